"""The training callbacks: CTDEvalCallback's logs and CSV rows."""

from __future__ import annotations

import csv

from helpers import captured, spbmaze, spbmaze_vec

from sb3_ctd import IQL, CTDEvalCallback
from sb3_ctd.maze.core import ACTION_NAMES


def test_eval_callback_logs_every_eval_freq_episodes(tmp_path):
    model = IQL("MlpLstmPolicy", spbmaze_vec(2, seed=0), seed=0, learning_starts=60)
    capture = captured(model)
    path = tmp_path / "eval.csv"
    callback = CTDEvalCallback(spbmaze(), eval_freq=4, n_eval_episodes=3, log_path=path)
    model.learn(400, callback=callback, log_interval=0)
    with path.open() as file:
        rows = list(csv.DictReader(file))
    episodes = [int(r["episodes"]) for r in rows]
    # one row each time the count crosses a multiple of 4 (a step of 2 envs crosses at most one)
    assert episodes and all(b // 4 > a // 4 for a, b in zip([0, *episodes], episodes))
    assert len(rows) == callback.n_episodes // 4
    assert callback.n_episodes == model._episode_num
    columns = set(rows[0])
    policy_columns = {f"sender_policy_at_booth/{g}/{a}" for g in ("up", "down") for a in ACTION_NAMES}
    assert {"episodes", "timesteps", "wall_time_s", "train_return_mean", "booth_visits/booth"} <= columns
    assert policy_columns <= columns
    assert all(int(r["n_episodes"]) == 3 for r in rows)
    assert [float(r["wall_time_s"]) for r in rows] == sorted(float(r["wall_time_s"]) for r in rows)
    logged = [row for row in capture.rows if "eval/mean_return" in row]
    assert len(logged) == len(rows)
    assert {"eval/visits/booth", "eval/steps_to_booth", "eval/channel_live_fraction"} <= set(logged[0])
    assert logged[0]["time/total_timesteps"] == int(rows[0]["timesteps"])
    assert callback.last_metrics is not None and callback.last_metrics["n_episodes"] == 3
