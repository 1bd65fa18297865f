"""``sb3-ctd reproduce``: the whole pipeline on tiny budgets, a rerun that skips what is complete,
an interrupted trial that resumes without redoing the finished ones, bad input, and the claims'
verdict rules on hand-made results."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sb3_ctd import cli
from sb3_ctd.experiments import claims, reproduce, runner
from sb3_ctd.settings import SettingsError


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory) -> tuple[Path, str]:
    """``sb3-ctd reproduce --quick`` once, in one process: its directory and its report."""
    out = tmp_path_factory.mktemp("reproduce")
    path = reproduce.main(["--quick", "--out", str(out), "--workers", "1"])
    return out, path.read_text()


def test_quick_runs_every_experiment_and_reports_every_claim(quick_run):
    out, text = quick_run
    record = json.loads((out / "reproduce.json").read_text())
    assert list(record["experiments"]) == list(reproduce.ORDER)
    assert all(entry["finished"] and entry["wall_time_s"] > 0 for entry in record["experiments"].values())
    assert "smoke run (--quick): not a result" in text
    for title, figures in reproduce.report.SECTIONS.values():
        assert f"## {title}" in text
        for figure in figures:  # every figure drawn, and linked from the report
            assert any(f"({p.relative_to(out)})" in text for p in out.rglob(figure))
    assert "| CTDUL solves SPBMaze" in text and "| OBL+DIAL stays at random guessing" in text
    assert "torch " in text and "cores" in text
    # the runs of policy-at-booth are the CTD runs, and ctu-ablation's CTDUL is ctu's
    assert sorted(p.name for p in (out / "ctd").iterdir() if p.is_dir()) == sorted(
        ["ctdl", "iql", "iql_ir", "obl", "obl_ir", "qmix", "maa2c", "si"]
    )
    assert len(list((out / "ctu" / "ctdul").iterdir())) == 1


def test_a_rerun_skips_every_complete_experiment(quick_run, capsys):
    out, text = quick_run
    model = out / "ctu" / "ctdul" / "seed_0" / "model.zip"
    before = model.stat().st_mtime_ns
    reproduce.main(["--quick", "--out", str(out)])  # other workers: the same results
    said = capsys.readouterr().out
    assert said.count("skipped") == len(reproduce.ORDER)
    assert model.stat().st_mtime_ns == before


def test_an_interrupted_reproduction_resumes_without_redoing_finished_trials(tmp_path, monkeypatch):
    argv = ["--quick", "--only", "ctd", "--out", str(tmp_path), "--workers", "1"]
    train = runner.train_run
    calls = []

    def interrupt_the_third(job, **kwargs):
        calls.append(job.out)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return train(job, **kwargs)

    monkeypatch.setattr(runner, "train_run", interrupt_the_third)
    with pytest.raises(KeyboardInterrupt):
        reproduce.main(argv)
    entry = json.loads((tmp_path / "reproduce.json").read_text())["experiments"]["ctd"]
    assert not entry["finished"] and entry["invocations"] == 1
    finished = {path: (path / "model.zip").stat().st_mtime_ns for path in calls[:2]}
    monkeypatch.setattr(runner, "train_run", train)
    report = reproduce.main(argv)
    assert all((path / "model.zip").stat().st_mtime_ns == t for path, t in finished.items())
    assert (calls[2] / "model.zip").exists() and report.exists()
    entry = json.loads((tmp_path / "reproduce.json").read_text())["experiments"]["ctd"]
    assert entry["finished"] and entry["invocations"] == 2


def test_the_report_names_what_it_leaves_out(tmp_path):
    text = reproduce.main(["--quick", "--only", "heatmap", "--out", str(tmp_path)]).read_text()
    assert "not in this report (not run to the end in this directory): ctd, policy-at-booth" in text
    assert "## MI heat map" in text and "## Cheap talk discovery" not in text


def test_bad_input_is_a_settings_error_naming_the_option(tmp_path):
    with pytest.raises(SettingsError, match="no experiment ctx"):
        reproduce.main(["--only", "ctd,ctx", "--out", str(tmp_path)])
    with pytest.raises(SettingsError, match="must be >= 1"):
        reproduce.main(["--seeds", "0", "--out", str(tmp_path)])
    (tmp_path / "reproduce.json").write_text(json.dumps({"settings": {"budget": "paper"}, "experiments": {}}))
    with pytest.raises(SettingsError, match="other settings"):
        reproduce.main(["--quick", "--only", "heatmap", "--out", str(tmp_path)])


def test_the_command_line_has_reproduce(capsys):
    with pytest.raises(SystemExit) as done:
        cli.main(["reproduce", "--help"])
    assert done.value.code == 0 and "--budget" in capsys.readouterr().out
    assert cli.main(["reproduce", "--only", "nothing"]) == 2  # a user error, not a traceback


def test_the_plan_gives_every_experiment_a_directory_and_each_budget():
    assert set(reproduce.ORDER) == set(reproduce.MODULES) == set(reproduce.PRESET["directories"])
    for budget in reproduce.BUDGETS:
        assert set(reproduce.PRESET["budgets"][budget]) == set(reproduce.ORDER) - {"heatmap"}


def test_where_trials_run_is_not_what_they_compute():
    argv = ["--out", "d", "--workers", "2", "--seeds", "4", "--ray", "auto"]
    assert reproduce.what_it_computes(argv) == ["--out", "d", "--seeds", "4"]


def test_each_budget_gives_every_experiment_its_arguments(tmp_path):
    for budget in reproduce.BUDGETS:
        args = reproduce.parse_args(["--budget", budget, "--out", str(tmp_path), "--ray", "auto"])
        for name in reproduce.ORDER:
            argv = reproduce.experiment_argv(name, args)
            assert argv[:2] == ["--out", str(reproduce.directory(tmp_path, name))]
            if name != "heatmap":
                assert "--episodes" in argv and argv[argv.index("--ray") + 1] == "auto"
    fast = reproduce.parse_args(["--out", str(tmp_path)])
    ctu = reproduce.experiment_argv("ctu", fast)
    # fair: the baselines train for CTDUL's budget, under the same stop rule
    assert ctu[ctu.index("--episodes") + 1] == ctu[ctu.index("--baseline-episodes") + 1]
    assert "--stop-when-solved" in reproduce.experiment_argv("ctu-ablation", fast)


# ---------------------------------------------------------------------------- the verdict rules
def _ctu(tests: dict[str, list[float]]) -> dict:
    return {
        "summary": {
            label: {
                "seeds": {
                    str(s): {"test_greedy_return": t, "solved_from_episode": 5000.0 if t >= 0.95 else None}
                    for s, t in enumerate(values)
                }
            }
            for label, values in tests.items()
        }
    }


def test_ctu_claims_need_every_seed_solved_and_every_baseline_guessing():
    rows = claims.ctu_claims(_ctu({"CTDUL": [1.0, 1.0, 1.0, 1.0], "IQL": [0.25, 0.31, 0.19, 0.25]}))
    assert [r.outcome for r in rows] == [claims.REPRODUCED, claims.REPRODUCED]
    rows = claims.ctu_claims(_ctu({"CTDUL": [1.0, 1.0, 0.2, 1.0], "QMIX": [0.25, 1.0, 0.0, 0.0]}))
    assert [r.outcome for r in rows] == [claims.DIFFERS, claims.DIFFERS]
    assert "3/4 seeds solve" in rows[0].verdict and "1/4 seeds solve" in rows[1].verdict
    above = claims.ctu_claims(_ctu({"CTDUL": [1.0], "SI": [0.5]}))[1]
    assert above.outcome == claims.DIFFERS  # above guessing without solving is not guessing


def test_ablation_claims_read_guessing_and_a_dip():
    data = _ctu(
        {"CTDUL": [1.0, 1.0], "OBL+DIAL": [1.0, 1.0], "IQL+MI+DIAL": [0.25, 1.0], "CTDL+IQL": [0.25, 0.3]}
    )
    rows = {r.claim.split(" ")[0].rstrip(":"): r.outcome for r in claims.ablation_claims(data)}
    assert rows == {
        "OBL+DIAL": claims.DIFFERS,
        "IQL+MI+DIAL": claims.REPRODUCED,
        "CTDL+IQL": claims.REPRODUCED,
    }


def test_ctd_discovery_is_the_optimal_steps_with_the_channel_live():
    curves = {
        "episodes": [100, 200, 300],
        "CTDL": {
            "steps_to_booth": [[20, 3, 3], [3, 3, 3]],
            "channel_live_fraction": [[0, 0.5, 0.9], [0.9, 1, 1]],
        },
    }
    assert claims.first_discovery(curves, "CTDL", 3) == [300, 100]
    summary = {"IQL": {"seeds": {"0": {"final": {"channel_live_fraction": 0.0}}}, "discovered": {"final": 0}}}
    rows = claims.ctd_claims({"optimal_steps_to_booth": 3, "curves": curves, "summary": summary})
    assert [r.outcome for r in rows] == [claims.REPRODUCED, claims.REPRODUCED]
    late = claims.ctd_claims({"optimal_steps_to_booth": 3, "curves": curves, "summary": summary}, within=200)
    assert late[0].outcome == claims.DIFFERS
    summary["IQL+IR"] = {"seeds": summary["IQL"]["seeds"], "discovered": {"final": 0}}
    rows = claims.ctd_claims({"optimal_steps_to_booth": 3, "curves": curves, "summary": summary})
    assert rows[-1].claim.startswith("IQL+IR discovers") and rows[-1].outcome == claims.DIFFERS


def test_booth_claims_need_the_expected_booth_in_every_seed():
    def entry(favourites, costly=0.0):
        return {"most_visited_per_seed": favourites, "mean_visits": {"perfect": 10.0, "costly": costly}}

    data = {"summary": {"MI@0.5": entry(["perfect", "perfect"]), "IR@0.3": entry(["noisy", "perfect"])}}
    rows = claims.booths_claims(data)
    assert [r.outcome for r in rows] == [claims.REPRODUCED, claims.DIFFERS, claims.REPRODUCED]
    data["summary"]["task@0.5"] = entry([None, None], costly=5.0)
    assert claims.booths_claims(data)[-1].outcome == claims.DIFFERS  # someone used the costly booth


def test_additions_are_reported_with_the_seeds_each_removal_loses():
    rows = claims.additions_claims(
        _ctu({"CTDUL": [1.0, 1.0], "CTDUL-bonus": [0.1, 1.0], "CTDUL (paper)": [0.1, 0.1]})
    )
    assert [r.outcome for r in rows] == ["reported", "reported"]
    assert "1 seed(s) lost" in rows[0].verdict and "2 seed(s) lost" in rows[1].verdict
