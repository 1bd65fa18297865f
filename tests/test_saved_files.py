"""Files saved by earlier versions keep loading and playing: the model zips of sb3-ctd 0.1.0 in
``tests/data/v0_1_0`` (tiny networks trained 600 steps, saved before the maze modules moved, with
what they played then in ``expected.json``) and the shipped CTDUL policy."""

from __future__ import annotations

import json
from importlib.resources import files
from pathlib import Path

import gymnasium as gym
import pytest

from sb3_ctd import CTDL, CTDUL, MAA2C, QMIX, evaluate
from sb3_ctd.common.policies import MlpLstmPolicy

DATA = Path(__file__).parent / "data" / "v0_1_0"
EXPECTED = json.loads((DATA / "expected.json").read_text())


@pytest.mark.parametrize("cls", [CTDUL, CTDL, QMIX, MAA2C], ids=lambda c: c.__name__)
def test_a_model_saved_by_0_1_0_loads_and_plays_as_it_did(cls):
    model = cls.load(DATA / f"{cls.__name__.lower()}.zip", device="cpu")
    metrics = evaluate(model, gym.make("sb3_ctd/SPBMaze-v0"), n_eval_episodes=10, seed=0)
    expected = EXPECTED[cls.__name__.lower()]
    for key, value in expected.items():
        assert metrics[key] == pytest.approx(value), key


@pytest.mark.parametrize("goal", ["up", "down"])
def test_the_shipped_ctdul_policy_loads_and_solves_both_goals(goal):
    policy = MlpLstmPolicy.load(files("sb3_ctd.data").joinpath("ctdul_spbmaze.zip"), device="cpu")
    env = gym.make("sb3_ctd/SPBMaze-v0")
    seeds = [s for s in range(40) if env.reset(seed=s)[1]["goal"] == goal][:10]
    returns = [evaluate(policy, env, n_eval_episodes=1, seed=s)["mean_return"] for s in seeds]
    assert len(seeds) == 10 and returns == [1.0] * 10
