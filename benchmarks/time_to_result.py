"""Time to result: wall seconds until CTDL is on the live SPBMaze channel in 3 steps.

    python benchmarks/time_to_result.py [--seeds 0 1 2 3] [--budget 1500] [--workers 2]
        [--hyperparams K=V ...] [--compare K=V ...]

Each seed trains ``CTDL("MlpLstmPolicy", make_env("SPBMaze-v0", 8, seed=seed), seed=seed)`` with
its defaults (or ``--hyperparams``; ``--compare`` adds a second setting, run in the same pool,
e.g. the paper's ``learning_rate=1e-4 exploration_initial_eps=0 exploration_final_eps=0``) and
evaluates it greedily every 20 finished training episodes
(``sb3_ctd.evaluate(model, env, n_eval_episodes=20)`` on its own env, seeded 0 at every
evaluation). The seed has **discovered** the channel at the first evaluation with
``steps_to_booth == 3`` and ``channel_live_fraction >= 0.8``; the run stops there, or at
``--budget`` training episodes. Reported per seed: the episodes, env steps and updates to
discovery, the wall seconds of training alone and with the evaluations, and then, in the same
process, the cost of one update of both agents against the bare-PyTorch floor of
``benchmarks/update_floor.py`` (alternating, medians). The seeds run ``--workers`` processes at a
time (one per core on the 2-core development machine), one torch thread each.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

EVAL_EVERY = 20  # training episodes between evaluations (the paper's)
EVAL_EPISODES = 20


def discovered(metrics: dict) -> bool:
    return metrics["steps_to_booth"] == 3 and metrics["channel_live_fraction"] >= 0.8


def run_seed(seed: int, budget: int, update_rounds: int, hyperparams: dict) -> dict:
    import torch as th
    from stable_baselines3.common.callbacks import BaseCallback

    import sb3_ctd
    from sb3_ctd import CTDL
    from sb3_ctd.registry import make_env

    sys.path.insert(0, str(Path(__file__).parent))
    from update_floor import update_against_floor

    th.set_num_threads(1)

    class Discovery(BaseCallback):
        def __init__(self):
            super().__init__()
            self.episodes, self.eval_seconds, self.found, self.last = 0, 0.0, None, None

        def _on_step(self) -> bool:
            before = self.episodes
            self.episodes += int(np.sum(self.locals["dones"]))
            if self.episodes // EVAL_EVERY == before // EVAL_EVERY:
                return self.episodes < budget
            start = time.perf_counter()
            self.last = sb3_ctd.evaluate(self.model, eval_env, n_eval_episodes=EVAL_EPISODES)
            self.eval_seconds += time.perf_counter() - start
            if discovered(self.last):
                self.found = self.episodes
                return False
            return self.episodes < budget

    model = CTDL("MlpLstmPolicy", make_env("SPBMaze-v0", 8, seed=seed), seed=seed, **hyperparams)
    eval_env = make_env("SPBMaze-v0", 1, seed=seed)
    callback = Discovery()
    start = time.perf_counter()
    model.learn(10**9, callback=callback)
    wall = time.perf_counter() - start
    cost = update_against_floor(model, update_rounds)
    return {
        "setting": " ".join(f"{k}={v}" for k, v in hyperparams.items()) or "defaults",
        "seed": seed,
        "episodes": callback.found,
        "budget": budget,
        "timesteps": model.num_timesteps,
        "updates": model._n_updates,
        "wall_s": wall,
        "train_s": wall - callback.eval_seconds,
        "steps_to_booth": callback.last["steps_to_booth"] if callback.last else float("nan"),
        "live": callback.last["channel_live_fraction"] if callback.last else float("nan"),
        **cost,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--budget", type=int, default=1500, help="training episodes at most per seed")
    parser.add_argument("--workers", type=int, default=2, help="seeds trained at a time")
    parser.add_argument("--update-rounds", type=int, default=9, help="rounds of the update/floor timing")
    parser.add_argument("--hyperparams", nargs="*", default=[], metavar="K=V", help="CTDL's arguments")
    parser.add_argument("--compare", nargs="*", default=None, metavar="K=V", help="a second setting")
    args = parser.parse_args(argv)
    from sb3_ctd.training import parse_kwargs

    settings = [parse_kwargs(args.hyperparams, "--hyperparams")]
    if args.compare is not None:
        settings.append(parse_kwargs(args.compare, "--compare"))
    load_before = os.getloadavg()[0]
    start = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        futures = [
            pool.submit(run_seed, s, args.budget, args.update_rounds, hp)
            for hp in settings
            for s in args.seeds
        ]
        results = [f.result() for f in futures]
    import sb3_ctd

    print(
        f"\n# sb3-ctd {sb3_ctd.__version__} at {Path(sb3_ctd.__file__).parent}; "
        f"{args.workers} processes at a time"
    )
    print(
        f"# load average (1 min) {load_before:.2f} before, {os.getloadavg()[0]:.2f} after; "
        "1 torch thread each"
    )
    header = (
        "setting",
        "seed",
        "discovered at ep.",
        "env steps",
        "updates",
        "train s",
        "with eval s",
        "update ms",
        "floor ms",
        "ratio",
    )
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("-" * (len(h) + 2) for h in header) + "|")
    for r in results:
        found = f"{r['episodes']}" if r["episodes"] is not None else f"not by {r['budget']}"
        print(
            f"| {r['setting']} | {r['seed']} | {found} | {r['timesteps']:,} | {r['updates']:,} | "
            f"{r['train_s']:.0f} | {r['wall_s']:.0f} | {r['update_ms']:.1f} | {r['floor_ms']:.1f} | "
            f"{r['ratio']:.2f}x |"
        )
    for setting in dict.fromkeys(r["setting"] for r in results):
        mine = [r for r in results if r["setting"] == setting]
        done = [r for r in mine if r["episodes"] is not None]
        if done:
            print(
                f"\n{setting}: median over the {len(done)} seeds that discovered: "
                f"{statistics.median(r['episodes'] for r in done):.0f} episodes, "
                f"{statistics.median(r['wall_s'] for r in done):.0f} s "
                f"with evaluations, {statistics.median(r['train_s'] for r in done):.0f} s training; "
                f"update / floor {statistics.median(r['ratio'] for r in mine):.2f}x"
            )
    print(f"total wall time {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
