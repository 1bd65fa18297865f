"""The sb3-ctd command end to end on tiny budgets: train (files, resume, no retraining), evaluate,
experiment, and one-line errors with exit status 2."""

from __future__ import annotations

import csv
import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from sb3_ctd.cli import main, parse_kwargs
from sb3_ctd.common import callbacks

TINY = ["--hyperparams", "learning_starts=60", "batch_size=4", "--n-envs", "2", "--log-interval", "6"]


def train_argv(out: Path, *extra: str, algo: str = "iql", episodes: int = 24) -> list[str]:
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
        "3",
        "--checkpoint-freq",
        "8",
        *TINY,
        *extra,
    ]


def rows(path: Path) -> list[dict[str, str]]:
    with path.open() as file:
        return list(csv.DictReader(file))


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sb3-ctd: error: "), err
    assert "Traceback" not in err
    return err


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "iql"
    assert main(train_argv(out)) == 0
    return out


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
    assert config["command"].startswith("sb3-ctd train iql --env SPBMaze-v0")
    assert {"sb3_ctd", "torch", "stable_baselines3", "gymnasium"} <= set(config["versions"])
    assert config["run"]["seed"] == 0 and config["run"]["budget"] == {"episodes": 24}
    assert config["algorithm"] == "IQL"
    hyper = config["hyperparameters"]
    assert hyper["learning_starts"] == 60 and hyper["batch_size"] == 4  # overrides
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


def test_a_finished_run_is_not_retrained(trained: Path, capsys):
    before = (trained / "model.zip").stat().st_mtime_ns
    capsys.readouterr()
    assert main(train_argv(trained)) == 0
    assert "already trained (24 episodes" in capsys.readouterr().out
    assert (trained / "model.zip").stat().st_mtime_ns == before


def test_other_settings_in_the_same_directory_are_refused(trained: Path, capsys):
    argv = train_argv(trained)
    argv[argv.index("--seed") + 1] = "1"
    assert main(argv) == 2
    assert "other settings (seed)" in one_line_error(capsys)


def test_an_interrupted_run_resumes_from_its_checkpoint(tmp_path: Path, monkeypatch, capsys):
    out = tmp_path / "run"
    save = callbacks.EpisodeCheckpointCallback._on_episodes

    def crash_after_first_checkpoint(self):
        save(self)
        raise KeyboardInterrupt  # the process dies right after writing the checkpoint

    monkeypatch.setattr(callbacks.EpisodeCheckpointCallback, "_on_episodes", crash_after_first_checkpoint)
    capsys.readouterr()
    assert main(train_argv(out)) == 130
    checkpoint = json.loads((out / "checkpoint" / "state.json").read_text())
    assert checkpoint["episodes"] >= 8 and not (out / "model.zip").exists()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"checkpoint at {checkpoint['episodes']} episodes saved in {out / 'checkpoint'}" in err
    assert err.rstrip().endswith(f"resume with: {shlex.join(['sb3-ctd', *train_argv(out)])}")
    monkeypatch.setattr(callbacks.EpisodeCheckpointCallback, "_on_episodes", save)

    capsys.readouterr()
    assert main(train_argv(out)) == 0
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


def test_a_timestep_budget(tmp_path: Path):
    argv = train_argv(tmp_path / "run")
    at = argv.index("--episodes")
    argv[at : at + 2] = ["--timesteps", "300"]
    assert main(argv) == 0
    state = json.loads((tmp_path / "run" / "state.json").read_text())
    assert 300 <= state["timesteps"] < 302


def test_ir_algorithm_trains_on_the_ir_maze(tmp_path: Path):
    assert main(train_argv(tmp_path / "ir", algo="iql_ir", episodes=4)) == 0
    config = json.loads((tmp_path / "ir" / "config.json").read_text())
    assert config["env"]["config"]["use_intermediate_reward"] is True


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
        (["evaluate", "missing.zip", "--env", "SPBMaze-v0"], "no such model file"),
    ],
)
def test_user_errors_are_one_line_and_exit_2(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert message in one_line_error(capsys)
    assert not (tmp_path / "x").exists()


def test_models_that_do_not_fit_are_one_line_errors(trained: Path, tmp_path: Path, capsys):
    model = str(trained / "model.zip")
    assert main(["evaluate", model, "--env", "sb3_ctd/MPBMaze-v0"]) == 2
    assert "Observation spaces do not match" in one_line_error(capsys)
    corrupt = tmp_path / "corrupt.zip"
    corrupt.write_bytes(b"PK\x03\x04 but nothing else")
    assert main(["evaluate", str(corrupt), "--env", "SPBMaze-v0"]) == 2
    assert "not a readable SB3 model file" in one_line_error(capsys)


def test_parse_kwargs_reads_json_values():
    parsed = parse_kwargs(["noise=0.3", "use_intermediate_reward=true", "name=perfect", "xs=[1, 2]"], "--x")
    assert parsed == {"noise": 0.3, "use_intermediate_reward": True, "name": "perfect", "xs": [1, 2]}


def test_experiment_heatmap(tmp_path: Path):
    assert main(["experiment", "heatmap", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "mi_heatmap.png").read_bytes()[:4] == b"\x89PNG"
    assert json.loads((tmp_path / "mi_heatmap.json").read_text())["mazes"]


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
