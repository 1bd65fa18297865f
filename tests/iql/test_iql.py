"""IQL and IQL + MI against hand computations: greedy exploitation, the double-Q n-step TD targets
and loss, and the sender's MI loss with the MI reward paid to both agents."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th
from helpers import on_booths, spbmaze

from sb3_ctd import IQL, IQLMI
from sb3_ctd.common.buffers import EpisodeBatch
from sb3_ctd.maze.core import AGENTS


def test_iql_exploits_greedily():
    model = IQL("MlpLstmPolicy", spbmaze(), seed=0)
    q = {a: th.randn(50, 7) for a in AGENTS}
    expected = np.stack([q[a].argmax(-1).numpy() for a in AGENTS], axis=1)
    np.testing.assert_array_equal(model._exploit_actions(q), expected)


def scripted_batch(lengths: list[int], seed: int = 0) -> EpisodeBatch:
    """Episodes of the given lengths (the last one truncated, the others exits), random rewards."""
    rng = np.random.default_rng(seed)
    n, horizon = len(lengths), max(lengths)
    steps = th.arange(horizon)
    mask = steps[None] < th.tensor(lengths)[:, None]
    dones = steps[None] == th.tensor(lengths)[:, None] - 1
    terminated = dones.clone()
    terminated[-1] = False
    rewards = th.as_tensor(rng.normal(size=(n, horizon)), dtype=th.float32) * mask
    return EpisodeBatch(
        observations={},
        actions=th.as_tensor(rng.integers(0, 7, size=(n, horizon, 2))),
        rewards=rewards,
        dones=dones,
        terminated=terminated,
        mask=mask,
        extras={},
        lengths=th.tensor(lengths),
    )


@pytest.mark.parametrize("n_steps", [1, 3])
def test_td_targets_are_double_q_n_step_returns_by_hand(n_steps):
    gamma = 0.9
    model = IQL("MlpLstmPolicy", spbmaze(), seed=0, n_steps=n_steps, gamma=gamma)
    batch = scripted_batch([5, 2, 4])
    q_online = th.randn(3, 6, 7)  # Q(o_t) for t = 0..T
    target_q = th.randn(3, 5, 7)  # Qhat(o_{t+1}) for t = 0..T-1
    for k in range(len(AGENTS)):
        got = model._td_targets(batch, k, q_online, target_q)
        for b, length in enumerate(batch.lengths.tolist()):
            for t in range(length):
                last = min(t + n_steps, length)  # the sum stops at the end (exit or limit alike)
                want = sum(gamma ** (i - t) * float(batch.rewards[b, i]) for i in range(t, last))
                if t + n_steps < length:  # bootstrap on o_{t+n}: the target's value of the online argmax
                    best = int(q_online[b, t + n_steps].argmax())
                    want += gamma**n_steps * float(target_q[b, t + n_steps - 1, best])
                assert float(got[b, t]) == pytest.approx(want, abs=1e-5), (k, b, t)


def test_the_td_loss_is_half_the_mean_square_error_on_the_steps_that_exist():
    model = IQL("MlpLstmPolicy", spbmaze(), seed=0, learning_starts=10**6)
    model.learn(200)
    batch = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    online = {a: model._unroll(batch, a) for a in AGENTS}
    losses = model._losses(batch, online)
    assert set(losses) == {"sender_td_loss", "receiver_td_loss"}
    mask = batch.mask.numpy()
    for k, agent in enumerate(AGENTS):
        q = online[agent].q_values.detach()
        targets = model._td_targets(batch, k, q, model._target_outputs(batch, k).detach()).numpy()
        taken = q[:, :-1].gather(-1, batch.actions[..., k : k + 1]).squeeze(-1).numpy()
        expected = 0.5 * ((taken - targets) ** 2)[mask].mean()
        assert losses[f"{agent}_td_loss"].item() == pytest.approx(expected, rel=1e-5)


def mi_bits(policy: np.ndarray, table: np.ndarray) -> float:
    """I(A; O) in bits of one state: ``policy`` p(a), ``table`` p(o | a)."""
    marginal = policy @ table
    return sum(
        policy[a] * table[a, o] * math.log2(table[a, o] / marginal[o])
        for a in range(len(policy))
        for o in range(table.shape[1])
        if policy[a] > 0 and table[a, o] > 0
    )


def test_iqlmi_pays_the_mi_reward_to_both_and_trains_the_senders_policy_towards_mi():
    model = IQLMI("MlpLstmPolicy", on_booths(), seed=0, beta=2.0, kappa=0.5, learning_starts=10**6)
    model.learn(200)
    batch = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    mi = batch.extras["mi"]
    assert (mi > 0).any()  # the agents start on their booths: the channel is live
    for k in range(len(AGENTS)):
        th.testing.assert_close(model._rewards(batch, k), batch.rewards + 2.0 * mi)
    online = {a: model._unroll(batch, a) for a in AGENTS}
    losses = model._losses(batch, online)
    assert set(losses) == {"sender_td_loss", "receiver_td_loss", "sender_mi_loss"}  # the sender's alone
    q = online["sender"].q_values[:, :-1].detach()
    policy = th.softmax(q / model.policy.temperature, -1).double().numpy()
    tables = batch.extras["mi_table"].double().numpy()
    values = [
        mi_bits(policy[b, t], tables[b, t])
        for b, length in enumerate(batch.lengths.tolist())
        for t in range(length)
    ]
    assert max(values) > 0.1
    assert losses["sender_mi_loss"].item() == pytest.approx(-0.5 * np.mean(values), rel=1e-4)
