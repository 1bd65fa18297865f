"""The speaker-listener zone env's configuration: the reception zone and the episode length, and
who hears what (:func:`in_zone`), shared by the env and its channel."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

SPEAKER, LISTENER = "speaker_0", "listener_0"
#: The words the speaker can say (its actions) and the listener's moves (no-op, left, right, down, up).
N_WORDS, N_MOVES = 3, 5
#: The listener's observation: velocity (2), the landmarks relative to it (3 x 2), the word (3).
LISTENER_OBS_DIM, COMM_INDEX = 11, 8


@dataclass(frozen=True)
class ZoneConfig:
    """The reception zone and the episode length.

    :param relay_landmark: the landmark (0-2) the relay point is anchored to, or None for a fixed
        point of the arena.
    :param relay_offset: the relay point relative to that landmark (or the fixed point).
    :param radius: the zone's radius around the relay point (the arena is ``[-1, 1]^2``).
    :param max_cycles: steps per episode (mpe2's ``max_cycles``).
    :param use_intermediate_reward: add ``intermediate_reward`` to both agents' reward on every
        step whose word reaches the listener (the IQL + IR baseline's env, as on PBMaze); the
        task reward stays in ``info["task_reward"]``.
    :param intermediate_reward: the size of that reward.
    """

    relay_landmark: int | None = 0
    relay_offset: tuple[float, float] = (0.0, 0.0)
    radius: float = 0.3
    max_cycles: int = 25
    use_intermediate_reward: bool = False
    intermediate_reward: float = 1.0

    def __post_init__(self) -> None:
        if self.relay_landmark is not None and (
            isinstance(self.relay_landmark, bool) or self.relay_landmark not in (0, 1, 2)
        ):
            raise ValueError(f"relay_landmark must be 0, 1, 2 or None, got {self.relay_landmark!r}")
        offset = tuple(self.relay_offset)
        if len(offset) != 2 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in offset):
            raise ValueError(f"relay_offset must be two finite numbers, got {self.relay_offset!r}")
        object.__setattr__(self, "relay_offset", (float(offset[0]), float(offset[1])))
        if not (isinstance(self.radius, (int, float)) and math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"radius must be a finite number > 0, got {self.radius!r}")
        if isinstance(self.max_cycles, bool) or not isinstance(self.max_cycles, int) or self.max_cycles < 1:
            raise ValueError(f"max_cycles must be an int >= 1, got {self.max_cycles!r}")
        if not isinstance(self.use_intermediate_reward, (bool, np.bool_)):
            raise ValueError(f"use_intermediate_reward must be a bool, got {self.use_intermediate_reward!r}")
        object.__setattr__(self, "use_intermediate_reward", bool(self.use_intermediate_reward))
        if isinstance(self.intermediate_reward, bool) or not (
            isinstance(self.intermediate_reward, (int, float)) and math.isfinite(self.intermediate_reward)
        ):
            raise ValueError(f"intermediate_reward must be a finite number, got {self.intermediate_reward!r}")
        object.__setattr__(self, "intermediate_reward", float(self.intermediate_reward))

    def to_dict(self) -> dict[str, Any]:
        """The config as plain values (JSON-able)."""
        data = asdict(self)
        data["relay_offset"] = list(self.relay_offset)
        return data

    def difference(self, other: Any) -> str:
        """What differs from ``other``, for the channel protocol's one-line refusal."""
        if not isinstance(other, ZoneConfig):
            return f"{self!r} != {other!r}"
        mine, theirs = self.to_dict(), other.to_dict()
        return ", ".join(f"{k}: {mine[k]!r} != {theirs[k]!r}" for k in mine if mine[k] != theirs[k])


def relay_points(config: ZoneConfig, landmarks: np.ndarray) -> np.ndarray:
    """``(..., 2)``: the relay point of each world, given its landmarks ``(..., 3, 2)``."""
    offset = np.asarray(config.relay_offset)
    if config.relay_landmark is None:
        return np.broadcast_to(offset, landmarks.shape[:-2] + (2,)).copy()
    return landmarks[..., config.relay_landmark, :] + offset


def shaped_rewards(config: ZoneConfig, rewards: npt.ArrayLike, live: npt.ArrayLike) -> np.ndarray:
    """The rewards paid for task rewards ``rewards`` on steps whose word was ``live``: the task
    reward, plus the intermediate reward on live steps where the config asks for it."""
    paid = np.asarray(rewards, dtype=np.float64)
    if config.use_intermediate_reward:
        paid = paid + config.intermediate_reward * np.asarray(live, dtype=np.float64)
    return paid


def in_zone(config: ZoneConfig, listener_pos: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
    """``(...)`` bool: whether the listener at ``listener_pos`` ``(..., 2)`` hears the speaker."""
    distance = np.linalg.norm(listener_pos - relay_points(config, landmarks), axis=-1)
    return np.asarray(distance <= config.radius)
