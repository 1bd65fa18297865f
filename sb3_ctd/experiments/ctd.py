"""``sb3-ctd experiment ctd``: cheap talk discovery on SPBMaze (the paper's CTD figure).

Steps for the greedy sender to first reach the functional booth, against training episodes, for
CTDL and the baselines, with the optimal line. Steps-to-booth alone is fragile here (the booth is
the corridor's dead end, so an untrained sender whose argmax is RIGHT "reaches" it in 3 steps), so
the figure and the summary also give the live-channel fraction (both agents on their booths) and
the sender's hint probability on the live channel.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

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
from sb3_ctd.maze.core import Maze
from sb3_ctd.registry import algorithms as registry
from sb3_ctd.settings import FIELD, SettingsError

#: The preset (``presets/ctd.toml``): budgets, env, and which of the roster leads.
PRESET = presets.load("ctd")
ENV_ID = PRESET.env_id
METRICS = {
    "steps_to_booth": "steps to the booth",
    "channel_live_fraction": "live-channel fraction",
    "hint_probability": "P(hint) on the live channel",
}
#: What a run with a learned MI source or belief also records at each evaluation, drawn where present.
LEARNED_METRICS = {
    "learned_mi_max_abs_bits": "learned MI: largest error (bits)",
    "learned_belief_mean_tv": "learned belief: mean TV",
}
TITLE = "Cheap talk discovery on SPBMaze (greedy evaluation; mean and standard error over seeds)"
#: Episode counts at which the summary reads each run (and its final evaluation).
CHECKPOINTS = (200, 400, 1000)


def hint_probability(row: dict[str, float]) -> float:
    """The sender's probability of HINT-UP + HINT-DOWN on the live channel, averaged over goals."""
    per_goal = [
        row.get(f"sender_policy_at_booth/{g}/HINT-UP", np.nan)
        + row.get(f"sender_policy_at_booth/{g}/HINT-DOWN", np.nan)
        for g in ("up", "down")
    ]
    return float(np.nanmean(per_goal)) if not np.all(np.isnan(per_goal)) else np.nan


def metric(row: dict[str, float], name: str) -> float:
    return hint_probability(row) if name == "hint_probability" else row.get(name, np.nan)


def jobs_for(args: argparse.Namespace, algos: Sequence[str], env_id: str = ENV_ID) -> list[TrainJob]:
    """The runs of ``algos`` (registry names or labels, any case) over ``--seeds``, budgeted by the
    ctd preset (``policy-at-booth`` shares these runs)."""
    apply_quick(args, PRESET)
    try:
        names = list(dict.fromkeys(registry.canonical_name(algo) for algo in algos))
    except ValueError as error:
        raise SettingsError(f"{FIELD}: {error}", "algos") from error
    return roster_jobs(args, PRESET, names, env_id)


def curves(jobs: Sequence[TrainJob]) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]]]:
    """Evaluation episodes and, per label and metric, a ``(seeds, evaluations)`` array: the
    :data:`METRICS`, and the :data:`LEARNED_METRICS` that some run recorded."""
    recorded = {key for job in jobs for row in job.eval_rows()[:1] for key in row}
    return eval_curves(jobs, [*METRICS, *(m for m in LEARNED_METRICS if m in recorded)], metric)


def _discovered(row: dict[str, float], optimal: int) -> bool:
    """An evaluation of a discovered booth: reached in the optimal steps, the channel live in at
    least 80% of the steps."""
    return row["steps_to_booth"] == optimal and row["channel_live_fraction"] >= 0.8


def summarize(jobs: Sequence[TrainJob], optimal: int) -> dict[str, dict]:
    """Per label: each seed's metrics at the checkpoints and at the end, the discovery counts, and
    each seed's first discovered evaluation (``first_discovered``, None: never)."""
    summary: dict[str, dict] = {}
    for label in dict.fromkeys(job.label for job in jobs):
        seeds: dict[int, dict[str, Any]] = {}  # checkpoint name -> its metrics (None: not reached)
        for job in (j for j in jobs if j.label == label):
            rows = job.eval_rows()
            if not rows:
                continue
            points = {f"at_{c}": next((r for r in rows if r["episodes"] >= c), None) for c in CHECKPOINTS}
            points["final"] = rows[-1]
            seeds[job.seed] = {
                name: None
                if row is None
                else {"episodes": row["episodes"], **{m: metric(row, m) for m in METRICS}}
                for name, row in points.items()
            }
        discovered = {
            name: sum(1 for s in seeds.values() if s[name] and _discovered(s[name], optimal))
            for name in [*(f"at_{c}" for c in CHECKPOINTS), "final"]
        }
        quiet = sum(1 for s in seeds.values() if s["final"]["channel_live_fraction"] <= 0.1)
        first = {
            job.seed: next((r["episodes"] for r in job.eval_rows() if _discovered(r, optimal)), None)
            for job in jobs
            if job.label == label
        }
        summary[label] = {
            "seeds": seeds,
            "discovered": discovered,
            "first_discovered": first,
            "live_fraction_at_most_0.1_final": quiet,
        }
    return summary


def plot(
    x: np.ndarray,
    data: dict[str, dict[str, np.ndarray]],
    optimal: int,
    path: Path,
    title: str | None = None,
) -> Path:
    """The CTD figure: per algorithm, the mean over seeds of each metric with its standard error
    shaded, against training episodes; the optimal steps to the booth dashed; the learned
    components' errors where the runs recorded them.

    :param data: label -> metric -> ``(seeds, evaluations)``, as :func:`curves` returns.
    :param title: the figure's title (default: what it shows).
    """
    panels = {
        **METRICS,
        **{m: label for m, label in LEARNED_METRICS.items() if m in next(iter(data.values()))},
    }
    fig, axes = plotting.figure(1, len(panels), (5.0, 3.6))
    axes = axes[0]
    for ax, (name, ylabel) in zip(axes, panels.items()):
        hline = optimal if name == "steps_to_booth" else None
        plotting.plot_curves(ax, x, {label: d[name] for label, d in data.items()}, ylabel, hline, "optimal")
    axes[0].set_ylim(0, None)
    axes[1].set_ylim(-0.02, 1.02)
    axes[2].set_ylim(-0.02, 1.02)
    plotting.legend_below(fig, axes)
    n_seeds = max(len(next(iter(d.values()))) for d in data.values())
    fig.suptitle(
        title or f"Cheap talk discovery on SPBMaze (greedy evaluation; mean and s.e. over {n_seeds} seeds)"
    )
    return plotting.save(fig, path)


def add_ctd_arguments(parser: argparse.ArgumentParser, preset: presets.Preset) -> None:
    """The options of the experiments on the CTD runs (``ctd`` and ``policy-at-booth`` share them);
    ``--algos`` defaults to the preset's roster, as the registry has it now."""
    add_common_arguments(parser, preset)
    algorithms = preset.algorithms()
    names = ", ".join(f"{name} ({spec.label})" for name, spec in registry.ALGORITHMS.items())
    parser.add_argument(
        "--algos",
        nargs="+",
        default=algorithms,
        metavar="ALGO",
        help=f"algorithms, by name or label in any case: {names} (default: {' '.join(algorithms)})",
    )
    lead = ", ".join(registry.label(name) for name in sorted(PRESET.full_budget))
    parser.add_argument(
        "--baseline-episodes",
        type=int,
        default=None,
        help=f"episodes of every algorithm but {lead} (default: --episodes): a cheaper no-discovery check",
    )


def build_parser(prog: str = "sb3-ctd experiment ctd") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    add_ctd_arguments(parser, PRESET)
    return parser


def main(argv: Sequence[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)
    start = time.perf_counter()
    jobs = jobs_for(args, args.algos)
    run_jobs(jobs, args.workers, args.ray)
    optimal = Maze.from_config(PBMazeConfig.spbmaze()).optimal_steps_to_booth
    x, data = curves(jobs)
    figure = plot(x, data, optimal, args.out / "ctd.png", figure_title(args, TITLE))
    results = {
        "baseline_episodes": args.baseline_episodes or args.episodes,
        "optimal_steps_to_booth": optimal,
        "summary": summarize(jobs, optimal),
        "curves": {
            "episodes": x.tolist(),
            **{lab: {m: v.tolist() for m, v in d.items()} for lab, d in data.items()},
        },
    }
    return write_results(args, argv, start, "ctd", figure, results, jobs)


if __name__ == "__main__":
    main()
