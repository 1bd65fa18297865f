"""``sb3-ctd experiment layouts``: CTDUL with its class defaults on a family of mazes.

Every layout of a split of the package's family (:func:`sb3_ctd.envs.layouts`: ``dev`` to choose
defaults on, ``test`` to report on), CTDUL and IQL (the reference without cheap talk discovery;
``--algos`` adds others, e.g. the no-MI ablation ``obl_dial`` or IQL + DIAL ``dial``), the same
budget and stop rule for every run. Writes the family's figure, a figure of the test returns, and
per layout and seed: the discovery episode, CTDUL's switch, the solved-from episode, the greedy
task return on 200 test episodes and how the run ends (what its agents do).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_ctd.analysis.exit_values import exit_values_of
from sb3_ctd.analysis.protocol import code_carrier, interventions
from sb3_ctd.analysis.report import load_policy
from sb3_ctd.envs import PBMazeEnv
from sb3_ctd.envs.render import render_rgb_array
from sb3_ctd.experiments import plotting, presets
from sb3_ctd.experiments.ctu import (
    RANDOM_GUESS,
    SOLVED,
    SOLVED_RUN,
    TEST_EPISODES,
    TEST_SEED,
    solved_from,
    switch_episode,
    test_returns,
)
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
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import GOAL_NAMES, Maze
from sb3_ctd.maze.layouts import SPLITS, layout_facts, layout_names, layouts
from sb3_ctd.registry import algorithms as registry
from sb3_ctd.settings import FIELD, SettingsError

#: The preset (``presets/layouts.toml``).
PRESET = presets.load("layouts")
#: A layout run has discovered the channel at its first evaluation with the channel live this
#: share of the episode's steps or more (the paper's CTD claim asks more: ``claims.LIVE_AT_LEAST``).
LIVE_FROM = 0.5
#: :func:`ending` reads a run's last this many evaluations, as many as a solved run must hold.
ENDING_EVALUATIONS = SOLVED_RUN


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-ctd experiment layouts", description=__doc__.split("\n\n")[0])
    add_common_arguments(parser, PRESET)
    parser.add_argument("--split", choices=SPLITS, default=PRESET.options["split"], help="which layouts")
    parser.add_argument(
        "--layouts", type=int, default=None, help="the first N layouts of the split (default: all)"
    )
    parser.add_argument(
        "--only", nargs="+", default=None, metavar="NAME", help="these layouts of the split, by name"
    )
    parser.add_argument(
        "--algos",
        nargs="+",
        default=PRESET.algorithms(),
        help="algorithms, by name or label (default: CTDUL, IQL)",
    )
    return parser


def split_layouts(args: argparse.Namespace) -> dict[str, PBMazeConfig]:
    """The layouts of ``--split`` (the first ``--layouts`` of them, or those named by ``--only``),
    by name."""
    try:
        configs = dict(zip(layout_names(args.split, args.layouts), layouts(args.split, args.layouts)))
    except ValueError as error:
        raise SettingsError(f"{FIELD}: {error}", "layouts") from error
    if args.only is None:
        return configs
    unknown = [name for name in args.only if name not in configs]
    if unknown:
        raise SettingsError(
            f"{FIELD}: no layout {', '.join(unknown)} in the {args.split} split"
            f" (it has {', '.join(configs)})",
            "only",
        )
    return {name: configs[name] for name in dict.fromkeys(args.only)}


def jobs_for(args: argparse.Namespace, configs: dict[str, PBMazeConfig]) -> list[TrainJob]:
    """One run per layout of ``configs``, algorithm and seed, in ``OUT/SPLIT/LAYOUT/ALGO/seed_S``."""
    apply_quick(args, PRESET)
    try:
        names = list(dict.fromkeys(registry.canonical_name(a) for a in args.algos))
    except ValueError as error:
        raise SettingsError(f"{FIELD}: {error}", "algos") from error
    return [
        TrainJob(
            label=f"{registry.label(name)}@{layout}",
            algo=name,
            env_id=PRESET.env_id,
            seed=seed,
            episodes=args.episodes,
            out=args.out / args.split / layout / name / f"seed_{seed}",
            env_kwargs={"config": config.to_dict()},
            hyperparams=job_hyperparams(args),
            **shared_settings(args),
        )
        for layout, config in configs.items()
        for name in names
        for seed in range(args.seeds)
    ]


def discovery_episode(rows: Sequence[dict[str, float]]) -> float | None:
    """The first evaluation's episode with the channel live :data:`LIVE_FROM` of the steps."""
    return next((r["episodes"] for r in rows if r.get("channel_live_fraction", 0.0) >= LIVE_FROM), None)


def ending(rows: Sequence[dict[str, float]], last: int = ENDING_EVALUATIONS) -> str | None:
    """How a run's ``last`` evaluations end, what its agents do: ``"solved"`` (a greedy return of
    :data:`~sb3_ctd.common.callbacks.SOLVED` or more on average, however the agents get it), else
    ``"no delivery"`` (a message delivered in fewer than half the episodes: no discovery, or the
    agents stopped meeting),
    ``"no exit after a token"`` (the receiver never leaves after hearing one), ``"one token
    understood"`` (it leaves after one of the two tokens only: the receiver's stall) or ``"both
    tokens used"``; None without evaluations."""
    if not rows:
        return None
    tail = rows[-last:]
    if np.mean([r["mean_return"] for r in tail]) >= SOLVED:
        return "solved"
    if np.nanmean([r.get("delivery_fraction", np.nan) for r in tail]) < 0.5:
        return "no delivery"
    exits = [
        np.nansum([r.get(f"token_exit/{token:+d}/{goal}", np.nan) for r in tail for goal in GOAL_NAMES])
        for token in (-1, 1)
    ]
    return ("no exit after a token", "one token understood", "both tokens used")[sum(e > 0 for e in exits)]


def summarize(jobs: Sequence[TrainJob]) -> dict[str, dict[str, Any]]:
    """Per run label (``ALGO@LAYOUT``) and seed: discovery, switch, solved-from, test returns, how
    the run ends (:func:`ending`), what carries a solved run's code and, for an unsolved run, its
    receiver's :func:`unsolved_exit_values`."""
    summary: dict[str, dict[str, Any]] = {}
    for job in jobs:
        rows = job.eval_rows()
        greedy, sampled = test_returns(job)
        summary.setdefault(job.label, {})[str(job.seed)] = {
            "episodes": rows[-1]["episodes"] if rows else 0,
            "discovery_episode": discovery_episode(rows),
            "switch_episode": switch_episode(job),
            "solved_from_episode": solved_from(
                [r["episodes"] for r in rows], [r["mean_return"] for r in rows]
            ),
            "test_greedy_return": greedy,
            "test_sampled_return": sampled,
            "ending": ending(rows),
            "code_carrier": solved_code_carrier(job, greedy),
            "exit_values": unsolved_exit_values(job, greedy),
        }
    return summary


def solved_code_carrier(job: TrainJob, test_return: float | None) -> str | None:
    """What carries a solved run's code (:func:`~sb3_ctd.analysis.protocol.code_carrier`: the
    token, its timing, both, or none the interventions detect), from its final model's greedy
    returns under the channel interventions; None for a run that has not solved its layout."""
    if test_return is None or test_return < SOLVED:
        return None
    policy, _ = load_policy(job.out / "model.zip")
    return code_carrier(interventions(policy, PBMazeConfig.from_dict(job.env_kwargs["config"])))


def unsolved_exit_values(job: TrainJob, test_return: float) -> list[dict[str, Any]] | None:
    """For a run that has not solved its layout, what its final receiver makes of the way to the
    goal's exit after each token (:func:`~sb3_ctd.analysis.exit_values.exit_values` on the test
    episodes); None for a solved run, or a learner without Q-values."""
    if test_return >= SOLVED:
        return None
    policy, _ = load_policy(job.out / "model.zip")
    config = PBMazeConfig.from_dict(job.env_kwargs["config"])
    return exit_values_of(policy, config, TEST_EPISODES, TEST_SEED)


def learner_table(summary: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per algorithm label, over every layout and seed of :func:`summarize`'s ``summary``: the
    number of ``runs``, the fraction ``solved`` (greedy test return at least
    :data:`~sb3_ctd.common.callbacks.SOLVED`), how the runs end (``endings``: a count per
    :func:`ending`), the mean ``solved_from_episode`` of the solved runs (None without one) and
    what carries their codes (``code_carriers``: a count per :func:`solved_code_carrier`): the
    CTU benchmark's table, one row per utilization learner."""
    runs: dict[str, list[dict[str, Any]]] = {}
    for label, seeds in summary.items():
        runs.setdefault(label.split("@")[0], []).extend(seeds.values())
    table = {}
    for algo, rows in runs.items():
        solved = [r for r in rows if (r["test_greedy_return"] or 0.0) >= SOLVED]
        froms = [r["solved_from_episode"] for r in solved if r["solved_from_episode"] is not None]
        endings: dict[str, int] = {}
        for r in rows:
            endings[str(r["ending"])] = endings.get(str(r["ending"]), 0) + 1
        carriers: dict[str, int] = {}
        for r in solved:
            carriers[str(r.get("code_carrier"))] = carriers.get(str(r.get("code_carrier")), 0) + 1
        table[algo] = {
            "runs": len(rows),
            "solved": len(solved) / len(rows) if rows else 0.0,
            "endings": endings,
            "solved_from_episode": float(np.mean(froms)) if froms else None,
            "code_carriers": carriers,
        }
    return table


def plot_family(configs: dict[str, PBMazeConfig], path: Path, title: str, columns: int = 4) -> Path:
    """One picture per layout (both rooms at reset, goal up), named with its booths and steps."""
    rows = -(-len(configs) // columns)
    fig, axes = plotting.figure(rows, columns, (3.4, 1.5))
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (name, config) in zip(axes.ravel(), configs.items()):
        env = PBMazeEnv(config)
        env.reset(seed=0)
        ax.imshow(render_rgb_array(env.maze, env.maze_state, cell_px=12))
        facts = layout_facts(config)
        booths = ", ".join(
            f"{b.name}" + (f" n{b.noise:g}" if b.noise else "") + (f" c{b.cost:g}" if b.cost else "")
            for b in config.booths
        )
        ax.set_title(
            f"{name}: {booths}\nnearest booth {min(facts.sender_steps.values())} steps, "
            f"fastest {facts.fastest}",
            fontsize=7,
        )
    fig.suptitle(title)
    return plotting.save(fig, path)


def plot_returns(summary: dict[str, dict[str, Any]], layouts_: Sequence[str], path: Path, title: str) -> Path:
    """The test return per layout: one bar per algorithm (mean over seeds), each seed a dot."""
    labels = list(dict.fromkeys(label.split("@")[0] for label in summary))
    fig, axes = plotting.figure(1, 1, (max(6.0, 0.9 * len(layouts_)), 3.6))
    ax = axes[0][0]
    width = 0.8 / len(labels)
    for i, label in enumerate(labels):
        legend: str | None = label  # on the learner's first bar, whichever layout it was run on
        for j, layout in enumerate(layouts_):
            values = [s["test_greedy_return"] for s in summary.get(f"{label}@{layout}", {}).values()]
            if not values:
                continue
            x = j + (i - (len(labels) - 1) / 2) * width
            colour = plotting.COLOURS.get(label, "grey")
            ax.bar(x, np.mean(values), width, color=colour, alpha=0.6, label=legend)
            legend = None
            ax.scatter([x] * len(values), values, color=colour, s=8, zorder=3)
    ax.axhline(RANDOM_GUESS, color="grey", ls=":", lw=1, label="random guess")
    ax.set_xticks(range(len(layouts_)), layouts_, rotation=30, fontsize=7)
    ax.set_ylabel("greedy task return, 200 test episodes")
    ax.set_ylim(-0.55, 1.05)
    ax.legend(fontsize=7)
    fig.suptitle(title)
    return plotting.save(fig, path)


def plot_runs(jobs: Sequence[TrainJob], path: Path, title: str, columns: int = 4) -> Path:
    """Every run's evaluations, one panel per layout: the greedy task return (solid) and the
    greedy delivery fraction (dotted), a line per algorithm and seed (the first seed darker), a
    run's line ending where it stopped; where a run fails, this is what its agents did."""
    layouts_ = list(dict.fromkeys(job.label.split("@", 1)[1] for job in jobs))
    fig, axes = plotting.figure(-(-len(layouts_) // columns), columns, (3.2, 2.2), sharey=True)
    for ax in axes.ravel()[len(layouts_) :]:
        ax.axis("off")
    panels = dict(zip(layouts_, axes.ravel()))
    for job in jobs:
        algo, layout = job.label.split("@", 1)
        rows = job.eval_rows()
        if not rows:
            continue
        episodes = [r["episodes"] for r in rows]
        colour = plotting.COLOURS.get(algo)
        alpha = 1.0 if job.seed == 0 else 0.55
        ax = panels[layout]
        ax.plot(episodes, [r["mean_return"] for r in rows], color=colour, alpha=alpha, lw=1.2,
                label=f"{algo} return" if job.seed == 0 else None)  # fmt: skip
        ax.plot(episodes, [r.get("delivery_fraction", np.nan) for r in rows], color=colour, alpha=alpha,
                lw=0.9, ls=":", label=f"{algo} delivery" if job.seed == 0 else None)  # fmt: skip
    for layout, ax in panels.items():
        ax.set_title(layout, fontsize=8)
        ax.set_ylim(-0.55, 1.05)
        ax.axhline(0.9, color="grey", lw=0.8, ls="--")
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    plotting.legend_below(fig, axes.ravel())
    fig.suptitle(title)
    return plotting.save(fig, path)


def main(argv: Sequence[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)
    start = time.perf_counter()
    configs = split_layouts(args)
    names = list(configs)
    jobs = jobs_for(args, configs)
    family = plot_family(configs, args.out / f"layouts_{args.split}.png", f"The {args.split} layouts")
    run_jobs(jobs, args.workers, args.ray)
    summary = summarize(jobs)
    title = figure_title(args, f"Layouts ({args.split}): greedy test return, {args.seeds} seed(s) each")
    figure = plot_returns(summary, names, args.out / f"layouts_{args.split}_returns.png", title)
    runs_title = figure_title(args, f"Layouts ({args.split}): greedy evaluations of every run")
    runs_figure = plot_runs(jobs, args.out / f"layouts_{args.split}_runs.png", runs_title)
    optimal = {n: Maze.from_config(c).optimal_steps_to_booth for n, c in configs.items()}
    data = {
        "split": args.split,
        "layouts": {n: c.to_dict() for n, c in configs.items()},
        "optimal_steps_to_booth": optimal,
        "family_figure": str(family),
        "runs_figure": str(runs_figure),
        "summary": summary,
        "learners": learner_table(summary),
    }
    return write_results(args, argv, start, f"layouts_{args.split}", figure, data, jobs, command="layouts")


if __name__ == "__main__":
    main()
