"""The learner core: one joint update of all agents, faithful save/load/resume, clear errors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, StopTrainingOnMaxEpisodes
from torch import nn

import sb3_ctd  # noqa: F401  (registers the environments)
from sb3_ctd import CTDL, IQL, OBL, MIRewardWrapper, evaluate
from sb3_ctd.common.policies import MlpLstmPolicy
from sb3_ctd.maze.core import AGENTS
from sb3_ctd.registry import make_env


def spbmaze() -> gym.Env:
    return gym.make("sb3_ctd/SPBMaze-v0")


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


def test_rollout_keeps_the_c_nets_messages():
    seen = []

    class Spy(IQL):
        def _step_extras(self, context, infos):
            seen.append(context.messages)
            return super()._step_extras(context, infos)

    model = Spy("MlpLstmPolicy", make_env("SPBMaze-v0", 3, seed=0), seed=0, learning_starts=10**6)
    model.learn(6)
    assert set(seen[0]) == set(AGENTS) and seen[0]["sender"].shape == (3,)


# ---------------------------------------------------------------------------- resume
def _first_run(cls, tmp_path, episodes: int, **kwargs):
    model = cls("MlpLstmPolicy", make_env("SPBMaze-v0", 1, seed=0), seed=3, **kwargs)
    model.learn(10**6, callback=StopTrainingOnMaxEpisodes(episodes))
    return model


@pytest.mark.parametrize(
    "cls, kwargs",
    [(IQL, {"learning_starts": 100, "batch_size": 4}), (CTDL, {"learning_starts": 100, "batch_size": 4})],
)
def test_a_saved_and_reloaded_run_continues_exactly_like_one_never_interrupted(cls, kwargs, tmp_path):
    """Adam's moments, the replay, epsilon, the counters and the learner's generator all survive
    save/load: the resumed run's weights equal those of a run that just went on (same envs)."""
    interrupted = _first_run(cls, tmp_path, 30, **kwargs)
    assert interrupted._n_updates > 0
    interrupted.save(tmp_path / "model.zip")
    interrupted.save_replay_buffer(tmp_path / "replay.pkl")

    resumed = cls.load(tmp_path / "model.zip", env=make_env("SPBMaze-v0", 1, seed=1))
    resumed.load_replay_buffer(tmp_path / "replay.pkl")
    uninterrupted = interrupted  # the same object goes on, on the same new env stream
    uninterrupted.set_env(make_env("SPBMaze-v0", 1, seed=1))
    # cached target outputs are derived data, not saved: recomputed, they differ in the last bits
    uninterrupted.replay_buffer.clear_cache()

    for model in (resumed, uninterrupted):
        assert model.exploration_rate == interrupted.exploration_rate
        model.learn(10**6, callback=StopTrainingOnMaxEpisodes(20), reset_num_timesteps=False)
    assert resumed._n_updates == uninterrupted._n_updates > 0
    assert resumed.num_timesteps == uninterrupted.num_timesteps
    for a, b in zip(resumed.policy.parameters(), uninterrupted.policy.parameters(), strict=True):
        assert th.equal(a, b)
    state_a = resumed.policy.optimizer.state_dict()["state"]
    state_b = uninterrupted.policy.optimizer.state_dict()["state"]
    for key in state_b:
        assert th.equal(state_a[key]["exp_avg_sq"], state_b[key]["exp_avg_sq"])


def test_the_zip_holds_adams_state(tmp_path):
    model = _first_run(IQL, tmp_path, 20, learning_starts=50, batch_size=4)
    model.save(tmp_path / "model.zip")
    loaded = IQL.load(tmp_path / "model.zip")
    saved = model.policy.optimizer.state_dict()
    got = loaded.policy.optimizer.state_dict()
    assert saved["state"] and got["state"].keys() == saved["state"].keys()
    for key, value in saved["state"].items():
        assert th.equal(got["state"][key]["exp_avg"], value["exp_avg"])
        assert got["state"][key]["step"] == value["step"]


def test_learning_in_chunks_with_an_evaluation_on_the_training_env_in_between():
    env = make_env("SPBMaze-v0", 2, seed=0)
    model = IQL("MlpLstmPolicy", env, seed=0, learning_starts=50, batch_size=2)
    for _ in range(3):
        model.learn(130, reset_num_timesteps=False)
        evaluate(model, env, n_eval_episodes=2)
    assert model.num_timesteps >= 390 and len(model.replay_buffer) > 0


# ---------------------------------------------------------------------------- threads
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


def test_the_mi_reward_is_not_counted_twice():
    with pytest.raises(ValueError, match="MIRewardWrapper"):
        CTDL("MlpLstmPolicy", MIRewardWrapper(spbmaze()))
    IQL("MlpLstmPolicy", MIRewardWrapper(spbmaze()))  # a plain learner may learn a shaped reward


def test_set_env_and_load_refuse_another_maze(tmp_path):
    model = OBL("MlpLstmPolicy", gym.make("sb3_ctd/MPBMaze-v0", noise=0.5), seed=0)
    with pytest.raises(ValueError, match="maze differs.*noise"):
        model.set_env(gym.make("sb3_ctd/MPBMaze-v0", noise=0.1))
    model.set_env(gym.make("sb3_ctd/MPBMaze-v0", noise=0.5))  # the same maze is fine
    model.save(tmp_path / "obl.zip")
    with pytest.raises(ValueError, match="maze differs"):
        OBL.load(tmp_path / "obl.zip", env=gym.make("sb3_ctd/MPBMaze-v0", noise=0.1))
    assert np.isclose(OBL.load(tmp_path / "obl.zip").maze_config.booths[2].noise, 0.5)


# ---------------------------------------------------------------------------- documentation
@pytest.mark.parametrize("cls", [IQL, OBL, CTDL, sb3_ctd.IQLMI, sb3_ctd.DIAL, sb3_ctd.CTDUL])
def test_every_constructor_parameter_is_documented_in_the_class_docstring(cls):
    import inspect

    names = {
        name
        for klass in cls.__mro__
        if "__init__" in vars(klass) and issubclass(klass, sb3_ctd.common.base.RecurrentMultiAgentAlgorithm)
        for name, p in inspect.signature(vars(klass)["__init__"]).parameters.items()
        if p.kind is p.POSITIONAL_OR_KEYWORD and name not in ("self", "_init_setup_model")
    }
    missing = sorted(name for name in names if f":param {name}:" not in cls.__doc__)
    assert not missing, f"{cls.__name__} does not document {missing}"
    assert ":param kwargs" not in cls.__doc__
