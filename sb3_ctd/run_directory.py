"""A run's directory: what it holds, where a run resumes from, and what is written before and
after training (``config.json``, the truncated logs of a resumed run).

A run lives in a directory: ``config.json`` (how it was made), ``progress.csv`` and ``tb/`` (SB3's
logs), ``eval.csv`` (the paper's metrics every ``eval_freq`` episodes), ``progress.log`` (a line
every ``progress_freq`` episodes), ``checkpoint/`` (model, replay and counts: what a resumed run
reads) and, once finished, ``model.zip`` and ``state.json``.
"""

from __future__ import annotations

import csv
import json
import platform
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecEnv

from sb3_ctd import __version__
from sb3_ctd.common.base import RecurrentMultiAgentAlgorithm
from sb3_ctd.common.callbacks import write_json_atomic
from sb3_ctd.registry.envs import resolve_env_id
from sb3_ctd.registry.loader import load_model
from sb3_ctd.registry.models import hyperparameters
from sb3_ctd.settings import FIELD, SettingsError, TrainSettings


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


def resume_point(settings: TrainSettings, run: dict[str, Any]) -> dict[str, Any] | TrainResult | None:
    """Where ``settings.out`` stands: None for a new run, the counts of the checkpoint to resume
    (or continue) from, or the result of a run already trained to the budget."""
    out = settings.out
    final, checkpoint = read_json(out / "state.json"), read_json(out / "checkpoint" / "state.json")
    if final is None and checkpoint is None:
        return None
    config = read_json(out / "config.json") or {}
    recorded = config.get("run") or {}
    run = json.loads(json.dumps(run))  # as recorded: tuples (a layout's cells) are lists there
    changed = [key for key in run if key != "budget" and recorded.get(key) != run[key]]
    unit, asked = settings.budget
    if unit not in recorded.get("budget", {}):
        changed.append("budget unit")
    if changed:
        raise SettingsError(
            f"{out} holds a run with other settings ({', '.join(changed)}); use another {FIELD}", "out"
        )
    have = (checkpoint if checkpoint is not None else final or {})[unit]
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
    return checkpoint


def read_json(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.exists() else None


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
    """Remove the logs of an earlier run in ``out`` and write ``config.json``: how the model was made."""
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("progress.csv", "eval.csv", "progress.log"):
        (out / stale).unlink(missing_ok=True)
    shutil.rmtree(out / "tb", ignore_errors=True)
    assert model.maze_config is not None  # set up with the model
    config = {
        "command": command,
        "versions": versions(),
        "run": run,
        "algorithm": type(model).__name__,
        "hyperparameters": hyperparameters(model),
        "env": {
            "id": resolve_env_id(run["env_id"]),
            "kwargs": run["env_kwargs"],
            "config": model.maze_config.to_dict(),
        },
        "torch_threads": th.get_num_threads(),
    }
    write_json_atomic(out / "config.json", config)


def record_budget(out: Path, run: dict[str, Any], command: str) -> None:
    """A run continued to another budget: ``config.json`` records it (and the command that asked),
    and the run is no longer finished until it reaches it."""
    config = read_json(out / "config.json") or {}
    if config.get("run", {}).get("budget") != run["budget"]:
        config["run"]["budget"] = run["budget"]
        config["command"] = command
        write_json_atomic(out / "config.json", config)
    (out / "state.json").unlink(missing_ok=True)


def resume_model(out: Path, env: VecEnv, done: dict[str, Any], seed: int) -> RecurrentMultiAgentAlgorithm:
    """The checkpointed model with its replay; the logs written after the checkpoint are dropped."""
    checkpoint = out / "checkpoint"
    try:
        model = load_model(checkpoint / "model.zip", env)
        model.load_replay_buffer(checkpoint / "replay.pkl")
    except (OSError, ValueError) as error:
        raise SettingsError(f"{checkpoint}: unreadable checkpoint ({error})") from error
    model.set_random_seed(seed)  # torch and the envs: a fresh stream, not the first run's again
    truncate_csv(out / "progress.csv", "time/total_timesteps", done["timesteps"])
    truncate_csv(out / "eval.csv", "episodes", done["episodes"])
    return model


def truncate_csv(path: Path, column: str, limit: float) -> None:
    """Drop the rows logged after the checkpoint a run resumes from (``column`` > ``limit``)."""
    if not path.exists() or path.stat().st_size == 0:
        return
    with path.open(newline="") as file:
        reader = csv.DictReader(file)
        fieldnames = reader.fieldnames or []
        rows = [row for row in reader if not row.get(column) or float(row[column]) <= limit]
    with path.open("w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=fieldnames)
        writer.writeheader()
        writer.writerows(rows)
