"""The progress lines of a run: one every ``freq`` episodes and one at the end, never the same twice."""

from __future__ import annotations

from stable_baselines3.common.callbacks import CallbackList, StopTrainingOnMaxEpisodes
from stable_baselines3.common.env_util import make_vec_env

from sb3_ctd import IQL
from sb3_ctd.common.callbacks import ProgressLogCallback


def _lines(budget_episodes: int, freq: int) -> list[str]:
    env = make_vec_env("sb3_ctd/SPBMaze-v0", n_envs=1, seed=0)
    model = IQL("MlpLstmPolicy", env, seed=0, policy_kwargs={"lstm_hidden_size": 8, "hidden_size": 8})
    lines: list[str] = []
    progress = ProgressLogCallback(freq, ("episodes", budget_episodes), lines.append)
    model.learn(10**6, callback=CallbackList([progress, StopTrainingOnMaxEpisodes(budget_episodes)]))
    return lines


def test_a_run_ending_on_a_line_writes_its_last_line_once():
    lines = _lines(budget_episodes=6, freq=3)
    assert [line.split(" | ")[0] for line in lines] == ["episodes 3/6 (50%)", "episodes 6/6 (100%)"]


def test_a_run_ending_between_lines_writes_the_end_too():
    lines = _lines(budget_episodes=5, freq=3)
    assert [line.split(" | ")[0] for line in lines] == ["episodes 3/5 (60%)", "episodes 5/5 (100%)"]
