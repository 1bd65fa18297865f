"""``sb3-ctd experiment ctu`` and ``ctu-ablation``: cheap talk utilization on SPBMaze.

The paper's CTU figure: the task return against training episodes for CTDUL and the baselines
(random guessing is 0.25), greedy and running, with CTDUL's switch from discovery to utilization
marked; the ablation figure removes one part of CTDUL at a time, and ``ctu-additions`` (not in the
paper) one of the package's additions to the paper's CTDUL at a time. ``--channel-given`` runs the
staged check instead: both agents start on their booths, and IQL + DIAL is compared with IQL.
"""

from __future__ import annotations

import argparse
import time
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from sb3_ctd.common.callbacks import SOLVED, SOLVED_RUN, STOP_RETURN
from sb3_ctd.common.evaluation import evaluate
from sb3_ctd.common.save_util import read_saved_data
from sb3_ctd.experiments import plotting, presets
from sb3_ctd.experiments.runner import (
    TrainJob,
    add_common_arguments,
    apply_quick,
    eval_curves,
    figure_title,
    roster_jobs,
    run_jobs,
    write_results,
)
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.registry import algorithms as registry
from sb3_ctd.registry.envs import make_env
from sb3_ctd.registry.loader import load_model
from sb3_ctd.settings import FIELD, SettingsError
from sb3_ctd.training import MAX_EVAL_ENVS

#: The presets (``presets/ctu.toml``, ``presets/ctu_ablation.toml``): rosters, budgets, env.
PRESET = presets.load("ctu")
ABLATION_PRESET = presets.load("ctu_ablation")
ADDITIONS_PRESET = presets.load("ctu_additions")
#: ``--channel-given`` (either figure): its roster, budgets and env (``ctu.toml``'s table).
GIVEN_PRESET = presets.from_dict("channel_given", PRESET.options["channel_given"])
ENV_ID = PRESET.env_id
GIVEN_ENV_ID = GIVEN_PRESET.env_id
METRICS = {
    "mean_return": "greedy task return",
    "train_return_mean": "running training return (IR included)",
    "delivery_fraction": "greedy delivery fraction",
}
#: The expected task return of a receiver that guesses its exit on SPBMaze.
RANDOM_GUESS = PBMazeConfig.spbmaze().random_guess_return
#: Every final model is also played greedily on this many test episodes (a fixed seed, not the
#: evaluations'): a 20-episode evaluation of a receiver that always takes one exit reads anywhere
#: in 0.1-0.4 by its goals alone; 200 episodes read 0.25 +- 0.05.
TEST_EPISODES, TEST_SEED = 200, 10_000


def channel_given_config() -> PBMazeConfig:
    """SPBMaze with both agents starting on their booths: the channel is given, only its use is
    to be learned."""
    starts = GIVEN_PRESET.options["config"]
    return PBMazeConfig.spbmaze(**{key: tuple(value) for key, value in starts.items()})


def jobs_for(
    args: argparse.Namespace, names: Sequence[str], preset: presets.Preset = PRESET
) -> list[TrainJob]:
    """The runs of ``names`` over ``--seeds``, budgeted by ``preset`` (``--channel-given``: by its
    own table, on its maze)."""
    apply_quick(args, preset)
    if args.channel_given:
        env_kwargs = {"config": channel_given_config().to_dict()}
        return roster_jobs(args, GIVEN_PRESET, names, env_kwargs=env_kwargs)
    return roster_jobs(args, preset, names)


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


def test_returns(job: TrainJob) -> tuple[float, float]:
    """The task return of the run's final model over :data:`TEST_EPISODES` test episodes, greedy
    and with its actions sampled (a policy-gradient actor's greedy play is not its behaviour:
    MAA2C's receiver spreads its exit between two actions, and its single most likely action is a
    move that never exits)."""
    model = load_model(job.out / "model.zip")
    env = make_env(job.env_id, MAX_EVAL_ENVS, TEST_SEED, job.env_kwargs)
    greedy, sampled = (
        float(evaluate(model, env, TEST_EPISODES, deterministic=d, seed=TEST_SEED)["mean_return"])
        for d in (True, False)
    )
    return greedy, sampled


def summarize(jobs: Sequence[TrainJob]) -> dict[str, dict]:
    """Per label and seed: the final and best greedy returns, the greedy and sampled returns on
    :data:`TEST_EPISODES` test episodes, the running return, the switch, and the episode from which
    the seed holds a solved maze."""
    summary: dict[str, dict] = {}
    for label in dict.fromkeys(job.label for job in jobs):
        seeds: dict[int, dict[str, Any]] = {}
        for job in (j for j in jobs if j.label == label):
            rows = job.eval_rows()
            if not rows:
                continue
            returns = [r["mean_return"] for r in rows]
            greedy, sampled = test_returns(job)
            tail = rows[-max(1, len(rows) // 10) :]
            seeds[job.seed] = {
                "episodes": rows[-1]["episodes"],
                "final_greedy_return": rows[-1]["mean_return"],
                "test_greedy_return": greedy,
                "test_sampled_return": sampled,
                "last_10pc_greedy_return": float(np.mean([r["mean_return"] for r in tail])),
                "last_10pc_running_return": float(np.nanmean([r["train_return_mean"] for r in tail])),
                "last_10pc_delivery_fraction": float(np.mean([r["delivery_fraction"] for r in tail])),
                "best_greedy_return": float(np.max(returns)),
                "solved_from_episode": solved_from([r["episodes"] for r in rows], returns),
                "switch_episode": switch_episode(job),
            }
        finals = [s["final_greedy_return"] for s in seeds.values()]
        tests = [s["test_greedy_return"] for s in seeds.values()]
        summary[label] = {
            "seeds": seeds,
            "final_greedy_return_mean": float(np.mean(finals)) if finals else None,
            "test_greedy_return_mean": float(np.mean(tests)) if tests else None,
            "seeds_at_or_above_0.95": sum(1 for t in tests if t >= STOP_RETURN),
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


def build_parser(prog: str, preset: presets.Preset) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    add_common_arguments(parser, preset)
    parser.add_argument(
        "--algos", nargs="+", default=None, help="a subset of the curves, by name or label (default: all)"
    )
    baseline_episodes = preset.baseline_episodes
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
    """The curves to run: ``names`` (``--channel-given``: its roster), or the subset ``--algos``
    asks for (names or labels)."""
    if args.channel_given:
        names = GIVEN_PRESET.algorithms()
    if not args.algos:
        return list(names)
    try:
        asked = {registry.canonical_name(algo) for algo in args.algos}
    except ValueError as error:
        raise SettingsError(f"{FIELD}: {error}", "algos") from error
    if not asked <= set(names):
        known = ", ".join(f"{n} ({registry.label(n)})" for n in names)
        raise SettingsError(
            f"{FIELD}: {', '.join(sorted(asked - set(names)))} is not in this figure: {known}", "algos"
        )
    return [n for n in names if n in asked]


def run(argv: Sequence[str] | None, name: str, preset: presets.Preset) -> dict:
    """The experiment of ``preset`` (``ctu`` or ``ctu_ablation``) with the arguments ``argv``."""
    parser = build_parser(f"sb3-ctd experiment {name.replace('_', '-')}", preset)
    args = parser.parse_args(argv)
    start = time.perf_counter()
    jobs = jobs_for(args, chosen(args, preset.algorithms()), preset)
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
    return write_results(args, argv, start, name, figure, result, jobs)


def main(argv: Sequence[str] | None = None) -> dict:
    return run(argv, "ctu", PRESET)


def main_ablation(argv: Sequence[str] | None = None) -> dict:
    return run(argv, "ctu_ablation", ABLATION_PRESET)


def main_additions(argv: Sequence[str] | None = None) -> dict:
    return run(argv, "ctu_additions", ADDITIONS_PRESET)


if __name__ == "__main__":
    main()
