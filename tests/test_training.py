"""The training layer without a command line: train_run on settings, its eval seeds, crash and
Ctrl-C safety, settings errors that name the field, logger keys, the experiments' job runner and
status lines, one vocabulary of algorithm names, and clear errors for foreign files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from stable_baselines3 import DQN
from stable_baselines3.common import logger as sb3_logger

from sb3_ctd import CTDL, IQL
from sb3_ctd.common import callbacks
from sb3_ctd.common.callbacks import LOGGER_KEY_LENGTH, logger_metrics
from sb3_ctd.common.evaluation import evaluate
from sb3_ctd.experiments import ctd, runner
from sb3_ctd.experiments.runner import TrainJob, run_jobs
from sb3_ctd.registry import algorithms as registry
from sb3_ctd.registry.loader import load_model
from sb3_ctd.settings import SettingsError
from sb3_ctd.training import derive_seed, train_run


# ---------------------------------------------------------------------------- layering
def test_the_training_layer_imports_neither_the_cli_nor_the_experiments():
    code = (
        "import sys, importlib.util\n"
        "import sb3_ctd.training, sb3_ctd.registry, sb3_ctd.settings\n"
        "assert not [m for m in sys.modules if m.startswith(('sb3_ctd.cli', 'sb3_ctd.experiments'))]\n"
        "import sb3_ctd.experiments.runner\n"
        "assert 'sb3_ctd.cli' not in sys.modules\n"
        "assert importlib.util.find_spec('sb3_ctd.experiments.registry') is None\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_train_run_is_the_train_command_without_a_command_line(tmp_path: Path, tiny_settings):
    result = train_run(tiny_settings(tmp_path / "run"), echo=False)
    assert result.trained and result.algorithm == "IQL" and result.episodes == 12
    assert {"model.zip", "config.json", "eval.csv", "state.json", "checkpoint"} <= {
        p.name for p in (tmp_path / "run").iterdir()
    }
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["command"].startswith("sb3-ctd train iql --env SPBMaze-v0 --episodes 12 --seed 0")
    assert config["run"]["hyperparams"] == {"learning_starts": 40, "batch_size": 4}
    again = train_run(tiny_settings(tmp_path / "run"), echo=False)
    assert not again.trained and again.episodes == 12


def test_the_evaluations_use_the_runs_own_eval_seed(tmp_path: Path, monkeypatch, tiny_settings):
    seeds: list[int | None] = []
    init = callbacks.CTDEvalCallback.__init__

    def remember_seed(self, *args, **kwargs):
        init(self, *args, **kwargs)
        seeds.append(self.seed)

    monkeypatch.setattr(callbacks.CTDEvalCallback, "__init__", remember_seed)
    for seed in (0, 1):
        train_run(tiny_settings(tmp_path / str(seed), seed=seed, episodes=2), echo=False)
    assert seeds == [derive_seed(0, 1), derive_seed(1, 1)]  # not the goals of another seed's training


# ---------------------------------------------------------------------------- the stop rule
def test_a_solved_run_stops_and_stays_finished(tmp_path: Path, monkeypatch, tiny_settings):
    monkeypatch.setattr(callbacks, "STOP_RETURN", -10.0)  # every evaluation holds it
    out = tmp_path / "run"
    result = train_run(tiny_settings(out, episodes=60, eval_freq=4, stop_when_solved=2), echo=False)
    rows = (out / "eval.csv").read_text().splitlines()[1:]
    assert result.trained and len(rows) == 2 and 8 <= result.episodes < 60
    state = json.loads((out / "state.json").read_text())
    assert state["solved"] and json.loads((out / "config.json").read_text())["run"]["stop_when_solved"] == 2
    assert "solved at" in (out / "progress.log").read_text()
    again = train_run(tiny_settings(out, episodes=60, eval_freq=4, stop_when_solved=2), echo=False)
    assert not again.trained and again.episodes == result.episodes  # finished: not trained again


def test_an_unsolved_run_trains_to_its_budget(tmp_path: Path, monkeypatch, tiny_settings):
    monkeypatch.setattr(callbacks, "STOP_RETURN", 10.0)  # no evaluation holds it
    out = tmp_path / "run"
    result = train_run(tiny_settings(out, episodes=12, eval_freq=4, stop_when_solved=1), echo=False)
    assert result.episodes >= 12 and not json.loads((out / "state.json").read_text())["solved"]


def test_the_solved_streak_counts_the_last_evaluations_in_a_row():
    assert callbacks.solved_streak([1.0, 0.2, 0.96, 1.0]) == 2
    assert callbacks.solved_streak([0.96, float("nan")]) == 0
    assert callbacks.solved_streak([]) == 0
    with pytest.raises(ValueError, match="n_evals"):
        callbacks.StopTrainingOnSolved(0)


def test_a_run_without_the_stop_rule_records_none(tmp_path: Path, tiny_settings):
    """0.1.0's run directories have no stop rule in their config: runs without one match them."""
    assert "stop_when_solved" not in tiny_settings(tmp_path).run()
    assert tiny_settings(tmp_path, stop_when_solved=3).run()["stop_when_solved"] == 3


# ---------------------------------------------------------------------------- crash safety
def test_a_crash_saves_a_checkpoint_before_it_propagates(tmp_path: Path, monkeypatch, tiny_settings):
    evaluate_once = callbacks.CTDEvalCallback._on_episodes

    def crash_at_the_second_evaluation(self):
        if self.n_episodes >= 12:
            raise RuntimeError("boom")
        return evaluate_once(self)

    monkeypatch.setattr(callbacks.CTDEvalCallback, "_on_episodes", crash_at_the_second_evaluation)
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="boom"):
        train_run(tiny_settings(out, episodes=18), echo=False)
    state = json.loads((out / "checkpoint" / "state.json").read_text())
    # checkpoint_freq is 100: only the crash saved it (the crashing step's episodes may be left out)
    assert state["episodes"] >= 10 and state["timesteps"] >= 200
    assert (out / "checkpoint" / "replay.pkl").stat().st_size > 0
    assert "failed at" in (out / "progress.log").read_text()
    monkeypatch.setattr(callbacks.CTDEvalCallback, "_on_episodes", evaluate_once)
    result = train_run(tiny_settings(out, episodes=18), echo=False)
    assert result.trained and result.episodes >= 18


def test_a_bad_setting_is_a_settings_error_naming_the_field_before_anything_is_written(
    tmp_path: Path, tiny_settings
):
    with pytest.raises(SettingsError, match="^n_envs must be >= 1, got 0$") as error:
        train_run(tiny_settings(tmp_path / "run", n_envs=0), echo=False)
    assert error.value.field == "n_envs"  # the command line shows it as --n-envs
    assert not (tmp_path / "run").exists()


# ---------------------------------------------------------------------------- logger keys
def _live_channel_evaluate(*args, **kwargs):
    """``evaluate`` as if the channel were live for both goals (an untrained sender rarely is)."""
    metrics = evaluate(*args, **kwargs)
    metrics["sender_policy_at_booth"] = {goal: [1 / 7] * 7 for goal in ("up", "down")}
    return metrics


def _truncated(key: str) -> tuple[str, str]:
    """The (tag, key) pair SB3's ``HumanOutputFormat`` keeps of ``key``."""
    tag = key[: key.find("/") + 1] if key.find("/") > 0 else ""
    rest = "   " + key[len(tag) :] if tag else key
    return tag, rest[: LOGGER_KEY_LENGTH - 3] + "..." if len(rest) > LOGGER_KEY_LENGTH else rest


def test_training_with_verbose_1_prints_every_evaluation_key(
    tmp_path: Path, monkeypatch, capsys, tiny_settings
):
    monkeypatch.setattr(callbacks, "evaluate", _live_channel_evaluate)
    recorded: list[str] = []
    record = sb3_logger.Logger.record

    def spy(self, key, value, exclude=None):
        recorded.append(key)
        record(self, key, value, exclude)

    monkeypatch.setattr(sb3_logger.Logger, "record", spy)
    train_run(tiny_settings(tmp_path / "run"), verbose=1, echo=False)  # sb3-ctd train -v
    out = capsys.readouterr().out
    assert "booth_pi/down/hint_up" in out and "booth_pi/down/hint_down" in out
    keys = set(recorded)
    assert {"eval/booth_pi/up/hint_down", "eval/visits/booth", "train/loss"} <= keys
    assert len({_truncated(key) for key in keys}) == len(keys)


def test_logger_keys_of_every_metric_are_distinct_within_36_characters():
    metrics = {
        "mean_return": 0.0,
        "booth_visits": {
            "perfect": 1.0,
            "a very long booth name one": 2.0,
            "a very long booth name two": 3.0,
        },
        "sender_policy_at_booth": {"up": [1 / 7] * 7, "down": None},
    }
    keys = list(logger_metrics(metrics))
    assert all(len(key) <= LOGGER_KEY_LENGTH for key in keys)
    assert len({_truncated(key) for key in keys}) == len(keys) == 1 + 3 + 14
    assert "eval/booth_pi/down/hint_up" in keys  # present with None: the CSV columns stay fixed


# ---------------------------------------------------------------------------- the experiments' runner
def test_an_experiment_reports_each_job_and_its_status(tmp_path: Path, monkeypatch, capsys, tiny_settings):
    monkeypatch.setattr(runner, "STATUS_EVERY", 0.05)

    def no_pool(*args, **kwargs):
        raise AssertionError("one worker runs the jobs in this process")

    monkeypatch.setattr(runner, "ProcessPoolExecutor", no_pool)
    jobs = [TrainJob(**vars(tiny_settings(tmp_path / f"seed_{s}", seed=s)), label="IQL") for s in (0, 1)]
    results = run_jobs(jobs, workers=1)
    assert [r.episodes for r in results] == [12, 12]
    out = capsys.readouterr().out
    assert "[1/2] IQL seed 0 done" in out and "[2/2] IQL seed 1 done" in out
    assert "[0/2 done]" in out and "of the episodes" in out and "ETA" in out


# ---------------------------------------------------------------------------- algorithm names
def test_names_and_labels_are_one_vocabulary():
    assert [registry.canonical_name(n) for n in ("IQL+IR", "iql_ir", "Iql_Ir", "iql+ir")] == ["iql_ir"] * 4
    assert registry.label("ctdl") == "CTDL" and registry.label("obl_ir") == "OBL+IR"
    with pytest.raises(ValueError, match="already registered"):
        registry.register_algorithm("IQL", registry.AlgorithmSpec(IQL, "other"))
    args = ctd.build_parser().parse_args(["--algos", "ctdl", "IQL+IR", "obl", "--seeds", "1"])
    jobs = ctd.jobs_for(args, args.algos)
    assert [(j.label, j.algo, j.out.parent.name) for j in jobs] == [
        ("CTDL", "ctdl", "ctdl"),
        ("IQL+IR", "iql_ir", "iql_ir"),
        ("OBL", "obl", "obl"),
    ]


# ---------------------------------------------------------------------------- bad files
def test_loading_another_libraries_model_names_its_algorithm(tmp_path: Path):
    path = tmp_path / "dqn.zip"
    DQN("MlpPolicy", "CartPole-v1", learning_starts=0).save(path)
    with pytest.raises(ValueError, match="a DQN model, not a CTDL model"):
        CTDL.load(path)
    with pytest.raises(ValueError, match="a DQN model, not an sb3-ctd model"):
        load_model(path)


def test_a_corrupt_replay_file_is_a_value_error_naming_it(tmp_path: Path):
    model = IQL("MlpLstmPolicy", "sb3_ctd/SPBMaze-v0")
    path = tmp_path / "replay.pkl"
    path.write_bytes(b"\x80\x05 this is not a pickle")
    with pytest.raises(ValueError, match=f"{path}: not a readable replay buffer file"):
        model.load_replay_buffer(path)
