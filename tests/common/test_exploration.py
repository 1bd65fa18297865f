"""Exploration and the learning-rate schedule (``common/exploration.py``): epsilon's linear decay
after the warm-up, epsilon-greedy and temporally-extended play, the step schedule of the learning
rate, and the uniform play of the warm-up."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from helpers import spbmaze, spbmaze_vec

from sb3_ctd import CTDL, IQL, OBL
from sb3_ctd.maze.core import AGENTS


def test_epsilon_is_one_during_warm_up_then_decays_linearly_to_the_floor():
    model = IQL("MlpLstmPolicy", spbmaze(), seed=0)  # the paper's schedule is the default
    assert (model.learning_starts, model.exploration_decay, model.exploration_final_eps) == (1000, 1e-5, 0.1)
    for steps, eps in [(0, 1.0), (999, 1.0), (1000, 1.0), (1001, 1.0 - 1e-5), (51_000, 0.5), (91_000, 0.1)]:
        model.num_timesteps = steps
        assert model.exploration_rate == pytest.approx(eps, abs=1e-12), steps
    model.num_timesteps = 10**7
    assert model.exploration_rate == 0.1


def test_epsilon_greedy_actions_follow_the_rate():
    model = IQL("MlpLstmPolicy", spbmaze(), seed=0)
    q = {a: th.randn(5000, 7) for a in AGENTS}
    greedy = np.stack([q[a].argmax(-1).numpy() for a in AGENTS], axis=1)
    model.num_timesteps = 10**7  # epsilon at its floor, 0.1
    actions = model._select_actions(q)
    # a random action equals the greedy one 1/7 of the time: P(not greedy) = 0.1 * 6/7
    assert np.mean(actions != greedy) == pytest.approx(0.1 * 6 / 7, abs=0.015)
    model.num_timesteps = 0
    assert np.mean(model._select_actions(q) != greedy) == pytest.approx(6 / 7, abs=0.02)


def test_temporally_extended_exploration_holds_each_random_action_for_zeta_steps():
    """With ``exploration_repeat=mu`` an exploratory action is held for n ~ Zeta(mu) steps: runs of
    one repeated action have the Zeta distribution's mean, plain epsilon's runs do not."""
    mu, n_envs, n_steps = 3.0, 2000, 60
    model = IQL("MlpLstmPolicy", spbmaze(), seed=0, exploration_repeat=mu)
    model.num_timesteps = 0  # epsilon 1: every step explores
    q = {a: th.zeros(n_envs, 7) for a in AGENTS}
    model._last_episode_starts = np.zeros(n_envs, dtype=bool)
    model._last_episode_starts[0] = True
    actions = np.stack([model._select_actions(q) for _ in range(n_steps)])  # (T, envs, agents)
    # the first hold of each env and agent: its length is the first draw, or longer when the next
    # uniform action happens to repeat it (P = 1/7 per new draw)
    first_run = (np.cumprod(actions == actions[:1], axis=0)).sum(0).ravel()
    zeta_mean = sum(n ** (1 - mu) for n in range(1, 10_000)) / sum(n ** (-mu) for n in range(1, 10_000))
    expected = zeta_mean * 7 / 6  # the Zeta draw, extended by chance repeats of the next hold
    assert first_run.mean() == pytest.approx(expected, rel=0.06)
    plain = IQL("MlpLstmPolicy", spbmaze(), seed=0)
    plain.num_timesteps = 0
    plain_actions = np.stack([plain._select_actions(q) for _ in range(n_steps)])
    assert (np.cumprod(plain_actions == plain_actions[:1], axis=0)).sum(0).mean() == pytest.approx(
        7 / 6, rel=0.1
    )


def test_a_held_exploratory_action_ends_with_its_episode():
    model = IQL("MlpLstmPolicy", spbmaze(), seed=0, exploration_repeat=1.01, exploration_final_eps=0.5)
    model.num_timesteps = 10**7  # epsilon 0.5
    q = {a: th.tensor([[0.0, 0, 0, 0, 0, 0, 9]]) for a in AGENTS}  # greedy: action 6
    model._last_episode_starts = np.array([False])
    model._held_exploration.steps = np.array([[5, 0]])
    model._held_exploration.actions = np.array([[2, 0]])
    assert model._select_actions(q)[0, 0] == 2  # held
    model._last_episode_starts = np.array([True])
    model._rng = np.random.default_rng(1)
    model.exploration_final_eps = 0.0  # no new holds: the new episode plays greedily
    model.exploration_initial_eps = 1e-12
    assert model._select_actions(q)[0].tolist() == [6, 6]


@pytest.mark.parametrize("mu", [1.0, 0.5, -2])
def test_exploration_repeat_must_be_a_zeta_exponent_above_one(mu):
    with pytest.raises(ValueError, match="exploration_repeat"):
        IQL("MlpLstmPolicy", spbmaze(), exploration_repeat=mu)


@pytest.mark.parametrize("cls", [IQL, OBL, CTDL])
@pytest.mark.parametrize(
    "kwargs",
    [{"exploration_initial_eps": 1.5}, {"exploration_final_eps": -0.1}, {"exploration_decay": -1e-5}],
)
def test_bad_exploration_settings_are_clear_errors(cls, kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        cls("MlpLstmPolicy", spbmaze(), **kwargs)


def test_warm_up_actions_are_uniform_whatever_q_says():
    model = IQL("MlpLstmPolicy", spbmaze_vec(4, seed=0), seed=0, learning_starts=10**6)
    with th.no_grad():  # make one action overwhelmingly greedy: warm-up must ignore it
        for agent in AGENTS:
            model.policy.q_net[agent].value.bias.fill_(0.0)
            model.policy.q_net[agent].advantage.bias.copy_(th.tensor([0, 0, 0, 0, 100.0, 0, 0]))
    model.learn(800)
    actions = np.concatenate(
        [model.replay_buffer.get(np.array([i])).actions[0] for i in range(len(model.replay_buffer))]
    )
    counts = np.bincount(actions.ravel(), minlength=7) / actions.size
    np.testing.assert_allclose(counts, 1 / 7, atol=0.03)
    assert model._n_updates == 0


def test_final_learning_rate_is_a_step_schedule_in_env_steps_that_reaches_adam():
    model = IQL(
        "MlpLstmPolicy",
        spbmaze(),
        seed=0,
        learning_starts=20,
        batch_size=2,
        learning_rate=1e-3,
        final_learning_rate=2e-4,
        learning_rate_steps=100,
        train_freq=1,
    )
    model.learn(100)  # 80 steps after the warm-up: still the first rate
    assert [group["lr"] for group in model.policy.optimizer.param_groups] == [1e-3]
    model.learn(100, reset_num_timesteps=False)
    assert model.current_learning_rate == 2e-4
    assert [group["lr"] for group in model.policy.optimizer.param_groups] == [2e-4]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"learning_rate": lambda progress: 1e-3, "final_learning_rate": 1e-4}, "a number as learning_rate"),
        ({"final_learning_rate": 0.0}, "final_learning_rate must be > 0"),
        ({"final_learning_rate": 1e-4, "learning_rate_steps": -1}, "learning_rate_steps"),
    ],
)
def test_final_learning_rate_refuses_bad_input(kwargs, message):
    with pytest.raises(ValueError, match=message):
        IQL("MlpLstmPolicy", spbmaze(), **kwargs)
