"""The ``sb3-ctd`` command (also ``python -m sb3_ctd``): train, evaluate, reproduce the paper.

::

    sb3-ctd train ctdl --env SPBMaze-v0 --episodes 12000 --seed 0 --out runs/ctdl/0
    sb3-ctd evaluate runs/ctdl/0/model.zip --env SPBMaze-v0 --json
    sb3-ctd experiment heatmap --out outputs/heatmap

This module parses and prints; :func:`sb3_ctd.training.train_run` and the experiments do the
work. User errors (an unknown algorithm or env, a model that does not fit the env, a missing or
corrupt file) print one line on stderr and exit with status 2; Ctrl-C during training saves a
checkpoint, prints the command that resumes it and exits with status 130. The training loop itself
is not guarded, so a bug there still shows its traceback (after a checkpoint is saved).
"""

from __future__ import annotations

import argparse
import importlib
import json
import shlex
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch as th

from sb3_ctd import __version__, registry
from sb3_ctd.common.callbacks import format_duration
from sb3_ctd.common.evaluation import evaluate
from sb3_ctd.maze.core import ACTION_NAMES
from sb3_ctd.training import (
    MAX_EVAL_ENVS,
    PROG,
    SettingsError,
    TrainingInterrupted,
    TrainSettings,
    parse_kwargs,
    train_run,
)

#: ``sb3-ctd experiment NAME``: module path of a ``main(argv)`` and a help line. Experiments parse
#: their own arguments (``sb3-ctd experiment NAME --help``).
EXPERIMENTS: dict[str, tuple[str, str]] = {
    "heatmap": ("sb3_ctd.experiments.heatmap", "the MI heat map of SPBMaze and MPBMaze (paper figure)"),
    "ctd": ("sb3_ctd.experiments.ctd", "cheap talk discovery on SPBMaze: steps to the booth (paper figure)"),
    "policy-at-booth": (
        "sb3_ctd.experiments.policy_at_booth",
        "the sender's policy on the live channel (bar plot)",
    ),
    "booths": ("sb3_ctd.experiments.booths", "MPBMaze: steps on each booth for task reward, IR and MI"),
    "ctu": ("sb3_ctd.experiments.ctu", "cheap talk utilization on SPBMaze: task return (paper figure)"),
    "ctu-ablation": ("sb3_ctd.experiments.ctu_ablation", "CTDUL's ablations on SPBMaze (paper figure)"),
}
#: The exit status of a command stopped by Ctrl-C (128 + SIGINT), as shells report it.
EXIT_INTERRUPTED = 130


# ---------------------------------------------------------------------------- train
def _train(args: argparse.Namespace) -> int:
    settings = TrainSettings(
        algo=args.algo,
        env_id=args.env,
        seed=args.seed,
        out=args.out,
        episodes=args.episodes,
        timesteps=args.timesteps,
        env_kwargs=parse_kwargs(args.env_kwargs, "--env-kwargs"),
        hyperparams=parse_kwargs(args.hyperparams, "--hyperparams"),
        n_envs=args.n_envs,
        eval_freq=args.eval_freq,
        eval_episodes=args.eval_episodes,
        checkpoint_freq=args.checkpoint_freq,
        log_interval=args.log_interval,
        progress_freq=args.progress_freq,
    )
    command = shlex.join([PROG, *args.argv])
    try:
        result = train_run(settings, verbose=args.verbose, progress_bar=args.progress, command=command)
    except TrainingInterrupted as stop:
        print(
            f"{PROG}: interrupted: checkpoint at {stop.episodes} episodes saved in {stop.checkpoint}; "
            f"resume with: {command}",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    if not result.trained:
        print(
            f"{result.out}: already trained ({result.episodes} episodes, {result.timesteps} timesteps); "
            "not retraining (use another --out to train again, or a larger budget to continue)"
        )
    else:
        print(
            f"{result.out}: trained {result.algorithm} for {result.episodes} episodes "
            f"({result.timesteps} steps) in {format_duration(result.wall_time_s)}"
        )
    return 0


# ---------------------------------------------------------------------------- evaluate
def format_metrics(metrics: dict[str, Any]) -> str:
    """A readable two-column table of :func:`~sb3_ctd.common.evaluation.evaluate`'s dict (one line
    per booth and per goal; a policy as ``ACTION p`` pairs)."""

    def text(value: Any) -> str:
        if value is None:
            return "-"
        if isinstance(value, list):
            return "  ".join(f"{name} {p:.2f}" for name, p in zip(ACTION_NAMES, value))
        return f"{value:.4g}" if isinstance(value, float) else str(value)

    rows = []
    for key, value in metrics.items():
        if isinstance(value, dict):
            rows += [(f"{key}/{name}", text(v)) for name, v in value.items()]
        else:
            rows.append((key, text(value)))
    width = max(len(key) for key, _ in rows)
    return "\n".join(f"{key:<{width}}  {value}" for key, value in rows)


def _evaluate(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        raise SettingsError("--episodes must be >= 1")
    env_kwargs = parse_kwargs(args.env_kwargs, "--env-kwargs")
    try:
        env = registry.make_env(args.env, min(args.episodes, MAX_EVAL_ENVS), args.seed, env_kwargs)
        model = registry.load_model(args.model, env)
    except ValueError as error:
        raise SettingsError(str(error)) from error
    metrics = evaluate(model, env, args.episodes, deterministic=not args.stochastic, seed=args.seed)
    print(json.dumps(metrics, indent=1) if args.json else format_metrics(metrics))
    return 0


# ---------------------------------------------------------------------------- experiment
def _experiment(args: argparse.Namespace) -> int:
    module, _ = EXPERIMENTS[args.experiment]
    main_function: Callable[[Sequence[str]], Any] = importlib.import_module(module).main
    main_function(args.experiment_args)
    return 0


# ---------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Cheap talk discovery and utilization (Lo et al., ICLR 2023) for SB3."
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    algos = "\n".join(
        f"  {name:<8} {spec.label:<8} {spec.description}" for name, spec in registry.ALGORITHMS.items()
    )
    train = commands.add_parser(
        "train",
        help="train an algorithm; resumes an interrupted run in the same --out",
        description="Train ALGO and write DIR/model.zip, config.json, progress.csv, eval.csv and tb/.\n"
        "Re-running the command on the same DIR resumes from its last checkpoint;\n"
        "a finished DIR is not retrained.",
        epilog=f"algorithms (name, label):\n{algos}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    train.add_argument("algo", metavar="ALGO", help="algorithm name or label, any case (see below)")
    _add_env_arguments(train)
    budget = train.add_mutually_exclusive_group()
    budget.add_argument(
        "--episodes",
        type=int,
        default=12_000,
        help="total training episodes (default: 12000, the paper's CTD)",
    )
    budget.add_argument("--timesteps", type=int, help="total env steps instead of episodes")
    train.add_argument("--seed", type=int, required=True)
    train.add_argument("--out", type=Path, required=True, metavar="DIR", help="run directory")
    train.add_argument(
        "--n-envs",
        type=int,
        default=8,
        help="envs stepped in lockstep (default: 8; the updates per finished episode stay the same)",
    )
    train.add_argument(
        "--hyperparams",
        nargs="*",
        metavar="K=V",
        help="hyper-parameters, e.g. learning_starts=500 batch_size=16",
    )
    train.add_argument(
        "--eval-freq", type=int, default=20, help="evaluate every E episodes (default: 20; 0: never)"
    )
    train.add_argument("--eval-episodes", type=int, default=20, help="episodes per evaluation (default: 20)")
    train.add_argument(
        "--checkpoint-freq",
        type=int,
        default=500,
        help="checkpoint every N episodes (default: 500; 0: never)",
    )
    train.add_argument("--log-interval", type=int, default=100, help="log training stats every N episodes")
    train.add_argument(
        "--progress-freq",
        type=int,
        default=200,
        help="a progress line (stdout, DIR/progress.log) every N episodes (default: 200; 0: at the end)",
    )
    train.add_argument("--progress", action="store_true", help="show a progress bar over the episode budget")
    train.add_argument("-v", "--verbose", action="count", default=0, help="print the logs")
    train.set_defaults(handler=_train)

    evaluate_parser = commands.add_parser(
        "evaluate",
        help="evaluate a saved model",
        description="Evaluate MODEL on ENV_ID and print the metrics (sb3_ctd.evaluate).",
    )
    evaluate_parser.add_argument("model", type=Path, metavar="MODEL.zip")
    _add_env_arguments(evaluate_parser)
    evaluate_parser.add_argument(
        "--episodes", type=int, default=100, help="evaluation episodes (default: 100)"
    )
    evaluate_parser.add_argument("--seed", type=int, default=0, help="seed of the eval env (default: 0)")
    evaluate_parser.add_argument("--stochastic", action="store_true", help="sample actions instead of greedy")
    evaluate_parser.add_argument("--json", action="store_true", help="print JSON")
    evaluate_parser.set_defaults(handler=_evaluate)

    experiment = commands.add_parser(
        "experiment", help="reproduce a figure of the paper", description="Reproduce a figure of the paper."
    )
    figures = experiment.add_subparsers(dest="experiment", required=True, metavar="NAME")
    for name, (_, help_text) in EXPERIMENTS.items():
        # the experiment parses its own options (--out, ...): they pass through untouched
        figures.add_parser(name, help=help_text, add_help=False)
    experiment.set_defaults(handler=_experiment)
    return parser


def _add_env_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--env", required=True, metavar="ENV_ID", help="e.g. sb3_ctd/SPBMaze-v0 (or SPBMaze-v0)"
    )
    parser.add_argument(
        "--env-kwargs",
        nargs="*",
        metavar="K=V",
        help="env arguments, e.g. noise=0.3 use_intermediate_reward=true",
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (0, or 2 for a user error)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if args.command == "experiment":
        args.experiment_args = extra
    elif extra:
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    args.argv = argv
    th.set_num_threads(1)  # one process per seed on a small machine: threads only contend
    try:
        return args.handler(args)
    except SettingsError as error:
        print(f"{PROG}: error: {' '.join(str(error).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; the same command resumes (finished runs are kept)", file=sys.stderr)
        return EXIT_INTERRUPTED
