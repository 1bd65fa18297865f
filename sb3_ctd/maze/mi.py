"""Exact mutual information I(A^1; O^2) between the sender's action and the receiver's next observation.

The receiver's next observation depends on the sender's action only through the token, so
``p(o | a)`` is the simulator's ``p(token | sender action)`` table (:meth:`Maze.token_probabilities`,
shape ``(..., 7, 3)``). One formula serves both uses of the paper:

- the **MI reward**: uniform ``p(a) = 1/7`` (the same for every action taken in a state);
- the **MI loss**: ``p(a)`` the sender's current policy, differentiable through torch.

All values are in bits (log base 2), matching the paper's heat map (1.1 on a noiseless booth).
"""

from __future__ import annotations

import numpy as np
import torch

from sb3_ctd.channel.information import mutual_information_torch
from sb3_ctd.maze.cache import per_maze, read_only
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import N_ACTIONS, Maze


def mutual_information(token_probs: np.ndarray, policy: np.ndarray | None = None) -> np.ndarray:
    """I(A; O) in bits (numpy); ``policy`` defaults to uniform over the 7 actions (the MI reward)."""
    token_probs_t = torch.as_tensor(np.asarray(token_probs, dtype=np.float64))
    if policy is None:
        policy_t = torch.full(token_probs_t.shape[:-1], 1.0 / N_ACTIONS, dtype=torch.float64)
    else:
        policy_t = torch.as_tensor(np.asarray(policy, dtype=np.float64))
    mi = mutual_information_torch(token_probs_t, policy_t).numpy()
    return np.where(mi < 1e-12, 0.0, mi)  # rounding leaves ~1e-16 where no action can inform


def state_mi(maze: Maze, sender: np.ndarray, receiver: np.ndarray) -> np.ndarray:
    """The MI reward (uniform p(a)) of a batch of states given by sender and receiver cells."""
    return mutual_information(maze.token_probabilities(np.asarray(sender), np.asarray(receiver)))


def mi_reward_table(maze: Maze) -> np.ndarray:
    """MI reward of every state, shape ``(n_sender_cells, n_receiver_cells)``.

    Computes afresh; readers of a maze use its cached copy, :func:`mi_rewards`.
    """
    s = np.arange(maze.n_sender_cells)[:, None]
    r = np.arange(maze.n_receiver_cells)[None, :]
    return state_mi(maze, *np.broadcast_arrays(s, r))


@per_maze
def mi_rewards(maze: Maze) -> np.ndarray:
    """:func:`mi_reward_table` of ``maze``, computed once per maze and read-only."""
    return read_only(mi_reward_table(maze))


def mi_heatmap(config: PBMazeConfig) -> np.ndarray:
    """The paper's heat map: for each sender cell ``[y, x]``, the largest MI reward over the
    receiver's cells; NaN on the sender's walls."""
    maze = Maze.from_config(config)
    best = mi_rewards(maze).max(axis=1).reshape(maze.sender_floor.shape)
    return np.where(maze.sender_floor, best, np.nan)
