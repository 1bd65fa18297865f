"""``sb3-ctd experiment zone``: cheap talk discovery and utilization on MPE's speaker-listener
with a reception zone (``sb3_ctd/SpeakerListenerZone-v0``).

Every method of the roster (IQL, IQL+IR, OBL, QMIX, MAA2C, CTDL, CTDUL) trains for the same
budget on the zone env, with two learned or random references: a random pair (uniform words and
moves) and IQL + DIAL on the original env, whose zone covers the arena (the channel always on,
meant as the upper bound). Writes per method and seed the greedy test return and how often the
channel is live (steps, and episodes with a live step) on 200 test episodes, each method's gap to
the bound as a fraction of the gap between the random pair and the bound, the returns of three
scripted listeners (:mod:`~sb3_ctd.experiments.zone_scripted`: what the words are worth on this
zone), and three figures: the live fractions over training, the test returns, and greedy
listener paths drawn around the zone.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.patches import Circle

from sb3_ctd.common.evaluation import evaluate
from sb3_ctd.envs.speaker_listener_zone import SpeakerListenerZoneEnv
from sb3_ctd.envs.zone_config import relay_points
from sb3_ctd.experiments import plotting, presets
from sb3_ctd.experiments.runner import (
    TrainJob,
    add_common_arguments,
    apply_quick,
    eval_curves,
    figure_title,
    job_hyperparams,
    run_jobs,
    shared_settings,
    write_results,
)
from sb3_ctd.experiments.zone_scripted import SCRIPTED, scripted_return
from sb3_ctd.registry import algorithms as registry
from sb3_ctd.registry.envs import make_env
from sb3_ctd.registry.loader import load_model
from sb3_ctd.settings import FIELD, SettingsError
from sb3_ctd.training import MAX_EVAL_ENVS

#: The preset (``presets/zone.toml``).
PRESET = presets.load("zone")
#: The upper bound: IQL + DIAL where the zone covers the arena (the channel always on).
BOUND, BOUND_LABEL, ALWAYS_ON = "dial", "IQL+DIAL (always on)", {"radius": 10.0}
RANDOM_LABEL = "random pair"
#: Hyper-parameters the zone env and the budget ask of a method: the env has no discrete listener
#: key, so CTDUL's count-based listener bonus is off; and CTDUL's latest switch is half the
#: budget's default (its own default, 5 000 episodes, is past the whole budget).
ZONE_HYPERPARAMS = {"ctdul": {"listener_bonus": 0.0, "n_discovery_episodes": 2_000}}
TEST_EPISODES, TEST_SEED = 200, 10_000
#: Greedy episodes drawn per method in the paths figure.
PATH_EPISODES = 6


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-ctd experiment zone", description=__doc__.split("\n\n")[0])
    add_common_arguments(parser, PRESET)
    parser.add_argument(
        "--algos", nargs="+", default=PRESET.algorithms(), help="algorithms, by name or label (default: all)"
    )
    return parser


def jobs_for(args: argparse.Namespace) -> list[TrainJob]:
    """One run per method and seed in ``OUT/ALGO/seed_S``, and the bound's in ``OUT/dial_always_on``."""
    apply_quick(args, PRESET)
    try:
        names = list(dict.fromkeys(registry.canonical_name(a) for a in args.algos))
    except ValueError as error:
        raise SettingsError(f"{FIELD}: {error}", "algos") from error
    runs: list[tuple[str, str, dict[str, Any], Path]] = [
        (registry.label(n), n, {}, args.out / n) for n in names
    ]
    runs.append((BOUND_LABEL, BOUND, ALWAYS_ON, args.out / f"{BOUND}_always_on"))
    return [
        TrainJob(
            label=label,
            algo=name,
            env_id=PRESET.env_id,
            seed=seed,
            episodes=args.episodes,
            out=out / f"seed_{seed}",
            env_kwargs=env_kwargs,
            hyperparams={**ZONE_HYPERPARAMS.get(name, {}), **job_hyperparams(args)},
            **shared_settings(args),
        )
        for label, name, env_kwargs, out in runs
        for seed in range(args.seeds)
    ]


class RandomPair:
    """Uniform words and moves, for the lower reference."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def predict(self, observation: dict[str, np.ndarray], state: Any = None, episode_start: Any = None,
                deterministic: bool = False) -> tuple[np.ndarray, None]:  # fmt: skip
        n = len(observation["sender"])
        return np.stack([self.rng.integers(0, 3, n), self.rng.integers(0, 5, n)], axis=1), None


def test_metrics(policy: Any, env_kwargs: dict[str, Any]) -> dict[str, float]:
    """A policy's greedy test return and live fractions on :data:`TEST_EPISODES` test episodes."""
    env = make_env(PRESET.env_id, MAX_EVAL_ENVS, TEST_SEED, env_kwargs)
    metrics = evaluate(policy, env, TEST_EPISODES, deterministic=True, seed=TEST_SEED)
    keys = ("mean_return", "channel_live_fraction", "live_episode_fraction", "heard_fraction")
    return {key: float(metrics[key]) for key in keys}


def summarize(jobs: Sequence[TrainJob]) -> dict[str, Any]:
    """Per label and seed the test metrics of the final model, per label their means; the random
    pair's; and CTDUL's gap to the bound as a fraction of the random pair's."""
    summary: dict[str, Any] = {}
    for job in jobs:
        summary.setdefault(job.label, {"seeds": {}})["seeds"][str(job.seed)] = test_metrics(
            load_model(job.out / "model.zip"), job.env_kwargs
        )
    for entry in summary.values():
        seeds = list(entry["seeds"].values())
        entry["mean"] = {key: float(np.mean([s[key] for s in seeds])) for key in seeds[0]}
    summary[RANDOM_LABEL] = {"mean": test_metrics(RandomPair(), {})}
    bound, random_ = summary[BOUND_LABEL]["mean"]["mean_return"], summary[RANDOM_LABEL]["mean"]["mean_return"]
    for entry in summary.values():
        if "seeds" in entry and bound > random_:
            entry["gap_fraction"] = (bound - entry["mean"]["mean_return"]) / (bound - random_)
    return summary


def plot_live(jobs: Sequence[TrainJob], path: Path, title: str) -> Path:
    """The greedy live fractions over training: of the steps (solid) and of the episodes with a live
    step (dotted), mean over seeds per method."""
    x, data = eval_curves(jobs, ("channel_live_fraction", "live_episode_fraction"))
    fig, axes = plotting.figure(1, 1, (7.0, 3.6))
    ax = axes[0][0]
    for label, curve in data.items():
        colour = plotting.COLOURS.get(label)
        ax.plot(x, np.nanmean(curve["channel_live_fraction"], 0), color=colour, label=f"{label}: steps")
        ax.plot(
            x, np.nanmean(curve["live_episode_fraction"], 0), color=colour, ls=":", label=f"{label}: episodes"
        )
    ax.set_xlabel("training episodes")
    ax.set_ylabel("greedy, channel live")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    plotting.legend_below(fig, axes.ravel())
    fig.suptitle(title)
    return plotting.save(fig, path)


def scripted_references() -> dict[str, dict[str, float]]:
    """Each scripted listener's return on the zone env's defaults, on :data:`TEST_EPISODES`
    episodes."""
    return {kind: scripted_return(kind, {}, TEST_EPISODES, TEST_SEED) for kind in SCRIPTED}


def plot_returns(
    summary: dict[str, Any], scripted: dict[str, dict[str, float]], path: Path, title: str
) -> Path:
    """The greedy test return per method (bar: mean over seeds; dots: seeds), with the random pair,
    the always-on bound and the scripted listeners as lines."""
    labels = [label for label, entry in summary.items() if "seeds" in entry and label != BOUND_LABEL]
    fig, axes = plotting.figure(1, 1, (max(6.0, 1.0 * len(labels)), 3.6))
    ax = axes[0][0]
    for i, label in enumerate(labels):
        values = [s["mean_return"] for s in summary[label]["seeds"].values()]
        colour = plotting.COLOURS.get(label, "grey")
        ax.bar(i, np.mean(values), 0.7, color=colour, alpha=0.6)
        ax.scatter([i] * len(values), values, color=colour, s=10, zorder=3)
    ax.axhline(summary[RANDOM_LABEL]["mean"]["mean_return"], color="grey", ls=":", label=RANDOM_LABEL)
    ax.axhline(summary[BOUND_LABEL]["mean"]["mean_return"], color="black", ls="--", label=BOUND_LABEL)
    for (kind, reference), colour in zip(scripted.items(), ("teal", "sienna", "crimson")):
        ax.axhline(reference["mean_return"], color=colour, ls="-.", lw=0.9, label=f"scripted: {kind}")
    ax.set_xticks(range(len(labels)), labels, fontsize=8)
    ax.set_ylabel(f"greedy task return, {TEST_EPISODES} test episodes")
    ax.legend(fontsize=7)
    fig.suptitle(title)
    return plotting.save(fig, path)


def plot_paths(jobs: Sequence[TrainJob], path: Path, title: str) -> Path:
    """Greedy listener paths of each method's seed-0 model, relative to the relay point, with the
    zone drawn: a path that enters the circle is a listener that found where it can hear."""
    firsts = [job for job in jobs if job.seed == 0 and job.label != BOUND_LABEL]
    fig, axes = plotting.figure(1, len(firsts), (2.6, 2.6))
    for ax, job in zip(axes.ravel(), firsts):
        model, env = load_model(job.out / "model.zip"), SpeakerListenerZoneEnv(**job.env_kwargs)
        for k in range(PATH_EPISODES):
            obs, _ = env.reset(seed=TEST_SEED + k)
            state, start, points = None, np.ones(1, bool), []
            for _ in range(env.config.max_cycles):
                s = env.simulator_state
                points.append(s.pos[0] - relay_points(env.config, s.landmarks)[0])
                action, state = model.predict(
                    {k_: v[None] for k_, v in obs.items()}, state, start, deterministic=True
                )
                start = np.zeros(1, bool)
                obs, _, _, truncated, _ = env.step(action[0])
                if truncated:
                    break
            points_ = np.array(points)
            ax.plot(points_[:, 0], points_[:, 1], lw=0.8)
            ax.scatter(points_[:1, 0], points_[:1, 1], s=6)
        ax.add_patch(Circle((0.0, 0.0), env.config.radius, fill=False, color="black", ls="--"))
        ax.set_title(job.label, fontsize=8)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
    fig.suptitle(title)
    return plotting.save(fig, path)


def main(argv: Sequence[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)
    start = time.perf_counter()
    jobs = jobs_for(args)
    run_jobs(jobs, args.workers, args.ray)
    summary = summarize(jobs)
    live = plot_live(
        jobs, args.out / "zone_live.png", figure_title(args, "Speaker-listener zone: channel live")
    )
    paths = plot_paths(
        jobs, args.out / "zone_paths.png", figure_title(args, "Greedy listener paths around the zone")
    )
    title = figure_title(args, f"Speaker-listener zone: greedy test return, {args.seeds} seed(s)")
    scripted = scripted_references()
    figure = plot_returns(summary, scripted, args.out / "zone.png", title)
    data = {"summary": summary, "scripted": scripted, "live_figure": str(live), "paths_figure": str(paths)}
    return write_results(args, argv, start, "zone", figure, data, jobs, command="zone")


if __name__ == "__main__":
    main()
