"""The TD targets' arithmetic (``common/targets.py``): n-step returns against a direct sum."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from sb3_ctd.common.targets import n_step_returns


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
