"""What the command line and the programmatic training tell a user: train_run without argv, crash
and Ctrl-C safety, larger budgets, logger keys, up-front checks of experiments, progress, one
vocabulary of algorithm names, clear errors for foreign files, and --quick marked as a smoke run."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
from stable_baselines3 import DQN
from stable_baselines3.common import logger as sb3_logger

from sb3_ctd import CTDL, IQL, registry
from sb3_ctd.cli import main
from sb3_ctd.common import callbacks
from sb3_ctd.common.callbacks import LOGGER_KEY_LENGTH, logger_metrics
from sb3_ctd.common.evaluation import evaluate
from sb3_ctd.experiments import ctd, runner
from sb3_ctd.experiments.runner import QUICK_NOTE, TrainJob, run_jobs
from sb3_ctd.training import SettingsError, TrainSettings, derive_seed, train_run

HYPER = {"learning_starts": 40, "batch_size": 4}


def tiny(out: Path, **overrides) -> TrainSettings:
    settings = {
        "algo": "iql",
        "env_id": "SPBMaze-v0",
        "seed": 0,
        "out": out,
        "episodes": 12,
        "hyperparams": HYPER,
        "n_envs": 2,
        "eval_freq": 6,
        "eval_episodes": 2,
        "checkpoint_freq": 100,
        "progress_freq": 6,
        **overrides,
    }
    return TrainSettings(**settings)


def train_argv(out: Path, *extra: str, algo: str = "iql", episodes: int = 12) -> list[str]:
    return [
        "train",
        algo,
        "--env",
        "SPBMaze-v0",
        "--episodes",
        str(episodes),
        "--seed",
        "0",
        "--out",
        str(out),
        "--eval-freq",
        "6",
        "--eval-episodes",
        "2",
        "--n-envs",
        "2",
        "--progress-freq",
        "6",
        "--hyperparams",
        "learning_starts=40",
        "batch_size=4",
        *extra,
    ]


def eval_numbers(out: Path) -> list[dict[str, str]]:
    """``eval.csv`` without its wall-clock column (the only one two identical runs differ in)."""
    with (out / "eval.csv").open() as file:
        return [{k: v for k, v in row.items() if k != "wall_time_s"} for row in csv.DictReader(file)]


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sb3-ctd: error: "), err
    return err


# ---------------------------------------------------------------------------- layering
def test_the_training_layer_imports_neither_the_cli_nor_the_experiments():
    code = (
        "import sys, importlib.util\n"
        "import sb3_ctd.training, sb3_ctd.registry\n"
        "assert not [m for m in sys.modules if m.startswith(('sb3_ctd.cli', 'sb3_ctd.experiments'))]\n"
        "import sb3_ctd.experiments.runner\n"
        "assert 'sb3_ctd.cli' not in sys.modules\n"
        "assert importlib.util.find_spec('sb3_ctd.experiments.registry') is None\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_train_run_is_the_train_command_without_a_command_line(tmp_path: Path):
    result = train_run(tiny(tmp_path / "run"), echo=False)
    assert result.trained and result.algorithm == "IQL" and result.episodes == 12
    assert {"model.zip", "config.json", "eval.csv", "state.json", "checkpoint"} <= {
        p.name for p in (tmp_path / "run").iterdir()
    }
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["command"].startswith("sb3-ctd train iql --env SPBMaze-v0 --episodes 12 --seed 0")
    assert config["run"]["hyperparams"] == HYPER
    again = train_run(tiny(tmp_path / "run"), echo=False)
    assert not again.trained and again.episodes == 12


def test_the_evaluations_use_the_runs_own_eval_seed(tmp_path: Path, monkeypatch):
    seeds: list[int | None] = []
    init = callbacks.CTDEvalCallback.__init__

    def remember_seed(self, *args, **kwargs):
        init(self, *args, **kwargs)
        seeds.append(self.seed)

    monkeypatch.setattr(callbacks.CTDEvalCallback, "__init__", remember_seed)
    for seed in (0, 1):
        train_run(tiny(tmp_path / str(seed), seed=seed, episodes=2), echo=False)
    assert seeds == [derive_seed(0, 1), derive_seed(1, 1)]  # not the goals of another seed's training


# ---------------------------------------------------------------------------- crash safety
def test_a_crash_saves_a_checkpoint_before_it_propagates(tmp_path: Path, monkeypatch):
    evaluate_once = callbacks.CTDEvalCallback._on_episodes

    def crash_at_the_second_evaluation(self):
        if self.n_episodes >= 12:
            raise RuntimeError("boom")
        return evaluate_once(self)

    monkeypatch.setattr(callbacks.CTDEvalCallback, "_on_episodes", crash_at_the_second_evaluation)
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="boom"):
        train_run(tiny(out, episodes=18), echo=False)
    state = json.loads((out / "checkpoint" / "state.json").read_text())
    # checkpoint_freq is 100: only the crash saved it (the crashing step's episodes may be left out)
    assert state["episodes"] >= 10 and state["timesteps"] >= 200
    assert (out / "checkpoint" / "replay.pkl").stat().st_size > 0
    assert "failed at" in (out / "progress.log").read_text()
    monkeypatch.setattr(callbacks.CTDEvalCallback, "_on_episodes", evaluate_once)
    result = train_run(tiny(out, episodes=18), echo=False)
    assert result.trained and result.episodes >= 18


def test_a_larger_budget_continues_a_finished_run(tmp_path: Path, capsys):
    out = tmp_path / "run"
    assert main(train_argv(out)) == 0
    assert main(train_argv(out, episodes=24)) == 0
    assert "resuming from the checkpoint at 12 episodes" in capsys.readouterr().out
    state = json.loads((out / "state.json").read_text())
    assert state["finished"] and 24 <= state["episodes"] <= 25
    assert [int(r["episodes"]) for r in eval_numbers(out)] == [6, 12, 18, 24]
    assert json.loads((out / "config.json").read_text())["run"]["budget"] == {"episodes": 24}
    assert main(train_argv(out, episodes=24)) == 0
    assert "already trained (24 episodes" in capsys.readouterr().out


def test_a_smaller_budget_or_other_settings_are_refused(tmp_path: Path, capsys):
    out = tmp_path / "run"
    assert main(train_argv(out, episodes=12)) == 0
    capsys.readouterr()
    assert main(train_argv(out, episodes=6)) == 2
    assert "holds a run of 12 episodes, more than the 6 asked" in one_line_error(capsys)
    argv = train_argv(out, episodes=24)
    argv[argv.index("--n-envs") + 1] = "3"
    assert main(argv) == 2
    assert "other settings (n_envs)" in one_line_error(capsys)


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


def test_training_with_verbose_1_prints_every_evaluation_key(tmp_path: Path, monkeypatch, capsys):
    monkeypatch.setattr(callbacks, "evaluate", _live_channel_evaluate)
    recorded: list[str] = []
    record = sb3_logger.Logger.record

    def spy(self, key, value, exclude=None):
        recorded.append(key)
        record(self, key, value, exclude)

    monkeypatch.setattr(sb3_logger.Logger, "record", spy)
    assert main([*train_argv(tmp_path / "run"), "-v"]) == 0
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


# ---------------------------------------------------------------------------- experiment misuse
@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (
            ["--hyperparams", "learning_rat=1"],
            "unknown hyper-parameter 'learning_rat' (did you mean learning_rate?)",
        ),
        (["--hyperparams", "batch_size=abc"], "hyper-parameter batch_size must be a number, got 'abc'"),
        (["--seeds", "0"], "--seeds must be >= 1"),
        (["--episodes", "-3"], "--episodes must be >= 1, got -3"),
        (["--noises", "2.0"], "noise must be in [0, 1]"),
        (["--workers", "0"], "--workers must be >= 1"),
        (["--eval-freq", "0"], "--eval-freq must be in [1, 16]"),
    ],
)
def test_experiment_misuse_is_one_line_before_any_run(extra, message, tmp_path: Path, capsys):
    out = tmp_path / "booths"
    argv = ["experiment", "booths", "--episodes", "16", "--eval-freq", "4", "--seeds", "1", "--noises", "0.5"]
    argv += ["--out", str(out)]
    assert main([*argv, *extra]) == 2
    assert message in one_line_error(capsys)
    assert not out.exists()  # no worker started


def test_unknown_algorithms_of_an_experiment_are_one_line(capsys):
    assert main(["experiment", "ctd", "--algos", "ctdl", "dqn"]) == 2
    assert "--algos: unknown algorithm 'dqn'" in one_line_error(capsys)


# ---------------------------------------------------------------------------- progress
def test_the_progress_bar_counts_episodes_to_100_percent(tmp_path: Path, capsys):
    assert main([*train_argv(tmp_path / "run"), "--progress"]) == 0
    err = capsys.readouterr().err
    assert "100%" in err and "12/12" in err


def test_progress_lines_go_to_stdout_and_the_log_file(tmp_path: Path, capsys):
    assert main(train_argv(tmp_path / "run")) == 0
    printed = [line for line in capsys.readouterr().out.splitlines() if line.startswith("episodes")]
    logged = (tmp_path / "run" / "progress.log").read_text().splitlines()
    assert logged == printed
    assert [line.split()[1] for line in logged] == ["6/12", "12/12", "12/12"]  # and at the end
    assert "(100%) | eval: return" in logged[-1] and "elapsed, ETA" in logged[-1]


def test_an_experiment_reports_each_job_and_its_status(tmp_path: Path, monkeypatch, capsys):
    monkeypatch.setattr(runner, "STATUS_EVERY", 0.05)
    jobs = [TrainJob(**vars(tiny(tmp_path / f"seed_{s}", seed=s)), label="IQL") for s in (0, 1)]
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


def test_train_takes_a_label_and_records_the_name(tmp_path: Path):
    assert main(train_argv(tmp_path / "run", algo="IQL+IR", episodes=4)) == 0
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["run"]["algo"] == "iql_ir" and config["env"]["config"]["use_intermediate_reward"]


# ---------------------------------------------------------------------------- bad files
def test_loading_another_libraries_model_names_its_algorithm(tmp_path: Path):
    path = tmp_path / "dqn.zip"
    DQN("MlpPolicy", "CartPole-v1", learning_starts=0).save(path)
    with pytest.raises(ValueError, match="a DQN model, not a CTDL model"):
        CTDL.load(path)
    with pytest.raises(ValueError, match="a DQN model, not an sb3-ctd model"):
        registry.load_model(path)


def test_a_corrupt_replay_file_is_a_value_error_naming_it(tmp_path: Path):
    model = IQL("MlpLstmPolicy", "sb3_ctd/SPBMaze-v0")
    path = tmp_path / "replay.pkl"
    path.write_bytes(b"\x80\x05 this is not a pickle")
    with pytest.raises(ValueError, match=f"{path}: not a readable replay buffer file"):
        model.load_replay_buffer(path)


# ---------------------------------------------------------------------------- --quick
def test_quick_figures_and_results_say_they_are_smoke_runs(tmp_path: Path, monkeypatch):
    titles: list[str] = []
    save = ctd.plotting.save

    def remember_title(fig, path):
        titles.append(fig._suptitle.get_text())
        return save(fig, path)

    monkeypatch.setattr(ctd.plotting, "save", remember_title)
    out = tmp_path / "ctd"
    quick = ["--quick", "--episodes", "8", "--seeds", "1", "--eval-episodes", "2", "--n-envs", "2"]
    assert main(["experiment", "ctd", *quick, "--algos", "IQL", "--out", str(out)]) == 0
    assert titles and titles[0].endswith(QUICK_NOTE)
    assert json.loads((out / "ctd.json").read_text())["quick"] is True
    titles.clear()
    slow = ["--episodes", "8", "--seeds", "1", "--eval-freq", "4", "--eval-episodes", "2", "--n-envs", "2"]
    assert main(["experiment", "ctd", *slow, "--algos", "IQL", "--out", str(tmp_path / "full")]) == 0
    assert QUICK_NOTE not in titles[0]
    assert json.loads((tmp_path / "full" / "ctd.json").read_text())["quick"] is False


def test_a_bad_setting_is_a_settings_error_before_anything_is_written(tmp_path: Path):
    with pytest.raises(SettingsError, match="--n-envs must be >= 1, got 0"):
        train_run(tiny(tmp_path / "run", n_envs=0), echo=False)
    assert not (tmp_path / "run").exists()
