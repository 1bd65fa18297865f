"""A family of PBMaze layouts: a seeded generator and a fixed split into development and test mazes.

:func:`random_layout` draws what the paper's table of parameters lets vary: the two rooms'
lengths (3-8), both starts, 1-3 functional booths anywhere in the sender's room, alcoves included
(the first noiseless and free; the others noisy or costly), 0-3 decoys, and the receiver's booth
(the exits are the junction's, at the receiver room's far end). Every layout it returns is
checked by :func:`check_layout`: the task can be done within the episode limit through a
functional booth, and a noiseless free booth carries the room's largest MI.

:func:`layouts` is the fixed family: ``"dev"`` (the layouts one may tune on: the mirrored sender
room, the far-booth layout and generated ones), ``"test"`` (generated from seeds disjoint from
the development ones: report on them, never tune on them) and ``"fresh"`` (a second held-out
split, from seeds disjoint from both, kept for reporting once on defaults frozen after the
test split had been seen).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sb3_ctd.maze.config import CORRIDOR, ROWS, Booth, Cell, PBMazeConfig
from sb3_ctd.maze.core import Maze, steps_between
from sb3_ctd.maze.mi import mi_heatmap

#: Room lengths the generator draws from (both rooms), inclusive.
LENGTHS = (3, 8)
#: Noises of a noisy booth, and the cost of a costly one (the paper's MPBMaze values).
NOISES = (0.1, 0.3, 0.5)
COST = 0.4
#: The generator's seeds of each split: disjoint, so that no test layout is a development one.
SPLIT_SEEDS = {"dev": tuple(range(0, 6)), "test": tuple(range(1000, 1008)), "fresh": tuple(range(2000, 2008))}
SPLITS = tuple(SPLIT_SEEDS)


@dataclass(frozen=True)
class LayoutFacts:
    """What :func:`layout_facts` checks of a layout.

    :param sender_steps: the sender's fewest steps from its start to each functional booth.
    :param receiver_steps: the receiver's fewest steps from its start to its booth.
    :param exit_steps: the receiver's fewest steps from its booth to an exit.
    :param fastest: the fewest steps of a delivered episode: both on their booths, one hint, then
        the walk to the exit.
    :param booth_mi: the MI reward (bits) of each functional booth, with the receiver on its booth.
    :param room_max_mi: the largest MI reward of any sender cell.
    """

    sender_steps: dict[str, int]
    receiver_steps: int
    exit_steps: int
    fastest: int
    booth_mi: dict[str, float]
    room_max_mi: float


def layout_facts(config: PBMazeConfig) -> LayoutFacts:
    """The steps and MI of ``config``'s layout (see :class:`LayoutFacts`)."""
    maze = Maze.from_config(config)
    lr = config.receiver_length
    exits = [maze.receiver_cell(lr, 0), maze.receiver_cell(lr, 2)]
    receiver_steps = steps_between(maze.receiver_next, maze.receiver_start, [maze.receiver_booth])
    exit_steps = steps_between(maze.receiver_next, maze.receiver_booth, exits)
    sender_steps = maze.steps_to_booths()
    delivery = maze.fastest_delivery_step
    fastest = delivery + 1 + exit_steps if delivery >= 0 and exit_steps >= 0 else -1
    heat = mi_heatmap(config)
    booth_mi = {
        name: float(heat[b.position[1], b.position[0]]) for name, b in zip(config.booth_names, config.booths)
    }
    return LayoutFacts(sender_steps, receiver_steps, exit_steps, fastest, booth_mi, float(np.nanmax(heat)))


def check_layout(config: PBMazeConfig) -> LayoutFacts:
    """:func:`layout_facts`, with a ``ValueError`` for a layout the family must not hold: no
    delivered episode fits the episode limit, or a noiseless free booth does not carry the room's
    largest MI."""
    facts = layout_facts(config)
    if facts.fastest < 0 or facts.fastest > config.episode_limit:
        raise ValueError(
            f"no delivered episode fits the episode limit {config.episode_limit}: it needs {facts.fastest} "
            "steps (-1: a booth or an exit is unreachable)"
        )
    free = [n for n, b in zip(config.booth_names, config.booths) if b.noise == 0 and b.cost == 0]
    if not free or max(facts.booth_mi[n] for n in free) < facts.room_max_mi - 1e-9:
        raise ValueError("no noiseless free booth carries the room's largest MI")
    return facts


def _cells(length: int) -> list[Cell]:
    return [(x, y) for y in range(ROWS) for x in range(length)]


def _draw(rng: np.random.Generator, episode_limit: int) -> PBMazeConfig:
    """One draw of the generator (not yet checked)."""
    ls, lr = (int(rng.integers(LENGTHS[0], LENGTHS[1] + 1)) for _ in range(2))
    corridor = [(x, CORRIDOR) for x in range(ls)]
    sender_start = corridor[int(rng.integers(len(corridor)))]
    free = [c for c in _cells(ls) if c != sender_start]
    n_booths = int(rng.integers(1, 4))
    picks = rng.choice(len(free), size=min(n_booths, len(free)), replace=False)
    booths = [Booth(free[int(picks[0])], name="perfect")]
    for i in picks[1:]:
        if rng.random() < 0.5:
            booths.append(Booth(free[int(i)], noise=float(rng.choice(NOISES)), name=f"noisy{len(booths)}"))
        else:
            booths.append(Booth(free[int(i)], cost=COST, name=f"costly{len(booths)}"))
    taken = {b.position for b in booths}
    rest = [c for c in free if c not in taken]
    n_decoys = min(int(rng.integers(0, 4)), len(rest))
    decoys = tuple(rest[int(i)] for i in rng.choice(len(rest), size=n_decoys, replace=False))
    receiver_booth = _cells(lr)[int(rng.integers(ROWS * lr))]
    starts = [(x, CORRIDOR) for x in range(lr + 1) if (x, CORRIDOR) != receiver_booth]
    receiver_start = starts[int(rng.integers(len(starts)))]
    return PBMazeConfig(
        sender_length=ls,
        receiver_length=lr,
        sender_start=sender_start,
        receiver_start=receiver_start,
        booths=tuple(booths),
        receiver_booth=receiver_booth,
        decoys=decoys,
        episode_limit=episode_limit,
    )


def random_layout(seed: int, episode_limit: int = 20, max_draws: int = 1000) -> PBMazeConfig:
    """A random layout of the family, the same for the same ``seed``: the first draw of a
    generator seeded with ``seed`` that :func:`check_layout` accepts.

    :param episode_limit: the layout's episode limit (the paper's 20).
    :param max_draws: draws before giving up with a ``ValueError``.
    """
    rng = np.random.default_rng(seed)
    for _ in range(max_draws):
        config = _draw(rng, episode_limit)
        try:
            check_layout(config)
        except ValueError:
            continue
        return config
    raise ValueError(f"no layout passed the checks in {max_draws} draws (seed {seed}, limit {episode_limit})")


def mirrored_room() -> PBMazeConfig:
    """SPBMaze with the sender's room mirrored: the booth at the corridor's left dead end, 3 steps
    from the sender, and the decoys mirrored with it."""
    return PBMazeConfig.spbmaze(
        sender_start=(3, 1), booths=(Booth((0, 1), name="booth"),), decoys=((7, 0), (5, 2))
    )


def far_booth() -> PBMazeConfig:
    """A far booth: the sender's booth in an alcove 6 steps from its start, a receiver room of 5
    cells with the receiver 3 steps from its booth."""
    return PBMazeConfig(
        sender_length=8,
        receiver_length=5,
        sender_start=(1, 1),
        receiver_start=(3, 1),
        booths=(Booth((6, 0), name="booth"),),
        receiver_booth=(0, 1),
        decoys=(),
    )


def layouts(split: str, n: int | None = None) -> list[PBMazeConfig]:
    """The family's layouts of ``split`` (``"dev"`` or ``"test"``), the same on every call; the
    first ``n`` of them (default: all). ``"dev"`` starts with :func:`mirrored_room` and
    :func:`far_booth`, then the generated ones; ``"test"`` is generated only."""
    names = layout_names(split, n)
    fixed = {"mirrored": mirrored_room, "far-booth": far_booth}
    return [fixed[name]() if name in fixed else random_layout(int(name.split("-")[1])) for name in names]


def layout_names(split: str, n: int | None = None) -> list[str]:
    """Names of :func:`layouts` ``(split, n)``, in the same order: ``mirrored``, ``far-booth``,
    then ``seed-S`` for the generator's seed ``S``."""
    if split not in SPLIT_SEEDS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    names = (["mirrored", "far-booth"] if split == "dev" else []) + [f"seed-{s}" for s in SPLIT_SEEDS[split]]
    if n is not None and not 1 <= n <= len(names):
        raise ValueError(f"n must be in [1, {len(names)}] for the {split} split, got {n}")
    return names[:n]
