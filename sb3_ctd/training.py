"""One training run as data: :func:`train_run` does what ``sb3-ctd train`` does.

It takes a :class:`~sb3_ctd.settings.TrainSettings` and trains in its directory (what a run
directory holds: :mod:`sb3_ctd.run_directory`). Calling :func:`train_run` again on the same
directory resumes an interrupted run, continues a finished one to a larger budget, and does
nothing when the budget is already trained. The command line and the experiments' workers both
call it; nothing here parses a command line or knows its flags: errors name the settings' fields.
"""

from __future__ import annotations

import csv
import math
import os
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.vec_env import VecEnv

from sb3_ctd.analysis.learned import learned_component_errors
from sb3_ctd.common.base import RecurrentMultiAgentAlgorithm
from sb3_ctd.common.callbacks import (
    CTDEvalCallback,
    EpisodeCallback,
    EpisodeProgressBarCallback,
    ProgressLogCallback,
    StopTrainingOnSolved,
    solved_streak,
)
from sb3_ctd.common.checkpoints import EpisodeCheckpointCallback, deferred_signals, write_json_atomic
from sb3_ctd.registry.envs import make_env
from sb3_ctd.registry.models import make_model
from sb3_ctd.run_directory import (
    Checkpoint,
    TrainResult,
    file_error,
    record_budget,
    resume_model,
    resume_point,
    start_directory,
)
from sb3_ctd.run_logs import StatusLog, make_logger
from sb3_ctd.settings import PROG, SettingsError, TrainSettings, parse_kwargs

__all__ = [  # the settings' names too: 0.1.0 had them here
    "MAX_EVAL_ENVS",
    "PROG",
    "SettingsError",
    "TrainResult",
    "TrainSettings",
    "TrainingInterrupted",
    "check_buildable",
    "derive_seed",
    "interrupt_on_signals",
    "parse_kwargs",
    "train_run",
]

#: Evaluation runs this many envs in lockstep at most (one batched forward pass per step).
MAX_EVAL_ENVS = 10
_EVAL_KEY, _RESUME_KEY = 1, 2


class TrainingInterrupted(KeyboardInterrupt):
    """A ``KeyboardInterrupt`` during training, raised once the checkpoint is saved."""

    def __init__(self, checkpoint: Path, episodes: int):
        super().__init__(checkpoint, episodes)  # the arguments again: it pickles (from a worker)
        self.checkpoint = checkpoint
        self.episodes = episodes

    def __str__(self) -> str:
        return f"checkpoint at {self.episodes} episodes in {self.checkpoint}"


@contextmanager
def interrupt_on_signals() -> Iterator[None]:
    """Within the block SIGTERM (a scheduler's, a pool's or ``kill``'s stop) interrupts as Ctrl-C
    does, with a ``KeyboardInterrupt``, so that a run saves its checkpoint before it ends (SIGINT
    too, unless it is ignored, as in a background job). After the first of them both are ignored
    until the block ends, so that a second cannot break the checkpoint being written."""
    if threading.current_thread() is not threading.main_thread():  # signals reach the main thread only
        yield
        return
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def interrupt(signum: int, frame: Any) -> None:
        for sig in previous:
            signal.signal(sig, signal.SIG_IGN)
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)
    if previous[signal.SIGINT] is signal.default_int_handler:
        signal.signal(signal.SIGINT, interrupt)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def derive_seed(seed: int, *keys: int) -> int:
    """An independent 32-bit seed for a purpose (``keys``) of the run seeded with ``seed``, so that
    e.g. the eval env of seed 0 does not replay the goals of the training env of seed 1."""
    return int(np.random.SeedSequence(seed, spawn_key=keys).generate_state(1)[0])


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
    error but a failed write saves one too before it propagates, so a crash never loses what was
    learned. A checkpoint is whole or absent (:class:`~sb3_ctd.common.checkpoints.EpisodeCheckpointCallback`),
    and so is ``model.zip``.

    With an episode budget, training stops at the step on which the budget's last episode ends:
    episodes of other envs that end on that step count too (at most ``n_envs - 1`` more), and a
    resumed run keeps to the same total.

    :param verbose: print SB3's logs and the evaluations to stdout.
    :param progress_bar: a progress bar over the episode budget (the step budget with ``timesteps``).
    :param echo: print the status lines (resuming, progress) on stdout too, not only into
        ``progress.log``.
    :param command: the command to record in ``config.json`` (default: the equivalent ``sb3-ctd
        train`` command).
    :raises SettingsError: for bad settings, a directory that cannot hold the run
        (:func:`~sb3_ctd.run_directory.resume_point`), or a failed file operation: one line naming
        the path and the remedy (a full disk during a save leaves the last checkpoint whole).
    """
    settings.check()
    try:
        return _train(settings, verbose, progress_bar, echo, command)
    except OSError as error:  # a full disk, a folder made read-only: the last checkpoint stays
        raise file_error(error, settings.out) from error


def _train(
    settings: TrainSettings, verbose: int, progress_bar: bool, echo: bool, command: str | None
) -> TrainResult:
    """:func:`train_run` once the settings are checked."""
    out, run = settings.out, settings.run()
    checkpoint = resume_point(settings, run)
    if isinstance(checkpoint, TrainResult):
        return checkpoint
    command = command or settings.command()
    env_seed = derive_seed(settings.seed, _RESUME_KEY, checkpoint.episodes) if checkpoint else settings.seed
    env = _make_env(settings, settings.n_envs, env_seed, settings.algo)
    eval_seed = derive_seed(settings.seed, _EVAL_KEY)
    # evaluate the task itself: IR and other training-only env overrides are left out
    eval_env = _make_env(settings, min(settings.eval_episodes, MAX_EVAL_ENVS), eval_seed, None)
    if checkpoint is None:  # nothing is written before the env and the model are made
        model = _new_model(settings, env)
        start_directory(out, model, run, command)
    else:
        model = resume_model(out, env, checkpoint, env_seed)
        record_budget(out, run, command)
    model.set_logger(make_logger(out, verbose))
    with StatusLog(out / "progress.log", sys.stdout if echo else None) as log:
        if checkpoint is not None:
            if checkpoint.note is not None:
                log.write(f"{out}: {checkpoint.note}")
            log.write(f"{out}: resuming from the checkpoint at {checkpoint.episodes} episodes")
        evaluator = CTDEvalCallback(
            eval_env,
            settings.eval_freq,
            settings.eval_episodes,
            out / "eval.csv",
            seed=eval_seed,
            verbose=verbose,
            callback_after_eval=_stopper(settings),
            extra_metrics=learned_component_errors,
        )
        return _learn(settings, model, evaluator, checkpoint, log, progress_bar)


class _StopTrainingOnEpisodes(EpisodeCallback):
    """Stops training at the step on which the ``total``-th episode (summed over the envs) ends;
    episodes of other envs that end on the same step count too (at most ``n_envs - 1`` more).

    SB3's ``StopTrainingOnMaxEpisodes`` counts per env instead: a total it does not divide (or a
    resumed run's rest) is rounded up to a multiple of the envs, and more envs than episodes run
    past it."""

    def __init__(self, total: int):
        super().__init__(freq=1)
        self.total = total

    def _on_episodes(self) -> bool:
        return self.n_episodes < self.total


def _learn(
    settings: TrainSettings,
    model: RecurrentMultiAgentAlgorithm,
    evaluator: CTDEvalCallback,
    checkpoint: Checkpoint | None,
    log: StatusLog,
    progress_bar: bool,
) -> TrainResult:
    """Train ``model`` from ``checkpoint`` (None: from scratch) to the budget with the run's
    callbacks, then save it."""
    episodes_done, wall_time_done = (checkpoint.episodes, checkpoint.wall_time_s) if checkpoint else (0, 0.0)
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
    if unit == "episodes":
        episodic.insert(0, _StopTrainingOnEpisodes(amount))
        left = amount - episodes_done
        # an upper bound on the steps (every env ends an episode within its limit): the callback stops first
        total_timesteps = (
            (math.ceil(left / settings.n_envs) + 1) * settings.n_envs * model.channel.episode_limit
        )
    else:
        left = amount - model.num_timesteps
        total_timesteps = left
    for callback in episodic:  # the counts go on from the checkpoint's
        callback.n_episodes, callback.wall_time_offset = episodes_done, wall_time_done
    callbacks: list[BaseCallback] = list(episodic)
    try:
        model.learn(
            total_timesteps if left > 0 else 0,  # 0: the budget is done (a final save was cut short)
            callback=CallbackList(callbacks),
            log_interval=settings.log_interval,
            reset_num_timesteps=checkpoint is None,
            progress_bar=progress_bar and unit == "timesteps",  # SB3's bar counts steps
        )
    except KeyboardInterrupt:
        if not _save_after_failure(checkpointer, log, "interrupted", echo=False):  # the caller says it
            raise
        raise TrainingInterrupted(checkpointer.save_path, checkpointer.n_episodes) from None
    except OSError:
        raise  # a failed write (a full disk) is not tried again: the last whole checkpoint stays
    except Exception:
        _save_after_failure(checkpointer, log, "failed")
        raise
    checkpointer.save()  # a larger budget continues from here
    _save_model_atomic(model, out / "model.zip")
    stopper = evaluator.callback_after_eval
    solved = isinstance(stopper, StopTrainingOnSolved) and stopper.solved
    if isinstance(stopper, StopTrainingOnSolved) and solved:
        log.write(
            f"{out}: solved at {checkpointer.n_episodes} episodes (greedy return >= "
            f"{stopper.threshold} for {stopper.n_evals} evaluations); stopped",
            echo=False,
        )
    result = TrainResult(
        out,
        type(model).__name__,
        checkpointer.n_episodes,
        model.num_timesteps,
        round(checkpointer.wall_time, 3),
        True,
    )
    state = {"episodes": result.episodes, "timesteps": result.timesteps, "wall_time_s": result.wall_time_s}
    write_json_atomic(out / "state.json", {**state, "finished": True, "solved": solved})
    return result


def _save_model_atomic(model: RecurrentMultiAgentAlgorithm, path: Path) -> None:
    """``model.save(path)`` whole or not at all: saved beside ``path``, then renamed over it
    (Ctrl-C and SIGTERM wait for it)."""
    tmp = path.with_name(f"tmp-{path.name}")
    with deferred_signals():
        try:
            model.save(tmp)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        os.replace(tmp, path)


def _stopper(settings: TrainSettings) -> StopTrainingOnSolved | None:
    """The run's stop rule (``stop_when_solved``), its streak carried on from the evaluations
    already in ``eval.csv`` (a resumed run's, cut to its checkpoint)."""
    if not settings.stop_when_solved:
        return None
    path = settings.out / "eval.csv"
    returns: list[float] = []
    if path.exists():
        with path.open() as file:
            returns = [float(row["mean_return"]) for row in csv.DictReader(file)]
    return StopTrainingOnSolved(settings.stop_when_solved, streak=solved_streak(returns))


def _save_after_failure(
    checkpointer: EpisodeCheckpointCallback, log: StatusLog, what: str, echo: bool = True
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


def _make_env(settings: TrainSettings, n_envs: int, seed: int, algo: str | None) -> VecEnv:
    try:
        return make_env(settings.env_id, n_envs, seed, settings.env_kwargs, algo)
    except ValueError as error:
        raise SettingsError(str(error)) from error


def _new_model(settings: TrainSettings, env: VecEnv) -> RecurrentMultiAgentAlgorithm:
    try:
        return make_model(settings.algo, env, settings.seed, **settings.hyperparams)
    except ValueError as error:
        raise SettingsError(str(error)) from error
