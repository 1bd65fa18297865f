"""CTDUL's learning check (minutes): ``pytest -m slow -s tests/ctdul`` (``-s`` prints the curve).

CTDUL with its class defaults on SPBMaze, seed 0, 8 envs, solves the task within 12 000 training
episodes (the ``ctu`` experiment's budget): every 100 episodes the greedy policy plays 100
evaluation episodes, and training stops at the first evaluation whose mean task return reaches 0.95.
A receiver that cannot read the goal earns 0.25 at best (random guessing between the exits); 0.95
needs the hint delivered and the exit it names taken in nearly every episode. With this version's
defaults, ``sb3-ctd experiment ctu`` had seed 0 solved from 6 100 episodes (``docs/algorithms/ctdul.md``).
"""

from __future__ import annotations

import csv
import time

import pytest
from stable_baselines3.common.callbacks import CallbackList, StopTrainingOnMaxEpisodes

from sb3_ctd import CTDUL, CTDEvalCallback, evaluate
from sb3_ctd.common import callbacks
from sb3_ctd.registry import make_env

SEED = 0
N_ENVS = 8
BUDGET = 12_000  # training episodes, over all envs
EVAL_FREQ = 100  # training episodes between evaluations
EVAL_EPISODES = 100
SOLVED = 0.95


class StopWhenSolved(CTDEvalCallback):
    """CTDEvalCallback that stops training at the first evaluation at or above ``SOLVED``."""

    solved_at: int | None = None

    def _on_episodes(self) -> bool:
        super()._on_episodes()
        assert self.last_metrics is not None
        if self.last_metrics["mean_return"] >= SOLVED:
            self.solved_at = self.n_episodes
            return False
        return True


@pytest.mark.slow
def test_ctdul_with_its_defaults_solves_spbmaze_within_12000_episodes(tmp_path):
    model = CTDUL("MlpLstmPolicy", make_env("SPBMaze-v0", N_ENVS, seed=SEED), seed=SEED)
    eval_env = make_env("SPBMaze-v0", 10, seed=SEED + 100)
    log = tmp_path / "eval.csv"
    solved = StopWhenSolved(eval_env, EVAL_FREQ, EVAL_EPISODES, log, seed=1000 + SEED)
    start = time.perf_counter()
    model.learn(10**9, callback=CallbackList([StopTrainingOnMaxEpisodes(BUDGET // N_ENVS), solved]))
    wall = time.perf_counter() - start
    print(f"\nCTDUL seed {SEED}: switch at {model.switch_episode}, solved at {solved.solved_at}", end="")
    print(f", {model.num_timesteps} env steps, {wall:.0f} s")
    print("  episodes, greedy return, delivery fraction, channel live fraction")
    with log.open() as file:
        for row in csv.DictReader(file):
            keys = ("mean_return", "delivery_fraction", "channel_live_fraction")
            print(f"  {row['episodes']:>6}", *(f"{float(row[k]):6.2f}" for k in keys))
    assert solved.solved_at is not None and solved.solved_at <= BUDGET, "not solved within the budget"
    assert model.stage == "utilization"  # the switch came first: the protocol is DIAL's
    # the same greedy policy on goals it was not stopped on: a protocol, not a lucky evaluation
    other = evaluate(model, eval_env, EVAL_EPISODES, seed=2000 + SEED)["mean_return"]
    print(f"  on other goals: {other:.2f}")
    assert other >= callbacks.SOLVED, f"the held-out greedy return is {other:.2f}"  # the experiments' 0.9
