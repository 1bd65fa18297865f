"""The env's info dict: quick to deep-copy, as SB3's DummyVecEnv does every step."""

from __future__ import annotations

import copy
import json
import pickle

import numpy as np
from stable_baselines3.common.env_util import make_vec_env

import sb3_ctd  # noqa: F401  (registers the environments)
from sb3_ctd.envs.pbmaze import PBMazeEnv, Position, StepInfo
from sb3_ctd.maze.core import LEFT, NOOP, RIGHT


def step_info() -> StepInfo:
    env = PBMazeEnv()
    env.reset(seed=0)
    return env.step((RIGHT, LEFT))[4]


def test_info_is_a_plain_dict_of_the_same_keys_and_values():
    info = step_info()
    assert isinstance(info, dict) and isinstance(info, StepInfo)
    assert info["sender_pos"] == (5, 1) and info["receiver_pos"] == (1, 1)
    assert isinstance(info["sender_pos"], tuple) and info["sender_pos"].x == 5
    plain = json.loads(json.dumps({k: v for k, v in info.items() if k != "mi_table"}))
    assert plain["sender_pos"] == [5, 1] and plain["goal"] == info["goal"]
    assert pickle.loads(pickle.dumps(info))["mi_table"].tolist() == info["mi_table"].tolist()


def test_deep_copy_shares_only_what_cannot_change():
    info = step_info()
    info["terminal_observation"] = {"sender": np.zeros(3)}  # what a VecEnv adds in place
    info["episode"] = {"r": 1.0, "l": 3}  # what Monitor adds
    copied = copy.deepcopy(info)
    assert type(copied) is StepInfo and copied.keys() == info.keys()
    assert copied["sender_pos"] is info["sender_pos"] and copied["goal"] is info["goal"]
    for key in ("mi_table", "terminal_observation", "episode"):
        assert copied[key] is not info[key]
    assert not np.shares_memory(copied["mi_table"], info["mi_table"])
    assert copied["terminal_observation"]["sender"] is not info["terminal_observation"]["sender"]
    np.testing.assert_array_equal(copied["mi_table"], info["mi_table"])
    assert copied["episode"] == info["episode"]
    copied["mi_table"][:] = 7.0  # the copy is independent of the original
    assert info["mi_table"].max() == 1.0
    assert copy.deepcopy(Position(1, 2)) == (1, 2)


def test_a_dummy_vec_env_reports_the_same_infos():
    venv = make_vec_env("sb3_ctd/SPBMaze-v0", n_envs=2, seed=0)
    venv.reset()
    central = PBMazeEnv()
    central.reset(seed=0)  # make_vec_env seeds env i with seed + i
    _, _, _, infos = venv.step(np.array([(RIGHT, LEFT), (NOOP, NOOP)]))
    *_, expected = central.step((RIGHT, LEFT))
    assert infos[0]["sender_pos"] == expected["sender_pos"] and infos[0]["goal"] == expected["goal"]
    np.testing.assert_array_equal(infos[0]["mi_table"], expected["mi_table"])
