"""IQL's learning check (minutes): ``pytest -m slow -s tests/iql`` (``-s`` prints the curves).

IQL on SPBMaze, 3 seeds x 5 000 episodes (n_envs 8): the greedy receiver learns to leave by an
exit, and the return settles at random guessing, 0.25, as the paper's baselines do.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest
from stable_baselines3.common.callbacks import CallbackList, StopTrainingOnMaxEpisodes

from sb3_ctd import IQL, CTDEvalCallback, evaluate
from sb3_ctd.registry import make_env

SEEDS = (0, 1, 2)
EPISODES = 5_000
N_ENVS = 8
EVAL_EPISODES = 100
EPISODE_LIMIT = 20
RANDOM_GUESS = 0.5 * 1.0 + 0.5 * -0.5  # correct exit +1, wrong exit -0.5, each half the time
# A receiver that cannot read the goal and acts greedily follows one trajectory in every episode,
# so it leaves by one fixed exit: +1 or -0.5 with probability 1/2 each (sd 0.75). Over 3 x 100
# independent evaluation episodes the mean return has sd 0.75 / sqrt(300) = 0.043; 3 sd = 0.13.
TOLERANCE = 3 * 0.75 / np.sqrt(len(SEEDS) * EVAL_EPISODES)


@pytest.mark.slow
def test_iql_receiver_learns_to_exit_and_returns_settle_at_random_guessing(tmp_path):
    finals = []
    for seed in SEEDS:
        model = IQL("MlpLstmPolicy", make_env("SPBMaze-v0", N_ENVS, seed), seed=seed)
        eval_env = make_env("SPBMaze-v0", 10, seed + 100)
        log = tmp_path / f"eval_{seed}.csv"
        callbacks = CallbackList(
            [
                StopTrainingOnMaxEpisodes(EPISODES // N_ENVS),  # counted per env
                CTDEvalCallback(eval_env, 500, EVAL_EPISODES, log, seed=1000 + seed),
            ]
        )
        model.learn(10**8, callback=callbacks)
        final = evaluate(model, eval_env, EVAL_EPISODES, seed=1000 + seed)
        finals.append(final)
        print(f"\nIQL seed {seed}: episodes, greedy return, greedy length, steps to booth, live fraction")
        with log.open() as file:
            for row in csv.DictReader(file):
                keys = ("mean_return", "mean_length", "steps_to_booth", "channel_live_fraction")
                print(f"  {row['episodes']:>5}", *(f"{float(row[k]):6.2f}" for k in keys))
        print(f"  final: {final}")
    for seed, final in zip(SEEDS, finals):
        assert final["mean_length"] < EPISODE_LIMIT, f"seed {seed}: the greedy receiver never leaves"
    mean_return = np.mean([final["mean_return"] for final in finals])
    assert abs(mean_return - RANDOM_GUESS) <= TOLERANCE, mean_return
