"""The sb3-ctd command end to end on tiny budgets: train (files, resume, no retraining, budgets,
progress), evaluate, the experiment commands (up-front checks, --quick marked as a smoke run), and
one-line errors with exit status 2 that name the flag."""

from __future__ import annotations

import csv
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sb3_ctd.cli import main, parse_kwargs
from sb3_ctd.common import checkpoints
from sb3_ctd.experiments import ctd
from sb3_ctd.experiments.runner import QUICK_NOTE


def train_argv(out: Path, *extra: str, algo: str = "iql", episodes: int = 12) -> list[str]:
    """A tiny run: 2 envs, evaluations of 2 episodes every 6, a checkpoint every 8 episodes."""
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
        "--checkpoint-freq",
        "8",
        "--progress-freq",
        "6",
        "--log-interval",
        "6",
        "--hyperparams",
        "learning_starts=40",
        "batch_size=4",
        *extra,
    ]


def rows(path: Path) -> list[dict[str, str]]:
    with path.open() as file:
        return list(csv.DictReader(file))


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "iql"
    assert main(train_argv(out, episodes=24)) == 0
    return out


# ---------------------------------------------------------------------------- train: the files
def test_train_writes_every_file(trained: Path):
    assert {p.name for p in trained.iterdir()} == {
        "model.zip",
        "config.json",
        "progress.csv",
        "eval.csv",
        "tb",
        "state.json",
        "progress.log",
        "checkpoint",
    }  # the final checkpoint stays: a larger budget continues from it
    assert any(p.name.startswith("events.out.tfevents") for p in (trained / "tb").iterdir())
    config = json.loads((trained / "config.json").read_text())
    assert config["command"] == shlex.join(["sb3-ctd", *train_argv(trained, episodes=24)])
    assert {"sb3_ctd", "torch", "stable_baselines3", "gymnasium"} <= set(config["versions"])
    assert config["run"] == {  # what a directory resumes only with (0.1.0's keys)
        "algo": "iql",
        "env_id": "SPBMaze-v0",
        "env_kwargs": {},
        "hyperparams": {"learning_starts": 40, "batch_size": 4},
        "seed": 0,
        "n_envs": 2,
        "budget": {"episodes": 24},
        "eval_freq": 6,
        "eval_episodes": 2,
    }
    assert config["algorithm"] == "IQL"
    hyper = config["hyperparameters"]
    assert hyper["learning_starts"] == 40 and hyper["batch_size"] == 4  # overrides
    assert hyper["gamma"] == 0.99 and hyper["exploration_decay"] == 1e-5  # defaults
    assert config["env"]["id"] == "sb3_ctd/SPBMaze-v0" and config["env"]["config"]["sender_length"] == 8
    assert config["torch_threads"] == 1
    state = json.loads((trained / "state.json").read_text())
    assert state["finished"] and state["episodes"] == 24
    evaluations = rows(trained / "eval.csv")
    assert [int(r["episodes"]) for r in evaluations] == [6, 12, 18, 24]
    assert {"steps_to_booth", "booth_visits/booth", "train_return_mean", "wall_time_s"} <= set(evaluations[0])
    progress = rows(trained / "progress.csv")
    assert {"train/loss", "eval/mean_return", "rollout/exploration_rate"} <= set(progress[0])


def test_progress_lines_go_to_stdout_and_the_log_file(tmp_path: Path, capsys):
    assert main(train_argv(tmp_path / "run")) == 0
    printed = [line for line in capsys.readouterr().out.splitlines() if line.startswith("episodes")]
    logged = (tmp_path / "run" / "progress.log").read_text().splitlines()
    assert logged == printed
    assert [line.split()[1] for line in logged] == ["6/12", "12/12"]  # the end's line once (a491ac9)
    assert "(100%) | eval: return" in logged[-1] and "elapsed, ETA" in logged[-1]


def test_the_progress_bar_counts_episodes_to_100_percent(tmp_path: Path, capsys):
    assert main([*train_argv(tmp_path / "run"), "--progress"]) == 0
    err = capsys.readouterr().err
    assert "100%" in err and "12/12" in err


def test_train_takes_a_label_and_records_the_name(tmp_path: Path):
    assert main(train_argv(tmp_path / "run", algo="IQL+IR", episodes=4)) == 0
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["run"]["algo"] == "iql_ir"  # and the algorithm's env override is applied
    assert config["env"]["config"]["use_intermediate_reward"] is True


# ---------------------------------------------------------------------------- train: resume and budgets
def test_a_finished_run_is_not_retrained(trained: Path, capsys):
    before = (trained / "model.zip").stat().st_mtime_ns
    capsys.readouterr()
    assert main(train_argv(trained, episodes=24)) == 0
    assert "already trained (24 episodes" in capsys.readouterr().out
    assert (trained / "model.zip").stat().st_mtime_ns == before


def test_other_settings_in_the_same_directory_are_refused(trained: Path, one_line_error):
    argv = train_argv(trained, episodes=24)
    argv[argv.index("--seed") + 1] = "1"
    assert main(argv) == 2
    err = one_line_error()
    assert "other settings (seed)" in err and err.rstrip().endswith("use another --out")


def test_an_interrupted_run_resumes_from_its_checkpoint(tmp_path: Path, monkeypatch, capsys):
    out = tmp_path / "run"
    save = checkpoints.EpisodeCheckpointCallback._on_episodes

    def crash_after_first_checkpoint(self):
        save(self)
        raise KeyboardInterrupt  # the process dies right after writing the checkpoint

    monkeypatch.setattr(checkpoints.EpisodeCheckpointCallback, "_on_episodes", crash_after_first_checkpoint)
    argv = train_argv(out, episodes=24)
    capsys.readouterr()
    assert main(argv) == 130
    checkpoint = json.loads((out / "checkpoint" / "state.json").read_text())
    assert checkpoint["episodes"] >= 8 and not (out / "model.zip").exists()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"checkpoint at {checkpoint['episodes']} episodes saved in {out / 'checkpoint'}" in err
    assert err.rstrip().endswith(f"resume with: {shlex.join(['sb3-ctd', *argv])}")
    monkeypatch.setattr(checkpoints.EpisodeCheckpointCallback, "_on_episodes", save)

    capsys.readouterr()
    assert main(argv) == 0
    assert f"resuming from the checkpoint at {checkpoint['episodes']} episodes" in capsys.readouterr().out
    state = json.loads((out / "state.json").read_text())
    assert state["finished"] and 24 <= state["episodes"] <= 25  # the remaining budget, not 24 more
    assert state["timesteps"] > checkpoint["timesteps"]
    assert state["wall_time_s"] >= checkpoint["wall_time_s"]
    episodes = [int(r["episodes"]) for r in rows(out / "eval.csv")]
    assert episodes == sorted(set(episodes)) and episodes[0] == 6 and episodes[-1] >= 24
    steps = [int(r["time/total_timesteps"]) for r in rows(out / "progress.csv")]
    assert steps == sorted(steps) and steps[0] <= checkpoint["timesteps"]  # the first part's rows kept
    final_checkpoint = json.loads((out / "checkpoint" / "state.json").read_text())
    assert final_checkpoint["episodes"] == state["episodes"]  # what a larger budget continues from


def _start_and_stop(argv: list[str], *started: Path, signum: int = signal.SIGTERM) -> int:
    """Start ``sb3-ctd ARGV`` in a background process (SIGINT ignored, as under ``nohup ... &``),
    send ``signum`` once every path of ``started`` exists, and return its exit status."""
    process = subprocess.Popen(
        [sys.executable, "-m", "sb3_ctd", *argv],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    deadline = time.monotonic() + 120
    while not all(p.exists() for p in started) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    process.send_signal(signum)
    _, err = process.communicate(timeout=120)
    assert b"Traceback" not in err, err.decode()
    return process.returncode


def test_sigterm_stops_a_run_as_ctrl_c_does_and_it_resumes(tmp_path: Path):
    out = tmp_path / "run"
    argv = train_argv(out, episodes=100_000)
    assert _start_and_stop(argv, out / "eval.csv") == 130
    checkpoint = json.loads((out / "checkpoint" / "state.json").read_text())
    assert 6 <= checkpoint["episodes"] < 100_000 and not (out / "model.zip").exists()
    argv[argv.index("--episodes") + 1] = str(checkpoint["episodes"] + 4)
    assert main(argv) == 0
    assert json.loads((out / "state.json").read_text())["episodes"] >= checkpoint["episodes"] + 4


def test_sigterm_to_an_experiment_stops_its_workers_with_their_checkpoints(tmp_path: Path):
    argv = [
        "experiment", "layouts", "--only", "seed-3", "--algos", "iql", "--seeds", "2",
        "--episodes", "100000", "--workers", "2", "--n-envs", "2", "--out", str(tmp_path),
    ]  # fmt: skip
    runs = [tmp_path / "dev" / "seed-3" / "iql" / f"seed_{seed}" for seed in (0, 1)]
    assert _start_and_stop(argv, *(run / "eval.csv" for run in runs)) == 130  # both workers training
    for run in runs:
        assert json.loads((run / "checkpoint" / "state.json").read_text())["episodes"] > 0


def test_a_timestep_budget(tmp_path: Path):
    argv = train_argv(tmp_path / "run")
    at = argv.index("--episodes")
    argv[at : at + 2] = ["--timesteps", "300"]
    assert main(argv) == 0
    state = json.loads((tmp_path / "run" / "state.json").read_text())
    assert 300 <= state["timesteps"] < 302


def test_a_larger_budget_continues_a_finished_run(tmp_path: Path, capsys):
    out = tmp_path / "run"
    assert main(train_argv(out)) == 0
    assert main(train_argv(out, episodes=24)) == 0
    assert "resuming from the checkpoint at 12 episodes" in capsys.readouterr().out
    state = json.loads((out / "state.json").read_text())
    assert state["finished"] and 24 <= state["episodes"] <= 25
    assert [int(r["episodes"]) for r in rows(out / "eval.csv")] == [6, 12, 18, 24]
    assert json.loads((out / "config.json").read_text())["run"]["budget"] == {"episodes": 24}
    assert main(train_argv(out, episodes=24)) == 0
    assert "already trained (24 episodes" in capsys.readouterr().out


def test_a_smaller_budget_or_other_settings_are_refused(tmp_path: Path, capsys, one_line_error):
    out = tmp_path / "run"
    assert main(train_argv(out, episodes=12)) == 0
    capsys.readouterr()
    assert main(train_argv(out, episodes=6)) == 2
    assert "holds a run of 12 episodes, more than the 6 asked" in one_line_error()
    argv = train_argv(out, episodes=24)
    argv[argv.index("--n-envs") + 1] = "3"
    assert main(argv) == 2
    assert "other settings (n_envs)" in one_line_error()


# ---------------------------------------------------------------------------- evaluate
def test_evaluate_prints_json_and_a_table(trained: Path, capsys):
    capsys.readouterr()
    argv = ["evaluate", str(trained / "model.zip"), "--env", "sb3_ctd/SPBMaze-v0", "--episodes", "4"]
    assert main([*argv, "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["n_episodes"] == 4 and metrics["optimal_steps_to_booth"] == 3
    assert set(metrics["sender_policy_at_booth"]) == {"up", "down"}
    assert main(argv) == 0
    table = capsys.readouterr().out
    assert "steps_to_booth" in table and "booth_visits/booth" in table


def test_models_that_do_not_fit_are_one_line_errors(trained: Path, tmp_path: Path, one_line_error):
    model = str(trained / "model.zip")
    assert main(["evaluate", model, "--env", "sb3_ctd/MPBMaze-v0"]) == 2
    assert "Observation spaces do not match" in one_line_error()
    corrupt = tmp_path / "corrupt.zip"
    corrupt.write_bytes(b"PK\x03\x04 but nothing else")
    assert main(["evaluate", str(corrupt), "--env", "SPBMaze-v0"]) == 2
    assert "not a readable SB3 model file" in one_line_error()


# ---------------------------------------------------------------------------- one-line errors
@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["train", "dqn", "--env", "SPBMaze-v0", "--seed", "0", "--out", "x"], "unknown algorithm 'dqn'"),
        (["train", "iql", "--env", "Nope-v0", "--seed", "0", "--out", "x"], "unknown env id 'Nope-v0'"),
        (
            ["train", "iql", "--env", "MPBMaze-v0", "--env-kwargs", "noise=2", "--seed", "0", "--out", "x"],
            "noise must be in [0, 1]",
        ),
        (
            ["train", "iql", "--env", "SPBMaze-v0", "--env-kwargs", "noise", "--seed", "0", "--out", "x"],
            "key=value",
        ),
        (
            ["train", "iql", "--env", "SPBMaze-v0", "--hyperparams", "gama=0.9", "--seed", "0", "--out", "x"],
            "iql: unknown hyper-parameter 'gama' (did you mean gamma?)",
        ),
        (
            ["train", "iql_ir", "--env", "SPBMaze-v0", "--env-kwargs", "use_intermediate_reward=false"]
            + ["--seed", "0", "--out", "x"],
            "iql_ir trains with use_intermediate_reward=True",
        ),
        (
            ["train", "iql", "--env", "SPBMaze-v0", "--n-envs", "0", "--seed", "0", "--out", "x"],
            "--n-envs must be >= 1, got 0",  # the training layer names the field, the CLI its flag
        ),
        (
            ["train", "iql", "--env", "SPBMaze-v0", "--timesteps", "0", "--seed", "0", "--out", "x"],
            "--timesteps must be >= 1, got 0",
        ),
        (["evaluate", "missing.zip", "--env", "SPBMaze-v0"], "no such model file"),
    ],
)
def test_user_errors_are_one_line_and_exit_2(argv, message, one_line_error, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert message in one_line_error()
    assert not (tmp_path / "x").exists()


def test_parse_kwargs_reads_json_values():
    parsed = parse_kwargs(["noise=0.3", "use_intermediate_reward=true", "name=perfect", "xs=[1, 2]"], "--x")
    assert parsed == {"noise": 0.3, "use_intermediate_reward": True, "name": "perfect", "xs": [1, 2]}


def test_python_dash_m_runs_the_same_command():
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "sb3_ctd"]
    bad = [*command, "train", "nope", "--env", "SPBMaze-v0", "--seed", "0", "--out", "x"]
    done = subprocess.run(bad, env=env, capture_output=True, text=True)
    assert done.returncode == 2
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("sb3-ctd: error: unknown algorithm 'nope'; known: iql")
    helped = subprocess.run([*command, "--help"], env=env, capture_output=True, text=True)
    assert helped.returncode == 0 and "train" in helped.stdout and "experiment" in helped.stdout


# ---------------------------------------------------------------------------- experiments
def test_experiment_heatmap(tmp_path: Path):
    assert main(["experiment", "heatmap", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "mi_heatmap.png").read_bytes()[:4] == b"\x89PNG"
    assert json.loads((tmp_path / "mi_heatmap.json").read_text())["mazes"]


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
def test_experiment_misuse_is_one_line_before_any_run(extra, message, tmp_path: Path, one_line_error):
    out = tmp_path / "booths"
    argv = ["experiment", "booths", "--episodes", "16", "--eval-freq", "4", "--seeds", "1", "--noises", "0.5"]
    argv += ["--out", str(out)]
    assert main([*argv, *extra]) == 2
    assert message in one_line_error()
    assert not out.exists()  # no worker started


def test_unknown_algorithms_of_an_experiment_are_one_line(one_line_error):
    assert main(["experiment", "ctd", "--algos", "ctdl", "dqn"]) == 2
    assert "--algos: unknown algorithm 'dqn'" in one_line_error()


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
