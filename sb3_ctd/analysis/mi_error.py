"""A learned MI source scored against PBMaze's exact MI (``mi_error``), and the two heat maps drawn
side by side (``draw_mi_error``).

The learned source (``mi="learned"``, :mod:`sb3_ctd.ctdl.learned_mi`) estimates the MI reward
I(A^1; O^2) of a state from both agents' observations; PBMaze knows it exactly
(:mod:`sb3_ctd.maze.mi`), so the estimate can be scored state by state: on the cells of the
paper's heat map (each sender cell, the receiver on its booth, nothing heard yet, either goal)
and on the states stored in the learner's replay.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sb3_ctd.channel.protocol import AGENTS
from sb3_ctd.ctdl.learned_mi import TokenModel, learned_tables_and_mi_numpy
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import GOAL_NAMES, Maze
from sb3_ctd.maze.mi import mi_rewards


def _learned_model(model: Any) -> TokenModel:
    mi_model = getattr(model, "mi_model", None)
    if not isinstance(mi_model, TokenModel):
        raise ValueError(f"{type(model).__name__} has no learned MI source: build it with mi='learned'")
    if not isinstance(model.env_identity, PBMazeConfig):
        raise ValueError(
            "mi_error scores a learned MI against PBMaze's exact MI: the model is of another env"
        )
    return mi_model


def learned_heatmap(model: Any) -> tuple[np.ndarray, np.ndarray]:
    """The learned MI reward of each heat-map cell, ``(n_goals, 3, sender_length)`` bits (NaN on
    walls): the sender on the cell with each goal, the receiver on its booth hearing nothing; and
    the exact heat map of those cells, ``(3, sender_length)``."""
    mi_model = _learned_model(model)
    maze = Maze.from_config(model.env_identity)
    cells = np.flatnonzero(maze.sender_floor.ravel())
    booth = np.full(len(cells), maze.receiver_booth)
    learned = np.full((len(GOAL_NAMES), maze.n_sender_cells), np.nan)
    for goal in range(len(GOAL_NAMES)):
        observations = {
            AGENTS[0]: maze.sender_observation(cells, np.full(len(cells), goal)),
            AGENTS[1]: maze.receiver_observation(booth, np.zeros(len(cells), dtype=np.int8)),
        }
        learned[goal, cells] = learned_tables_and_mi_numpy(mi_model, observations, model.device)[1]
    exact = np.full(maze.n_sender_cells, np.nan)
    exact[cells] = mi_rewards(maze)[cells, maze.receiver_booth]
    shape = maze.sender_floor.shape
    return learned.reshape(len(GOAL_NAMES), *shape), exact.reshape(shape)


def replay_states(model: Any) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The exact MI reward of every step stored in ``model``'s replay (a learner of a PBMaze
    env), ``(n_steps,)`` bits, and the steps' observations: the cells are read from the
    observations' agent grids and each episode's decoys from the sender's booth grid (the maze
    it was played in)."""
    config = model.env_identity
    if not isinstance(config, PBMazeConfig):
        raise ValueError("the exact MI of the replay's states needs a model of a PBMaze env")
    base = Maze.from_config(config)
    buffer = model.replay_buffer
    if len(buffer) == 0:
        return np.zeros(0), {}
    batch = buffer.get(np.arange(len(buffer)))
    mask = batch.mask.cpu().numpy()
    obs = {a: batch.observations[a][:, :-1].cpu().numpy()[mask] for a in AGENTS}
    n_s, n_r = base.n_sender_cells, base.n_receiver_cells
    sender = obs[AGENTS[0]][:, 2 * n_s : 3 * n_s].argmax(-1)
    receiver = obs[AGENTS[1]][:, 2 * n_r : 3 * n_r].argmax(-1)
    exact = np.zeros(len(sender))
    functional = {b.position for b in config.booths}
    grids, which = np.unique(obs[AGENTS[0]][:, n_s : 2 * n_s] > 0.5, axis=0, return_inverse=True)
    for g, grid in enumerate(grids):
        cells = (base.sender_xy(int(c)) for c in np.flatnonzero(grid))
        decoys = tuple(cell for cell in cells if cell not in functional)
        maze = base if decoys == base.decoys else base.with_decoys(decoys)
        rows = which.ravel() == g
        exact[rows] = mi_rewards(maze)[sender[rows], receiver[rows]]
    return exact, obs


def mi_error(model: Any) -> dict[str, Any]:
    """How far a learned MI source (``mi="learned"``) is from PBMaze's exact MI, in bits.

    :return: ``max_abs_bits`` and ``mean_abs_bits`` over the heat map's cells (each sender floor
        cell, the receiver on its booth; a cell's error is the larger over the two goals),
        ``replay_mean_abs_bits`` and ``replay_max_abs_bits`` over the steps in the replay
        (``replay_steps`` of them; None for an empty replay), ``worst_cell`` ``(x, y)`` and the
        maps themselves (``learned``: per goal; ``exact``), NaN on walls.
    """
    learned, exact = learned_heatmap(model)
    error = np.abs(learned - exact[None]).max(axis=0)  # NaN on walls
    y, x = np.unravel_index(np.nanargmax(error), error.shape)
    replay_exact, observations = replay_states(model)
    empty = len(replay_exact) == 0
    replay_learned = (
        replay_exact
        if empty
        else learned_tables_and_mi_numpy(_learned_model(model), observations, model.device)[1]
    )
    replay_error = np.abs(replay_learned - replay_exact)
    return {
        "max_abs_bits": float(np.nanmax(error)),
        "mean_abs_bits": float(np.nanmean(error)),
        "worst_cell": (int(x), int(y)),
        "replay_mean_abs_bits": None if empty else float(replay_error.mean()),
        "replay_max_abs_bits": None if empty else float(replay_error.max()),
        "replay_steps": len(replay_error),
        "learned": learned,
        "exact": exact,
    }


def draw_mi_error(model: Any, path: str | Path, command: str | None = None) -> Path:
    """The exact heat map and the learned one (the mean over the goals) side by side, PNG at
    ``path`` with the arrays beside it (``.json``)."""
    from sb3_ctd.experiments.heatmap import plot_heatmaps  # drawing code: loaded when drawn

    result = mi_error(model)
    config = model.env_identity
    maps = {"exact": result["exact"], "learned": result["learned"].mean(axis=0)}
    title = (
        f"MI reward, receiver on its booth: exact and learned "
        f"(max error {result['max_abs_bits']:.3f} bits at {result['worst_cell']})"
    )
    return plot_heatmaps({name: config for name in maps}, path, command=command, title=title, maps=maps)
