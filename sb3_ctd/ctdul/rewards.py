"""CTDUL's rewards after the switch: the early-delivery bonus and the listener bonus (pure functions)."""

from __future__ import annotations

import torch as th


def first_deliveries(delivered: th.Tensor) -> th.Tensor:
    """``(B, T)`` float: 1 on the first delivered step of each episode, 0 elsewhere."""
    delivered = delivered.to(th.float32)
    return delivered * (th.cumsum(delivered, dim=1) == 1)


def delivery_bonuses(
    delivered: th.Tensor, bonus: float, episode_limit: int, first_step: int = 0
) -> th.Tensor:
    """``(B, T)`` float: CTDUL's delivery bonus on each step.

    ``bonus`` on the step of the first delivered message of each episode, shrunk linearly with that
    step from ``first_step`` (the full bonus there and before) to 0 at ``episode_limit``: a message
    is worth the time left to use it, so the sender is paid to deliver early rather than merely to
    deliver, and, paid once, not for camping after it.
    """
    first = first_deliveries(delivered)
    steps = th.arange(first.shape[1], device=first.device, dtype=first.dtype)
    left = 1.0 - (steps - first_step).clamp_min(0.0) / (episode_limit - first_step)
    return bonus * first * left


def listener_keys(receiver_obs: th.Tensor, n_cells: int) -> th.Tensor:
    """``(..., T)`` long: for each step ``t``, the pair (the last token the receiver has been
    shown up to ``o_{t+1}``, its cell in ``o_{t+1}``) as ``2 * cell + (token > 0)``; -1 on the
    steps before any token was heard.

    :param receiver_obs: ``(..., T + 1, obs_dim)`` receiver observations, ``[wall grid, booth
        grid, agent grid, token]`` (:meth:`~sb3_ctd.maze.core.Maze.receiver_observation`).
    :param n_cells: the cells of the receiver's room (each grid's size).
    """
    tokens = receiver_obs[..., -1]
    cells = receiver_obs[..., 2 * n_cells : 3 * n_cells].argmax(-1)
    steps = th.arange(tokens.shape[-1], device=tokens.device).expand_as(tokens)
    last = th.cummax(th.where(tokens != 0, steps, 0), dim=-1).values
    heard = tokens.gather(-1, last)[..., 1:]
    keys = 2 * cells[..., 1:] + (heard > 0).long()
    return th.where(heard != 0, keys, -1)


def listener_bonuses(keys: th.Tensor, counts: th.Tensor, bonus: float) -> th.Tensor:
    """``(..., T)`` float: ``bonus / sqrt(N)`` on each step with a key (:func:`listener_keys`),
    ``N`` its count (at least 1); 0 on the steps before a token was heard."""
    n = counts[keys.clamp_min(0)].clamp_min(1.0)
    return th.where(keys >= 0, bonus / n.sqrt(), 0.0)
