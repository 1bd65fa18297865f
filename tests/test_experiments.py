"""Each experiment command end to end with --quick on a tiny budget: data, summary and figure."""

import csv
import json

import numpy as np
import pytest

from sb3_ctd.cli import main
from sb3_ctd.experiments.policy_at_booth import probe_sender_policy, shortest_path
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import Maze
from sb3_ctd.training import SettingsError

# one worker: the runs train in the test process, without a worker's start-up
TINY = ["--quick", "--episodes", "16", "--seeds", "1", "--eval-episodes", "2", "--n-envs", "2"]
TINY += ["--workers", "1"]


def _png(path):
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def eval_rows(run):
    """A run directory's ``eval.csv``, numbers parsed (an empty cell, a metric not reached, is None:
    what the result files write for it)."""
    with (run / "eval.csv").open() as file:
        return [
            {k: None if v in ("", "None") else float(v) for k, v in row.items()}
            for row in csv.DictReader(file)
        ]


def test_ctd_experiment(tmp_path):
    out = tmp_path / "ctd"
    assert main(["experiment", "ctd", *TINY, "--algos", "CTDL", "IQL", "--out", str(out)]) == 0
    _png(out / "ctd.png")
    result = json.loads((out / "ctd.json").read_text())
    assert result["optimal_steps_to_booth"] == 3
    assert result["seeds"] == [0]
    assert set(result["summary"]) == {"CTDL", "IQL"}
    curves = result["curves"]
    for run, label in (("ctdl", "CTDL"), ("iql", "IQL")):
        rows = eval_rows(out / run / "seed_0")
        assert len(rows) >= 2 and (out / run / "seed_0" / "model.zip").exists()
        # the summary and the curves are the run's own evaluations
        final = result["summary"][label]["seeds"]["0"]["final"]
        assert final["episodes"] == rows[-1]["episodes"]
        assert 16 - 3 <= final["episodes"] <= 16 + 2  # the last evaluation (every 3 episodes in --quick)
        for metric in ("steps_to_booth", "channel_live_fraction"):
            assert final[metric] == rows[-1][metric]
            assert curves[label][metric][0] == [row[metric] for row in rows]
    assert curves["episodes"] == [row["episodes"] for row in eval_rows(out / "ctdl" / "seed_0")]


def test_policy_at_booth_experiment_reuses_runs(tmp_path):
    out = tmp_path / "ctd"
    args = ["experiment", "policy-at-booth", *TINY, "--algos", "CTDL", "OBL+IR", "--out", str(out)]
    assert main(args) == 0
    first = (out / "ctdl" / "seed_0" / "model.zip").stat().st_mtime
    assert main(args) == 0  # finished runs are not retrained
    assert (out / "ctdl" / "seed_0" / "model.zip").stat().st_mtime == first
    _png(out / "policy_at_booth.png")
    result = json.loads((out / "policy_at_booth.json").read_text())
    assert result["command"].startswith("sb3-ctd experiment policy-at-booth --quick")
    summary = result["summary"]
    for label in ("CTDL", "OBL+IR"):
        assert sum(summary[label]["mean"]) == pytest.approx(1.0, abs=1e-5)
        per_goal = summary[label]["per_seed"]["0"]
        assert set(per_goal) == {"up", "down"}
        # one seed: the bars are its distribution averaged over the two goals
        by_goal = np.array(
            [[per_goal[goal][action] for action in result["actions"]] for goal in ("up", "down")]
        )
        np.testing.assert_allclose(summary[label]["mean"], by_goal.mean(axis=0), rtol=1e-6)


def test_booths_experiment(tmp_path):
    out = tmp_path / "booths"
    assert main(["experiment", "booths", *TINY, "--noises", "0.5", "--out", str(out)]) == 0
    _png(out / "booths.png")
    result = json.loads((out / "booths.json").read_text())
    assert result["command"].startswith("sb3-ctd experiment booths --quick")
    assert result["booths"] == ["perfect", "costly", "noisy"]
    _png(out / "booth_curves.png")
    assert result["curves"] == str(out / "booth_curves.png")
    for reward, run in (("task", "obl"), ("IR", "obl_ir"), ("MI", "ctdl")):
        summary = result["summary"][f"{reward}@0.5"]
        visits = summary["mean_visits"]
        # one seed: its visits over the last 10% of its evaluations (at least the last one)
        rows = eval_rows(out / "noise_0.5" / run / "seed_0")
        last = rows[-max(1, int(len(rows) * 0.1)) :]
        for booth in result["booths"]:
            expected = np.mean([row[f"booth_visits/{booth}"] for row in last])
            assert visits[booth] == pytest.approx(expected)
        assert sum(visits.values()) <= 20
        for seed, since in summary["most_visited_since_per_seed"].items():
            assert (since is None) == (summary["most_visited_per_seed"][int(seed)] is None)
            assert since is None or 0 < since <= 200  # --quick's 200 episodes


def _booths_args(argv):
    from sb3_ctd.experiments import booths

    return booths.jobs_for(booths.parse_args(argv))


def test_booths_runs_at_the_papers_replay_ratio_with_epsilon_unless_told_otherwise():
    from sb3_ctd.experiments.booths import HYPERPARAMS

    eps = {"exploration_initial_eps": 0.4, "exploration_final_eps": 0.05, "exploration_decay": 3.5e-5}
    # the paper's learning rate for all three rewards (CTDL's own default is 1e-3)
    assert {"learning_rate": 1e-4, "train_freq": 1, "gradient_steps": 20, **eps} == HYPERPARAMS
    (job,) = _booths_args(["--seeds", "1"])[:1]
    assert job.hyperparams == HYPERPARAMS
    assert "--hyperparams" in job.argv() and "gradient_steps=20" in job.argv()
    job = _booths_args(["--seeds", "1", "--hyperparams", "gradient_steps=4", "exploration_final_eps=0"])[0]
    assert job.hyperparams == {**HYPERPARAMS, "gradient_steps": 4, "exploration_final_eps": 0}
    (job,) = _booths_args(["--seeds", "1", "--quick"])[:1]
    assert job.hyperparams == {}  # smoke runs use the package's default ratio


def test_settled_from_is_the_evaluation_after_the_last_change_of_favourite(tmp_path):
    from sb3_ctd.experiments import booths

    job = booths.jobs_for(booths.parse_args(["--seeds", "1", "--noises", "0.5", "--out", str(tmp_path)]))[0]
    job.out.mkdir(parents=True)
    visits = [(0, 0, 0), (0, 9, 1), (19, 0, 0), (0, 20, 0), (18, 1, 0), (19, 0, 0)]
    lines = ["episodes,booth_visits/perfect,booth_visits/costly,booth_visits/noisy"]
    lines += [f"{20 * (i + 1)},{p},{c},{n}" for i, (p, c, n) in enumerate(visits)]
    (job.out / "eval.csv").write_text("\n".join(lines) + "\n")
    assert booths.settled_from(job, ["perfect", "costly", "noisy"]) == 100
    (job.out / "eval.csv").write_text("\n".join([*lines[:3], "60,0,0,0"]) + "\n")
    assert booths.settled_from(job, ["perfect", "costly", "noisy"]) is None


def test_booths_runs_only_the_rewards_asked_for():
    jobs = _booths_args(["--seeds", "2", "--noises", "0.1", "0.5", "--rewards", "MI"])
    assert [(j.label, j.algo, j.seed) for j in jobs] == [
        ("MI@0.1", "ctdl", 0),
        ("MI@0.1", "ctdl", 1),
        ("MI@0.5", "ctdl", 0),
        ("MI@0.5", "ctdl", 1),
    ]
    assert len(_booths_args(["--seeds", "1", "--noises", "0.5"])) == 3  # task, IR and MI by default
    with pytest.raises(SystemExit):
        _booths_args(["--rewards", "mi"])


def test_experiment_hyperparams_must_be_key_value_pairs():
    with pytest.raises(SettingsError, match="hyperparams expects key=value pairs, got 'gradient_steps'"):
        _booths_args(["--hyperparams", "gradient_steps"])


def test_shortest_paths_to_the_booths():
    maze = Maze.from_config(PBMazeConfig.spbmaze())
    assert shortest_path(maze.sender_next, maze.sender_start, {maze.sender_cell(7, 1)}) == [1, 1, 1]
    assert shortest_path(maze.receiver_next, maze.receiver_start, {maze.receiver_booth}) == [0, 0]
    mpb = Maze.from_config(PBMazeConfig.mpbmaze())
    assert shortest_path(mpb.sender_next, mpb.sender_start, {mpb.sender_cell(1, 1)}) == [0, 0]
    assert shortest_path(mpb.sender_next, mpb.sender_start, {mpb.sender_cell(3, 0)}) == [2]


class _UniformSender:
    """A stand-in model whose policy is uniform for the sender and greedy-irrelevant for the receiver."""

    class policy:  # noqa: N801 - mimics model.policy
        @staticmethod
        def action_probabilities(obs, state, start):
            n = obs["sender"].shape[0]
            probs = np.zeros((n, 2, 7))
            probs[:, 0] = np.arange(1, 8) / 28  # distinct, so averaging is visible
            probs[:, 1] = 1 / 7
            return probs, state


def test_probe_reads_the_policy_at_the_first_live_state():
    probs = probe_sender_policy(_UniformSender(), PBMazeConfig.spbmaze(), n_episodes=10)
    assert set(probs) == {"up", "down"}
    for values in probs.values():
        assert values == pytest.approx((np.arange(1, 8) / 28).tolist())
