"""SB3 callbacks that act every N finished *episodes*, the paper's unit of training time.

The paper evaluates every 20 episodes; SB3's ``EvalCallback`` and ``CheckpointCallback`` count
calls (env steps of the VecEnv), which drift against episodes as episode lengths change.
"""

from __future__ import annotations

import csv
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import safe_mean
from stable_baselines3.common.vec_env import VecEnv
from tqdm import tqdm

from sb3_ctd.common.evaluation import evaluate, flatten_metrics
from sb3_ctd.maze.core import ACTION_NAMES, N_ACTIONS

if TYPE_CHECKING:
    pass


class EpisodeCallback(BaseCallback):
    """Counts finished training episodes (``dones`` of each step) and calls :meth:`_on_episodes`
    whenever the count crosses a multiple of ``freq`` (0 never).

    ``n_episodes`` and ``wall_time_offset`` may be set before training to continue the counts of
    an interrupted run.
    """

    def __init__(self, freq: int, verbose: int = 0):
        super().__init__(verbose)
        if freq < 0:
            raise ValueError(f"the frequency must be >= 0 episodes, got {freq}")
        self.freq = freq
        self.n_episodes = 0
        self.wall_time_offset = 0.0
        self._start = 0.0

    @property
    def wall_time(self) -> float:
        """Seconds of training so far, including ``wall_time_offset``."""
        return self.wall_time_offset + time.perf_counter() - self._start

    def _on_training_start(self) -> None:
        self._start = time.perf_counter()

    def _on_step(self) -> bool:
        before = self.n_episodes
        self.n_episodes += int(np.sum(self.locals["dones"]))
        if self.freq and self.n_episodes // self.freq > before // self.freq:
            return self._on_episodes()
        return True

    def _on_episodes(self) -> bool:
        """Called every ``freq`` episodes; return False to stop training."""
        raise NotImplementedError


def eval_summary(metrics: dict[str, Any]) -> str:
    """An evaluation in a few words: its greedy return, the sender's steps to a booth (on PBMaze)
    and the fraction of steps with the channel live."""
    booth = f"steps to booth {metrics['steps_to_booth']:.2f}, " if "steps_to_booth" in metrics else ""
    return f"return {metrics['mean_return']:.3f}, {booth}live {metrics['channel_live_fraction']:.2f}"


class CTDEvalCallback(EpisodeCallback):
    """Evaluates the model every ``eval_freq`` finished training episodes with
    :func:`~sb3_ctd.common.evaluation.evaluate`.

    Every metric goes to the SB3 logger under short keys (:func:`logger_metrics`:
    ``eval/visits/<booth>``, ``eval/booth_pi/<goal>/<action>``), and one row per evaluation is
    appended to ``log_path`` (CSV): ``episodes``, ``timesteps``, ``wall_time_s``,
    ``train_return_mean`` (the running training return, over ``model.ep_info_buffer``) and the
    flattened metrics. The eval env is re-seeded with ``seed`` at every evaluation, so that
    successive evaluations compare the policy on the same goals.

    :param eval_env: a PBMaze env or a VecEnv of them (a VecEnv batches the evaluation).
    :param eval_freq: evaluate every this many training episodes (the paper: 20).
    :param extra_metrics: more metrics of the model, recorded with each evaluation's (the
        training runs' :func:`~sb3_ctd.analysis.learned.learned_component_errors`).
    :param callback_after_eval: run after every evaluation, as in SB3's ``EvalCallback``; it may
        stop training (SB3's ``StopTrainingOnRewardThreshold`` reads :attr:`best_mean_reward`,
        the best greedy task return so far, and :attr:`last_mean_reward`).
    """

    def __init__(
        self,
        eval_env: gym.Env | VecEnv,
        eval_freq: int = 20,
        n_eval_episodes: int = 20,
        log_path: str | os.PathLike | None = None,
        deterministic: bool = True,
        seed: int | None = 0,
        verbose: int = 0,
        callback_after_eval: BaseCallback | None = None,
        extra_metrics: Callable[[Any], dict[str, float]] | None = None,
    ):
        super().__init__(eval_freq, verbose)
        self.extra_metrics = extra_metrics
        self.callback_after_eval = callback_after_eval
        if callback_after_eval is not None:
            callback_after_eval.parent = self
        self.best_mean_reward = -np.inf
        self.last_mean_reward = -np.inf
        self.eval_env = eval_env
        self.n_eval_episodes = n_eval_episodes
        self.log_path = Path(log_path) if log_path is not None else None
        self.deterministic = deterministic
        self.seed = seed
        self.last_metrics: dict[str, Any] | None = None

    def _init_callback(self) -> None:
        if self.callback_after_eval is not None:
            self.callback_after_eval.init_callback(self.model)

    def _on_episodes(self) -> bool:
        metrics = evaluate(self.model, self.eval_env, self.n_eval_episodes, self.deterministic, self.seed)
        if self.extra_metrics is not None:
            metrics.update(self.extra_metrics(self.model))
        self.last_metrics = metrics
        self.last_mean_reward = metrics["mean_return"]
        self.best_mean_reward = max(self.best_mean_reward, self.last_mean_reward)
        flat = flatten_metrics(metrics)
        for key, value in logger_metrics(metrics).items():
            if value is not None:
                self.logger.record(key, value)
        self.logger.record("time/episodes", self.n_episodes, exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(self.num_timesteps)
        if self.log_path is not None:
            assert self.model.ep_info_buffer is not None  # made by SB3's _setup_learn
            train_return = safe_mean([ep["r"] for ep in self.model.ep_info_buffer])
            row = {
                "episodes": self.n_episodes,
                "timesteps": self.num_timesteps,
                "wall_time_s": round(self.wall_time, 3),
                "train_return_mean": train_return,
                **flat,
            }
            _append_csv_row(self.log_path, row)
        if self.verbose >= 1:
            print(f"Eval at {self.n_episodes} episodes: {eval_summary(metrics)}")
        return True if self.callback_after_eval is None else self.callback_after_eval.on_step()


#: A run has solved the maze from the first of ``SOLVED_RUN`` evaluations in a row whose greedy
#: task return is at least ``SOLVED`` (and a final model is solved with a test return of at least
#: ``SOLVED``): the experiments' criterion.
SOLVED, SOLVED_RUN = 0.9, 5
#: The greedy task return a run must hold for the stop rule to end it early
#: (:class:`StopTrainingOnSolved`), stricter than ``SOLVED``: a run stops once it is beyond doubt.
STOP_RETURN = 0.95


class StopTrainingOnSolved(BaseCallback):
    """Stops training once the greedy task return of the parent :class:`CTDEvalCallback` has held
    ``>= threshold`` for ``n_evals`` evaluations in a row: for ``callback_after_eval``, like SB3's
    ``StopTrainingOnRewardThreshold``, but a single lucky evaluation does not stop a run.

    :param n_evals: consecutive evaluations at or above ``threshold`` (>= 1).
    :param threshold: the return to hold (default: :data:`STOP_RETURN`).
    :param streak: evaluations already held before training starts (a resumed run's, from its
        ``eval.csv``: :func:`solved_streak`).
    """

    parent: CTDEvalCallback

    def __init__(self, n_evals: int, threshold: float | None = None, streak: int = 0, verbose: int = 0):
        super().__init__(verbose)
        if n_evals < 1:
            raise ValueError(f"n_evals must be >= 1, got {n_evals}")
        self.n_evals, self.streak = n_evals, streak
        self.threshold = STOP_RETURN if threshold is None else threshold

    @property
    def solved(self) -> bool:
        return self.streak >= self.n_evals

    def _on_step(self) -> bool:
        held = self.parent.last_mean_reward >= self.threshold
        self.streak = self.streak + 1 if held else 0
        if self.solved and self.verbose >= 1:
            print(f"Stopping: the greedy return held >= {self.threshold} for {self.n_evals} evaluations")
        return not self.solved


def solved_streak(returns: list[float], threshold: float | None = None) -> int:
    """How many of the last ``returns`` in a row are ``>= threshold`` (default:
    :data:`STOP_RETURN`)."""
    threshold = STOP_RETURN if threshold is None else threshold
    streak = 0
    for value in reversed(returns):
        if not value >= threshold:
            break
        streak += 1
    return streak


#: SB3's stdout logger cuts keys (less their ``tag/``, plus a 3-space indent) to this many
#: characters and fails on two keys that become equal.
LOGGER_KEY_LENGTH = 36
_BOOTH_NAME_LENGTH = LOGGER_KEY_LENGTH - len("eval/visits/")


def logger_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    """:func:`~sb3_ctd.common.evaluation.evaluate`'s metrics under logger keys that stay distinct
    within :data:`LOGGER_KEY_LENGTH` characters: ``eval/booth_pi/down/hint_up`` for the sender's
    probability of HINT-UP at the booth with goal down (its flat name,
    ``sender_policy_at_booth/down/HINT-UP``, and HINT-DOWN's share their first 36 characters), and
    ``eval/visits/<booth>`` (a name too long to fit keeps its start and its index)."""
    out: dict[str, Any] = {}
    for key, value in metrics.items():
        if key == "sender_policy_at_booth":
            for goal, probs in value.items():
                for action, p in zip(ACTION_NAMES, probs or [None] * N_ACTIONS):
                    out[f"eval/booth_pi/{goal}/{action.lower().replace('-', '_')}"] = p
        elif key == "booth_visits":
            for i, (name, visits) in enumerate(value.items()):
                short = name if len(name) <= _BOOTH_NAME_LENGTH else f"{name[: _BOOTH_NAME_LENGTH - 4]}~{i}"
                out[f"eval/visits/{short}"] = visits
        elif isinstance(value, dict):
            out.update({f"eval/{key}/{name}": v for name, v in value.items()})
        else:
            out[f"eval/{key}"] = value
    return out


def _append_csv_row(path: Path, row: dict[str, Any]) -> None:
    new = not path.exists() or path.stat().st_size == 0
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(row))
        if new:
            writer.writeheader()
        writer.writerow(row)


class EpisodeProgressBarCallback(EpisodeCallback):
    """A progress bar over the episode budget (SB3's ``ProgressBarCallback`` counts env steps,
    whose total is only an upper bound when the budget is in episodes).

    :param total: the budget in episodes, counted from 0 (``n_episodes`` of a resumed run is
        already done).
    """

    def __init__(self, total: int):
        super().__init__(freq=1)
        self.total = total
        self.bar: tqdm | None = None

    def _on_training_start(self) -> None:
        super()._on_training_start()
        self.bar = tqdm(total=self.total, initial=min(self.n_episodes, self.total), unit="episode")

    def _on_episodes(self) -> bool:
        assert self.bar is not None
        self.bar.update(min(self.n_episodes, self.total) - self.bar.n)
        return True

    def _on_training_end(self) -> None:
        assert self.bar is not None
        self.bar.refresh()
        self.bar.close()


class ProgressLogCallback(EpisodeCallback):
    """One line every ``freq`` finished episodes and at the end of training: episodes (or steps)
    done of the budget, the latest greedy evaluation of ``evaluator``, elapsed time and ETA.

    A long run without a progress bar then still says where it is, in a log file too.

    :param total: the budget: ``("episodes", n)`` or ``("timesteps", n)``.
    :param write: where each line goes (e.g. a file and stdout).
    :param evaluator: the evaluation callback whose ``last_metrics`` a line reports (place it
        before this callback, so that a line at an evaluation reports it).
    """

    def __init__(
        self,
        freq: int,
        total: tuple[str, int],
        write: Callable[[str], None],
        evaluator: CTDEvalCallback | None = None,
    ):
        super().__init__(freq)
        self.total = total
        self.write = write
        self.evaluator = evaluator
        self._done_at_start = 0
        self._last_written: int | None = None

    def _done(self) -> int:
        return self.n_episodes if self.total[0] == "episodes" else self.num_timesteps

    def _on_training_start(self) -> None:
        super()._on_training_start()
        self._done_at_start = self.n_episodes if self.total[0] == "episodes" else self.model.num_timesteps
        self._last_written = None

    def _on_episodes(self) -> bool:
        self._write()
        return True

    def _on_training_end(self) -> None:
        if self._last_written != self._done():  # a run that ends on a line's episode has said it
            self._write()

    def _write(self) -> None:
        self._last_written = self._done()
        self.write(self.line())

    def line(self) -> str:
        unit, total = self.total
        done = self._done()
        parts = [f"{unit} {done}/{total} ({100 * min(done / total, 1):.0f}%)"]
        if unit == "timesteps":
            parts[0] += f", {self.n_episodes} episodes"
        metrics = self.evaluator.last_metrics if self.evaluator is not None else None
        if metrics is not None:
            parts.append(f"eval: {eval_summary(metrics)}")
        session = time.perf_counter() - self._start
        rate = (done - self._done_at_start) / session if session > 0 else 0.0
        eta = format_duration((total - done) / rate) if rate > 0 and done < total else "-"
        parts.append(f"{format_duration(self.wall_time)} elapsed, ETA {eta}")
        return " | ".join(parts)


def format_duration(seconds: float) -> str:
    """``3h05m``, ``4m10s``, ``12s``: durations of training read at a glance."""
    seconds = max(0, round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    if hours:
        return f"{hours}h{minutes:02d}m"
    return f"{minutes}m{secs:02d}s" if minutes else f"{secs}s"
