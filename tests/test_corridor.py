"""The learners on a cheap-talk env that is not PBMaze (``tests/corridor.py``), through the
channel protocol alone."""

import numpy as np
import pytest
from corridor import LENGTH, CorridorEnv, CorridorMI, States, token_tables
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_ctd import CTDL, CTDUL, IQL, QMIX
from sb3_ctd.channel.information import mutual_information_torch

QUICK = dict(learning_starts=64, batch_size=8, buffer_size=2_000, seed=0)


def corridor_envs(n: int = 4) -> DummyVecEnv:
    return DummyVecEnv([CorridorEnv for _ in range(n)])


def test_the_corridor_is_a_valid_gymnasium_env():
    check_env(CorridorEnv(), skip_render_check=True)


def test_the_corridors_mi_source_matches_its_token_tables():
    import torch as th

    states = States(np.arange(LENGTH), np.zeros(LENGTH, int), np.zeros(LENGTH, int), np.zeros(LENGTH, int))
    tables = th.as_tensor(token_tables(states))
    uniform = th.full(tables.shape[:-1], 1.0 / tables.shape[-2], dtype=tables.dtype)
    np.testing.assert_allclose(CorridorMI().mi(states), mutual_information_torch(tables, uniform).numpy())
    assert CorridorMI().mi(states)[-1] > 1.0 and (CorridorMI().mi(states)[:-1] == 0).all()


@pytest.mark.parametrize(
    "cls, kwargs",
    [(IQL, {}), (CTDL, {}), (CTDUL, {"n_discovery_episodes": 60, "switch": "fixed"})],
    ids=["IQL", "CTDL", "CTDUL"],
)
def test_learners_train_on_the_corridor_save_and_load(tmp_path, cls, kwargs):
    env = corridor_envs()
    model = cls("MlpLstmPolicy", env, **QUICK, **kwargs).learn(1_500)
    assert model._episode_num > 100 and model._n_updates > 0
    stored = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    assert np.isfinite(stored.rewards.numpy()).all()
    if cls is not IQL:  # the MI reward of the booth came from the corridor's MI source
        assert stored.extras["mi"].max().item() == pytest.approx(CorridorMI().mi(
            States(np.array([LENGTH - 1]), np.zeros(1, int), np.zeros(1, int), np.zeros(1, int))
        )[0], rel=1e-6)
    if cls is CTDUL:
        assert model.stage == "utilization" and model.switch_episode is not None
    model.save(tmp_path / "model.zip")
    loaded = cls.load(tmp_path / "model.zip", env=corridor_envs())
    assert loaded.env_identity == f"corridor-{LENGTH}-8"
    obs = env.reset()
    actions, _ = loaded.predict(obs, deterministic=True)
    expected, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, expected)
    loaded.learn(200, reset_num_timesteps=False)  # goes on training on the corridor


def test_a_learner_refuses_the_corridor_without_the_capability_it_needs():
    with pytest.raises(ValueError, match="QMIX needs the env's global_state capability"):
        QMIX("MlpLstmPolicy", corridor_envs(), **QUICK)


def test_the_pbmaze_of_the_model_is_refused_for_a_corridor_model():
    import gymnasium as gym

    model = IQL("MlpLstmPolicy", corridor_envs(), **QUICK)
    with pytest.raises(ValueError, match="differs from the model's"):
        model.set_env(DummyVecEnv([lambda: gym.make("sb3_ctd/SPBMaze-v0")]))
