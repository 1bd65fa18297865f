"""Nothing lost: a run directory is the package's own (foreign files refused, never deleted), a
checkpoint is whole or absent (a kill between its renames, a full disk, a mixed checkpoint), every
setting is checked with its type before anything is written, ``--episodes`` is what runs, and bad
paths or corrupt run files are one line with exit status 2. docs/cli.md's "Reliability" table
names each test here."""

from __future__ import annotations

import errno
import importlib
import json
import os
import shutil
import signal
import zipfile
from pathlib import Path

import gymnasium as gym
import pytest
from stable_baselines3 import PPO

from sb3_ctd import IQL, training
from sb3_ctd import cli as cli_module
from sb3_ctd.cli import main
from sb3_ctd.common import callbacks, checkpoints
from sb3_ctd.common.checkpoints import file_digests
from sb3_ctd.registry.loader import load_model
from sb3_ctd.settings import SettingsError, TrainSettings


def argv(out: Path, *extra: str, episodes: int = 12, algo: str = "iql") -> list[str]:
    """A tiny run: 2 envs, an evaluation of 2 episodes every 6, a checkpoint every 4 episodes."""
    return [
        "train", algo, "--env", "SPBMaze-v0", "--seed", "0", "--out", str(out),
        "--episodes", str(episodes), "--n-envs", "2", "--eval-freq", "6", "--eval-episodes", "2",
        "--checkpoint-freq", "4", "--progress-freq", "0", "--log-interval", "6",
        "--hyperparams", "learning_starts=40", "batch_size=4", *extra,
    ]  # fmt: skip


def state(folder: Path) -> dict:
    return json.loads((folder / "state.json").read_text())


def tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` and its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


class Killed(BaseException):
    """A process killed there: no handler of the package runs (as with SIGKILL)."""


# ---------------------------------------------------------------------------- the run directory
def test_a_folder_of_foreign_files_is_refused_with_their_names_and_kept(tmp_path: Path, one_line_error):
    out = tmp_path / "d"
    (out / "tb").mkdir(parents=True)
    (out / "tb" / "notes.txt").write_text("mine")
    (out / "eval.csv").write_text("mine")
    before = tree(out)
    assert main(argv(out)) == 2
    assert f"{out} holds files sb3-ctd did not write (eval.csv, tb/notes.txt)" in one_line_error()
    assert tree(out) == before


def test_files_beside_a_runs_own_are_never_deleted(tmp_path: Path, monkeypatch, capsys):
    out = tmp_path / "run"
    evaluate_once = callbacks.CTDEvalCallback._on_episodes

    def killed_at_the_first_evaluation(self):
        raise Killed  # before the first checkpoint (every 4 episodes: the evaluation comes at 6)

    monkeypatch.setattr(checkpoints.EpisodeCheckpointCallback, "_on_episodes", lambda self: True)
    monkeypatch.setattr(callbacks.CTDEvalCallback, "_on_episodes", killed_at_the_first_evaluation)
    with pytest.raises(Killed):
        main(argv(out))
    assert not (out / "checkpoint").exists() and (out / "config.json").exists()
    (out / "notes.txt").write_text("mine")
    (out / "tb" / "notes.txt").write_text("mine")
    monkeypatch.setattr(callbacks.CTDEvalCallback, "_on_episodes", evaluate_once)
    assert main(argv(out)) == 0  # the same run starts again: its own logs go, nothing else
    assert (out / "notes.txt").read_text() == "mine" and (out / "tb" / "notes.txt").read_text() == "mine"
    assert [line.split(",")[0] for line in (out / "eval.csv").read_text().splitlines()] == [
        "episodes",
        "6",
        "12",
    ]
    assert len(list((out / "tb").glob("events.out.tfevents.*"))) == 1


def test_a_run_stopped_before_its_first_checkpoint_is_not_taken_over_by_another(
    tmp_path: Path, monkeypatch, one_line_error
):
    out = tmp_path / "run"

    def killed_at_the_first_checkpoint(self):
        raise Killed

    monkeypatch.setattr(checkpoints.EpisodeCheckpointCallback, "save", killed_at_the_first_checkpoint)
    with pytest.raises(Killed):
        main(argv(out))
    config = (out / "config.json").read_bytes()
    assert main(argv(out, algo="obl")) == 2
    assert f"{out} holds a run with other settings (algo)" in one_line_error()
    assert (out / "config.json").read_bytes() == config


def test_an_experiment_refuses_a_run_folder_of_foreign_files_before_any_run(tmp_path: Path, one_line_error):
    run = tmp_path / "ctd" / "iql" / "seed_0"
    run.mkdir(parents=True)
    (run / "notes.txt").write_text("mine")
    quick = ["--episodes", "8", "--seeds", "1", "--eval-freq", "4", "--eval-episodes", "2", "--n-envs", "2"]
    assert main(["experiment", "ctd", *quick, "--algos", "IQL", "--out", str(tmp_path / "ctd")]) == 2
    assert f"{run} holds files sb3-ctd did not write (notes.txt)" in one_line_error()
    assert tree(tmp_path) == {"ctd/iql/seed_0/notes.txt": b"mine"}


# ---------------------------------------------------------------------------- settings and their types
def test_integral_floats_of_integer_settings_are_integers(tmp_path: Path):
    settings = TrainSettings(
        algo="iql",
        env_id="SPBMaze-v0",
        seed=0,
        out=tmp_path / "run",
        episodes=16.0,
        n_envs=2.0,
        hyperparams={"batch_size": 16.0, "n_steps": 2.0, "buffer_size": 1e4, "learning_rate": 1},
    )
    assert (settings.episodes, settings.n_envs) == (16, 2) and type(settings.episodes) is int
    assert settings.hyperparams == {"batch_size": 16, "n_steps": 2, "buffer_size": 10_000, "learning_rate": 1}
    assert all(type(v) is int for v in settings.hyperparams.values())  # a float hyper-parameter stays


def test_integer_hyperparameters_given_as_floats_train_and_resume(tmp_path: Path, capsys):
    out = tmp_path / "run"
    floats = argv(out, "n_steps=2.0", "gradient_steps=1.0", episodes=16)
    floats[floats.index("batch_size=4")] = "batch_size=4.0"
    assert main(floats) == 0
    recorded = json.loads((out / "config.json").read_text())["run"]["hyperparams"]
    assert recorded == {"learning_starts": 40, "batch_size": 4, "n_steps": 2, "gradient_steps": 1}
    assert all(type(value) is int for value in recorded.values())  # 4, not 4.0
    capsys.readouterr()
    assert main(argv(out, "n_steps=2", "gradient_steps=1", episodes=16)) == 0  # the same run
    assert "already trained (16 episodes" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["gradient_steps=1.5"], "iql: hyper-parameter gradient_steps must be an integer, got 1.5"),
        (["n_steps=2.5"], "iql: hyper-parameter n_steps must be an integer, got 2.5"),
        (["batch_size=true"], "iql: hyper-parameter batch_size must be an integer, got True"),
    ],
)
def test_a_non_integral_integer_setting_is_one_line_before_anything_is_written(
    extra, message, tmp_path: Path, one_line_error
):
    out = tmp_path / "run"
    assert main(argv(out, *extra)) == 2
    assert message in one_line_error()
    assert not out.exists()


def test_a_fractional_integer_field_is_refused_by_the_check(tmp_path: Path):
    with pytest.raises(SettingsError, match=r"^episodes must be an integer, got 16\.5$"):
        TrainSettings(algo="iql", env_id="SPBMaze-v0", seed=0, out=tmp_path, episodes=16.5).check()


# ---------------------------------------------------------------------------- --episodes is what runs
def test_more_envs_than_episodes_are_refused(tmp_path: Path, one_line_error):
    out = tmp_path / "run"
    wide = argv(out, episodes=40)
    wide[wide.index("--n-envs") + 1] = "3000"
    assert main(wide) == 2
    assert "--n-envs must be <= the budget of 40 episodes, got 3000" in one_line_error()
    assert not out.exists()


def test_training_stops_at_the_step_its_last_episode_ends_and_a_resume_keeps_to_it(
    tmp_path: Path, monkeypatch, capsys
):
    counts: list[int] = []
    stop = training._StopTrainingOnEpisodes._on_episodes

    def remember(self):
        counts.append(self.n_episodes)
        return stop(self)

    monkeypatch.setattr(training._StopTrainingOnEpisodes, "_on_episodes", remember)
    out = tmp_path / "run"
    wide = argv(out, episodes=17)
    wide[wide.index("--n-envs") + 1] = "8"
    assert main(wide) == 0
    done = state(out)["episodes"]
    assert counts[-1] == done and counts[-2] < 17 <= done <= 17 + 7  # the step of the 17th, no later
    assert f"{done} episodes" in capsys.readouterr().out

    counts.clear()
    save = checkpoints.EpisodeCheckpointCallback._on_episodes

    def interrupted_after_the_first_checkpoint(self):
        save(self)
        raise KeyboardInterrupt

    resumed = tmp_path / "resumed"
    monkeypatch.setattr(
        checkpoints.EpisodeCheckpointCallback, "_on_episodes", interrupted_after_the_first_checkpoint
    )
    assert main(argv(resumed, episodes=23)) == 130
    monkeypatch.setattr(checkpoints.EpisodeCheckpointCallback, "_on_episodes", save)
    assert main(argv(resumed, episodes=23)) == 0
    assert counts[-2] < 23 <= counts[-1] == state(resumed)["episodes"] <= 24  # the total, not the rest again


# ---------------------------------------------------------------------------- bad paths and files
def test_an_out_that_is_a_file_or_under_one_is_one_line(tmp_path: Path, one_line_error):
    file = tmp_path / "f"
    file.write_text("mine")
    assert main(argv(file)) == 2
    assert f"{file} is a file, not a directory; use another --out" in one_line_error()
    assert main(argv(file / "sub")) == 2
    assert f"{file / 'sub'}: {file} is a file, so no directory can be made under it" in one_line_error()
    assert file.read_text() == "mine"


def test_an_unwritable_out_is_one_line_before_anything_is_built(tmp_path: Path, monkeypatch, one_line_error):
    locked = tmp_path / "locked"
    locked.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda path, mode: Path(path) != locked and real_access(path, mode))
    monkeypatch.setattr(IQL, "__init__", lambda *args, **kwargs: pytest.fail("built a model"))
    assert main(argv(locked / "run")) == 2
    assert f"{locked} is not writable; make it writable, or use another --out" in one_line_error()


def test_a_write_refused_mid_run_is_one_line_naming_the_path(tmp_path: Path, monkeypatch, one_line_error):
    out = tmp_path / "run"

    def refused(self, *args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied", str(out / "eval.csv"))

    monkeypatch.setattr(callbacks.CTDEvalCallback, "_on_episodes", refused)
    assert main(argv(out)) == 2
    err = one_line_error()
    assert f"{out / 'eval.csv'}: Permission denied; make it writable, or write elsewhere" in err
    kept = state(out / "checkpoint")["episodes"]  # the one before the failed write
    assert f"(the checkpoint at {kept} episodes in {out / 'checkpoint'} is kept)" in err


def test_a_full_disk_during_a_checkpoint_keeps_the_last_one_and_is_one_line(
    tmp_path: Path, monkeypatch, one_line_error, capsys
):
    out = tmp_path / "run"
    first = {}
    save_replay = IQL.save_replay_buffer

    def disk_full_after_the_first_checkpoint(self, path):
        if (out / "checkpoint").exists():
            first.update(tree(out / "checkpoint"))
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        save_replay(self, path)

    monkeypatch.setattr(IQL, "save_replay_buffer", disk_full_after_the_first_checkpoint)
    assert main(argv(out)) == 2
    err = one_line_error()
    kept = state(out / "checkpoint")
    assert f"{out / 'checkpoint.new' / 'replay.pkl'}: No space left on device; free some space" in err
    assert f"(the checkpoint at {kept['episodes']} episodes in {out / 'checkpoint'} is kept)" in err
    assert tree(out / "checkpoint") == first and not (out / "checkpoint.new").exists()
    assert kept["files"] == {k: v for k, v in file_digests(out / "checkpoint").items() if k != "state.json"}
    monkeypatch.setattr(IQL, "save_replay_buffer", save_replay)
    capsys.readouterr()
    assert main(argv(out)) == 0
    assert f"resuming from the checkpoint at {kept['episodes']} episodes" in capsys.readouterr().out


def test_analyze_refuses_an_out_that_is_a_file_before_analysing(tmp_path: Path, monkeypatch, one_line_error):
    report = importlib.import_module("sb3_ctd.analysis.report")
    monkeypatch.setattr(report, "analyze", lambda *args, **kwargs: pytest.fail("analysed first"))
    file = tmp_path / "f"
    file.write_text("mine")
    model = tmp_path / "model.zip"
    IQL("MlpLstmPolicy", gym.make("sb3_ctd/SPBMaze-v0")).save(model)
    assert main(["analyze", str(model), "--out", str(file)]) == 2
    assert f"{file} is a file, not a directory; use another --out" in one_line_error()


def test_any_command_writing_under_a_file_is_one_line(tmp_path: Path, one_line_error):
    file = tmp_path / "f"
    file.write_text("mine")
    assert main(["experiment", "heatmap", "--out", str(file / "maps")]) == 2
    assert (
        f"{file / 'maps'}: Not a directory; a file is in the way of a directory: move it" in one_line_error()
    )
    assert file.read_text() == "mine"


@pytest.mark.parametrize("name", ["config.json", "checkpoint/state.json", "state.json"])
def test_a_corrupt_run_file_is_one_line_naming_it_and_the_remedy(name, tmp_path: Path, one_line_error):
    out = tmp_path / "run"
    assert main(argv(out)) == 0
    (out / name).write_text('{"episodes": 1')  # cut short
    assert main(argv(out, episodes=24)) == 2
    err = one_line_error()
    assert f"{out / name}" in err and "corrupt, not JSON" in err
    remedy = {
        "config.json": "restore it, or use another --out",
        "checkpoint/state.json": f"delete {out / 'checkpoint'} to train the run again from the start",
        "state.json": "delete it: the same command then continues the run from its checkpoint",
    }
    assert remedy[name] in err


# ---------------------------------------------------------------------------- checkpoints: whole or absent
def test_a_kill_between_the_checkpoints_renames_resumes_from_the_last_whole_one(
    tmp_path: Path, monkeypatch, capsys
):
    out = tmp_path / "run"
    live = out / "checkpoint"
    rename = os.replace

    def killed_after_the_first_rename(src, dst):
        rename(src, dst)
        if Path(src) == live:  # the live checkpoint moved aside, the new one not yet in place
            raise Killed

    monkeypatch.setattr(os, "replace", killed_after_the_first_rename)
    with pytest.raises(Killed):
        main(argv(out, episodes=24))
    monkeypatch.setattr(os, "replace", rename)
    assert not live.exists()
    old, new = state(out / "checkpoint.old"), state(out / "checkpoint.new")
    assert old["episodes"] < new["episodes"]
    capsys.readouterr()
    assert main(argv(out, episodes=24)) == 0
    printed = capsys.readouterr().out
    assert f"{live} is missing (a save was cut short between its renames)" in printed
    assert f"resuming from the last whole checkpoint, {out / 'checkpoint.new'}" in printed
    assert f"resuming from the checkpoint at {new['episodes']} episodes" in printed
    assert {p.name for p in out.iterdir()} >= {"checkpoint", "model.zip"}
    assert not (out / "checkpoint.old").exists() and not (out / "checkpoint.new").exists()
    final = state(out)
    assert final["episodes"] >= 24
    assert load_model(out / "model.zip").num_timesteps == final["timesteps"] == state(live)["timesteps"]


def test_ctrl_c_or_sigterm_during_a_checkpoint_waits_for_it_to_be_written(
    tmp_path: Path, monkeypatch, capsys
):
    out = tmp_path / "run"
    save_replay = IQL.save_replay_buffer
    started: list[Path] = []
    written: list[Path] = []

    def signalled_while_saving(self, path):
        started.append(Path(path))
        os.kill(os.getpid(), signal.SIGTERM)  # what a scheduler sends; Ctrl-C's SIGINT acts the same
        save_replay(self, path)  # the interrupt waits: this file and the checkpoint are written whole
        written.append(Path(path))

    monkeypatch.setattr(IQL, "save_replay_buffer", signalled_while_saving)
    capsys.readouterr()
    assert main(argv(out, episodes=24)) == 130
    assert written == started  # every save went on, the one the signal arrived in too
    err = capsys.readouterr().err
    kept = state(out / "checkpoint")
    assert f"interrupted: checkpoint at {kept['episodes']} episodes saved" in err and "Traceback" not in err
    assert kept["files"] == {k: v for k, v in file_digests(out / "checkpoint").items() if k != "state.json"}


def test_a_kill_while_saving_the_final_model_leaves_none_and_the_same_command_finishes(
    tmp_path: Path, monkeypatch, capsys
):
    out = tmp_path / "run"
    save = IQL.save

    def killed_halfway(self, path, *args, **kwargs):
        if Path(path).name == "tmp-model.zip":  # the final model, not a checkpoint's
            Path(path).write_bytes(b"PK\x03\x04 half a zip")
            raise Killed
        save(self, path, *args, **kwargs)

    monkeypatch.setattr(IQL, "save", killed_halfway)
    with pytest.raises(Killed):
        main(argv(out))
    monkeypatch.setattr(IQL, "save", save)
    assert not (out / "model.zip").exists() and not (out / "state.json").exists()
    done = state(out / "checkpoint")
    assert done["episodes"] >= 12  # the budget is trained: only the final files are missing
    capsys.readouterr()
    assert main(argv(out)) == 0
    assert f"resuming from the checkpoint at {done['episodes']} episodes" in capsys.readouterr().out
    assert state(out)["timesteps"] == done["timesteps"] == load_model(out / "model.zip").num_timesteps
    assert not (out / "tmp-model.zip").exists()


def test_a_mixed_checkpoint_falls_back_to_the_whole_one_beside_it(tmp_path: Path, capsys):
    out = tmp_path / "run"
    assert main(argv(out)) == 0
    earlier = tmp_path / "at_12"
    shutil.copytree(out / "checkpoint", earlier)
    assert main(argv(out, episodes=24)) == 0
    live = out / "checkpoint"
    shutil.copy(earlier / "model.zip", live / "model.zip")  # a model of 12 episodes, a state of 24
    shutil.copytree(earlier, out / "checkpoint.old")
    capsys.readouterr()
    assert main(argv(out, episodes=30)) == 0
    printed = capsys.readouterr().out
    assert (
        f"{live / 'model.zip'} is not the file its state.json lists (a mixed or damaged checkpoint)"
        in printed
    )
    assert f"resuming from the last whole checkpoint, {out / 'checkpoint.old'}" in printed
    assert f"resuming from the checkpoint at {state(earlier)['episodes']} episodes" in printed
    final = state(out)
    assert load_model(out / "model.zip").num_timesteps == final["timesteps"] and final["episodes"] >= 30


def test_a_mixed_checkpoint_with_none_whole_beside_it_is_one_line(tmp_path: Path, one_line_error):
    out = tmp_path / "run"
    assert main(argv(out)) == 0
    replay = out / "checkpoint" / "replay.pkl"
    replay.write_bytes(replay.read_bytes()[:-10])
    before = tree(out)
    assert main(argv(out, episodes=24)) == 2
    err = one_line_error()
    assert f"{replay} is not the file its state.json lists (a mixed or damaged checkpoint)" in err
    assert f"no whole checkpoint is beside it; delete {out / 'checkpoint'} to train the run again" in err
    assert tree(out) == before


def test_a_checkpoint_lists_the_digest_of_each_file(tmp_path: Path):
    out = tmp_path / "run"
    assert main(argv(out)) == 0
    listed = state(out / "checkpoint")["files"]
    assert set(listed) == {"model.zip", "replay.pkl"}
    assert listed == {k: v for k, v in file_digests(out / "checkpoint").items() if k != "state.json"}


# ---------------------------------------------------------------------------- what the messages say
def test_a_ppo_zip_is_named_as_a_stable_baselines3_model(tmp_path: Path, one_line_error):
    path = tmp_path / "ppo.zip"
    PPO("MlpPolicy", "CartPole-v1", n_steps=64, batch_size=32).save(path)
    assert main(["evaluate", str(path), "--env", "SPBMaze-v0"]) == 2
    assert f"{path}: a Stable-Baselines3 model, not an sb3-ctd model" in one_line_error()


def test_a_zip_with_a_bad_crc_is_named_corrupt(tmp_path: Path, one_line_error):
    path = tmp_path / "iql.zip"
    IQL("MlpLstmPolicy", gym.make("sb3_ctd/SPBMaze-v0")).save(path)
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as archive:
        member = archive.getinfo("policy.pth")
    assert member.compress_type == zipfile.ZIP_STORED  # its bytes are the file's: one flips its CRC
    data[member.header_offset + 30 + len(member.filename) + len(member.extra) + 100] ^= 0xFF
    path.write_bytes(bytes(data))
    assert main(["evaluate", str(path), "--env", "SPBMaze-v0"]) == 2
    err = one_line_error()
    assert f"{path}: a corrupt model file (Bad CRC-32 for file 'policy.pth')" in err and "zip-file" not in err


def test_an_experiments_usage_names_the_sb3_ctd_command(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["experiment", "heatmap", "--bogus"])
    assert exit_.value.code == 2
    assert capsys.readouterr().err.startswith("usage: sb3-ctd experiment heatmap ")


@pytest.mark.parametrize("where", ["the parser", "an experiment's imports"])
def test_ctrl_c_outside_training_exits_130_without_a_traceback(where, monkeypatch, capsys):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    if where == "the parser":
        monkeypatch.setattr(cli_module, "build_parser", interrupted)
    else:
        monkeypatch.setattr(importlib, "import_module", interrupted)
    assert main(["experiment", "heatmap"]) == 130
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sb3-ctd: interrupted") and "Traceback" not in err


def test_a_torn_last_row_of_eval_csv_does_not_survive_a_resume(tmp_path: Path):
    out = tmp_path / "run"
    assert main(argv(out)) == 0
    with (out / "eval.csv").open("a") as file:
        file.write("1")  # a row cut short by a kill: no newline, most fields missing
    assert main(argv(out, episodes=18)) == 0
    header, *rows = [line.split(",") for line in (out / "eval.csv").read_text().splitlines()]
    assert len(rows) == 3 and all(len(row) == len(header) and "" not in row[:3] for row in rows)
    assert [int(row[0]) for row in rows] == sorted({int(row[0]) for row in rows}) and rows[0][0] == "6"


def test_ctrl_c_while_the_package_loads_exits_130_without_a_traceback(monkeypatch, capsys):
    """The console script imports the command line inside its ``try``: an interrupt while Python
    loads torch and the learners is one line too."""
    import sys

    import sb3_ctd_cli

    class Interrupted:
        def find_spec(self, name, path=None, target=None):
            if name == "sb3_ctd.cli":
                raise KeyboardInterrupt
            return None

    monkeypatch.delitem(sys.modules, "sb3_ctd.cli")
    monkeypatch.setattr(sys, "meta_path", [Interrupted(), *sys.meta_path])
    assert sb3_ctd_cli.main() == 130
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sb3-ctd: interrupted") and "Traceback" not in err
