"""``sb3-ctd experiment ctu`` and ``ctu-ablation``: cheap talk utilization on SPBMaze.

The paper's CTU figure: the task return against training episodes for CTDUL and the baselines
(random guessing is 0.25), greedy and running, with CTDUL's switch from discovery to utilization
marked; the ablation figure removes one part of CTDUL at a time. ``--channel-given`` runs the
staged check instead: both agents start on their booths, and IQL + DIAL is compared with IQL.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from sb3_ctd import registry
from sb3_ctd.common.save_util import read_saved_data
from sb3_ctd.experiments import plotting
from sb3_ctd.experiments.runner import (
    TrainJob,
    add_common_arguments,
    apply_quick,
    eval_curves,
    figure_title,
    job_hyperparams,
    run_jobs,
    write_results,
)
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.training import SettingsError

ENV_ID = "sb3_ctd/SPBMaze-v0"
GIVEN_ENV_ID = "sb3_ctd/PBMaze-v0"
#: The curves of each figure (registry names; the figure and the JSON show their labels).
BASELINES = ("ctdul", "iql", "iql_ir", "obl", "qmix", "maa2c", "si")
ABLATIONS = ("ctdul", "iql_mi_dial", "obl_dial", "ctdl_iql")
GIVEN = ("iql", "dial")
#: These train for --episodes; the others (baselines) for --baseline-episodes.
FULL_BUDGET = {"dial", *ABLATIONS}
METRICS = {
    "mean_return": "greedy task return",
    "train_return_mean": "running training return (IR included)",
    "delivery_fraction": "greedy delivery fraction",
}
RANDOM_GUESS = 0.25
#: A seed has solved the maze from the first evaluation of this many in a row at >= SOLVED.
SOLVED, SOLVED_RUN = 0.9, 5


def channel_given_config() -> PBMazeConfig:
    """SPBMaze with both agents starting on their booths: the channel is given, only its use is
    to be learned."""
    return dataclasses.replace(PBMazeConfig.spbmaze(), sender_start=(7, 1), receiver_start=(0, 1))


def jobs_for(args: argparse.Namespace, names: Sequence[str]) -> list[TrainJob]:
    if args.quick:
        apply_quick(args, episodes=300)
    env_id, env_kwargs = ENV_ID, {}
    if args.channel_given:
        env_id, env_kwargs = GIVEN_ENV_ID, {"config": channel_given_config().to_dict()}
    baseline_episodes = args.baseline_episodes or args.episodes
    return [
        TrainJob(
            label=registry.label(name),
            algo=name,
            env_id=env_id,
            seed=seed,
            episodes=args.episodes if name in FULL_BUDGET else baseline_episodes,
            out=args.out / name / f"seed_{seed}",
            env_kwargs=env_kwargs,
            hyperparams=job_hyperparams(args),
            n_envs=args.n_envs,
            eval_freq=args.eval_freq,
            eval_episodes=args.eval_episodes,
        )
        for name in names
        for seed in range(args.seeds)
    ]


def switch_episode(job: TrainJob) -> int | None:
    """The episode at which a CTDUL run switched to utilization (None: it did not, or not CTDUL)."""
    try:
        value = read_saved_data(job.out / "model.zip").get("switch_episode")
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None
    return int(value) if isinstance(value, int | float) else None


def solved_from(episodes: Sequence[float], returns: Sequence[float]) -> float | None:
    """The first evaluation's episode from which the greedy return holds >= SOLVED over SOLVED_RUN
    consecutive evaluations (None: never)."""
    good = np.asarray(returns, dtype=float) >= SOLVED
    for i in range(len(good) - SOLVED_RUN + 1):
        if good[i : i + SOLVED_RUN].all():
            return float(episodes[i])
    return None


def summarize(jobs: Sequence[TrainJob]) -> dict[str, dict]:
    """Per label and seed: the final and best greedy returns, the running return, the switch, and
    the episode from which the seed holds a solved maze."""
    summary: dict[str, dict] = {}
    for label in dict.fromkeys(job.label for job in jobs):
        seeds: dict[int, dict[str, Any]] = {}
        for job in (j for j in jobs if j.label == label):
            rows = job.eval_rows()
            if not rows:
                continue
            returns = [r["mean_return"] for r in rows]
            tail = rows[-max(1, len(rows) // 10) :]
            seeds[job.seed] = {
                "episodes": rows[-1]["episodes"],
                "final_greedy_return": rows[-1]["mean_return"],
                "last_10pc_greedy_return": float(np.mean([r["mean_return"] for r in tail])),
                "last_10pc_running_return": float(np.nanmean([r["train_return_mean"] for r in tail])),
                "last_10pc_delivery_fraction": float(np.mean([r["delivery_fraction"] for r in tail])),
                "best_greedy_return": float(np.max(returns)),
                "solved_from_episode": solved_from([r["episodes"] for r in rows], returns),
                "switch_episode": switch_episode(job),
            }
        finals = [s["final_greedy_return"] for s in seeds.values()]
        summary[label] = {
            "seeds": seeds,
            "final_greedy_return_mean": float(np.mean(finals)) if finals else None,
            "seeds_at_or_above_0.95": sum(1 for f in finals if f >= 0.95),
        }
    return summary


def curves(jobs: Sequence[TrainJob]) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]]]:
    """Evaluation episodes and, per label and metric, a ``(seeds, evaluations)`` array."""
    return eval_curves(jobs, METRICS)


def plot(
    x: np.ndarray, data: dict[str, dict[str, np.ndarray]], switches: list[int], title: str, path: Path
) -> Path:
    fig, axes = plt.subplots(1, len(METRICS), figsize=(5.2 * len(METRICS), 4))
    for ax, (name, ylabel) in zip(axes, METRICS.items()):
        hline = RANDOM_GUESS if name != "delivery_fraction" else None
        plotting.plot_curves(
            ax, x, {label: d[name] for label, d in data.items()}, ylabel, hline, "random guess"
        )
        for i, episode in enumerate(switches):
            ax.axvline(episode, color="grey", ls=":", lw=1, label="CTDUL's switch" if i == 0 else None)
        ax.set_ylim(-0.55 if name != "delivery_fraction" else -0.02, 1.05)
    axes[0].legend(fontsize=8, loc="lower right")
    fig.suptitle(title)
    fig.tight_layout()
    return plotting.save(fig, path)


def build_parser(
    prog: str, episodes: int, out: str, baseline_episodes: int | None
) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    add_common_arguments(parser, episodes=episodes, out=out)
    parser.set_defaults(eval_freq=100)
    parser.add_argument(
        "--algos", nargs="+", default=None, help="a subset of the curves, by name or label (default: all)"
    )
    parser.add_argument(
        "--baseline-episodes",
        type=int,
        default=baseline_episodes,
        help=f"episodes of the baselines (default {baseline_episodes or 'as --episodes'}): they stay at "
        "random guessing, a shorter budget shows it",
    )
    parser.add_argument(
        "--channel-given",
        action="store_true",
        help="the staged check: both agents start on their booths; IQL + DIAL against IQL",
    )
    return parser


def chosen(args: argparse.Namespace, names: Sequence[str]) -> list[str]:
    """The curves to run: ``names``, or the subset ``--algos`` asks for (names or labels)."""
    if args.channel_given:
        names = GIVEN
    if not args.algos:
        return list(names)
    try:
        asked = {registry.canonical_name(algo) for algo in args.algos}
    except ValueError as error:
        raise SettingsError(f"--algos: {error}") from error
    if not asked <= set(names):
        known = ", ".join(f"{n} ({registry.label(n)})" for n in names)
        raise SettingsError(
            f"--algos: {', '.join(sorted(asked - set(names)))} is not in this figure: {known}"
        )
    return [n for n in names if n in asked]


def run(argv: Sequence[str] | None, name: str, names: Sequence[str], parser: argparse.ArgumentParser) -> dict:
    args = parser.parse_args(argv)
    start = time.perf_counter()
    jobs = jobs_for(args, chosen(args, names))
    run_jobs(jobs, args.workers, args.ray)
    x, data = curves(jobs)
    switches = sorted(s for s in (switch_episode(j) for j in jobs) if s is not None)
    what = "channel given (both agents start on their booths)" if args.channel_given else "SPBMaze"
    title = f"Cheap talk utilization, {what}: mean and standard error over {args.seeds} seeds"
    figure = plot(x, data, switches, figure_title(args, title), args.out / f"{name}.png")
    result = {
        "channel_given": args.channel_given,
        "baseline_episodes": args.baseline_episodes or args.episodes,
        "summary": summarize(jobs),
        "curves": {
            "episodes": x.tolist(),
            **{k: {m: v.tolist() for m, v in d.items()} for k, d in data.items()},
        },
    }
    return write_results(args, argv, start, name, figure, result)


def main(argv: Sequence[str] | None = None) -> dict:
    parser = build_parser("sb3-ctd experiment ctu", 12_000, "outputs/ctu", 3_000)
    return run(argv, "ctu", BASELINES, parser)


def main_ablation(argv: Sequence[str] | None = None) -> dict:
    parser = build_parser("sb3-ctd experiment ctu-ablation", 12_000, "outputs/ctu_ablation", None)
    return run(argv, "ctu_ablation", ABLATIONS, parser)


if __name__ == "__main__":
    main()
