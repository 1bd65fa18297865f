"""``sb3-ctd experiment policy-at-booth``: the sender's policy when both agents are on the booths.

The paper's bar plot: CTDL spreads its mass evenly over HINT-UP and HINT-DOWN (the MI maximum, no
convention), the IR baselines favour moves that keep them on the booth, IQL stays near uniform.

Baselines that never reach the booth in greedy play have no live-channel states of their own, so
each trained model is *probed*: both agents are walked to their booths along shortest paths (the
one that arrives first waits with NO-OP) and the sender's distribution (softmax of Q over its
temperature) is read at the first live-channel state, for both goals. The runs are the CTD
experiment's (same ``--out``: trained once, shared), plus the OBL + IR variant of the paper.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from sb3_ctd.envs.pbmaze import PBMazeEnv
from sb3_ctd.experiments import ctd, plotting, presets
from sb3_ctd.experiments.runner import figure_title, run_jobs, write_results
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import ACTION_NAMES, GOAL_NAMES, NOOP, Maze
from sb3_ctd.registry.loader import load_model

#: The preset (``presets/policy_at_booth.toml``): the ctd experiment's runs, its own roster.
PRESET = presets.load("policy_at_booth")


def shortest_path(next_table: np.ndarray, start: int, targets: set[int]) -> list[int]:
    """Actions of a shortest walk from ``start`` to any cell of ``targets`` on a room's move table."""
    parents: dict[int, tuple[int, int] | None] = {start: None}
    frontier = [start]
    while frontier and not targets & set(frontier):
        step = []
        for cell in frontier:
            for action, nxt in enumerate(next_table[cell].tolist()):
                if nxt not in parents:
                    parents[nxt] = (cell, action)
                    step.append(nxt)
        frontier = step
    reached = next((c for c in frontier if c in targets), None)
    if reached is None:
        raise ValueError("no path to the booth")
    actions = []
    while (parent := parents[reached]) is not None:
        reached, action = parent
        actions.append(action)
    return actions[::-1]


def probe_sender_policy(
    model, config: PBMazeConfig, n_episodes: int = 40, seed: int = 0
) -> dict[str, list[float]]:
    """The sender's action distribution at the first live-channel state, per goal, with both agents
    walked to their booths by shortest paths."""
    env = PBMazeEnv(config)
    maze = Maze.from_config(config)
    booths = {maze.sender_cell(*b.position) for b in config.booths}
    sender_path = shortest_path(maze.sender_next, maze.sender_start, booths)
    receiver_path = shortest_path(maze.receiver_next, maze.receiver_start, {maze.receiver_booth})
    found: dict[str, list[np.ndarray]] = {goal: [] for goal in GOAL_NAMES}
    for episode in range(n_episodes):
        obs, info = env.reset(seed=seed + episode)
        state, start = None, np.ones(1, dtype=bool)
        for t in range(config.episode_limit):
            probs, state = model.policy.action_probabilities(
                {k: v[None] for k, v in obs.items()}, state, start
            )
            start = np.zeros(1, dtype=bool)
            if info["channel_live"]:
                found[info["goal"]].append(probs[0, 0])
                break
            action = [path[t] if t < len(path) else NOOP for path in (sender_path, receiver_path)]
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
    return {goal: np.mean(values, axis=0).tolist() for goal, values in found.items() if values}


TITLE = "Sender's policy with both agents on the booths (SPBMaze; mean and s.e. over seeds)"


def plot_policy(series: Mapping[str, np.ndarray], path: Path, title: str | None = None) -> Path:
    """The paper's bar plot: the sender's action distribution with both agents on the booths.

    :param series: label -> per-seed distributions ``(seeds, 7)``; bars are the mean over seeds,
        error bars the standard error, with the uniform policy and the MI maximum (1/3) as lines.
    :param title: the figure's title (default: what it shows).
    """
    fig, axes = plotting.figure(1, 1, (9.0, 3.8))
    ax = axes[0][0]
    top = plotting.plot_bars(ax, list(ACTION_NAMES), series, "probability")
    ax.axhline(1 / len(ACTION_NAMES), color="grey", ls=":", lw=1, label="uniform")
    ax.axhline(1 / 3, color="grey", ls="--", lw=1, label="1/3 (MI maximum)")
    ax.set_ylim(0, max(top, 1 / 3) * 1.08)
    plotting.legend_below(fig, [ax])
    fig.suptitle(title or TITLE)
    return plotting.save(fig, path)


def build_parser(prog: str = "sb3-ctd experiment policy-at-booth") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    ctd.add_ctd_arguments(parser, PRESET)
    probe = PRESET.options["probe_episodes"]
    parser.add_argument(
        "--probe-episodes", type=int, default=probe, help=f"probe episodes per model (default {probe})"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)
    start = time.perf_counter()
    jobs = ctd.jobs_for(args, args.algos)
    run_jobs(jobs, args.workers, args.ray)
    config = PBMazeConfig.spbmaze()
    per_label: dict[str, dict[int, dict[str, list[float]]]] = {}
    for job in jobs:
        model = load_model(job.out / "model.zip")
        per_label.setdefault(job.label, {})[job.seed] = probe_sender_policy(
            model, config, args.probe_episodes, job.seed
        )
    # bar heights: per seed, the distribution averaged over the two goals
    series = {
        label: np.array([np.mean([seeds[s][g] for g in GOAL_NAMES], axis=0) for s in sorted(seeds)])
        for label, seeds in per_label.items()
    }
    figure = plot_policy(series, args.out / "policy_at_booth.png", figure_title(args, TITLE))
    summary = {
        label: {
            "mean": series[label].mean(axis=0).tolist(),
            "hint_mass": float(series[label][:, 5:].sum(axis=1).mean()),
            "per_seed": {
                s: {goal: dict(zip(ACTION_NAMES, probs)) for goal, probs in seeds[s].items()} for s in seeds
            },
            "hint_gap_per_goal_max": float(
                max(abs(seeds[s][g][5] - seeds[s][g][6]) for s in seeds for g in GOAL_NAMES)
            ),
        }
        for label, seeds in per_label.items()
    }
    data = {"actions": list(ACTION_NAMES), "summary": summary}
    return write_results(args, argv, start, "policy_at_booth", figure, data, jobs)


if __name__ == "__main__":
    main()
