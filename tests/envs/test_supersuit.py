"""PBMazeParallelEnv(pad_observations=True) and the PettingZoo -> SuperSuit -> SB3 recipe."""

from __future__ import annotations

import importlib.util
import warnings
from pathlib import Path

import numpy as np
import pytest
import supersuit as ss
from gymnasium import spaces
from pettingzoo.test import parallel_api_test
from stable_baselines3 import PPO

from sb3_ctd.envs.parallel import PBMazeParallelEnv
from sb3_ctd.envs.pbmaze import PBMazeEnv
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import LEFT, NOOP, RIGHT

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "pettingzoo_supersuit_ppo.py"
CONFIGS = {"spb": PBMazeConfig.spbmaze(), "mpb": PBMazeConfig.mpbmaze(noise=0.3)}


@pytest.mark.parametrize("config", CONFIGS.values(), ids=CONFIGS.keys())
def test_padded_observations_are_the_central_ones_then_zeros(config):
    env = PBMazeParallelEnv(config, pad_observations=True)
    central = PBMazeEnv(config)
    dim = max(central.observation_space[a].shape[0] for a in ("sender", "receiver"))
    box = spaces.Box(-1.0, 1.0, (dim,), np.float32)
    assert env.observation_space("sender") == env.observation_space("receiver") == box
    obs, _ = env.reset(seed=3)
    expected, _ = central.reset(seed=3)
    for action in [(RIGHT, LEFT), (RIGHT, LEFT), (RIGHT, NOOP)]:
        for agent in ("sender", "receiver"):
            own = expected[agent].shape[0]
            assert obs[agent].shape == (dim,) and obs[agent].dtype == np.float32
            np.testing.assert_array_equal(obs[agent][:own], expected[agent])
            assert not obs[agent][own:].any()
            assert box.contains(obs[agent])
        obs, *_ = env.step(dict(zip(("sender", "receiver"), action)))
        expected, *_ = central.step(action)


def test_unpadded_observations_keep_their_own_lengths():
    env = PBMazeParallelEnv()
    assert env.observation_space("sender").shape == (74,) and env.observation_space("receiver").shape == (46,)
    with pytest.raises(AssertionError, match="pad_observations"):
        ss.pettingzoo_env_to_vec_env_v1(env)  # why the option exists


def test_parallel_api_test_with_padding():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(PBMazeParallelEnv(PBMazeConfig.mpbmaze(), pad_observations=True), num_cycles=200)


@pytest.mark.parametrize("value", [1, "yes", None])
def test_pad_observations_must_be_a_bool(value):
    with pytest.raises(ValueError, match="pad_observations"):
        PBMazeParallelEnv(pad_observations=value)


def test_the_supersuit_recipe_trains_sb3_ppo():
    venv = ss.pettingzoo_env_to_vec_env_v1(PBMazeParallelEnv(pad_observations=True))
    venv = ss.concat_vec_envs_v1(venv, 1, num_cpus=0, base_class="stable_baselines3")
    assert venv.num_envs == 2 and venv.observation_space.shape == (74,)
    venv.venv.reset(seed=0)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1)
    model.learn(256)
    assert model.num_timesteps >= 256
    # the VecEnv's two rows are the sender's and the receiver's padded observations of one maze
    rows, _ = venv.venv.reset(seed=5)
    central, _ = PBMazeEnv().reset(seed=5)
    np.testing.assert_array_equal(rows[0], central["sender"])
    np.testing.assert_array_equal(rows[1, :46], central["receiver"])
    assert not rows[1, 46:].any()
    action, _ = model.predict(rows, deterministic=True)
    assert action.shape == (2,)
    venv.close()


def test_the_example_runs(capsys):
    spec = importlib.util.spec_from_file_location("pettingzoo_supersuit_ppo", EXAMPLE)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    model = example.main(["--timesteps", "64", "--copies", "1", "--n-steps", "64"])
    assert model.num_timesteps >= 64
    out = capsys.readouterr().out
    assert "VecEnv: 2 envs" in out and "after training" in out
