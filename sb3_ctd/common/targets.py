"""Return maths shared by the learners: masked means, n-step and lambda-returns on padded episode batches."""

from __future__ import annotations

import torch as th


def masked_mean(values: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """Mean of ``values`` over the steps that exist (``mask``), 0 for an empty mask."""
    mask = mask.to(values.dtype)
    return (values * mask).sum() / mask.sum().clamp_min(1.0)


def double_q_values(q_online: th.Tensor, target_q: th.Tensor) -> th.Tensor:
    """``Qhat(o_{t+1}, argmax_a Q(o_{t+1}, a))``, ``(B, T)``: the double-Q value of each next step.

    ``q_online`` holds the online Q-values of ``o_0 .. o_T`` (``(B, T + 1, n_actions)``),
    ``target_q`` the target network's of ``o_1 .. o_T`` (``(B, T, n_actions)``).
    """
    best = q_online[:, 1:].argmax(-1, keepdim=True)
    return target_q.gather(-1, best).squeeze(-1)


def n_step_returns(
    rewards: th.Tensor, dones: th.Tensor, next_values: th.Tensor, gamma: float, n_steps: int
) -> th.Tensor:
    """``G_t = sum_{i<n} gamma^i r_{t+i} + gamma^n V(o_{t+n})``, cut at the episode's end, ``(B, T)``.

    ``next_values[:, t]`` is ``V(o_{t+1})``; ``dones[:, t]`` says step t ended the episode (every
    stored episode ends with one, so steps past it, padding included, never enter a sum). The
    sums are one banded matrix product rather than a Python loop over ``n_steps``.
    """
    horizon = rewards.shape[1]
    done = dones.to(rewards.dtype)
    ended = th.cumsum(done, 1)  # episode ends at or before t
    rewards = rewards * (ended - done == 0)  # nothing after the end enters a sum
    steps = th.arange(horizon, device=rewards.device)
    lag = steps[:, None] - steps[None, :]  # [i, t] = i - t
    in_window = (lag >= 0) & (lag < n_steps)
    weights = th.where(in_window, gamma ** lag.clamp_min(0).to(rewards.dtype), 0.0)
    returns = rewards @ weights
    last = (steps + n_steps - 1).clamp_max(horizon - 1).expand_as(rewards)  # the window's last step
    alive = (ended.gather(1, last) - (ended - done) == 0).to(rewards.dtype)  # no end in the window
    return returns + alive * gamma**n_steps * next_values.gather(1, last)


def lambda_returns(
    rewards: th.Tensor, dones: th.Tensor, next_values: th.Tensor, gamma: float, lam: float
) -> th.Tensor:
    """Peng's Q(lambda) returns ``G_t = r_t + gamma ((1 - lambda) V(o_{t+1}) + lambda G_{t+1})``,
    ``G_t = r_t`` on the step that ends the episode, ``(B, T)``.

    ``lam=1`` is the Monte-Carlo return within the episode, ``lam=0`` the one-step target; in
    between, every step's target mixes the stored walk with the values of the cells it reached.
    ``next_values`` and ``dones`` as in :func:`n_step_returns`; one triangular matrix product.
    """
    if not 0.0 <= lam <= 1.0:
        raise ValueError(f"lam must be in [0, 1], got {lam!r}")
    horizon = rewards.shape[1]
    done = dones.to(rewards.dtype)
    ended = th.cumsum(done, 1)
    before_end = (ended - done == 0).to(rewards.dtype)  # the step exists: at or before the end
    per_step = (rewards + gamma * (1.0 - lam) * next_values * (1.0 - done)) * before_end
    steps = th.arange(horizon, device=rewards.device)
    lag = steps[:, None] - steps[None, :]  # [i, t] = i - t
    weights = th.where(lag >= 0, (gamma * lam) ** lag.clamp_min(0).to(rewards.dtype), 0.0)
    return per_step @ weights
