"""The CTU experiments end to end on a tiny budget, and their summary on hand-built evaluations."""

import csv
import json

import pytest

from sb3_ctd import registry
from sb3_ctd.cli import main
from sb3_ctd.experiments.ctu import SOLVED_RUN, channel_given_config, solved_from


def eval_rows(run):
    """A run directory's ``eval.csv``, numbers parsed (an empty cell, a metric not reached, is None:
    what the result files write for it)."""
    with (run / "eval.csv").open() as file:
        return [
            {k: None if v in ("", "None") else float(v) for k, v in row.items()}
            for row in csv.DictReader(file)
        ]


# one worker: the runs train in the test process, without a worker's start-up
TINY = ["--quick", "--episodes", "16", "--seeds", "1", "--eval-episodes", "2", "--n-envs", "2"]
TINY += ["--workers", "1"]


def test_solved_from_needs_a_run_of_good_evaluations():
    episodes = list(range(0, 1000, 100))
    assert solved_from(episodes, [0.0, 1.0, 1.0, 0.5] + [1.0] * SOLVED_RUN + [0.0]) == 400
    assert solved_from(episodes, [1.0] * (SOLVED_RUN - 1) + [0.0] * 6) is None
    assert solved_from(episodes, [0.9] * 10) == 0


def test_channel_given_config_starts_both_agents_on_their_booths():
    config = channel_given_config()
    assert config.sender_start == config.booths[0].position and config.receiver_start == config.receiver_booth


@pytest.mark.parametrize(
    "extra",
    [
        ["--algos", "CTDUL", "IQL"],
        ["--algos", "QMIX", "MAA2C", "SI"],
        ["--channel-given", "--algos", "IQL+DIAL"],
    ],
)
def test_ctu_experiment(tmp_path, extra):
    out = tmp_path / "ctu"
    args = ["experiment", "ctu", *TINY, "--baseline-episodes", "8", "--out", str(out), *extra]
    assert main(args) == 0
    assert (out / "ctu.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    result = json.loads((out / "ctu.json").read_text())
    given = "--channel-given" in extra
    labels = {registry.label(registry.canonical_name(a)) for a in extra[extra.index("--algos") + 1 :]}
    assert set(result["summary"]) == labels and result["channel_given"] == given
    for label, entry in result["summary"].items():
        seed = entry["seeds"]["0"]
        rows = eval_rows(out / registry.canonical_name(label) / "seed_0")
        returns = [row["mean_return"] for row in rows]
        # the summary and the curves are the run's own evaluations
        assert seed["final_greedy_return"] == returns[-1] == entry["final_greedy_return_mean"]
        assert seed["best_greedy_return"] == max(returns)
        assert seed["episodes"] == rows[-1]["episodes"]
        assert result["curves"][label]["mean_return"][0] == returns
        deliveries = [row["delivery_fraction"] for row in rows]
        assert result["curves"][label]["delivery_fraction"][0] == deliveries
    if "IQL" in labels:
        assert result["summary"]["IQL"]["seeds"]["0"]["episodes"] <= 8 + 2
        assert result["summary"]["CTDUL"]["seeds"]["0"]["episodes"] >= 16 - 4


def test_ctu_ablation_experiment(tmp_path):
    out = tmp_path / "abl"
    args = ["experiment", "ctu-ablation", *TINY, "--algos", "obl_dial", "IQL+MI+DIAL", "--out", str(out)]
    assert main(args) == 0
    result = json.loads((out / "ctu_ablation.json").read_text())
    assert list(result["summary"]) == ["IQL+MI+DIAL", "OBL+DIAL"]  # the figure's order, not the asked
    for name, label in (("obl_dial", "OBL+DIAL"), ("iql_mi_dial", "IQL+MI+DIAL")):
        returns = [row["mean_return"] for row in eval_rows(out / name / "seed_0")]
        assert result["curves"][label]["mean_return"][0] == returns
