"""Configuration of the phone-booth maze (PBMaze): every parameter of the paper's table.

Geometry: each room is a band of 3 rows (``y`` in 0, 1, 2) and ``length`` columns; row 1 is a
corridor, rows 0 and 2 are wall except cells that hold a booth (alcoves). The receiver's room has
one more column, the junction ``x = receiver_length``, whose top and bottom cells are the UP and
DOWN exits.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

Cell = tuple[int, int]

ROWS = 3
CORRIDOR = 1


#: What a booth's cost is charged for (``PBMazeConfig.booth_cost_per``).
BOOTH_COST_PER = ("step", "hint")


@dataclass(frozen=True)
class Booth:
    """A functional phone booth in the sender's room, connected to the receiver's booth.

    :param position: ``(x, y)`` cell in the sender's room (corridor, or an alcove in row 0 or 2).
    :param cost: reward ``-cost`` for using this booth: on every step the sender stands on it, or
        on every HINT taken on it (live channel or not), as ``PBMazeConfig.booth_cost_per`` says.
    :param noise: probability that a message sent on a live channel is dropped.
    :param name: name reported in ``info["booth"]`` and in evaluation metrics.
    """

    position: Cell
    cost: float = 0.0
    noise: float = 0.0
    name: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _as_cell(self.position, "Booth.position"))
        cost, noise = _as_float(self.cost, "Booth.cost"), _as_float(self.noise, "Booth.noise")
        if not 0.0 <= noise <= 1.0:
            raise ValueError(f"Booth.noise must be in [0, 1], got {self.noise!r}")
        if cost < 0.0:
            raise ValueError(f"Booth.cost must be >= 0, got {self.cost!r}")
        object.__setattr__(self, "cost", cost)
        object.__setattr__(self, "noise", noise)


def _as_float(value: Any, name: str) -> float:
    """A finite float, else a ValueError naming the field (NaN or inf would poison every return)."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a float, got {value!r}") from None
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return out


def _as_cell(value: Any, name: str) -> Cell:
    try:
        x, y = value
        cell = (int(x), int(y))
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an (x, y) pair of ints, got {value!r}") from None
    if cell != tuple(value):
        raise ValueError(f"{name} must be an (x, y) pair of ints, got {value!r}")
    return cell


@dataclass(frozen=True)
class PBMazeConfig:
    """Every parameter of the paper's PBMaze table; validated on construction.

    :param sender_length: columns of the sender's room.
    :param receiver_length: columns of the receiver's room, not counting the junction column.
    :param sender_start: the sender's start cell.
    :param receiver_start: the receiver's start cell.
    :param booths: the functional booths of the sender's room.
    :param receiver_booth: the receiver's booth cell.
    :param decoys: cells of decoy booths (look like booths, do nothing). With ``reinit_decoys`` an
        int is accepted too: the number of decoys, drawn at every reset.
    :param reinit_decoys: redraw the decoy cells at every reset.
    :param correct_reward: reward for leaving by the goal's exit.
    :param wrong_reward: reward for leaving by the other exit.
    :param use_intermediate_reward: reward ``intermediate_reward`` on every step taken with the
        sender on a functional booth and the receiver on its booth (the IR baselines).
    :param intermediate_reward: the size of that reward.
    :param booth_cost_per: what a booth's ``cost`` is charged for: ``"step"`` (every step the
        sender stands on the booth, the paper's "cost of using the booth") or ``"hint"`` (every HINT
        taken on it). Under ``"hint"`` a sender that does not hint uses a costly booth for free,
        while the MI reward (uniform p(a)) still pays for standing on it.
    :param episode_limit: steps before the episode is truncated.
    """

    sender_length: int = 8
    receiver_length: int = 4
    sender_start: Cell = (4, 1)
    receiver_start: Cell = (2, 1)
    booths: tuple[Booth, ...] = (Booth((7, 1), name="booth"),)
    receiver_booth: Cell = (0, 1)
    decoys: tuple[Cell, ...] | int = ((0, 0), (2, 2))
    reinit_decoys: bool = False
    correct_reward: float = 1.0
    wrong_reward: float = -0.5
    use_intermediate_reward: bool = False
    intermediate_reward: float = 1.0
    booth_cost_per: str = "step"
    episode_limit: int = 20
    _booth_names: tuple[str, ...] = field(init=False, repr=False, compare=False, default=())

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name in ("sender_length", "receiver_length", "episode_limit"):
            value = getattr(self, name)
            try:
                is_int = not isinstance(value, bool) and int(value) == value
            except (TypeError, ValueError, OverflowError):
                is_int = False
            if not is_int:
                raise ValueError(f"{name} must be an int, got {value!r}")
            set_(self, name, int(value))
        if self.sender_length < 1:
            raise ValueError(f"sender_length must be >= 1, got {self.sender_length}")
        if self.receiver_length < 1:
            raise ValueError(f"receiver_length must be >= 1, got {self.receiver_length}")
        if self.episode_limit < 1:
            raise ValueError(f"episode_limit must be >= 1, got {self.episode_limit}")
        set_(self, "sender_start", _as_cell(self.sender_start, "sender_start"))
        set_(self, "receiver_start", _as_cell(self.receiver_start, "receiver_start"))
        set_(self, "receiver_booth", _as_cell(self.receiver_booth, "receiver_booth"))
        booths = tuple(b if isinstance(b, Booth) else Booth(**b) for b in self.booths)
        set_(self, "booths", booths)
        for name in ("correct_reward", "wrong_reward", "intermediate_reward"):
            set_(self, name, _as_float(getattr(self, name), name))
        set_(self, "reinit_decoys", bool(self.reinit_decoys))
        set_(self, "use_intermediate_reward", bool(self.use_intermediate_reward))
        if self.booth_cost_per not in BOOTH_COST_PER:
            raise ValueError(f"booth_cost_per must be one of {BOOTH_COST_PER}, got {self.booth_cost_per!r}")
        self._validate_geometry()
        names = tuple(b.name or f"booth{i}" for i, b in enumerate(self.booths))
        if len(set(names)) != len(names):
            raise ValueError(f"booths: names must be unique, got {names}")
        set_(self, "_booth_names", names)

    def _validate_geometry(self) -> None:
        if not self.booths:
            raise ValueError("booths: at least one functional booth is needed")
        booth_cells = [b.position for b in self.booths]
        for i, cell in enumerate(booth_cells):
            self._check_in_sender_room(cell, f"booths[{i}].position")
        if len(set(booth_cells)) != len(booth_cells):
            raise ValueError(f"booths: two booths share a cell: {booth_cells}")
        if isinstance(self.decoys, bool):
            raise ValueError(f"decoys must be a tuple of cells or an int, got {self.decoys!r}")
        if isinstance(self.decoys, int):
            if not self.reinit_decoys:
                raise ValueError("decoys: a number of decoys needs reinit_decoys=True; give cells instead")
            if self.decoys < 0:
                raise ValueError(f"decoys must be >= 0, got {self.decoys}")
            n_decoys = self.decoys
        else:
            decoys = tuple(_as_cell(c, f"decoys[{i}]") for i, c in enumerate(self.decoys))
            object.__setattr__(self, "decoys", decoys)
            for i, cell in enumerate(decoys):
                self._check_in_sender_room(cell, f"decoys[{i}]")
                if cell in booth_cells:
                    raise ValueError(f"decoys[{i}] {cell} overlaps a functional booth")
            if len(set(decoys)) != len(decoys):
                raise ValueError(f"decoys: two decoys share a cell: {decoys}")
            n_decoys = len(decoys)
        self._check_in_sender_room(self.sender_start, "sender_start")
        sender_floor = {(x, CORRIDOR) for x in range(self.sender_length)} | set(booth_cells)
        if not self.reinit_decoys and not isinstance(self.decoys, int):
            sender_floor |= set(self.decoys)
        if self.sender_start not in sender_floor:
            raise ValueError(
                f"sender_start {self.sender_start} is in a wall: it must be on the corridor (y=1) or a "
                "booth's alcove" + (" (decoys move when reinit_decoys=True)" if self.reinit_decoys else "")
            )
        if self.reinit_decoys:
            free = ROWS * self.sender_length - len(set(booth_cells) | {self.sender_start})
            if n_decoys > free:
                raise ValueError(f"decoys: {n_decoys} decoys cannot be redrawn on {free} free cells")
        rx, ry = self.receiver_booth
        if not (0 <= rx < self.receiver_length and 0 <= ry < ROWS):
            raise ValueError(
                f"receiver_booth {self.receiver_booth} is outside the receiver's room "
                f"(x in [0, {self.receiver_length - 1}], y in [0, 2]; the junction column has no booth)"
            )
        sx, sy = self.receiver_start
        if sx == self.receiver_length and sy != CORRIDOR and 0 <= sy < ROWS:
            raise ValueError(f"receiver_start {self.receiver_start} is on an exit")
        if not (0 <= sx <= self.receiver_length and 0 <= sy < ROWS):
            raise ValueError(f"receiver_start {self.receiver_start} is outside the receiver's room")
        if sy != CORRIDOR and self.receiver_start != self.receiver_booth:
            raise ValueError(
                f"receiver_start {self.receiver_start} is in a wall: it must be on the corridor (y=1) "
                "or the receiver's booth alcove"
            )

    def _check_in_sender_room(self, cell: Cell, name: str) -> None:
        x, y = cell
        if not (0 <= x < self.sender_length and 0 <= y < ROWS):
            raise ValueError(
                f"{name} {cell} is outside the sender's room "
                f"(x in [0, {self.sender_length - 1}], y in [0, 2])"
            )

    # ------------------------------------------------------------------ derived facts
    @property
    def booth_names(self) -> tuple[str, ...]:
        """Names of the functional booths, in the order of ``booths``."""
        return self._booth_names

    @property
    def random_guess_return(self) -> float:
        """The expected task return of a receiver that guesses its exit: half the correct exit's
        reward and half the wrong one's (0.25 in the paper's mazes)."""
        return (self.correct_reward + self.wrong_reward) / 2

    @property
    def n_decoys(self) -> int:
        return self.decoys if isinstance(self.decoys, int) else len(self.decoys)

    def replace(self, **changes: Any) -> PBMazeConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def difference(self, other: PBMazeConfig) -> str:
        """The fields ``other`` differs in, ``name: mine -> other's`` (or ``decoy layout``)."""
        a, b = self.to_dict(), other.to_dict()
        return ", ".join(f"{k}: {a[k]!r} -> {b.get(k)!r}" for k in a if a[k] != b.get(k)) or "decoy layout"

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict; ``PBMazeConfig.from_dict`` inverts it."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.init}
        out["booths"] = [dataclasses.asdict(b) for b in self.booths]
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PBMazeConfig:
        data = dict(data)
        data["booths"] = tuple(Booth(**b) if isinstance(b, dict) else b for b in data.get("booths", ()))
        if not isinstance(data.get("decoys", ()), int):
            data["decoys"] = tuple(tuple(c) for c in data.get("decoys", ()))
        return cls(**data)

    # ------------------------------------------------------------------ presets
    @classmethod
    def spbmaze(cls, **overrides: Any) -> PBMazeConfig:
        """Single Phone Booth Maze: one noiseless booth at the corridor's dead end, two decoys."""
        base = cls(
            sender_length=8,
            receiver_length=4,
            sender_start=(4, 1),
            receiver_start=(2, 1),
            booths=(Booth((7, 1), name="booth"),),
            receiver_booth=(0, 1),
            decoys=((0, 0), (2, 2)),
        )
        return base.replace(**overrides) if overrides else base

    @classmethod
    def mpbmaze(cls, noise: float = 0.5, **overrides: Any) -> PBMazeConfig:
        """Multiple Phone Booth Maze: a perfect, a costly (0.4) and a noisy booth (``noise``)."""
        base = cls(
            sender_length=5,
            receiver_length=3,
            sender_start=(3, 1),
            receiver_start=(1, 1),
            booths=(
                Booth((1, 1), name="perfect"),
                Booth((4, 1), cost=0.4, name="costly"),
                Booth((3, 0), noise=noise, name="noisy"),
            ),
            receiver_booth=(0, 1),
            decoys=(),
        )
        return base.replace(**overrides) if overrides else base
