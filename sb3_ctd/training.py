"""One training run as data: :func:`train_run` does what ``sb3-ctd train`` does.

A run lives in a directory: ``config.json`` (how it was made), ``progress.csv`` and ``tb/`` (SB3's
logs), ``eval.csv`` (the paper's metrics every ``eval_freq`` episodes), ``progress.log`` (a line
every ``progress_freq`` episodes), ``checkpoint/`` (model, replay and counts: what a resumed run
reads) and, once finished, ``model.zip`` and ``state.json``. Calling :func:`train_run` again on
the same directory resumes an interrupted run, continues a finished one to a larger budget, and
does nothing when the budget is already trained. The command line and the experiments' workers
both call it; nothing here parses a command line.
"""

from __future__ import annotations

import csv
import json
import math
import platform
import shutil
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, StopTrainingOnMaxEpisodes
from stable_baselines3.common.logger import (
    CSVOutputFormat,
    HumanOutputFormat,
    Logger,
    TensorBoardOutputFormat,
)
from stable_baselines3.common.vec_env import VecEnv

from sb3_ctd import __version__, registry
from sb3_ctd.common.base import RecurrentMultiAgentAlgorithm
from sb3_ctd.common.callbacks import (
    CTDEvalCallback,
    EpisodeCallback,
    EpisodeCheckpointCallback,
    EpisodeProgressBarCallback,
    ProgressLogCallback,
    write_json_atomic,
)

PROG = "sb3-ctd"
#: Evaluation runs this many envs in lockstep at most (one batched forward pass per step).
MAX_EVAL_ENVS = 10
_EVAL_KEY, _RESUME_KEY = 1, 2


class SettingsError(ValueError):
    """A bad setting of a run (an unknown algorithm, a negative budget, a run directory that holds
    another run): the command line reports it as one line with exit status 2."""


class TrainingInterrupted(KeyboardInterrupt):
    """A ``KeyboardInterrupt`` during training, raised once the checkpoint is saved."""

    def __init__(self, checkpoint: Path, episodes: int):
        super().__init__(checkpoint, episodes)  # the arguments again: it pickles (from a worker)
        self.checkpoint = checkpoint
        self.episodes = episodes

    def __str__(self) -> str:
        return f"checkpoint at {self.episodes} episodes in {self.checkpoint}"


def parse_kwargs(items: Sequence[str] | None, option: str) -> dict[str, Any]:
    """``k=v`` pairs; values are JSON when they parse (``0.3``, ``true``, ``[1, 2]``), else strings."""
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise SettingsError(f"{option} expects key=value pairs, got {item!r}")
        try:
            out[key] = json.loads(text)
        except json.JSONDecodeError:
            out[key] = text
    return out


def derive_seed(seed: int, *keys: int) -> int:
    """An independent 32-bit seed for a purpose (``keys``) of the run seeded with ``seed``, so that
    e.g. the eval env of seed 0 does not replay the goals of the training env of seed 1."""
    return int(np.random.SeedSequence(seed, spawn_key=keys).generate_state(1)[0])


@dataclass(frozen=True)
class TrainSettings:
    """Everything ``sb3-ctd train`` is told; the fields of :meth:`run` define the run (a directory
    only resumes a run with the same ones), the others only how it is logged.

    :param episodes: the budget in training episodes (summed over envs), unless ``timesteps``.
    :param timesteps: the budget in env steps instead.
    :param progress_freq: a progress line every this many episodes (0: only at the end).
    """

    algo: str
    env_id: str
    seed: int
    out: Path
    episodes: int = 12_000
    timesteps: int | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    hyperparams: dict[str, Any] = field(default_factory=dict)
    n_envs: int = 8
    eval_freq: int = 20
    eval_episodes: int = 20
    checkpoint_freq: int = 500
    log_interval: int = 100
    progress_freq: int = 200

    @property
    def budget(self) -> tuple[str, int]:
        return ("episodes", self.episodes) if self.timesteps is None else ("timesteps", self.timesteps)

    def run(self) -> dict[str, Any]:
        """The settings that define the run (``config.json``'s ``run``), the algorithm by its
        registry name."""
        unit, amount = self.budget
        return {
            "algo": registry.canonical_name(self.algo),
            "env_id": self.env_id,
            "env_kwargs": self.env_kwargs,
            "hyperparams": self.hyperparams,
            "seed": self.seed,
            "n_envs": self.n_envs,
            "budget": {unit: amount},
            "eval_freq": self.eval_freq,
            "eval_episodes": self.eval_episodes,
        }

    def argv(self) -> list[str]:
        """The ``sb3-ctd train`` arguments that give these settings."""
        unit, amount = self.budget
        args = ["train", registry.canonical_name(self.algo), "--env", self.env_id, f"--{unit}", str(amount)]
        args += ["--seed", str(self.seed), "--out", str(self.out)]
        for name in (
            "n_envs",
            "eval_freq",
            "eval_episodes",
            "checkpoint_freq",
            "log_interval",
            "progress_freq",
        ):
            args += [f"--{name.replace('_', '-')}", str(getattr(self, name))]
        for option, values in (("--env-kwargs", self.env_kwargs), ("--hyperparams", self.hyperparams)):
            if values:
                args += [option, *(f"{k}={json.dumps(v)}" for k, v in values.items())]
        return args

    def check(self) -> None:
        """A :class:`SettingsError` for a bad value, before anything is built (the env kwargs and
        the hyper-parameters' values are checked by :func:`check_buildable`)."""
        try:
            registry.canonical_name(self.algo)
            registry.resolve_env_id(self.env_id)
            registry.check_hyperparameters(self.algo, self.hyperparams)
        except ValueError as error:
            raise SettingsError(str(error)) from error
        minimums = {"n_envs": 1, "eval_episodes": 1, "eval_freq": 0, "checkpoint_freq": 0, "progress_freq": 0}
        unit, amount = self.budget
        for name, minimum in {unit: 1, **minimums}.items():
            value = amount if name == unit else getattr(self, name)
            if value < minimum:
                raise SettingsError(f"--{name.replace('_', '-')} must be >= {minimum}, got {value}")


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train_run` left in ``out``.

    :param trained: False when the directory was already trained to the budget.
    """

    out: Path
    algorithm: str
    episodes: int
    timesteps: int
    wall_time_s: float
    trained: bool


def check_buildable(settings: TrainSettings) -> None:
    """A :class:`SettingsError` unless the settings' env and model can be made: one env and one
    model, no training, so that a bad env kwarg or hyper-parameter value fails before any run."""
    settings.check()
    env = _make_env(settings, 1, settings.seed, settings.algo)
    _new_model(settings, env)
    env.close()


def train_run(
    settings: TrainSettings,
    *,
    verbose: int = 0,
    progress_bar: bool = False,
    echo: bool = True,
    command: str | None = None,
) -> TrainResult:
    """Train (or resume, or continue) the run of ``settings`` in ``settings.out``.

    An interrupt (Ctrl-C) saves a checkpoint and raises :class:`TrainingInterrupted`; any other
    error saves one too before it propagates, so a crash never loses what was learned.

    :param verbose: print SB3's logs and the evaluations to stdout.
    :param progress_bar: a progress bar over the episode budget (the step budget with ``timesteps``).
    :param echo: print the status lines (resuming, progress) on stdout too, not only into
        ``progress.log``.
    :param command: the command to record in ``config.json`` (default: the equivalent ``sb3-ctd
        train`` command).
    :raises SettingsError: for bad settings, or a directory that holds a different run.
    """
    settings.check()
    out, run = settings.out, settings.run()
    done = _resume_point(settings, run)
    if isinstance(done, TrainResult):
        return done
    command = command or " ".join([PROG, *settings.argv()])
    resumed = done is not None
    env_seed = derive_seed(settings.seed, _RESUME_KEY, done["episodes"]) if done else settings.seed
    env = _make_env(settings, settings.n_envs, env_seed, settings.algo)
    eval_seed = derive_seed(settings.seed, _EVAL_KEY)
    # evaluate the task itself: IR and other training-only env overrides are left out
    eval_env = _make_env(settings, min(settings.eval_episodes, MAX_EVAL_ENVS), eval_seed, None)
    if done is None:  # nothing is written before the env and the model are made
        model = _new_model(settings, env)
        _start_directory(out, model, run, command)
        done = {"episodes": 0, "timesteps": 0, "wall_time_s": 0.0}
    else:
        model = _resume_model(out, env, done, env_seed)
        _record_budget(out, run, command)
    model.set_logger(_make_logger(out, verbose))
    with _Log(out / "progress.log", sys.stdout if echo else None) as log:
        if resumed:
            log.write(f"{out}: resuming from the checkpoint at {done['episodes']} episodes")
        evaluator = CTDEvalCallback(
            eval_env,
            settings.eval_freq,
            settings.eval_episodes,
            out / "eval.csv",
            seed=eval_seed,
            verbose=verbose,
        )
        return _learn(settings, model, evaluator, done, log, progress_bar, resumed)


def _resume_point(settings: TrainSettings, run: dict[str, Any]) -> dict[str, Any] | TrainResult | None:
    """Where ``settings.out`` stands: None for a new run, the counts of the checkpoint to resume
    (or continue) from, or the result of a run already trained to the budget."""
    out = settings.out
    final, checkpoint = _read_json(out / "state.json"), _read_json(out / "checkpoint" / "state.json")
    if final is None and checkpoint is None:
        return None
    config = _read_json(out / "config.json") or {}
    recorded = config.get("run") or {}
    changed = [key for key in run if key != "budget" and recorded.get(key) != run[key]]
    unit, asked = settings.budget
    if unit not in recorded.get("budget", {}):
        changed.append("budget unit")
    if changed:
        raise SettingsError(
            f"{out} holds a run with other settings ({', '.join(changed)}); use another --out"
        )
    have = (checkpoint if checkpoint is not None else final or {})[unit]
    if final is not None and recorded["budget"][unit] <= asked <= have:
        return TrainResult(
            out,
            config.get("algorithm", ""),
            final["episodes"],
            final["timesteps"],
            final["wall_time_s"],
            False,
        )
    if asked < have:
        raise SettingsError(
            f"{out} holds a run of {have} {unit}, more than the {asked} asked; use another --out"
        )
    if checkpoint is None:
        raise SettingsError(
            f"{out} holds a finished run without a checkpoint to continue from; use another --out"
        )
    return checkpoint


def _learn(
    settings: TrainSettings,
    model: RecurrentMultiAgentAlgorithm,
    evaluator: CTDEvalCallback,
    done: dict[str, Any],
    log: _Log,
    progress_bar: bool,
    resumed: bool,
) -> TrainResult:
    """Train ``model`` from ``done`` to the budget with the run's callbacks, then save it."""
    out, verbose = settings.out, evaluator.verbose
    unit, amount = settings.budget
    checkpointer = EpisodeCheckpointCallback(out / "checkpoint", settings.checkpoint_freq, verbose=verbose)
    episodic: list[EpisodeCallback] = [
        evaluator,
        checkpointer,
        ProgressLogCallback(settings.progress_freq, settings.budget, log.write, evaluator),
    ]
    if progress_bar and unit == "episodes":
        episodic.append(EpisodeProgressBarCallback(amount))
    for callback in episodic:  # the counts go on from the checkpoint's
        callback.n_episodes, callback.wall_time_offset = done["episodes"], done["wall_time_s"]
    callbacks: list[BaseCallback] = list(episodic)
    if unit == "episodes":
        # StopTrainingOnMaxEpisodes counts per env; the budget is the total (the paper's x-axis)
        per_env = math.ceil((amount - done["episodes"]) / settings.n_envs)
        callbacks.insert(0, StopTrainingOnMaxEpisodes(per_env))
        # an upper bound on the steps: the callback stops first
        assert model.maze_config is not None  # set up with the model
        total_timesteps = (per_env + 1) * settings.n_envs * model.maze_config.episode_limit
    else:
        total_timesteps = amount - model.num_timesteps
    try:
        model.learn(
            total_timesteps,
            callback=CallbackList(callbacks),
            log_interval=settings.log_interval,
            reset_num_timesteps=not resumed,
            progress_bar=progress_bar and unit == "timesteps",  # SB3's bar counts steps
        )
    except KeyboardInterrupt:
        if not _save_after_failure(checkpointer, log, "interrupted", echo=False):  # the caller says it
            raise
        raise TrainingInterrupted(checkpointer.save_path, checkpointer.n_episodes) from None
    except Exception:
        _save_after_failure(checkpointer, log, "failed")  # a failing save chains both errors
        raise
    checkpointer.save()  # a larger budget continues from here
    model.save(out / "model.zip")
    result = TrainResult(
        out,
        type(model).__name__,
        checkpointer.n_episodes,
        model.num_timesteps,
        round(checkpointer.wall_time, 3),
        True,
    )
    state = {"episodes": result.episodes, "timesteps": result.timesteps, "wall_time_s": result.wall_time_s}
    write_json_atomic(out / "state.json", {**state, "finished": True})
    return result


def _save_after_failure(
    checkpointer: EpisodeCheckpointCallback, log: _Log, what: str, echo: bool = True
) -> bool:
    """Checkpoint what was learned before an interrupt or a crash; False if training had not
    started (nothing to save)."""
    if getattr(checkpointer, "model", None) is None:
        return False
    checkpointer.save()
    log.write(
        f"{what} at {checkpointer.n_episodes} episodes; checkpoint saved in {checkpointer.save_path}", echo
    )
    return True


class _Log:
    """Status lines to ``path`` (appended: a resumed run continues its log) and to ``stream``."""

    def __init__(self, path: Path, stream: TextIO | None):
        self.file = path.open("a")
        self.stream = stream

    def write(self, line: str, echo: bool = True) -> None:
        for target in (self.file, self.stream if echo else None):
            if target is not None:
                print(line, file=target, flush=True)

    def __enter__(self) -> _Log:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.file.close()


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


def _make_env(settings: TrainSettings, n_envs: int, seed: int, algo: str | None) -> VecEnv:
    try:
        return registry.make_env(settings.env_id, n_envs, seed, settings.env_kwargs, algo)
    except ValueError as error:
        raise SettingsError(str(error)) from error


def _new_model(settings: TrainSettings, env: VecEnv) -> RecurrentMultiAgentAlgorithm:
    try:
        return registry.make_model(settings.algo, env, settings.seed, **settings.hyperparams)
    except ValueError as error:
        raise SettingsError(str(error)) from error


def _start_directory(
    out: Path, model: RecurrentMultiAgentAlgorithm, run: dict[str, Any], command: str
) -> None:
    """Remove the logs of an earlier run in ``out`` and write ``config.json``: how the model was made."""
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("progress.csv", "eval.csv", "progress.log"):
        (out / stale).unlink(missing_ok=True)
    shutil.rmtree(out / "tb", ignore_errors=True)
    assert model.maze_config is not None  # set up with the model
    config = {
        "command": command,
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


def _record_budget(out: Path, run: dict[str, Any], command: str) -> None:
    """A run continued to another budget: ``config.json`` records it (and the command that asked),
    and the run is no longer finished until it reaches it."""
    config = _read_json(out / "config.json") or {}
    if config.get("run", {}).get("budget") != run["budget"]:
        config["run"]["budget"] = run["budget"]
        config["command"] = command
        write_json_atomic(out / "config.json", config)
    (out / "state.json").unlink(missing_ok=True)


def _resume_model(out: Path, env: VecEnv, done: dict[str, Any], seed: int) -> RecurrentMultiAgentAlgorithm:
    """The checkpointed model with its replay; the logs written after the checkpoint are dropped."""
    checkpoint = out / "checkpoint"
    try:
        model = registry.load_model(checkpoint / "model.zip", env)
        model.load_replay_buffer(checkpoint / "replay.pkl")
    except (OSError, ValueError) as error:
        raise SettingsError(f"{checkpoint}: unreadable checkpoint ({error})") from error
    model.set_random_seed(seed)  # torch and the envs: a fresh stream, not the first run's again
    _truncate_csv(out / "progress.csv", "time/total_timesteps", done["timesteps"])
    _truncate_csv(out / "eval.csv", "episodes", done["episodes"])
    return model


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
