"""The C-Net policy: shapes, the dueling identity, no sharing between roles, recurrent predict."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import random_rollout, spbmaze, stack

from sb3_ctd.common.policies import MlpLstmPolicy
from sb3_ctd.maze.core import AGENTS


@pytest.fixture(scope="module")
def env() -> gym.Env:
    return spbmaze()


@pytest.fixture
def policy(env) -> MlpLstmPolicy:
    th.manual_seed(0)
    return MlpLstmPolicy(env.observation_space, env.action_space, lambda _: 1e-4)


def rollout_observations(env: gym.Env, n_steps: int, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """Observations of a random-action rollout (resets included), for feeding the policy."""
    return random_rollout(env, n_steps, seed)[0]


def test_network_shapes_q_message_and_features(policy, env):
    for agent in AGENTS:
        dim = env.observation_space[agent].shape[0]
        out = policy.q_net[agent](th.randn(6, 4, dim))  # (T, B, obs_dim), time-major
        assert out.q_values.shape == (6, 4, 7)
        assert out.message.shape == (6, 4)
        assert out.features.shape == (6, 4, 128)
        assert out.state[0].shape == out.state[1].shape == (1, 4, 128)


def test_dueling_head_q_is_value_plus_centred_advantage(policy, env):
    net = policy.q_net["sender"]
    obs = th.randn(5, 3, env.observation_space["sender"].shape[0])
    out = net(obs)
    hidden = net.trunk(out.features)
    value, advantage = net.value(hidden), net.advantage(hidden)
    th.testing.assert_close(out.q_values, value + advantage - advantage.mean(-1, keepdim=True))
    th.testing.assert_close(out.q_values.mean(-1), value.squeeze(-1))  # the mean of Q is V


def test_no_parameters_shared_between_roles_and_targets_start_equal(policy):
    sender = {p.data_ptr() for p in policy.q_net["sender"].parameters()}
    receiver = {p.data_ptr() for p in policy.q_net["receiver"].parameters()}
    target = {p.data_ptr() for p in policy.q_net_target.parameters()}
    assert not sender & receiver and not (sender | receiver) & target
    for online, tgt in zip(policy.q_net.parameters(), policy.q_net_target.parameters()):
        assert th.equal(online, tgt) and not tgt.requires_grad
    optimised = {p.data_ptr() for group in policy.optimizer.param_groups for p in group["params"]}
    assert optimised == sender | receiver  # the targets are never stepped


def test_xavier_weights_and_zero_biases(policy):
    """Xavier-uniform weights: U(-b, b) with b = sqrt(6 / (fan_in + fan_out)), so a mean square of
    b^2 / 3 (torch's default init, U(+-1/sqrt(fan_in)), has a third of it or less)."""
    for name, param in policy.q_net.named_parameters():
        if "bias" in name:
            assert not param.any(), name
        else:
            fan_out, fan_in = param.shape
            bound = np.sqrt(6.0 / (fan_in + fan_out))
            values = param.detach().numpy().ravel()
            assert np.abs(values).max() <= bound + 1e-6, name
            # the mean of x^2 over n draws: b^2 / 3, with a relative sd of sqrt(0.8 / n)
            tolerance = 5 * np.sqrt(0.8 / values.size)
            assert np.mean(values**2) == pytest.approx(bound**2 / 3, rel=tolerance), name


def test_states_along_matches_the_lstm_unroll(policy, env):
    net = policy.q_net["receiver"]
    obs = th.randn(7, 2, env.observation_space["receiver"].shape[0])
    h, c = net.states_along(obs)
    features, (h_last, c_last) = net.lstm(obs)
    th.testing.assert_close(h, features)  # the LSTM's output is its hidden state
    th.testing.assert_close(h[-1:], h_last)
    th.testing.assert_close(c[-1:], c_last)


def test_predict_single_and_vectorised_observations_agree(policy, env):
    observations = rollout_observations(env, 4)
    batch = stack(observations)
    actions, (h, c) = policy.predict(batch, deterministic=True)
    assert actions.shape == (4, 2) and h.shape == c.shape == (2, 4, 128)
    for i, obs in enumerate(observations):
        single, state = policy.predict(obs, deterministic=True)
        assert single.shape == (2,)
        np.testing.assert_array_equal(single, actions[i])
        np.testing.assert_allclose(state[0][:, 0], h[:, i], atol=1e-6)


def test_predict_carries_state_like_an_unroll_of_the_whole_episode(policy, env):
    observations = rollout_observations(env, 6)
    state, probs = None, []
    for t, obs in enumerate(observations):
        p, state = policy.action_probabilities(stack([obs]), state, np.array([t == 0]))
        probs.append(p[0])
    sequence = {a: th.as_tensor(stack(observations)[a])[:, None] for a in AGENTS}
    for k, agent in enumerate(AGENTS):
        unrolled = policy.probabilities(policy.q_net[agent](sequence[agent]).q_values[:, 0])
        np.testing.assert_allclose(np.stack(probs)[:, k], unrolled.detach().numpy(), atol=1e-6)


def test_episode_start_zeroes_the_state_of_those_envs_only(policy, env):
    observations = rollout_observations(env, 5)
    batch = stack(observations[:2])
    state = None
    for obs in observations[2:]:  # build a non-zero state for both envs
        _, state = policy.action_probabilities(stack([obs, obs]), state)
    assert np.abs(state[0]).max() > 0
    restarted, new_state = policy.action_probabilities(batch, state, np.array([True, False]))
    fresh, fresh_state = policy.action_probabilities(batch, None)
    carried, _ = policy.action_probabilities(batch, state, np.array([False, False]))
    np.testing.assert_allclose(restarted[0], fresh[0], atol=1e-6)  # env 0: as a fresh state
    np.testing.assert_allclose(new_state[0][:, 0], fresh_state[0][:, 0], atol=1e-6)
    np.testing.assert_allclose(restarted[1], carried[1], atol=1e-6)  # env 1: state kept
    assert not np.allclose(restarted[1], fresh[1], atol=1e-6)


def test_action_probabilities_are_the_temperature_softmax_of_q(env):
    th.manual_seed(0)
    hot = MlpLstmPolicy(env.observation_space, env.action_space, lambda _: 1e-4, temperature=0.1)
    obs, _ = env.reset(seed=0)
    probs, _ = hot.action_probabilities(stack([obs]))
    q, _, _ = hot.step({a: th.as_tensor(obs[a])[None] for a in AGENTS}, hot.initial_state(1))
    for k, agent in enumerate(AGENTS):
        expected = th.softmax(q[agent] / 0.1, -1).detach().numpy()
        np.testing.assert_allclose(probs[:, k], expected, rtol=1e-5)
    assert probs.shape == (1, 2, 7)
    np.testing.assert_allclose(probs.sum(-1), 1.0, rtol=1e-6)


def test_deterministic_predict_is_the_argmax_and_sampling_follows_the_distribution(policy, env):
    obs, _ = env.reset(seed=1)
    probs, _ = policy.action_probabilities(obs)
    greedy, _ = policy.predict(obs, deterministic=True)
    np.testing.assert_array_equal(greedy, probs[0].argmax(-1))
    th.manual_seed(0)
    batch = {a: np.repeat(obs[a][None], 4000, axis=0) for a in AGENTS}
    sampled, _ = policy.predict(batch, deterministic=False)
    for k in range(2):
        frequencies = np.bincount(sampled[:, k], minlength=7) / len(sampled)
        np.testing.assert_allclose(frequencies, probs[0, k], atol=0.03)


def test_bad_observations_and_states_are_rejected(policy, env):
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="keys"):
        policy.predict({"sender": obs["sender"]})
    with pytest.raises(ValueError, match="shape"):
        policy.predict(obs, state=(np.zeros((2, 3, 128)), np.zeros((2, 3, 128))))
    with pytest.raises(ValueError, match="Dict observations"):
        MlpLstmPolicy(env.observation_space["sender"], env.action_space, lambda _: 1e-4)


def test_mi_value_head_adds_its_part_to_q_until_it_is_dropped(env):
    th.manual_seed(0)
    policy = MlpLstmPolicy(env.observation_space, env.action_space, lambda _: 1e-4, mi_value_head=True)
    assert policy.mi_in_q_values
    obs = {a: th.rand(6, 3, env.observation_space[a].shape[0]) for a in AGENTS}
    steps = th.ones(6, 3, dtype=th.bool)
    steps[4:, 0] = False  # the first episode ends early
    for agent in AGENTS:
        net = policy.q_net[agent]
        with_mi = net(obs[agent], steps=steps)
        assert with_mi.mi_q_values is not None
        policy.mi_in_q_values = False
        task = net(obs[agent], steps=steps)
        policy.mi_in_q_values = True
        th.testing.assert_close(with_mi.q_values, task.q_values + with_mi.mi_q_values)
        assert with_mi.mi_q_values[4:, 0].abs().sum() == 0  # no head output past an episode's end
        full = net(obs[agent])  # every row: the same values where the episode exists
        th.testing.assert_close(with_mi.mi_q_values[steps], full.mi_q_values[steps])
    policy.mi_in_q_values = False
    assert not any(net.include_mi for nets in (policy.q_net, policy.q_net_target) for net in nets.values())
    plain = MlpLstmPolicy(env.observation_space, env.action_space, lambda _: 1e-4)
    plain.mi_in_q_values = True  # no MI heads: nothing to include
    assert not plain.mi_in_q_values and plain.q_net[AGENTS[0]](obs[AGENTS[0]]).mi_q_values is None
