"""The ``sb3-ctd`` command (also ``python -m sb3_ctd``): train, evaluate, reproduce the paper.

::

    sb3-ctd train ctdl --env SPBMaze-v0 --episodes 12000 --seed 0 --out runs/ctdl/0
    sb3-ctd evaluate runs/ctdl/0/model.zip --env SPBMaze-v0 --json
    sb3-ctd experiment heatmap --out outputs/heatmap

This module parses and prints; :func:`sb3_ctd.training.train_run` and the experiments do the
work. User errors (an unknown algorithm or env, a bad setting, a model that does not fit the env,
a missing or corrupt file, an output path that cannot be written, a full disk) print one line on
stderr and exit with status 2; Ctrl-C saves a checkpoint during training, prints the command that
resumes it and exits with status 130 (quietly at any other time). The training loop itself is not
guarded, so a bug there still shows its traceback (after a checkpoint is saved).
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

from sb3_ctd import __version__
from sb3_ctd.common.callbacks import format_duration
from sb3_ctd.common.evaluation import evaluate
from sb3_ctd.envs.interventions import INTERVENTIONS
from sb3_ctd.envs.pbmaze import maze_config
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import ACTION_NAMES
from sb3_ctd.registry.algorithms import ALGORITHMS
from sb3_ctd.registry.envs import make_env
from sb3_ctd.registry.loader import load_model
from sb3_ctd.run_directory import check_output_dir, file_error
from sb3_ctd.settings import PROG, SettingsError, TrainSettings, add_arguments, flag, from_args, parse_kwargs
from sb3_ctd.training import MAX_EVAL_ENVS, TrainingInterrupted, interrupt_on_signals, train_run

__all__ = ["EXPERIMENTS", "build_parser", "format_metrics", "main", "parse_kwargs"]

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
    "ctu-additions": (
        "sb3_ctd.experiments.ctu_additions",
        "CTDUL without each of the package's additions (not in the paper)",
    ),
    "layouts": ("sb3_ctd.experiments.layouts", "CTDUL on a family of mazes (dev or test split)"),
    "zone": ("sb3_ctd.experiments.zone", "CTD and CTU on MPE's speaker-listener with a reception zone"),
}
#: The exit status of a command stopped by Ctrl-C (128 + SIGINT), as shells report it.
EXIT_INTERRUPTED = 130


# ---------------------------------------------------------------------------- train
def _train(args: argparse.Namespace) -> int:
    settings = from_args(TrainSettings, args)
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
        unit, asked = settings.budget
        extra = result.episodes - asked if unit == "episodes" and result.episodes > asked else 0
        more = f"; {asked} were asked: {extra} more ended on the same last step" if extra else ""
        print(
            f"{result.out}: trained {result.algorithm} for {result.episodes} episodes "
            f"({result.timesteps} steps) in {format_duration(result.wall_time_s)}{more}"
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
    env_kwargs = parse_kwargs(args.env_kwargs, "env_kwargs")
    try:
        env = make_env(args.env_id, min(args.episodes, MAX_EVAL_ENVS), args.seed, env_kwargs)
        model = load_model(args.model, env)
    except ValueError as error:
        raise SettingsError(str(error)) from error
    metrics = evaluate(model, env, args.episodes, deterministic=not args.stochastic, seed=args.seed)
    print(json.dumps(metrics, indent=1) if args.json else format_metrics(metrics))
    return 0


# ---------------------------------------------------------------------------- analyze
def _analyze(args: argparse.Namespace) -> int:
    from sb3_ctd.analysis.report import analyze, write_report  # matplotlib only when analysing

    if args.episodes < 1:
        raise SettingsError("--episodes must be >= 1")
    check_output_dir(args.out)  # before the analysis, not after it
    config = None
    if args.env_id is not None:
        env_kwargs = parse_kwargs(args.env_kwargs, "env_kwargs")
        try:
            config = maze_config(make_env(args.env_id, 1, args.seed, env_kwargs))
        except ValueError as error:
            raise SettingsError(str(error)) from error
    try:
        result = analyze(
            args.paths,
            config,
            args.episodes,
            args.seed,
            adapt=args.adaptation,
            adapt_max_episodes=args.adaptation_episodes,
            adapt_log_dir=args.out,
        )
    except ValueError as error:
        raise SettingsError(str(error)) from error
    json_path, png_path = write_report(result, args.out)
    returns = result["interventions"]
    print(
        "greedy return with the channel "
        + ", ".join(f"{name} {returns[name]:.2f}" for name in INTERVENTIONS)
        + f" (random guessing {PBMazeConfig.from_dict(result['config']).random_guess_return:.2f}); "
        + f"goal-token MI {result['signalling']['mi_bits']:.2f} bits"
    )
    print("code carried by " + ", ".join(f"{c} {share:.0%}" for c, share in result["code_carriers"].items()))
    if "cross_play" in result:
        print(f"cross-play: same code in {result['cross_play']['shared_convention']:.0%} of pairs")
    for model in result["per_model"]:
        r = model["interventions"]
        print(
            f"{model['path']}: code carried by {model['code_carrier']} "
            f"(intact {r['intact']:.2f}, constant {r['constant']:.2f}, delayed {r['delayed']:.2f})"
        )
        if "learned_mi" in model:
            mi = model["learned_mi"]
            print(f"{model['path']}: learned MI off by at most {mi['max_abs_bits']:.3f} bits on the heat map")
        if "learned_belief" in model:
            tv = model["learned_belief"]["mean_tv"]
            print(f"{model['path']}: learned belief off by {tv:.3f} in mean total variation")
        for row in model.get("exit_values") or ():
            if row["token"] is not None:
                print(
                    f"{model['path']}: goal {row['goal']}, token {row['token']:+d}: return greedy "
                    f"{row['greedy_return']:.2f}, guided to the exit {row['guided_return']:.2f}; "
                    f"receiver's Q of the move into the exit {_optional(row['q_exit'])}"
                )
    print(f"wrote {json_path} and {png_path}")
    return 0


def _optional(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


# ---------------------------------------------------------------------------- experiment
def _experiment(args: argparse.Namespace) -> int:
    module, _ = EXPERIMENTS[args.experiment]
    main_function: Callable[[Sequence[str]], Any] = importlib.import_module(module).main
    main_function(args.experiment_args)
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from sb3_ctd.experiments import reproduce

    reproduce.main(args.experiment_args)
    return 0


# ---------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Cheap talk discovery and utilization (Lo et al., ICLR 2023) for SB3."
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    algos = "\n".join(f"  {name:<8} {spec.label:<8} {spec.description}" for name, spec in ALGORITHMS.items())
    train = commands.add_parser(
        "train",
        help="train an algorithm; resumes an interrupted run in the same --out",
        description="Train ALGO and write DIR/model.zip, config.json, progress.csv, eval.csv and tb/.\n"
        "Re-running the command on the same DIR resumes from its last checkpoint;\n"
        "a finished DIR is not retrained.",
        epilog=f"algorithms (name, label):\n{algos}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(train, TrainSettings)  # every run setting, its default and its help: sb3_ctd.settings
    train.add_argument("--progress", action="store_true", help="show a progress bar over the episode budget")
    train.add_argument("-v", "--verbose", action="count", default=0, help="print the logs")
    train.set_defaults(handler=_train)

    evaluate_parser = commands.add_parser(
        "evaluate",
        help="evaluate a saved model",
        description="Evaluate MODEL on ENV_ID and print the metrics (sb3_ctd.evaluate).",
    )
    evaluate_parser.add_argument("model", type=Path, metavar="MODEL.zip")
    add_arguments(evaluate_parser, TrainSettings, only=("env_id", "env_kwargs"))
    evaluate_parser.add_argument(
        "--episodes", type=int, default=100, help="evaluation episodes (default: 100)"
    )
    evaluate_parser.add_argument("--seed", type=int, default=0, help="seed of the eval env (default: 0)")
    evaluate_parser.add_argument("--stochastic", action="store_true", help="sample actions instead of greedy")
    evaluate_parser.add_argument("--json", action="store_true", help="print JSON")
    evaluate_parser.set_defaults(handler=_evaluate)

    analyze_parser = commands.add_parser(
        "analyze",
        help="is the talk real? interventions on the channel, signalling, cross-play",
        description="Measure the protocol of saved models or policies (sb3_ctd.analysis): the task\n"
        "return with the channel intact, constant, noisy, negated or delayed (and so whether the\n"
        "code is in the token or its timing), the sender's signalling, the token's causal\n"
        "influence on the receiver, and with several files the cross-play matrix.\n"
        "Writes DIR/analysis.json and DIR/analysis.png.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    analyze_parser.add_argument(
        "paths", nargs="+", metavar="PATH", help="model zips (model.save) or policy zips"
    )
    analyze_parser.add_argument(
        "--env", dest="env_id", default=None, help="the maze (default: the first model's, else SPBMaze-v0)"
    )
    add_arguments(analyze_parser, TrainSettings, only=("env_kwargs",))
    analyze_parser.add_argument("--out", type=Path, default=Path("outputs/analysis"), help="output directory")
    analyze_parser.add_argument("--episodes", type=int, default=200, help="greedy episodes per measure")
    analyze_parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    analyze_parser.add_argument(
        "--adaptation",
        action="store_true",
        help="also train each model on the maze with swapped exits, and a new one from scratch",
    )
    analyze_parser.add_argument(
        "--adaptation-episodes", type=int, default=20_000, help="episode budget of each adaptation run"
    )
    analyze_parser.set_defaults(handler=_analyze)

    experiment = commands.add_parser(
        "experiment", help="reproduce a figure of the paper", description="Reproduce a figure of the paper."
    )
    figures = experiment.add_subparsers(dest="experiment", required=True, metavar="NAME")
    for name, (_, help_text) in EXPERIMENTS.items():
        # the experiment parses its own options (--out, ...): they pass through untouched
        figures.add_parser(name, help=help_text, add_help=False)
    experiment.set_defaults(handler=_experiment)

    reproduce = commands.add_parser(
        "reproduce",
        help="every experiment of the paper and a report beside the paper's numbers",
        add_help=False,  # it parses its own options (sb3-ctd reproduce --help)
    )
    reproduce.set_defaults(handler=_reproduce)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status: 0, 2 for a user error (one line on
    stderr: a bad setting or path, a file that cannot be read or written) or 130 for Ctrl-C."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        parser = build_parser()
        args, extra = parser.parse_known_args(argv)
        if args.command in ("experiment", "reproduce"):
            args.experiment_args = extra
        elif extra:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        args.argv = argv
        th.set_num_threads(1)  # one process per seed on a small machine: threads only contend
        with interrupt_on_signals():  # SIGTERM stops a command as Ctrl-C does
            return args.handler(args)
    except SettingsError as error:  # it names a setting's field: the user typed its flag
        return _error(error.render(flag))
    except OSError as error:  # a file an experiment or the analysis writes (train's say more)
        return _error(file_error(error).render(flag))
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; the same command resumes (finished runs are kept)", file=sys.stderr)
        return EXIT_INTERRUPTED


def _error(message: str) -> int:
    """Print ``message`` as the command's one error line; the exit status of a user error."""
    print(f"{PROG}: error: {' '.join(message.split())}", file=sys.stderr)
    return 2
