"""``sb3-ctd experiment booths``: MI as a measure of channel capacity on MPBMaze (the paper's bar plots).

MPBMaze has a perfect booth (two steps away), a costly one (one step, cost 0.4 a step on it, or a
hint with ``--booth-cost-per hint``) and a noisy one (one step, noise x). For x in 0.1, 0.3 and
0.5, the sender's mean steps per episode on each booth under greedy play, for the task reward
only, the intermediate reward (IR: rewards every live step equally, so the nearer noisy booth
wins) and the MI reward (CTDL: a noisier booth carries less information, so the perfect booth
should win). All three learn with OBL.

Replay ratio: these runs update at the paper's ratio, one update per env step (20 per finished
20-step episode), 40 times the package's default. At the default ratio each seed's booth is
fixed early (seeds 0-3 at noise 0.5: noisy, perfect, costly, costly, the same at 1 000 and
12 000 episodes; seeds 0 and 1 keep the booth their untrained greedy route reaches): the sender
commits (temperature 0.1) before its values see more than a few steps ahead, and over a short
horizon the nearer booths look best.

Exploration: the behaviour also plays epsilon-uniform actions, 0.4 decaying to 0.05 over the
first 10 000 env steps (0.4 is Ape-X's base epsilon; the CTD paper gives OBL no epsilon). With
the Boltzmann behaviour alone, a sender that sits on the costly booth before its values mature
never walks the path to the perfect booth again (4 of 8 seeds at noise 0.5 stayed there; none
with epsilon). ``docs/results.md`` has the runs with and without it. 12 000 episodes at this
ratio would take over an hour per run here, so 1 000 episodes are the default.

All three rewards learn at the paper's learning rate, 1e-4, so that only the reward differs.
CTDL's own defaults (learning rate 1e-3 and epsilon 0.4 -> 0 over 40 000 steps, at the package's
replay ratio) also pick the perfect booth at noise 0.5, from episode 900-1 900 of 3 000, in a
minute or two a run.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from sb3_ctd.experiments import plotting, presets
from sb3_ctd.experiments.runner import (
    TrainJob,
    add_common_arguments,
    apply_quick,
    figure_title,
    job_hyperparams,
    run_jobs,
    shared_settings,
    write_results,
)
from sb3_ctd.maze.config import BOOTH_COST_PER, PBMazeConfig

#: The preset (``presets/booths.toml``): the rewards, the noises, the budget and the hyper-parameters.
PRESET = presets.load("booths")
ENV_ID = PRESET.env_id
#: Reward label -> the registry entry that learns with it, and its colour in the figures.
REWARDS: dict[str, str] = {reward: entry["algorithm"] for reward, entry in PRESET.options["rewards"].items()}
REWARD_COLOURS: dict[str, str] = {
    reward: entry["colour"] for reward, entry in PRESET.options["rewards"].items()
}
#: The paper's learning rate and replay ratio (one update per env step of a 20-step episode) and
#: epsilon-uniform exploration on top of OBL's Boltzmann behaviour, the same for the three rewards
#: (CTDL's own default learning rate is 1e-3).
HYPERPARAMS = PRESET.hyperparams
NOISES: tuple[float, ...] = tuple(PRESET.options["noises"])
#: The booth visits of a run: the mean over its last evaluations (this fraction of them).
FINAL_FRACTION = 0.1


def jobs_for(args: argparse.Namespace) -> list[TrainJob]:
    return [
        TrainJob(
            label=f"{reward}@{noise}",
            algo=algo,
            env_id=ENV_ID,
            seed=seed,
            episodes=args.episodes,
            out=args.out / f"noise_{noise}" / algo / f"seed_{seed}",
            env_kwargs={"noise": noise, "booth_cost_per": args.booth_cost_per},
            hyperparams=job_hyperparams(args),
            **shared_settings(args),
        )
        for noise in args.noises
        for reward, algo in REWARDS.items()
        if reward in args.rewards
        for seed in range(args.seeds)
    ]


def final_visits(job: TrainJob, booths: Sequence[str]) -> np.ndarray:
    rows = job.eval_rows()
    if not rows:
        raise RuntimeError(f"{job.out}: no evaluations")
    last = rows[-max(1, int(len(rows) * FINAL_FRACTION)) :]
    return np.array([np.mean([row[f"booth_visits/{b}"] for row in last]) for b in booths])


def visit_curves(jobs: Sequence[TrainJob], booths: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Evaluation episodes and the runs' visits at each, ``(runs, evaluations, booths)`` (cut to
    the shortest run)."""
    rows = [job.eval_rows() for job in jobs]
    n = min(len(r) for r in rows)
    x = np.array([row["episodes"] for row in rows[0][:n]])
    return x, np.array([[[row[f"booth_visits/{b}"] for b in booths] for row in r[:n]] for r in rows])


def settled_from(job: TrainJob, booths: Sequence[str]) -> float | None:
    """The first evaluation episode from which the most visited booth is always the final one
    (the sender has stopped changing booth), or None if no booth is visited at the end."""
    rows = job.eval_rows()
    visits = np.array([[row[f"booth_visits/{b}"] for b in booths] for row in rows])
    favourite = np.where(visits.max(axis=1) > 0, visits.argmax(axis=1), -1)
    if favourite[-1] < 0:
        return None
    changed = np.flatnonzero(favourite != favourite[-1])
    return rows[changed[-1] + 1 if changed.size else 0]["episodes"]


CURVES_TITLE = "MPBMaze: steps per episode on each booth during training (greedy; mean and s.e.)"
BARS_TITLE = "MPBMaze: where the sender stays (greedy evaluation; mean and s.e. over seeds)"


def plot_visit_curves(
    curves: Mapping[float, Mapping[str, tuple[np.ndarray, np.ndarray]]],
    booths: Sequence[str],
    path: Path,
    title: str | None = None,
) -> Path:
    """Steps per episode on each booth (rows) against training episodes, per noise (columns).

    :param curves: noise -> reward -> ``(evaluation episodes, visits (runs, evaluations, booths))``,
        as :func:`visit_curves` returns for that reward's runs.
    :param title: the figure's title (default: what it shows).
    """
    noises = list(curves)
    fig, axes = plotting.figure(len(booths), len(noises), (4.2, 2.4), sharex="col", sharey=True)
    limit = PBMazeConfig.mpbmaze().episode_limit
    for column, noise in enumerate(noises):
        for row, booth in enumerate(booths):
            ax = axes[row][column]
            runs = curves[noise]
            x = next(iter(runs.values()))[0]
            by_reward = {r: c[1][:, :, row] for r, c in runs.items()}
            plotting.plot_curves(ax, x, by_reward, f"steps on {booth}", colours=REWARD_COLOURS)
            ax.set_ylim(-0.5, limit + 0.5)
            if row == 0:
                ax.set_title(f"noisy booth: noise {noise}")
            if row < len(booths) - 1:
                ax.set_xlabel("")
            if column > 0:
                ax.set_ylabel("")
    plotting.legend_below(fig, axes.ravel())
    fig.suptitle(title or CURVES_TITLE)
    return plotting.save(fig, path)


def plot_booth_bars(
    series: Mapping[float, Mapping[str, np.ndarray]],
    booths: Sequence[str],
    path: Path,
    title: str | None = None,
) -> Path:
    """The paper's bar plots: per noise (panels), the sender's steps per episode on each booth.

    :param series: noise -> reward -> final visits ``(seeds, booths)``; bars are the mean over
        seeds, error bars the standard error (the y axis reaches the highest of them).
    :param title: the figure's title (default: what it shows).
    """
    fig, axes = plotting.figure(1, len(series), (4.2, 3.4), sharey=True)
    top = float(PBMazeConfig.mpbmaze().episode_limit)
    for ax, (noise, by_reward) in zip(axes[0], series.items()):
        bars = plotting.plot_bars(ax, booths, by_reward, "steps per episode on the booth", REWARD_COLOURS)
        top = max(top, bars)
        ax.set_title(f"noisy booth: noise {noise}")
    for ax in axes[0][1:]:
        ax.set_ylabel("")
    axes[0][0].set_ylim(0, top * 1.05)
    plotting.legend_below(fig, axes[0])
    fig.suptitle(title or BARS_TITLE)
    return plotting.save(fig, path)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-ctd experiment booths", description=__doc__.split("\n\n")[0])
    add_common_arguments(parser, PRESET)
    parser.add_argument(
        "--noises", nargs="+", type=float, default=list(NOISES), help="noise of the noisy booth"
    )
    parser.add_argument(
        "--rewards",
        nargs="+",
        choices=list(REWARDS),
        default=list(REWARDS),
        help="which rewards to run (default all: task, IR, MI)",
    )
    parser.add_argument(
        "--booth-cost-per",
        choices=BOOTH_COST_PER,
        default=PRESET.options["booth_cost_per"],
        help="charge the costly booth's cost per step on it (default) or per hint taken on it",
    )
    return parser


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    args = build_parser().parse_args(argv)
    args.rewards = [r for r in REWARDS if r in args.rewards]  # the table's order, each once
    apply_quick(args, PRESET)
    return args


def main(argv: Sequence[str] | None = None) -> dict:
    args = parse_args(argv)
    start = time.perf_counter()
    jobs = jobs_for(args)
    run_jobs(jobs, args.workers, args.ray)
    booths = list(PBMazeConfig.mpbmaze().booth_names)
    series: dict[float, dict[str, np.ndarray]] = {}
    curves: dict[float, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    summary: dict[str, dict] = {}
    for noise in args.noises:
        series[noise], curves[noise] = {}, {}
        for reward in args.rewards:
            runs = [j for j in jobs if j.label == f"{reward}@{noise}"]
            visits = np.array([final_visits(j, booths) for j in runs])
            series[noise][reward] = visits
            curves[noise][reward] = visit_curves(runs, booths)
            favourite = [booths[int(np.argmax(v))] if v.max() > 0 else None for v in visits]
            summary[f"{reward}@{noise}"] = {
                "mean_visits": dict(zip(booths, visits.mean(axis=0).tolist())),
                "per_seed": {j.seed: dict(zip(booths, v.tolist())) for j, v in zip(runs, visits)},
                "most_visited_per_seed": favourite,
                "most_visited_since_per_seed": {j.seed: settled_from(j, booths) for j in runs},
            }
    figure = plot_booth_bars(series, booths, args.out / "booths.png", figure_title(args, BARS_TITLE))
    curves_figure = plot_visit_curves(
        curves, booths, args.out / "booth_curves.png", figure_title(args, CURVES_TITLE)
    )
    data = {"booths": booths, "summary": summary, "curves": str(curves_figure)}
    return write_results(args, argv, start, "booths", figure, data, jobs)


if __name__ == "__main__":
    main()
