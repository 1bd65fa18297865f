"""The ``--ray`` backend on a local Ray instance: the same runs as the local processes, and a
rerun that skips the finished ones."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sb3_ctd.experiments.runner import TrainJob, run_jobs

ray = pytest.importorskip("ray", reason="the --ray backend needs Ray: pip install -e '.[ray]'")


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture
def jobs(tiny_settings):
    """``make(root, seeds)``: a tiny IQL run per seed in ``root/seed_S``."""

    def make(root: Path, seeds=(0, 1)) -> list[TrainJob]:
        return [
            TrainJob(**vars(tiny_settings(root / f"seed_{seed}", seed=seed)), label="IQL") for seed in seeds
        ]

    return make


def test_ray_trains_what_the_local_backend_trains_and_skips_finished_runs(
    tmp_path: Path, local_ray, capsys, jobs, eval_numbers
):
    local, remote = jobs(tmp_path / "local"), jobs(tmp_path / "ray")
    run_jobs(local, workers=1)
    results = run_jobs(remote, ray_address="local")
    assert [r.trained for r in results] == [True, True] and [r.episodes for r in results] == [12, 12]
    for here, there in zip(local, remote):
        assert eval_numbers(here.out) == eval_numbers(there.out)  # same seed, same numbers
    assert "[2/2] IQL seed" in capsys.readouterr().out

    model = remote[0].out / "model.zip"
    before = model.stat().st_mtime_ns
    again = run_jobs(jobs(tmp_path / "ray", seeds=(0, 1, 2)), ray_address="local")
    assert [r.trained for r in again] == [False, False, True]  # only the new seed trains
    assert model.stat().st_mtime_ns == before


def test_reproduce_runs_its_trials_on_ray(tmp_path: Path, local_ray):
    from sb3_ctd.experiments import reproduce

    report = reproduce.main(["--quick", "--only", "ctu-ablation", "--ray", "local", "--out", str(tmp_path)])
    record = json.loads((tmp_path / "reproduce.json").read_text())
    assert record["experiments"]["ctu-ablation"]["argv"][-2:] == ["--ray", "local"]
    assert all((tmp_path / "ctu" / name / "seed_0" / "model.zip").exists() for name in ("ctdul", "obl_dial"))
    assert "## CTDUL's ablations" in report.read_text()
