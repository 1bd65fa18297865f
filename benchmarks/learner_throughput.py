"""Learner throughput: env steps per second *while learning*, against SB3 references.

    python benchmarks/learner_throughput.py [--seconds 25] [--repeats 3] [--floor-rounds 15]

Each learner runs with its defaults through its warm-up (IQL/OBL/CTDL: 1000 random steps; DQN:
100), then is timed for ``--seconds`` of learning; the rate is the env steps taken in that window
over its wall time, so rollout, updates and logging all count. Runs: IQL on SPBMaze at n_envs 1
and 8; sb3-contrib ``RecurrentPPO("MultiInputLstmPolicy")`` on the same env (PBMaze's
``MultiDiscrete([7, 7])`` joint action and Dict observation need no wrapper); SB3
``DQN("MlpPolicy")`` on CartPole-v1 as the reference; OBL, CTDL, QMIX, MAA2C, SI and CTDUL (in each stage) at
n_envs 8. The learners
are run ``--repeats`` times, in rounds (every learner once per round), and the medians are
reported, with the median of the per-round ratios for the targets: the machine is shared, and a
round sees one load. The projected wall time of 12 000 SPBMaze episodes uses the mean training
episode length. Targets: IQL >= 10x RecurrentPPO and >= 0.5x DQN-CartPole; CTDL >= 0.5x IQL.

Then the cost of one update of both agents (IQL's and CTDL's defaults) against the bare-PyTorch
compute floor of ``benchmarks/update_floor.py``, timed alternately in this process. One torch
thread throughout.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import sb3_contrib
import stable_baselines3
import torch as th
from sb3_contrib import RecurrentPPO
from stable_baselines3 import DQN
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback

import sb3_ctd
from sb3_ctd import CTDL, CTDUL, IQL, MAA2C, OBL, QMIX, SI
from sb3_ctd.registry import make_env

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from update_floor import trained_model, update_against_floor  # noqa: E402

EPISODES = 12_000


class Stopwatch(BaseCallback):
    """Starts the clock once ``warmup_steps`` env steps are done, stops training ``seconds`` later."""

    def __init__(self, warmup_steps: int, seconds: float):
        super().__init__()
        self.warmup_steps, self.seconds = warmup_steps, seconds
        self.start: tuple[float, int] | None = None
        self.rate = float("nan")

    def _on_step(self) -> bool:
        now = time.perf_counter()
        if self.start is None:
            if self.num_timesteps >= self.warmup_steps:
                self.start = (now, self.num_timesteps)
            return True
        elapsed = now - self.start[0]
        if elapsed < self.seconds:
            return True
        self.rate = (self.num_timesteps - self.start[1]) / elapsed
        return False


@dataclass
class Result:
    name: str
    steps_per_s: float
    mean_episode_length: float


def measure(name: str, build: Callable[[], BaseAlgorithm], warmup_steps: int, seconds: float) -> Result:
    model = build()
    stopwatch = Stopwatch(warmup_steps, seconds)
    model.learn(10**9, callback=stopwatch)
    length = float(np.mean([ep["l"] for ep in model.ep_info_buffer])) if model.ep_info_buffer else np.nan
    print(f"  {name}: {stopwatch.rate:,.0f} steps/s", flush=True)
    return Result(name, stopwatch.rate, length)


def spbmaze(n_envs: int):
    return make_env("sb3_ctd/SPBMaze-v0", n_envs=n_envs, seed=0)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=25.0, help="timed learning per run")
    parser.add_argument("--repeats", type=int, default=3, help="rounds of every learner (medians)")
    parser.add_argument("--floor-rounds", type=int, default=15, help="rounds of the update/floor timing")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    load_before = os.getloadavg()
    start = time.perf_counter()
    warmup = 1000 + 200  # past learning_starts and the first updates
    runs = [
        ("IQL, SPBMaze, n_envs 1", lambda: IQL("MlpLstmPolicy", spbmaze(1), seed=0), warmup),
        ("IQL, SPBMaze, n_envs 8", lambda: IQL("MlpLstmPolicy", spbmaze(8), seed=0), warmup),
        (
            "RecurrentPPO, SPBMaze",
            lambda: RecurrentPPO("MultiInputLstmPolicy", gym.make("sb3_ctd/SPBMaze-v0"), seed=0),
            256,  # past the first rollout and update
        ),
        ("DQN, CartPole-v1", lambda: DQN("MlpPolicy", gym.make("CartPole-v1"), seed=0), 200),
        ("OBL, SPBMaze, n_envs 8", lambda: OBL("MlpLstmPolicy", spbmaze(8), seed=0), warmup),
        ("CTDL, SPBMaze, n_envs 8", lambda: CTDL("MlpLstmPolicy", spbmaze(8), seed=0), warmup),
        ("QMIX, SPBMaze, n_envs 8", lambda: QMIX("MlpLstmPolicy", spbmaze(8), seed=0), warmup),
        ("MAA2C, SPBMaze, n_envs 8", lambda: MAA2C("MlpLstmPolicy", spbmaze(8), seed=0), warmup),
        ("SI, SPBMaze, n_envs 8", lambda: SI("MlpLstmPolicy", spbmaze(8), seed=0), warmup),
        (
            "CTDUL discovery, n_envs 8",
            lambda: CTDUL("MlpLstmPolicy", spbmaze(8), seed=0, n_discovery_episodes=10**6),
            warmup,
        ),
        (  # switched after the first finished episode: IQL + DIAL updates
            "CTDUL utilization, n_envs 8",
            lambda: CTDUL("MlpLstmPolicy", spbmaze(8), seed=0, switch="fixed", n_discovery_episodes=1),
            warmup,
        ),
    ]
    print(f"timing {len(runs)} learners for {args.seconds:g} s each, {args.repeats} rounds", flush=True)
    rounds = [
        {name: measure(name, build, steps, args.seconds) for name, build, steps in runs}
        for _ in range(args.repeats)
    ]
    load_after_learners = os.getloadavg()
    print("timing one update against the floor", flush=True)
    costs = {name: update_against_floor(trained_model(name), args.floor_rounds) for name in ("IQL", "CTDL")}
    load_after = os.getloadavg()

    versions = (
        f"Python {platform.python_version()}, torch {th.__version__}, SB3 {stable_baselines3.__version__}, "
        f"sb3-contrib {sb3_contrib.__version__}, sb3-ctd {sb3_ctd.__version__}"
    )
    print(f"\n# {platform.machine()}, {os.cpu_count()} CPUs, {versions}")
    print(
        f"# load average (1 min) {load_before[0]:.2f} before, {load_after_learners[0]:.2f} after the "
        f"learners, {load_after[0]:.2f} at the end; 1 torch thread"
    )
    print(
        f"| {'learner':<26} | {'env steps/s':>11} | {'rounds':>23} "
        f"| {'mean ep. length':>15} | {'12 000 episodes':>15} |"
    )
    print(f"|{'-' * 28}|{'-' * 13}|{'-' * 25}|{'-' * 17}|{'-' * 17}|")
    rate = {}
    for name, *_ in runs:
        rates = [r[name].steps_per_s for r in rounds]
        rate[name] = statistics.median(rates)
        length = statistics.median(r[name].mean_episode_length for r in rounds)
        each = ", ".join(f"{x:,.0f}" for x in rates)
        projected = f"{EPISODES * length / rate[name] / 60:.0f} min" if "SPBMaze" in name else "-"
        print(f"| {name:<26} | {rate[name]:>11,.0f} | {each:>23} | {length:>15.1f} | {projected:>15} |")

    def ratio(a: str, b: str) -> float:
        return statistics.median(r[a].steps_per_s / r[b].steps_per_s for r in rounds)

    checks = [
        ("IQL (n_envs 8) / RecurrentPPO", ratio("IQL, SPBMaze, n_envs 8", "RecurrentPPO, SPBMaze"), 10.0),
        ("IQL (n_envs 8) / DQN-CartPole", ratio("IQL, SPBMaze, n_envs 8", "DQN, CartPole-v1"), 0.5),
        ("CTDL / IQL (both n_envs 8)", ratio("CTDL, SPBMaze, n_envs 8", "IQL, SPBMaze, n_envs 8"), 0.5),
    ]
    print()
    for name, value, target in checks:
        print(f"{name:<36} {value:7.2f}x  target >= {target:<4}  {'met' if value >= target else 'MISSED'}")
    print(
        f"\n| {'one update of both agents':<26} | {'update ms':>9} | {'floor ms':>8} "
        f"| {'update / floor':>14} |"
    )
    print(f"|{'-' * 28}|{'-' * 11}|{'-' * 10}|{'-' * 16}|")
    for name, c in costs.items():
        print(
            f"| {name + ' defaults':<26} | {c['update_ms']:>9.1f} | {c['floor_ms']:>8.1f} "
            f"| {c['ratio']:>13.2f}x |"
        )
    print(f"\ntotal wall time {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
