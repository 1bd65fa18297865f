"""A run's directory: what it holds, where a run resumes from, and what is written before and
after training (``config.json``, the truncated logs of a resumed run).

A run lives in a directory: ``config.json`` (how it was made), ``progress.csv`` and ``tb/`` (SB3's
logs), ``eval.csv`` (the paper's metrics every ``eval_freq`` episodes), ``progress.log`` (a line
every ``progress_freq`` episodes), ``checkpoint/`` (model, replay and counts: what a resumed run
reads) and, once finished, ``model.zip`` and ``state.json``.

The directory is the package's own: ``config.json`` marks it. A run starts only in a new or empty
directory or in one that holds a run of the same settings; a directory holding anything else is
refused, naming what it holds, and nothing the package did not write is ever deleted or
overwritten (files put beside a run's own are left alone). A bad path, an unreadable run file or a
failed write is a :class:`~sb3_ctd.settings.SettingsError`: one line naming the path and the remedy.
"""

from __future__ import annotations

import csv
import errno
import json
import os
import platform
import shutil
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecEnv

from sb3_ctd import __version__
from sb3_ctd.common.base import RecurrentMultiAgentAlgorithm
from sb3_ctd.common.checkpoints import NEW_SUFFIX, OLD_SUFFIX, file_digests, write_json_atomic
from sb3_ctd.registry.envs import resolve_env_id
from sb3_ctd.registry.loader import load_model
from sb3_ctd.registry.models import hyperparameters
from sb3_ctd.settings import FIELD, SettingsError, TrainSettings

#: The logs a run writes beside ``config.json``, removed when a run starts again from scratch.
LOG_FILES = ("progress.csv", "eval.csv", "progress.log")
#: SB3's TensorBoard event files in ``tb/`` (the only files of ``tb/`` a fresh start removes).
TB_EVENTS = "events.out.tfevents.*"
#: How many of a directory's foreign files an error names.
SHOWN_FILES = 3


@dataclass(frozen=True)
class TrainResult:
    """What :func:`~sb3_ctd.training.train_run` left in ``out``.

    :param trained: False when the directory was already trained to the budget.
    """

    out: Path
    algorithm: str
    episodes: int
    timesteps: int
    wall_time_s: float
    trained: bool


@dataclass(frozen=True)
class Checkpoint:
    """A whole checkpoint of a run: what a resumed run starts from.

    :param path: its folder: the run's ``checkpoint``, or the ``checkpoint.new`` or
        ``checkpoint.old`` left beside it by a save cut short.
    :param note: why the run's ``checkpoint`` was passed over for this one (None if it was not).
    """

    path: Path
    episodes: int
    timesteps: int
    wall_time_s: float
    note: str | None = None


def check_output_dir(path: Path, writable: bool = True) -> None:
    """A :class:`SettingsError` naming the ``out`` setting unless ``path`` is a directory or one
    can be made there (no file on the way), and, if ``writable``, the nearest existing one is
    writable."""
    field = "out"
    if path.exists() and not path.is_dir():
        raise SettingsError(f"{path} is a file, not a directory; use another {FIELD}", field)
    existing = path
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise SettingsError(
            f"{path}: {existing} is a file, so no directory can be made under it; use another {FIELD}", field
        )
    if writable and not os.access(existing, os.W_OK | os.X_OK):
        raise SettingsError(f"{existing} is not writable; make it writable, or use another {FIELD}", field)


def run_config(out: Path) -> dict[str, Any] | None:
    """The ``config.json`` of the run in ``out``; None for a new or empty directory.

    :raises SettingsError: ``out`` is a file (or under one), holds files sb3-ctd did not write
        (naming the first of them), or its ``config.json`` is not one of a run.
    """
    check_output_dir(out, writable=False)
    if not out.exists() or not any(out.iterdir()):
        return None
    path = out / "config.json"
    if not path.is_file():
        found = sorted(str(file.relative_to(out)) for file in out.rglob("*") if not file.is_dir())
        found = found or sorted(f"{folder.name}/" for folder in out.iterdir())
        shown = ", ".join(found[:SHOWN_FILES]) + (
            f" and {len(found) - SHOWN_FILES} more" if len(found) > SHOWN_FILES else ""
        )
        raise SettingsError(
            f"{out} holds files sb3-ctd did not write ({shown}); use a new or empty {FIELD}", "out"
        )
    config = read_json(path, f"restore it, or use another {FIELD}")
    if config is None or not isinstance(config.get("run"), dict):
        raise SettingsError(f"{path} is not the config of an sb3-ctd run; use a new or empty {FIELD}", "out")
    return config


def resume_point(settings: TrainSettings, run: dict[str, Any]) -> Checkpoint | TrainResult | None:
    """Where ``settings.out`` stands: None for a new run (or one stopped before its first
    checkpoint: it starts again), the checkpoint to resume (or continue) from, or the result of a
    run already trained to the budget. Nothing is written.

    :raises SettingsError: the directory cannot hold this run (:func:`run_config`, another run's
        settings, a larger budget done, a damaged checkpoint with none whole beside it, a path
        that cannot be written).
    """
    out = settings.out
    config = run_config(out)
    if config is None:
        check_output_dir(out)
        return None
    recorded = config["run"]
    run = json.loads(json.dumps(run))  # as recorded: tuples (a layout's cells) are lists there
    changed = [key for key in run if key != "budget" and recorded.get(key) != run[key]]
    unit, asked = settings.budget
    if unit not in recorded.get("budget", {}):
        changed.append("budget unit")
    if changed:
        raise SettingsError(
            f"{out} holds a run with other settings ({', '.join(changed)}); use another {FIELD}", "out"
        )
    final_path = out / "state.json"
    final = read_json(final_path, "delete it: the same command then continues the run from its checkpoint")
    checkpoint = find_checkpoint(out)
    if checkpoint is not None:
        have = getattr(checkpoint, unit)
    elif final is not None:
        have = final[unit]
    else:  # stopped before its first checkpoint: it starts again
        check_output_dir(out)
        return None
    # a run stopped by its stop rule is finished for any budget (the rule is part of the run)
    solved = final is not None and final.get("solved", False) and final[unit] == have
    if final is not None and (solved or recorded["budget"][unit] <= asked <= have):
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
            f"{out} holds a run of {have} {unit}, more than the {asked} asked; use another {FIELD}", "out"
        )
    if checkpoint is None:
        raise SettingsError(
            f"{out} holds a finished run without a checkpoint to continue from; use another {FIELD}", "out"
        )
    check_output_dir(out)
    return checkpoint


def read_json(path: Path, remedy: str) -> dict[str, Any] | None:
    """The JSON object in ``path``; None if there is no such file.

    :param remedy: what the user can do about a file that is not a JSON object (the error says it).
    """
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except ValueError as error:  # not JSON, or not text
        raise SettingsError(f"{path}: corrupt, not JSON ({error}); {remedy}", "out") from error
    if not isinstance(data, dict):
        raise SettingsError(f"{path}: corrupt, not a JSON object; {remedy}", "out")
    return data


def find_checkpoint(out: Path) -> Checkpoint | None:
    """The checkpoint the run in ``out`` resumes from: ``out/checkpoint`` if it is whole, else
    the newest whole one a save cut short left beside it (with a :attr:`Checkpoint.note`
    saying why); None if the run has none (a run stopped during its first save has none).

    :raises SettingsError: ``out/checkpoint`` is damaged and no whole one is beside it.
    """
    live = out / "checkpoint"
    checkpoint, problem = _whole_checkpoint(live)
    if checkpoint is not None:
        return checkpoint
    beside = [_whole_checkpoint(live.with_name(live.name + suffix))[0] for suffix in (NEW_SUFFIX, OLD_SUFFIX)]
    whole = [other for other in beside if other is not None]
    if whole:
        newest = max(whole, key=lambda other: other.timesteps)
        return replace(newest, note=f"{problem}; resuming from the last whole checkpoint, {newest.path}")
    if live.exists():
        raise SettingsError(
            f"{problem}, and no whole checkpoint is beside it; delete {live} to train the run again "
            f"from the start, or use another {FIELD}",
            "out",
        )
    return None


def _whole_checkpoint(folder: Path) -> tuple[Checkpoint | None, str]:
    """The checkpoint in ``folder`` if it is whole (its ``state.json``, written last, reads and
    every file it lists has the digest it records), else None and what is wrong with it."""
    path = folder / "state.json"
    if not folder.exists():
        return None, f"{folder} is missing (a save was cut short between its renames)"
    try:
        state = json.loads(path.read_text())
    except FileNotFoundError:
        return None, f"{folder} has no state.json (a save was cut short)"
    except ValueError as error:
        return None, f"{path} is corrupt, not JSON ({error})"
    if not isinstance(state, dict) or not {"episodes", "timesteps", "wall_time_s"} <= set(state):
        return None, f"{path} is not the state of a checkpoint"
    listed = state.get("files", {})  # checkpoints of sb3-ctd 0.1.0 list none: nothing to check
    found = file_digests(folder) if listed else {}
    for name, digest in listed.items():
        if found.get(name) != digest:
            return (
                None,
                f"{folder / name} is not the file its state.json lists (a mixed or damaged checkpoint)",
            )
    return Checkpoint(folder, state["episodes"], state["timesteps"], state["wall_time_s"]), ""


def file_error(error: OSError, out: Path | None = None) -> SettingsError:
    """The one line of a failed file operation: the path, the reason and the remedy, and for a
    run directory ``out`` the checkpoint that stays (a failed save leaves the last one whole)."""
    path = error.filename if error.filename is not None else out
    if error.errno in (errno.ENOSPC, errno.EDQUOT):
        remedy = "free some space, then run the same command again"
    elif error.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        remedy = "make it writable, or write elsewhere"
    elif error.errno in (errno.EEXIST, errno.ENOTDIR):  # a directory to make, a file there
        remedy = "a file is in the way of a directory: move it, or write elsewhere"
    else:
        remedy = "check the path, or write elsewhere"
    kept = ""
    if out is not None:
        try:
            checkpoint = find_checkpoint(out)
        except (SettingsError, OSError):  # the error is the failed write's, not the checkpoint's
            checkpoint = None
        if checkpoint is not None:
            kept = f" (the checkpoint at {checkpoint.episodes} episodes in {checkpoint.path} is kept)"
    return SettingsError(f"{path}: {error.strerror or error}; {remedy}{kept}")


def versions() -> dict[str, str]:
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


def start_directory(
    out: Path, model: RecurrentMultiAgentAlgorithm, run: dict[str, Any], command: str
) -> None:
    """Write ``config.json`` (how the model was made) in ``out``, after removing the logs of a run
    of the same settings stopped before its first checkpoint (:data:`LOG_FILES` and ``tb/``'s
    event files, nothing else)."""
    out.mkdir(parents=True, exist_ok=True)
    for stale in LOG_FILES:
        (out / stale).unlink(missing_ok=True)
    for events in (out / "tb").glob(TB_EVENTS):
        events.unlink()
    config = {
        "command": command,
        "versions": versions(),
        "run": run,
        "algorithm": type(model).__name__,
        "hyperparameters": hyperparameters(model),
        "env": {
            "id": resolve_env_id(run["env_id"]),
            "kwargs": run["env_kwargs"],
            "config": model.env_identity.to_dict(),
        },
        "torch_threads": th.get_num_threads(),
    }
    write_json_atomic(out / "config.json", config)


def record_budget(out: Path, run: dict[str, Any], command: str) -> None:
    """A run continued to another budget: ``config.json`` records it (and the command that asked),
    and the run is no longer finished until it reaches it."""
    config = run_config(out)
    assert config is not None  # a resumed run's
    if config["run"].get("budget") != run["budget"]:
        config["run"]["budget"] = run["budget"]
        config["command"] = command
        write_json_atomic(out / "config.json", config)
    (out / "state.json").unlink(missing_ok=True)


def resume_model(out: Path, env: VecEnv, checkpoint: Checkpoint, seed: int) -> RecurrentMultiAgentAlgorithm:
    """The model of ``checkpoint`` with its replay; a checkpoint found beside ``out/checkpoint``
    (:func:`find_checkpoint`) first takes its place, and the logs written after it are dropped."""
    live = out / "checkpoint"
    if checkpoint.path != live:
        if live.exists():
            shutil.rmtree(live)  # the damaged one the checkpoint was found instead of
        os.replace(checkpoint.path, live)
    try:
        model = load_model(live / "model.zip", env)
        model.load_replay_buffer(live / "replay.pkl")
    except (OSError, ValueError) as error:
        raise SettingsError(
            f"{live}: unreadable checkpoint ({error}); delete it to train the run again from the start, "
            f"or use another {FIELD}",
            "out",
        ) from error
    model.set_random_seed(seed)  # torch and the envs: a fresh stream, not the first run's again
    truncate_csv(out / "progress.csv", "time/total_timesteps", checkpoint.timesteps)
    truncate_csv(out / "eval.csv", "episodes", checkpoint.episodes)
    return model


def truncate_csv(path: Path, column: str, limit: float) -> None:
    """Drop the rows logged after the checkpoint a run resumes from (``column`` > ``limit``) and a
    torn last row (a write cut short: the file does not end with a newline, or the row lacks
    fields)."""
    if not path.exists() or path.stat().st_size == 0:
        return
    text = path.read_text()
    lines = text.splitlines(keepends=True)
    if not text.endswith("\n"):
        lines = lines[:-1]
    reader = csv.DictReader(lines)
    if reader.fieldnames is None:  # the header itself was torn
        path.unlink()
        return
    rows = [
        row
        for row in reader
        if None not in row.values()
        and None not in row
        and (not row.get(column) or float(row[column]) <= limit)
    ]
    with path.open("w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=reader.fieldnames)
        writer.writeheader()
        writer.writerows(rows)
