"""``sb3-ctd experiment layouts`` on tiny budgets: its runs, its table and its figures."""

from __future__ import annotations

import csv
import json

import pytest

from sb3_ctd import evaluate
from sb3_ctd.analysis.exit_values import exit_values_of
from sb3_ctd.experiments import ctu, layouts
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.registry import load_model, make_env
from sb3_ctd.settings import SettingsError

TINY = ["--quick", "--seeds", "1", "--episodes", "4", "--eval-freq", "2", "--eval-episodes", "2"]


def test_the_experiment_trains_every_layout_and_algorithm_and_writes_its_table(tmp_path):
    layouts.main([*TINY, "--layouts", "2", "--n-envs", "2", "--workers", "1", "--out", str(tmp_path)])
    data = json.loads((tmp_path / "layouts_dev.json").read_text())
    assert data["command"].startswith("sb3-ctd experiment layouts --quick --seeds 1")
    assert set(data["summary"]) == {"CTDUL@mirrored", "CTDUL@far-booth", "IQL@mirrored", "IQL@far-booth"}
    seed = data["summary"]["CTDUL@far-booth"]["0"]
    assert set(seed) == {
        "episodes",
        "discovery_episode",
        "switch_episode",
        "solved_from_episode",
        "test_greedy_return",
        "test_sampled_return",
        "ending",
        "code_carrier",
        "exit_values",
    }
    assert seed["episodes"] >= 4
    # the table is what the run's files say: its evaluations, and its model replayed on the test goals
    run_dir = tmp_path / "dev" / "far-booth" / "ctdul" / "seed_0"
    with (run_dir / "eval.csv").open() as file:
        rows = [{k: float(v) for k, v in row.items() if v != ""} for row in csv.DictReader(file)]
    assert seed["ending"] == layouts.ending(rows)
    episodes, returns = [r["episodes"] for r in rows], [r["mean_return"] for r in rows]
    assert seed["solved_from_episode"] == ctu.solved_from(episodes, returns)
    model = load_model(run_dir / "model.zip")
    config = json.loads((run_dir / "config.json").read_text())["run"]
    env = make_env(config["env_id"], ctu.MAX_EVAL_ENVS, ctu.TEST_SEED, config["env_kwargs"])
    replayed = evaluate(model, env, ctu.TEST_EPISODES, deterministic=True, seed=ctu.TEST_SEED)
    assert seed["test_greedy_return"] == pytest.approx(replayed["mean_return"])
    # an unsolved run says what its receiver makes of the way to the goal's exit after each token
    assert seed["test_greedy_return"] < 0.9
    maze = PBMazeConfig.from_dict(config["env_kwargs"]["config"])
    assert seed["exit_values"] == exit_values_of(model.policy, maze, ctu.TEST_EPISODES, ctu.TEST_SEED)
    assert sum(row["episodes"] for row in seed["exit_values"]) == ctu.TEST_EPISODES
    assert data["optimal_steps_to_booth"] == {"mirrored": 3, "far-booth": 6}
    for figure in ("layouts_dev.png", "layouts_dev_returns.png", "layouts_dev_runs.png"):
        assert (tmp_path / figure).stat().st_size > 0
    assert data["runs_figure"] == str(tmp_path / "layouts_dev_runs.png")
    assert data["learners"] == layouts.learner_table(data["summary"])
    assert set(data["learners"]) == {"CTDUL", "IQL"}
    run = tmp_path / "dev" / "far-booth" / "ctdul" / "seed_0" / "config.json"
    assert json.loads(run.read_text())["run"]["env_kwargs"]["config"]["booths"][0]["position"] == [6, 0]


def test_a_bad_layout_count_names_the_option(tmp_path):
    with pytest.raises(SettingsError, match="n must be in"):
        layouts.main([*TINY, "--layouts", "99", "--out", str(tmp_path)])


def test_only_runs_the_named_layouts_in_the_given_order_and_a_rerun_keeps_them(tmp_path):
    args = [*TINY, "--algos", "iql", "--n-envs", "2", "--workers", "1", "--out", str(tmp_path)]
    data = layouts.main([*args, "--only", "seed-3", "mirrored"])
    assert list(data["layouts"]) == ["seed-3", "mirrored"]
    assert set(data["summary"]) == {"IQL@seed-3", "IQL@mirrored"}
    model = tmp_path / "dev" / "seed-3" / "iql" / "seed_0" / "model.zip"
    before = model.stat().st_mtime_ns
    layouts.main([*args, "--only", "seed-3"])  # the layout's cells are recorded as lists, not tuples
    assert model.stat().st_mtime_ns == before


def test_an_unknown_layout_name_lists_the_split(tmp_path):
    with pytest.raises(SettingsError, match="no layout seed-1000 in the dev split"):
        layouts.main([*TINY, "--only", "seed-1000", "--out", str(tmp_path)])


def _evaluation(ret: float, delivered: float, exits: dict[str, float]) -> dict[str, float]:
    row = {"episodes": 100.0, "mean_return": ret, "delivery_fraction": delivered}
    for token in ("-1", "+1"):
        for goal in ("up", "down"):
            row[f"token_exit/{token}/{goal}"] = exits.get(f"{token}/{goal}", 0.0)
    return row


@pytest.mark.parametrize(
    ("rows", "expected"),
    [
        ([], None),
        ([_evaluation(1.0, 0.4, {"+1/up": 9})] * 5, "solved"),
        ([_evaluation(0.0, 1.0, {})] + [_evaluation(0.0, 0.2, {"+1/up": 9})] * 5, "no delivery"),
        ([_evaluation(0.0, 1.0, {})] * 5, "no exit after a token"),
        ([_evaluation(0.5, 1.0, {"-1/down": 6})] * 5, "one token understood"),
        ([_evaluation(0.5, 1, {"-1/up": 3})] * 4 + [_evaluation(0.5, 1, {"+1/up": 1})], "both tokens used"),
    ],
)
def test_ending_reads_what_the_agents_do_in_the_last_evaluations(rows, expected):
    assert layouts.ending(rows) == expected


def test_ending_reads_only_the_last_evaluations():
    early = [_evaluation(0.5, 1.0, {"-1/up": 5, "+1/down": 5})] * 3
    late = [_evaluation(0.5, 1.0, {"-1/up": 5})] * layouts.ENDING_EVALUATIONS
    assert layouts.ending(early + late) == "one token understood"
    assert layouts.ending(early + late[:2]) == "both tokens used"
    assert layouts.ending([_evaluation(1.0, 1.0, {})] * 3 + late) == "one token understood"


def test_the_learner_table_counts_solved_runs_endings_and_solved_from_per_learner():
    def run(test_return, ending, solved_from, carrier=None):
        return {
            "test_greedy_return": test_return,
            "ending": ending,
            "solved_from_episode": solved_from,
            "code_carrier": carrier,
        }

    summary = {
        "CTDUL@a": {"0": run(1.0, "solved", 5000, "token"), "1": run(0.57, "one token understood", None)},
        "CTDUL@b": {"0": run(0.95, "solved", 7000, "timing"), "1": run(0.9, "solved", None, "token")},
        "OBL+DIAL@a": {"0": run(0.14, "no delivery", None), "1": run(None, None, None)},
    }
    table = layouts.learner_table(summary)
    assert table["CTDUL"] == {
        "runs": 4,
        "solved": 0.75,  # a test return of 0.9 or more
        "endings": {"solved": 3, "one token understood": 1},
        "solved_from_episode": 6000.0,  # of the solved runs with a solved-from episode
        "code_carriers": {"token": 2, "timing": 1},
    }
    assert table["OBL+DIAL"]["solved"] == 0.0 and table["OBL+DIAL"]["solved_from_episode"] is None
    assert table["OBL+DIAL"]["endings"] == {"no delivery": 1, "None": 1}  # a run without evaluations


def test_the_returns_figure_names_a_learner_not_run_on_the_first_layout(tmp_path, monkeypatch):
    figures = []
    monkeypatch.setattr(layouts.plotting, "save", lambda fig, path: figures.append(fig) or path)
    summary = {
        "CTDUL@mirrored": {"0": {"test_greedy_return": 1.0}},
        "CTDUL (VDN)@seed-2": {"0": {"test_greedy_return": 0.57}},
    }
    layouts.plot_returns(summary, ["mirrored", "seed-2"], tmp_path / "returns.png", "returns")
    legend = figures[0].axes[0].get_legend()
    assert sorted(t.get_text() for t in legend.get_texts()) == ["CTDUL", "CTDUL (VDN)", "random guess"]
