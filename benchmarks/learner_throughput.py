"""Learner throughput: env steps per second *while learning*, against SB3 references.

    python benchmarks/learner_throughput.py [--seconds 25]

Each learner runs with its defaults through its warm-up (IQL/OBL/CTDL: 1000 random steps; DQN:
100), then is timed for ``--seconds`` of learning; the rate is the env steps taken in that window
over its wall time, so rollout, updates and logging all count. Runs: IQL on SPBMaze at n_envs 1
and 8; sb3-contrib ``RecurrentPPO("MultiInputLstmPolicy")`` on the same env (PBMaze's
``MultiDiscrete([7, 7])`` joint action and Dict observation need no wrapper); SB3
``DQN("MlpPolicy")`` on CartPole-v1 as the reference; OBL, CTDL, QMIX, MAA2C and SI at n_envs 8. The projected
wall time of 12 000 SPBMaze episodes uses the mean training episode length. Targets (issue 3):
IQL >= 10x RecurrentPPO and >= 0.5x DQN-CartPole; CTDL >= 0.5x IQL. One torch thread throughout.
"""

from __future__ import annotations

import argparse
import os
import platform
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
from sb3_ctd import CTDL, IQL, MAA2C, OBL, QMIX, SI
from sb3_ctd.registry import make_env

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
    ]
    print(f"timing {len(runs)} learners for {args.seconds:g} s each", flush=True)
    results = {name: measure(name, build, steps, args.seconds) for name, build, steps in runs}
    load_after = os.getloadavg()

    versions = (
        f"Python {platform.python_version()}, torch {th.__version__}, SB3 {stable_baselines3.__version__}, "
        f"sb3-contrib {sb3_contrib.__version__}, sb3-ctd {sb3_ctd.__version__}"
    )
    print(f"\n# {platform.machine()}, {os.cpu_count()} CPUs, {versions}")
    print(f"# load average (1 min) {load_before[0]:.2f} before, {load_after[0]:.2f} after; 1 torch thread")
    print(f"| {'learner':<26} | {'env steps/s':>11} | {'mean ep. length':>15} | {'12 000 episodes':>15} |")
    print(f"|{'-' * 28}|{'-' * 13}|{'-' * 17}|{'-' * 17}|")
    for r in results.values():
        projected = (
            f"{EPISODES * r.mean_episode_length / r.steps_per_s / 60:.0f} min" if "SPBMaze" in r.name else "-"
        )
        print(
            f"| {r.name:<26} | {r.steps_per_s:>11,.0f} | {r.mean_episode_length:>15.1f} | {projected:>15} |"
        )

    rate = {name: r.steps_per_s for name, r in results.items()}
    iql = max(rate["IQL, SPBMaze, n_envs 1"], rate["IQL, SPBMaze, n_envs 8"])
    checks = [
        ("IQL (best n_envs) / RecurrentPPO", iql / rate["RecurrentPPO, SPBMaze"], 10.0),
        ("IQL (best n_envs) / DQN-CartPole", iql / rate["DQN, CartPole-v1"], 0.5),
        ("CTDL / IQL (both n_envs 8)", rate["CTDL, SPBMaze, n_envs 8"] / rate["IQL, SPBMaze, n_envs 8"], 0.5),
    ]
    print()
    for name, value, target in checks:
        print(f"{name:<36} {value:7.2f}x  target >= {target:<4}  {'met' if value >= target else 'MISSED'}")
    print(f"\ntotal wall time {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
