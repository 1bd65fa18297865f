"""Checking actions at the envs' doors: a wrong action is a one-line ValueError, never a silent cast.

Every interface (the central env, the PettingZoo env, the wrappers) reads its actions through
these two functions, so that they accept and reject the same things.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_ctd.maze.core import N_ACTIONS


def _integral(value: Any, n: int, name: str, shapes: tuple[tuple[int, ...], ...]) -> int:
    """``value`` (a numpy or Python number, or an array of one of ``shapes``) as an int in ``[0, n)``."""
    array = np.asarray(value)
    if array.shape not in shapes or array.dtype.kind not in "iuf":
        raise ValueError(
            f"{name} must be one int in [0, {n}), got {value!r} (shape {array.shape}, dtype {array.dtype})"
        )
    item = array.item() if array.shape == () else array[0].item()
    if item % 1 != 0:  # also catches nan and inf
        raise ValueError(f"{name} must be an int in [0, {n}), got {value!r}")
    return int(item)


def as_action(value: Any, n: int, name: str = "action") -> int:
    """``value`` as an int in ``[0, n)``, else a ValueError naming ``name``.

    Accepts Python and numpy integers, integral floats and integer arrays of shape ``()`` or
    ``(1,)`` (what ``space.sample()`` and SB3's ``predict`` return); rejects bools and strings so
    that a mistaken action fails loudly instead of being cast.
    """
    if value.__class__ is not int:  # fast path for the common case
        value = _integral(value, n, name, ((), (1,)))
    if not 0 <= value < n:
        raise ValueError(f"{name} must be in [0, {n}), got {value}")
    return value


def as_joint_action(action: Any) -> tuple[int, int]:
    """``action`` as ``(sender, receiver)`` ints in ``[0, 7)``, else a ValueError saying what is wrong.

    Accepts an integer (or integral-float) array of shape ``(2,)``, what SB3 hands a
    ``MultiDiscrete`` env, or a tuple or list of two scalars of the kinds :func:`as_action`
    accepts; rejects bools, non-integral floats, strings and anything of another length or shape.
    """
    if action.__class__ is np.ndarray:
        if action.shape != (2,) or action.dtype.kind not in "iuf":
            raise ValueError(
                f"action must be a pair (sender, receiver) of ints in [0, {N_ACTIONS}), got an array of "
                f"shape {action.shape} and dtype {action.dtype}"
            )
        action = action.tolist()
    elif not isinstance(action, (tuple, list)) or len(action) != 2:
        raise ValueError(
            f"action must be a pair (sender, receiver) of ints in [0, {N_ACTIONS}), got {action!r}"
        )
    a_s, a_r = action
    if a_s.__class__ is not int:
        a_s = _integral(a_s, N_ACTIONS, "action[0] (sender)", ((),))
    if a_r.__class__ is not int:
        a_r = _integral(a_r, N_ACTIONS, "action[1] (receiver)", ((),))
    if not (0 <= a_s < N_ACTIONS and 0 <= a_r < N_ACTIONS):
        raise ValueError(f"action {(a_s, a_r)} is outside MultiDiscrete([{N_ACTIONS}, {N_ACTIONS}])")
    return a_s, a_r
