"""The benchmark scripts run: a tiny run of each, so that an API change cannot leave one broken.

They are not timed here; the figures they print are in ``docs/benchmarks.md``.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def test_time_to_result_runs_a_seed_with_its_setting(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    benchmark = load("time_to_result")
    result = benchmark.run_seed(0, budget=80, update_rounds=1, hyperparams={"learning_rate": 1e-4})
    assert result["setting"] == "learning_rate=0.0001"
    assert (result["seed"], result["budget"]) == (0, 80)
    assert result["updates"] > 0 and result["timesteps"] > 0
    assert result["floor_ms"] > 0 and result["update_ms"] > 0
    assert 0 < result["train_s"] <= result["wall_s"]  # the evaluations' time is not training


def test_update_floor_times_an_update_of_a_trained_model(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    benchmark = load("update_floor")
    cost = benchmark.update_against_floor(benchmark.trained_model("IQL", steps=1200), rounds=1)
    assert cost["ratio"] == pytest.approx(cost["update_ms"] / cost["floor_ms"], rel=1e-9)
    assert cost["update_ms"] > 0


def test_update_floor_levers_each_run_once(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    benchmark = load("update_floor")
    model = benchmark.trained_model("IQL", steps=1200)
    runs = {**benchmark.lever_runs(benchmark.replay_lengths(model)), **benchmark.batched_agents_runs()}
    for run in runs.values():
        run()
    fp32 = benchmark.bf16_runs(model)
    updates = model._n_updates
    fp32["update"]()
    fp32["floor"]()
    assert model._n_updates == updates + 1


def test_update_floor_bf16_levers_run_where_the_cpu_has_bf16(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    benchmark = load("update_floor")
    if not benchmark.bf16_lstm_supported():
        pytest.skip("this CPU has no AVX-512 BF16 or AMX: oneDNN cannot run a bfloat16 LSTM")
    model = benchmark.trained_model("IQL", steps=1200)
    runs = benchmark.bf16_runs(model)
    updates = model._n_updates
    runs["update, bf16 autocast"]()
    runs["floor, bf16 autocast"]()
    assert model._n_updates == updates + 1


def test_update_floor_prints_unsupported_where_the_cpu_lacks_bf16(monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    benchmark = load("update_floor")
    monkeypatch.setattr(benchmark, "bf16_lstm_supported", lambda: False)
    trained = benchmark.trained_model
    monkeypatch.setattr(benchmark, "trained_model", lambda name: trained(name, steps=1200))
    benchmark.main(["--rounds", "1", "--levers"])
    assert "unsupported on this CPU" in capsys.readouterr().out


def test_env_throughput_runs(capsys):
    load("env_throughput").main(["--steps", "200", "--repeats", "1"])
    assert "CartPole" in capsys.readouterr().out


def test_learner_throughput_measures_a_learner(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    benchmark = load("learner_throughput")
    from sb3_ctd import IQL

    result = benchmark.measure("IQL", lambda: IQL("MlpLstmPolicy", benchmark.spbmaze(2), seed=0), 1100, 0.5)
    assert result.name == "IQL" and result.steps_per_s > 0
    assert 1 <= result.mean_episode_length <= 20


def test_reproduce_time_reads_a_reproduction(tmp_path, monkeypatch, capsys):
    from sb3_ctd.experiments import reproduce

    reproduce.main(["--quick", "--only", "ctu", "--out", str(tmp_path), "--workers", "1"])
    monkeypatch.setattr(sys, "argv", ["reproduce_time.py", str(tmp_path)])
    load("reproduce_time").main()
    printed = capsys.readouterr().out
    assert "| ctu |" in printed and "7 distinct trials: 28 episodes" in printed


def test_learned_components_times_an_update_round_with_and_without_the_mi_model(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    benchmark = load("learned_components")
    timings = benchmark.update_round_ms(repeats=1)
    assert set(timings) == {"agents and MI model", "agents alone"} and min(timings.values()) > 0


def test_the_zone_env_benchmark_measures_each_path(monkeypatch):
    pytest.importorskip("mpe2", reason="the zone env needs the mpe extra (mpe2)")
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    result = load("zone_env").main(["--steps", "30"])
    assert all(value > 0 for value in result.values()) and len(result) == 5
