"""The per-maze caches of derived tables: each module that computes a table keeps it per
:class:`~sb3_ctd.maze.core.Maze` object (weakly), so every reader of one maze shares one copy and
a redrawn decoy layout never reads another layout's tables."""

from __future__ import annotations

import functools
import weakref
from collections.abc import Callable
from typing import TypeVar

import numpy as np

_M = TypeVar("_M")
_T = TypeVar("_T")


def read_only(array: np.ndarray) -> np.ndarray:
    """``array``, marked read-only (a cached table is shared by every reader)."""
    array.setflags(write=False)
    return array


def per_maze(compute: Callable[[_M], _T]) -> Callable[[_M], _T]:
    """``compute``, memoised per :class:`~sb3_ctd.maze.core.Maze` object (weakly: an entry goes
    with its maze), so that every reader of one maze (the env, the learners, the belief) shares
    one computed table."""
    memo: weakref.WeakKeyDictionary[_M, _T] = weakref.WeakKeyDictionary()

    @functools.wraps(compute)
    def cached(maze: _M) -> _T:
        if maze not in memo:
            memo[maze] = compute(maze)
        return memo[maze]

    return cached
