"""The swapped-exits maze and training to a threshold."""

from __future__ import annotations

import numpy as np
import pytest
from scripted_pairs import Pair

from sb3_ctd import IQL
from sb3_ctd.analysis.adaptation import adaptation, episodes_to_threshold, swapped_env
from sb3_ctd.analysis.protocol import mean_return
from sb3_ctd.common.evaluation import evaluate
from sb3_ctd.envs.interventions import SwappedExits
from sb3_ctd.envs.pbmaze import PBMazeEnv
from sb3_ctd.maze.config import PBMazeConfig

SPBMAZE = PBMazeConfig.spbmaze()
TINY = {"policy_kwargs": {"lstm_hidden_size": 8, "hidden_size": 8}, "learning_starts": 100}


def test_swapped_exits_show_the_sender_the_other_goal_only():
    plain, swapped = PBMazeEnv(SPBMAZE), SwappedExits(PBMazeEnv(SPBMAZE))
    a, info_a = plain.reset(seed=3)
    b, info_b = swapped.reset(seed=3)
    np.testing.assert_array_equal(a["sender"][:-2], b["sender"][:-2])
    np.testing.assert_array_equal(a["sender"][-2:], b["sender"][-2:][::-1])
    np.testing.assert_array_equal(a["receiver"], b["receiver"])
    assert info_a["goal"] == info_b["goal"]  # the goal that pays


def test_a_perfect_pair_takes_the_wrong_exit_once_the_exits_are_swapped():
    assert evaluate(Pair(), swapped_env(SPBMAZE, 4, 0), n_eval_episodes=40)["mean_return"] == -0.5


def test_training_stops_at_the_first_evaluation_at_the_threshold():
    model = IQL("MlpLstmPolicy", swapped_env(SPBMAZE, 2, 0), seed=0, **TINY)
    reached = episodes_to_threshold(
        model, swapped_env(SPBMAZE, 2, 1), threshold=-1.0, eval_freq=10, n_eval_episodes=4, max_episodes=200
    )
    assert reached == 10 and model._episode_num in (10, 11)


def test_training_gives_up_at_the_budget():
    model = IQL("MlpLstmPolicy", swapped_env(SPBMAZE, 2, 0), seed=0, **TINY)
    reached = episodes_to_threshold(
        model, swapped_env(SPBMAZE, 2, 1), threshold=2.0, eval_freq=10, n_eval_episodes=4, max_episodes=30
    )
    assert reached is None and 30 <= model._episode_num <= 31


def test_adaptation_of_a_saved_model(tmp_path):
    model = IQL("MlpLstmPolicy", swapped_env(SPBMAZE, 2, 0), seed=0, **TINY).learn(400)
    model.save(tmp_path / "model.zip")
    result = adaptation(
        tmp_path / "model.zip",
        SPBMAZE,
        algo="iql",
        n_envs=2,
        threshold=2.0,
        max_episodes=20,
        eval_freq=10,
        n_eval_episodes=4,
        log_dir=tmp_path / "logs",
    )
    assert result.from_trained is None and result.from_scratch is None
    assert -0.5 <= result.return_before <= 1.0
    for name in ("trained", "scratch"):  # one row per evaluation: at 10 and 20 episodes
        rows = (tmp_path / "logs" / f"adaptation_{name}.csv").read_text().splitlines()
        assert len(rows) == 3 and rows[0].startswith("episodes,")


def test_mean_return_of_records():
    from sb3_ctd.analysis.protocol import play

    assert mean_return(play(Pair(), SPBMAZE, 10)) == pytest.approx(1.0)
