"""Model and replay files (``common/save_util.py``): a reloaded run continues exactly, the zip holds
Adam's state, replays round-trip, and files that do not fit are clear errors. (Every registered
algorithm's save and load: ``tests/registry/test_every_algorithm.py``.)"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import spbmaze, spbmaze_vec
from stable_baselines3.common.callbacks import StopTrainingOnMaxEpisodes

from sb3_ctd import CTDL, IQL, OBL


def _first_run(cls, tmp_path, episodes: int, **kwargs):
    model = cls("MlpLstmPolicy", spbmaze_vec(1, seed=0), seed=3, **kwargs)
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

    resumed = cls.load(tmp_path / "model.zip", env=spbmaze_vec(1, seed=1))
    resumed.load_replay_buffer(tmp_path / "replay.pkl")
    uninterrupted = interrupted  # the same object goes on, on the same new env stream
    uninterrupted.set_env(spbmaze_vec(1, seed=1))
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


def test_replay_round_trip_and_mismatch(tmp_path: Path):
    model = IQL("MlpLstmPolicy", spbmaze(), seed=0, learning_starts=10**6)
    model.learn(100)
    model.save_replay_buffer(tmp_path / "replay.pkl")
    other = IQL("MlpLstmPolicy", spbmaze(), seed=1)
    other.load_replay_buffer(tmp_path / "replay.pkl")
    assert len(other.replay_buffer) == len(model.replay_buffer)
    np.testing.assert_array_equal(
        other.replay_buffer.storage["actions"], model.replay_buffer.storage["actions"]
    )
    obl = OBL("MlpLstmPolicy", spbmaze(), seed=0)
    with pytest.raises(ValueError, match="fields differ"):
        obl.load_replay_buffer(tmp_path / "replay.pkl")  # OBL stores fictitious fields too


@pytest.fixture(scope="module")
def saved_iql(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("iql") / "iql.zip"
    IQL("MlpLstmPolicy", spbmaze(), seed=0).save(path)
    return path


def test_loading_a_corrupt_or_truncated_file_is_a_clear_error(saved_iql: Path, tmp_path: Path):
    garbage = tmp_path / "garbage.zip"
    garbage.write_bytes(b"not a zip at all")
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(saved_iql.read_bytes()[: saved_iql.stat().st_size // 2])
    for path in (garbage, truncated):
        with pytest.raises(ValueError, match=str(path.name)):
            IQL.load(path)


def test_loading_a_model_of_another_algorithm_is_a_clear_error(saved_iql: Path):
    with pytest.raises(ValueError, match="a IQL model, not a CTDL model"):
        CTDL.load(saved_iql)
    with pytest.raises(ValueError, match="not a OBL model"):
        OBL.load(saved_iql, env=spbmaze())


def test_loading_with_a_mismatched_env_is_a_clear_error(saved_iql: Path):
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        IQL.load(saved_iql, env=gym.make("sb3_ctd/MPBMaze-v0"))
    assert IQL.load(saved_iql, env=spbmaze()).env_identity.sender_length == 8


def test_loading_a_foreign_sb3_model_names_it(tmp_path: Path):
    from stable_baselines3 import DQN

    path = tmp_path / "dqn.zip"
    DQN("MlpPolicy", "CartPole-v1", learning_starts=0).save(path)
    with pytest.raises(ValueError, match="a DQN model, not a IQL model"):
        IQL.load(path)


def test_load_refuses_another_maze(tmp_path):
    model = OBL("MlpLstmPolicy", gym.make("sb3_ctd/MPBMaze-v0", noise=0.5), seed=0)
    model.save(tmp_path / "obl.zip")
    with pytest.raises(ValueError, match="env differs from the model.s.*noise"):
        OBL.load(tmp_path / "obl.zip", env=gym.make("sb3_ctd/MPBMaze-v0", noise=0.1))
    assert OBL.load(tmp_path / "obl.zip").env_identity.booths[2].noise == 0.5
