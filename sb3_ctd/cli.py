"""The ``sb3-ctd`` command (also ``python -m sb3_ctd``): train, evaluate, reproduce the paper.

::

    sb3-ctd train ctdl --env SPBMaze-v0 --episodes 12000 --seed 0 --out runs/ctdl/0
    sb3-ctd evaluate runs/ctdl/0/model.zip --env SPBMaze-v0 --json
    sb3-ctd experiment heatmap --out outputs/heatmap

User errors (an unknown algorithm or env, a model that does not fit the env, a missing or corrupt
file) print one line on stderr and exit with status 2; the training loop itself is not guarded,
so a bug there still shows its traceback.
"""

from __future__ import annotations

import argparse
import csv
import importlib
import json
import math
import pickle
import platform
import shlex
import shutil
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, StopTrainingOnMaxEpisodes
from stable_baselines3.common.logger import (
    CSVOutputFormat,
    HumanOutputFormat,
    Logger,
    TensorBoardOutputFormat,
)

from sb3_ctd import __version__
from sb3_ctd.common.callbacks import CTDEvalCallback, EpisodeCheckpointCallback, write_json_atomic
from sb3_ctd.common.evaluation import evaluate
from sb3_ctd.envs.core import ACTION_NAMES
from sb3_ctd import registry

PROG = "sb3-ctd"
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
}
#: Evaluation runs this many envs in lockstep at most (one batched forward pass per step).
MAX_EVAL_ENVS = 10


class CLIError(Exception):
    """A user error: reported as one line, exit status 2."""


# ---------------------------------------------------------------------------- helpers
def parse_kwargs(items: Sequence[str] | None, option: str) -> dict[str, Any]:
    """``k=v`` pairs; values are JSON when they parse (``0.3``, ``true``, ``[1, 2]``), else strings."""
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise CLIError(f"{option} expects key=value pairs, got {item!r}")
        try:
            out[key] = json.loads(text)
        except json.JSONDecodeError:
            out[key] = text
    return out


def derive_seed(seed: int, *keys: int) -> int:
    """An independent 32-bit seed for a purpose (``keys``) of the run seeded with ``seed``, so that
    e.g. the eval env of seed 0 does not replay the goals of the training env of seed 1."""
    return int(np.random.SeedSequence(seed, spawn_key=keys).generate_state(1)[0])


_EVAL_KEY, _RESUME_KEY = 1, 2


def _read_json(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.exists() else None


def _versions() -> dict[str, str]:
    import sb3_contrib
    import stable_baselines3

    return {
        "sb3_ctd": __version__,
        "stable_baselines3": stable_baselines3.__version__,
        "sb3_contrib": sb3_contrib.__version__,
        "torch": th.__version__,
        "gymnasium": gym.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def _make_env(env_id: str, n_envs: int, seed: int, env_kwargs: dict[str, Any], algo: str | None):
    try:
        return registry.make_env(env_id, n_envs, seed, env_kwargs, algo)
    except ValueError as error:
        raise CLIError(str(error)) from error


def _load_model(path: Path, env) -> BaseAlgorithm:
    try:
        return registry.load_model(path, env)
    except ValueError as error:
        raise CLIError(str(error)) from error


class _ContinuingCSVOutputFormat(CSVOutputFormat):
    """SB3's CSV writer, continuing the file of an interrupted run instead of truncating it."""

    def __init__(self, filename: str):
        path = Path(filename)
        previous = path.read_text() if path.exists() else ""
        super().__init__(filename)
        if previous:
            self.file.write(previous)
            self.file.flush()
            self.keys = previous.split("\n", 1)[0].split(",")


def _truncate_csv(path: Path, column: str, limit: float) -> None:
    """Drop the rows logged after the checkpoint a run resumes from (``column`` > ``limit``)."""
    if not path.exists() or path.stat().st_size == 0:
        return
    with path.open(newline="") as file:
        reader = csv.DictReader(file)
        fields = reader.fieldnames or []
        rows = [row for row in reader if not row.get(column) or float(row[column]) <= limit]
    with path.open("w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def _make_logger(out: Path, verbose: int) -> Logger:
    formats = [
        _ContinuingCSVOutputFormat(str(out / "progress.csv")),
        TensorBoardOutputFormat(str(out / "tb")),
    ]
    if verbose:
        formats.append(HumanOutputFormat(sys.stdout))
    return Logger(folder=str(out), output_formats=formats)


# ---------------------------------------------------------------------------- train
def _run_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The settings that define a run; a run directory only resumes a run with the same ones."""
    try:
        registry.get_algorithm(args.algo)
    except ValueError as error:
        raise CLIError(str(error)) from error
    for name, minimum in (("n_envs", 1), ("eval_episodes", 1), ("eval_freq", 0), ("checkpoint_freq", 0)):
        if getattr(args, name) < minimum:
            raise CLIError(f"--{name.replace('_', '-')} must be >= {minimum}")
    budget = {"episodes": args.episodes} if args.timesteps is None else {"timesteps": args.timesteps}
    if min(budget.values()) < 1:
        raise CLIError(f"--{next(iter(budget))} must be >= 1")
    return {
        "algo": args.algo,
        "env_id": args.env,
        "env_kwargs": parse_kwargs(args.env_kwargs, "--env-kwargs"),
        "hyperparams": parse_kwargs(args.hyperparams, "--hyperparams"),
        "seed": args.seed,
        "n_envs": args.n_envs,
        "budget": budget,
        "eval_freq": args.eval_freq,
        "eval_episodes": args.eval_episodes,
    }


def _resume_model(out: Path, env, state: dict[str, Any], seed: int) -> BaseAlgorithm:
    """The checkpointed model with its replay; the logs written after the checkpoint are dropped."""
    checkpoint = out / "checkpoint"
    model = _load_model(checkpoint / "model.zip", env)
    try:
        model.load_replay_buffer(checkpoint / "replay.pkl")
    except (OSError, ValueError, EOFError, pickle.UnpicklingError) as error:
        raise CLIError(f"{checkpoint}: unreadable replay checkpoint ({error})") from error
    model.set_random_seed(seed)  # torch and the envs: a fresh stream, not the first run's again
    _truncate_csv(out / "progress.csv", "time/total_timesteps", state["timesteps"])
    _truncate_csv(out / "eval.csv", "episodes", state["episodes"])
    print(
        f"{out}: resuming from the checkpoint at {state['episodes']} episodes ({model.num_timesteps} steps)"
    )
    return model


def _new_model(out: Path, env, run: dict[str, Any], argv: Sequence[str]) -> BaseAlgorithm:
    """A fresh model; ``config.json`` records how it was made and stale logs are removed."""
    try:
        model = registry.make_model(run["algo"], env, run["seed"], **run["hyperparams"])
    except ValueError as error:
        raise CLIError(str(error)) from error
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("progress.csv", "eval.csv"):
        (out / stale).unlink(missing_ok=True)
    shutil.rmtree(out / "tb", ignore_errors=True)
    config = {
        "command": shlex.join([PROG, *argv]),
        "versions": _versions(),
        "run": run,
        "algorithm": type(model).__name__,
        "hyperparameters": registry.hyperparameters(model),
        "env": {
            "id": registry.resolve_env_id(run["env_id"]),
            "kwargs": run["env_kwargs"],
            "config": model.maze_config.to_dict(),
        },
        "torch_threads": th.get_num_threads(),
    }
    write_json_atomic(out / "config.json", config)
    return model


def _train(args: argparse.Namespace) -> int:
    out: Path = args.out
    run = _run_settings(args)
    final, resume = _read_json(out / "state.json"), _read_json(out / "checkpoint" / "state.json")
    if final is not None or resume is not None:
        recorded = (_read_json(out / "config.json") or {}).get("run") or {}
        changed = [key for key in run if recorded.get(key) != run[key]]
        if changed:
            raise CLIError(f"{out} holds a run with other settings ({', '.join(changed)}); use another --out")
    if final is not None and final.get("finished"):
        print(
            f"{out}: already trained ({final['episodes']} episodes, {final['timesteps']} timesteps); "
            "not retraining (use another --out to train again)"
        )
        return 0

    done = resume or {"episodes": 0, "timesteps": 0, "wall_time_s": 0.0}
    env_seed = derive_seed(args.seed, _RESUME_KEY, done["episodes"]) if resume else args.seed
    env = _make_env(args.env, args.n_envs, env_seed, run["env_kwargs"], args.algo)
    eval_seed = derive_seed(args.seed, _EVAL_KEY)
    # evaluate the task itself: IR and other training-only env overrides are left out
    eval_env = _make_env(args.env, min(args.eval_episodes, MAX_EVAL_ENVS), eval_seed, run["env_kwargs"], None)
    model = _resume_model(out, env, done, env_seed) if resume else _new_model(out, env, run, args.argv)
    model.set_logger(_make_logger(out, args.verbose))

    evaluator = CTDEvalCallback(
        eval_env, args.eval_freq, args.eval_episodes, out / "eval.csv", seed=eval_seed, verbose=args.verbose
    )
    checkpointer = EpisodeCheckpointCallback(out / "checkpoint", args.checkpoint_freq, verbose=args.verbose)
    callbacks: list[BaseCallback] = [evaluator, checkpointer]
    for callback in (evaluator, checkpointer):
        callback.n_episodes, callback.wall_time_offset = done["episodes"], done["wall_time_s"]
    if "episodes" in run["budget"]:
        # StopTrainingOnMaxEpisodes counts per env; the budget is the total (the paper's x-axis)
        per_env = math.ceil((run["budget"]["episodes"] - done["episodes"]) / args.n_envs)
        callbacks.insert(0, StopTrainingOnMaxEpisodes(per_env))
        # an upper bound on the steps: the callback stops first
        total_timesteps = (per_env + 1) * args.n_envs * model.maze_config.episode_limit
    else:
        total_timesteps = run["budget"]["timesteps"] - model.num_timesteps
    model.learn(
        total_timesteps,
        callback=CallbackList(callbacks),
        log_interval=args.log_interval,
        reset_num_timesteps=resume is None,
        progress_bar=args.progress,
    )
    model.save(out / "model.zip")
    state = {
        "episodes": checkpointer.n_episodes,
        "timesteps": model.num_timesteps,
        "wall_time_s": round(checkpointer.wall_time, 3),
        "finished": True,
    }
    write_json_atomic(out / "state.json", state)
    shutil.rmtree(out / "checkpoint", ignore_errors=True)
    print(
        f"{out}: trained {type(model).__name__} for {state['episodes']} episodes "
        f"({state['timesteps']} steps) in {state['wall_time_s']:.0f} s"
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
        raise CLIError("--episodes must be >= 1")
    env_kwargs = parse_kwargs(args.env_kwargs, "--env-kwargs")
    env = _make_env(args.env, min(args.episodes, MAX_EVAL_ENVS), args.seed, env_kwargs, None)
    model = _load_model(args.model, env)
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

    algos = "\n".join(f"  {name:<8} {spec.description}" for name, spec in registry.ALGORITHMS.items())
    train = commands.add_parser(
        "train",
        help="train an algorithm; resumes an interrupted run in the same --out",
        description="Train ALGO and write DIR/model.zip, config.json, progress.csv, eval.csv and tb/.\n"
        "Re-running the command on the same DIR resumes from its last checkpoint;\n"
        "a finished DIR is not retrained.",
        epilog=f"algorithms:\n{algos}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    train.add_argument("algo", metavar="ALGO", help="algorithm name (see below)")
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
    train.add_argument("--progress", action="store_true", help="show a progress bar (over the step budget)")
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
    except CLIError as error:
        print(f"{PROG}: error: {' '.join(str(error).split())}", file=sys.stderr)
        return 2
