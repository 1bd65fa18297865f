"""The episode loop every learner shares (``common/base.py``, ``common/rollout.py``): one joint update
of all agents, the target copies, the rollout's records, chunked learning, threads, seeding and
clear errors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import assert_episodes_follow_the_maze, spbmaze, spbmaze_vec
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn

from sb3_ctd import CTDL, CTDUL, IQL, OBL, evaluate
from sb3_ctd.common.policies import MlpLstmPolicy
from sb3_ctd.maze.core import AGENTS


class CoupledPolicy(MlpLstmPolicy):
    """A policy with one more trained module (as a mixer would be), listed in target_pairs."""

    def _make_extra_modules(self):
        self.coupler = nn.Linear(2, 1)
        self.coupler_target = nn.Linear(2, 1)
        self.coupler_target.load_state_dict(self.coupler.state_dict())
        self.coupler_target.requires_grad_(False)

    def target_pairs(self):
        return [*super().target_pairs(), (self.coupler, self.coupler_target)]


class CoupledIQL(IQL):
    """A loss that needs both agents' outputs at once: it must see them in one call."""

    seen: list[set[str]]

    def _losses(self, batch, online):
        self.seen.append(set(online))
        taken = [online[a].q_values[:, :-1].max(-1).values for a in AGENTS]
        coupled = self.policy.coupler(th.stack(taken, -1)).squeeze(-1)
        return {**super()._losses(batch, online), "coupled": coupled.pow(2).mean()}


# ---------------------------------------------------------------------------- updates
def test_one_loss_sees_every_agent_and_every_listed_module_is_trained_clipped_and_copied():
    model = CoupledIQL(
        CoupledPolicy, spbmaze(), seed=0, learning_starts=10**6, batch_size=4, target_update_interval=2
    )
    model.seen = []
    model.learn(200)  # fill the replay only
    before = [p.detach().clone() for p in model.policy.coupler.parameters()]
    model.train(gradient_steps=1, batch_size=4)
    assert model.seen == [set(AGENTS)]
    assert all(not th.equal(b, p) for b, p in zip(before, model.policy.coupler.parameters()))
    assert not th.equal(model.policy.coupler.weight, model.policy.coupler_target.weight)
    model.train(gradient_steps=1, batch_size=4)  # the second update copies the targets
    assert th.equal(model.policy.coupler.weight, model.policy.coupler_target.weight)
    assert th.equal(
        model.policy.q_net["sender"].message.weight, model.policy.q_net_target["sender"].message.weight
    )


def test_gradient_clipping_covers_every_trained_module():
    model = CoupledIQL(CoupledPolicy, spbmaze(), seed=0, learning_starts=10**6, batch_size=4)
    model.seen = []
    model.learn(200)
    seen_norms = []
    clip = th.nn.utils.clip_grad_norm_

    def spy(parameters, max_norm, *args, **kwargs):
        parameters = list(parameters)
        seen_norms.append({id(p) for p in parameters})
        return clip(parameters, max_norm, *args, **kwargs)

    th.nn.utils.clip_grad_norm_ = spy
    try:
        model.train(gradient_steps=1, batch_size=4)
    finally:
        th.nn.utils.clip_grad_norm_ = clip
    assert {id(p) for p in model.policy.coupler.parameters()} <= seen_norms[0]
    assert {id(p) for p in model.policy.q_net.parameters()} <= seen_norms[0]


def test_targets_are_copied_every_target_update_interval_gradient_updates():
    model = IQL(
        "MlpLstmPolicy", spbmaze(), seed=0, target_update_interval=3, learning_starts=10**6, batch_size=4
    )
    model.learn(200)  # fill the replay without training
    assert model._n_updates == 0 and len(model.replay_buffer) > 0

    def same() -> bool:
        pairs = zip(model.policy.q_net.parameters(), model.policy.q_net_target.parameters())
        return all(th.equal(p, t) for p, t in pairs)

    model.train(gradient_steps=2, batch_size=4)
    assert model._n_updates == 2 and not same()
    model.train(gradient_steps=1, batch_size=4)
    assert model._n_updates == 3 and same()
    model.train(gradient_steps=1, batch_size=4)
    assert not same()


# ---------------------------------------------------------------------------- rollout
def test_rollout_keeps_the_c_nets_messages():
    """The messages a step records are the C-Net's for the observations read so far, per env."""
    seen = []

    class Spy(IQL):
        def _step_extras(self, context, infos, next_obs):
            seen.append((context.observations, context.messages))
            return super()._step_extras(context, infos, next_obs)

    model = Spy("MlpLstmPolicy", spbmaze_vec(3, seed=0), seed=0, learning_starts=10**6)
    with th.no_grad():  # messages that differ from state to state
        model.policy.q_net["sender"].message.weight.normal_(0.0, 1.0)
        model.policy.q_net["receiver"].message.weight.normal_(0.0, 1.0)
    model.learn(6)  # two steps of 3 envs
    assert len(seen) == 2 and set(seen[0][1]) == set(AGENTS)
    for agent in AGENTS:
        # the first two observations of each env, unrolled from a zero state (time-major)
        sequence = th.as_tensor(np.stack([seen[0][0][agent], seen[1][0][agent]]))
        with th.no_grad():
            expected = model.policy.q_net[agent](sequence).message  # (2 steps, 3 envs)
        for t in range(2):
            th.testing.assert_close(seen[t][1][agent], expected[t])
        assert expected[1].abs().min() > 0 and not th.allclose(expected[0], expected[1])


def test_learning_in_chunks_with_an_evaluation_on_the_training_env_in_between():
    """An evaluation resets the training envs: the next chunk starts fresh episodes, so every stored
    episode is still a true episode of the maze, from its start state."""
    env = spbmaze_vec(2, seed=0)
    model = IQL("MlpLstmPolicy", env, seed=0, learning_starts=50, batch_size=2)
    for chunk in range(1, 4):
        model.learn(130, reset_num_timesteps=False)
        assert model.num_timesteps == 130 * chunk
        evaluate(model, env, n_eval_episodes=2)
        assert len(model.replay_buffer) == model._episode_num
        assert assert_episodes_follow_the_maze(model.replay_buffer, model.env_identity) == model._episode_num
    assert model._n_updates > 0


def test_learn_runs_on_the_configured_torch_threads_and_restores_them():
    seen = []

    class Threads(BaseCallback):
        def _on_step(self) -> bool:
            seen.append(th.get_num_threads())
            return True

    before = th.get_num_threads()
    th.set_num_threads(2)
    try:
        IQL("MlpLstmPolicy", spbmaze(), seed=0).learn(5, callback=Threads())
        assert set(seen) == {1} and th.get_num_threads() == 2
        seen.clear()
        IQL("MlpLstmPolicy", spbmaze(), seed=0, n_threads=None).learn(5, callback=Threads())
        assert set(seen) == {2}
    finally:
        th.set_num_threads(before)


def test_set_random_seed_reseeds_the_learners_own_generator():
    model = IQL("MlpLstmPolicy", spbmaze(), seed=0)
    model.set_random_seed(7)
    first = model._rng.random(3)
    model.set_random_seed(7)
    assert np.array_equal(first, model._rng.random(3))
    model.set_random_seed(8)
    assert not np.array_equal(first, model._rng.random(3))


# ---------------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"gamma": 1.5}, "gamma"),
        ({"gamma": -0.1}, "gamma"),
        ({"max_grad_norm": -1.0}, "max_grad_norm"),
        ({"n_threads": 0}, "n_threads"),
        ({"policy_kwargs": {"temperature": 1.0}}, "temperature"),
    ],
)
def test_bad_hyper_parameters_are_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        OBL("MlpLstmPolicy", spbmaze(), **kwargs)


@pytest.mark.parametrize("steps", [-5, 1.5, "100", True])
def test_bad_budgets_are_clear_errors(steps):
    with pytest.raises(ValueError, match="total_timesteps"):
        IQL("MlpLstmPolicy", spbmaze()).learn(steps)


class LookAlike(gym.Env):
    """PBMaze's spaces without a maze behind them."""

    def __init__(self) -> None:
        self.observation_space = spbmaze().observation_space
        self.action_space = spbmaze().action_space


def test_an_env_without_a_channel_protocol_is_refused():
    with pytest.raises(ValueError, match="needs a cheap-talk env with a `channel`"):
        IQL("MlpLstmPolicy", LookAlike())


@pytest.mark.parametrize("cls", [CTDL, CTDUL])
def test_a_non_cheap_talk_env_is_refused_in_one_line_before_sb3s_checks(cls):
    with pytest.raises(ValueError, match=f"{cls.__name__} needs a cheap-talk env"):
        cls("MlpLstmPolicy", gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match=f"{cls.__name__} needs a cheap-talk env"):
        cls("MlpLstmPolicy", "CartPole-v1")


def test_an_env_is_needed_to_build_a_model_and_to_learn_after_load(tmp_path):
    with pytest.raises(ValueError, match="CTDL needs an env"):
        CTDL("MlpLstmPolicy", None)
    IQL("MlpLstmPolicy", spbmaze(), seed=0).save(tmp_path / "iql.zip")
    loaded = IQL.load(tmp_path / "iql.zip")
    assert loaded.channel.episode_limit == 20 and loaded.env_identity == spbmaze().unwrapped.config
    with pytest.raises(ValueError, match="no env to learn on: pass env= to IQL.load or call set_env"):
        loaded.learn(100)
    loaded.set_env(spbmaze())
    loaded.learn(100)


def test_a_vec_env_of_different_tasks_is_refused():
    env = DummyVecEnv([lambda n=n: gym.make("sb3_ctd/MPBMaze-v0", noise=n) for n in (0.1, 0.5)])
    with pytest.raises(ValueError, match="CTDL learns one task: the envs of this VecEnv differ.*noise"):
        CTDL("MlpLstmPolicy", env)


def test_set_env_refuses_another_maze():
    model = OBL("MlpLstmPolicy", gym.make("sb3_ctd/MPBMaze-v0", noise=0.5), seed=0)
    with pytest.raises(ValueError, match="env differs from the model's.*noise"):
        model.set_env(gym.make("sb3_ctd/MPBMaze-v0", noise=0.1))
    model.set_env(gym.make("sb3_ctd/MPBMaze-v0", noise=0.5))  # the same maze is fine
    assert model.env_identity.booths[2].noise == 0.5
