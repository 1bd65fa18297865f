"""Environment throughput: steps per second of every PBMaze interface against CartPole.

    python benchmarks/env_throughput.py [--repeats 3] [--steps 100000]

Random actions are drawn before the clock starts; the Gymnasium loops reset on episode ends (as a
learner's rollout does). Each figure is the best of ``--repeats`` runs. The ``DummyVecEnv`` rows
step 8 envs built by SB3's ``make_vec_env`` (env-steps/s), as SB3's learners do, which also
deep-copies every step's ``info``. Targets: central env >= 1.5x CartPole-v1, MI
wrapper >= 0.8x the plain env, batched core >= 20 M state-steps/s at batch 4096.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from stable_baselines3.common.env_util import make_vec_env

import sb3_ctd  # noqa: F401  (registers the environments)
from sb3_ctd.envs import Maze, MIRewardWrapper, PBMazeConfig, PBMazeParallelEnv


def best_rate(run: Callable[[], int], repeats: int) -> float:
    """Largest ``items / second`` over ``repeats`` calls of ``run`` (which returns its item count)."""
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        items = run()
        rates.append(items / (time.perf_counter() - start))
    return max(rates)


def gym_loop(env: gym.Env, actions: list) -> Callable[[], int]:
    def run() -> int:
        env.reset(seed=0)
        for action in actions:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        return len(actions)

    return run


def parallel_loop(env: PBMazeParallelEnv, actions: np.ndarray) -> Callable[[], int]:
    joint = [{"sender": a, "receiver": b} for a, b in actions.tolist()]

    def run() -> int:
        env.reset(seed=0)
        for action in joint:
            env.step(action)
            if not env.agents:
                env.reset()
        return len(joint)

    return run


def vec_loop(env_id: str, actions: np.ndarray) -> Callable[[], int]:
    """``actions`` ``(steps, n_envs, ...)`` through ``make_vec_env(env_id, n_envs)`` (it resets itself)."""
    venv = make_vec_env(env_id, n_envs=actions.shape[1], seed=0)
    venv.reset()

    def run() -> int:
        for action in actions:
            venv.step(action)
        return actions.shape[0] * actions.shape[1]

    return run


def core_loop(maze: Maze, batch: int, steps: int, rng: np.random.Generator) -> Callable[[], int]:
    actions = rng.integers(7, size=(steps, 2, batch))
    uniforms = rng.random((steps, batch))
    start = maze.reset_state(rng.integers(2, size=batch))

    def run() -> int:
        state = start
        for (a_s, a_r), u in zip(actions, uniforms):
            state = maze.step(state, a_s, a_r, u).state
        return steps * batch

    return run


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=100_000, help="env steps per run")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    n = args.steps
    pbmaze_actions = list(rng.integers(7, size=(n, 2)))  # arrays, as SB3 hands them to the env
    cartpole_actions = rng.integers(2, size=n).tolist()
    maze = Maze.from_config(PBMazeConfig.spbmaze())

    rates = {
        "CartPole-v1 (gym.make)": best_rate(
            gym_loop(gym.make("CartPole-v1"), cartpole_actions), args.repeats
        ),
        "SPBMaze-v0 (gym.make)": best_rate(
            gym_loop(gym.make("sb3_ctd/SPBMaze-v0"), pbmaze_actions), args.repeats
        ),
        "SPBMaze-v0 + MIRewardWrapper": best_rate(
            gym_loop(MIRewardWrapper(gym.make("sb3_ctd/SPBMaze-v0")), pbmaze_actions), args.repeats
        ),
        "PBMazeParallelEnv (PettingZoo)": best_rate(
            parallel_loop(PBMazeParallelEnv(), np.array(pbmaze_actions)), args.repeats
        ),
        "SPBMaze-v0, DummyVecEnv x8 (env-steps/s)": best_rate(
            vec_loop("sb3_ctd/SPBMaze-v0", rng.integers(7, size=(n // 8, 8, 2))), args.repeats
        ),
        "CartPole-v1, DummyVecEnv x8 (env-steps/s)": best_rate(
            vec_loop("CartPole-v1", rng.integers(2, size=(n // 8, 8))), args.repeats
        ),
    }
    for batch in (1, 64, 4096):
        steps = max(n // batch, 200)
        rates[f"Maze.step, batch {batch} (state-steps/s)"] = best_rate(
            core_loop(maze, batch, steps, rng), args.repeats
        )

    cartpole = rates["CartPole-v1 (gym.make)"]
    plain = rates["SPBMaze-v0 (gym.make)"]
    versions = f"Python {platform.python_version()}, numpy {np.__version__}, gymnasium {gym.__version__}"
    print(f"# {platform.machine()}, {os.cpu_count()} CPUs, {versions}")
    print(f"| {'interface':<44} | {'steps/s':>12} | {'vs CartPole':>11} |")
    print(f"|{'-' * 46}|{'-' * 14}|{'-' * 13}|")
    for name, rate in rates.items():
        print(f"| {name:<44} | {rate:>12,.0f} | {rate / cartpole:>10.2f}x |")
    checks = [
        ("central env / CartPole", plain / cartpole, 1.5),
        ("MI wrapper / plain env", rates["SPBMaze-v0 + MIRewardWrapper"] / plain, 0.8),
        (
            "batched core at 4096 (M state-steps/s)",
            rates["Maze.step, batch 4096 (state-steps/s)"] / 1e6,
            20.0,
        ),
    ]
    print()
    for name, value, target in checks:
        print(f"{name:<40} {value:8.2f}  target >= {target:<5}  {'ok' if value >= target else 'MISSED'}")


if __name__ == "__main__":
    main()
