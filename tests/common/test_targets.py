"""The TD targets' arithmetic (``common/targets.py``): n-step and lambda-returns against direct sums."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from sb3_ctd.common.targets import lambda_returns, n_step_returns


@pytest.mark.parametrize("n_steps", [1, 2, 3, 25])
def test_n_step_returns_match_a_direct_sum_cut_at_the_end(n_steps):
    rng = np.random.default_rng(n_steps)
    lengths = [5, 3, 1]
    horizon, gamma = max(lengths), 0.9
    rewards = th.zeros(len(lengths), horizon)
    dones = th.zeros(len(lengths), horizon, dtype=th.bool)
    next_values = th.as_tensor(rng.normal(size=(len(lengths), horizon)), dtype=th.float32)
    for b, length in enumerate(lengths):
        rewards[b, :length] = th.as_tensor(rng.normal(size=length))
        dones[b, length - 1] = True
    got = n_step_returns(rewards, dones, next_values, gamma, n_steps)
    for b, length in enumerate(lengths):
        for t in range(length):
            last = min(t + n_steps, length)  # the sum stops at the episode's end, bootstrapped before it
            want = sum(gamma ** (i - t) * rewards[b, i] for i in range(t, last))
            if t + n_steps < length:
                want = want + gamma**n_steps * next_values[b, t + n_steps - 1]
            assert got[b, t].item() == pytest.approx(float(want), abs=1e-5)
    if n_steps == 1:
        th.testing.assert_close(got, rewards + gamma * (~dones).float() * next_values)


def _random_episodes(seed: int, lengths: list[int]):
    rng = np.random.default_rng(seed)
    horizon = max(lengths)
    rewards = th.as_tensor(rng.normal(size=(len(lengths), horizon)), dtype=th.float32)  # padding too
    next_values = th.as_tensor(rng.normal(size=(len(lengths), horizon)), dtype=th.float32)
    dones = th.zeros(len(lengths), horizon, dtype=th.bool)
    for b, length in enumerate(lengths):
        dones[b, length - 1] = True
    return rewards, dones, next_values


@pytest.mark.parametrize("lam", [0.0, 0.5, 0.8, 1.0])
def test_lambda_returns_match_the_backward_recursion(lam):
    lengths, gamma = [6, 3, 1], 0.9
    rewards, dones, next_values = _random_episodes(int(lam * 10), lengths)
    got = lambda_returns(rewards, dones, next_values, gamma, lam)
    for b, length in enumerate(lengths):
        g = rewards[b, length - 1].item()  # the last step: its reward only
        assert got[b, length - 1].item() == pytest.approx(g, abs=1e-5)
        for t in reversed(range(length - 1)):
            g = rewards[b, t].item() + gamma * ((1 - lam) * next_values[b, t].item() + lam * g)
            assert got[b, t].item() == pytest.approx(g, abs=1e-5)


def test_lambda_returns_end_in_monte_carlo_and_one_step_targets():
    lengths = [5, 2, 4]
    rewards, dones, next_values = _random_episodes(3, lengths)
    mask = th.arange(max(lengths))[None, :] < th.tensor(lengths)[:, None]
    for lam, n_steps in [(1.0, max(lengths)), (0.0, 1)]:
        got = lambda_returns(rewards, dones, next_values, 0.99, lam)[mask]
        # n_step_returns ignores the padding's rewards as well
        th.testing.assert_close(got, n_step_returns(rewards, dones, next_values, 0.99, n_steps)[mask])


def test_lambda_outside_the_unit_interval_is_refused():
    rewards, dones, next_values = _random_episodes(0, [2])
    with pytest.raises(ValueError, match="lam must be in"):
        lambda_returns(rewards, dones, next_values, 0.99, 1.5)
