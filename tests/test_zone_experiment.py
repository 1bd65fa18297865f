"""``sb3-ctd experiment zone`` end to end at a tiny budget, and the generic evaluation it uses."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("mpe2", reason="the zone env needs the mpe extra (mpe2)")

from sb3_ctd.common.evaluation import evaluate  # noqa: E402
from sb3_ctd.experiments import zone  # noqa: E402
from sb3_ctd.registry.envs import make_env  # noqa: E402
from sb3_ctd.registry.models import make_model  # noqa: E402

TINY = ["--quick", "--seeds", "1", "--episodes", "4", "--n-envs", "2"]
TINY += ["--eval-freq", "2", "--eval-episodes", "2"]


def test_the_experiment_trains_every_method_and_both_references(tmp_path):
    zone.main([*TINY, "--algos", "ctdl", "iql", "--workers", "1", "--out", str(tmp_path)])
    data = json.loads((tmp_path / "zone.json").read_text())
    summary = data["summary"]
    assert set(summary) == {"CTDL", "IQL", zone.BOUND_LABEL, zone.RANDOM_LABEL}
    seed = summary["CTDL"]["seeds"]["0"]
    assert set(seed) == {"mean_return", "channel_live_fraction", "live_episode_fraction", "heard_fraction"}
    assert summary[zone.BOUND_LABEL]["mean"]["channel_live_fraction"] == 1.0  # the zone over the arena
    assert list(data["scripted"]) == list(zone.SCRIPTED)
    bound = json.loads((tmp_path / "dial_always_on" / "seed_0" / "config.json").read_text())["run"]
    assert bound["algo"] == "dial" and bound["env_kwargs"] == zone.ALWAYS_ON
    for figure in ("zone.png", "zone_live.png", "zone_paths.png"):
        assert (tmp_path / figure).stat().st_size > 0


def test_ctdul_runs_without_the_listener_bonus_the_zone_env_cannot_key(tmp_path):
    args = zone.build_parser().parse_args([*TINY, "--algos", "ctdul", "--out", str(tmp_path)])
    jobs = zone.jobs_for(args)
    assert jobs[0].hyperparams == {"listener_bonus": 0.0, "n_discovery_episodes": 2_000}
    assert jobs[-1].label == zone.BOUND_LABEL


def test_the_generic_evaluation_counts_live_steps_and_heard_episodes():
    env = make_env("SpeakerListenerZone-v0", 2, seed=0, env_kwargs={"radius": 10.0})
    metrics = evaluate(zone.RandomPair(0), env, 6, seed=0)
    assert metrics["n_episodes"] == 6 and metrics["mean_length"] == 25.0
    assert metrics["channel_live_fraction"] == 1.0 and metrics["heard_fraction"] == 1.0  # always on
    far = {"relay_landmark": None, "relay_offset": (50.0, 50.0)}  # a zone no listener reaches
    never = make_env("SpeakerListenerZone-v0", 2, seed=0, env_kwargs=far)
    metrics = evaluate(zone.RandomPair(0), never, 4, seed=0)
    assert metrics["channel_live_fraction"] == 0.0 and metrics["heard_fraction"] == 0.0
    assert np.isfinite(metrics["mean_return"]) and metrics["mean_return"] < 0


def test_the_evaluation_reports_the_task_return_without_the_intermediate_reward():
    on = {"radius": 10.0}
    plain = evaluate(
        zone.RandomPair(0), make_env("SpeakerListenerZone-v0", 2, seed=0, env_kwargs=on), 4, seed=0
    )
    shaped_env = make_env("SpeakerListenerZone-v0", 2, seed=0, env_kwargs=on, algo="iql_ir")
    shaped = evaluate(zone.RandomPair(0), shaped_env, 4, seed=0)
    assert shaped_env.get_attr("config")[0].use_intermediate_reward
    assert shaped["mean_return"] == pytest.approx(plain["mean_return"], abs=1e-9)


def test_iql_ir_is_refused_on_a_zone_env_without_the_intermediate_reward():
    assert (
        type(make_model("iql_ir", make_env("SpeakerListenerZone-v0", 2, 0, algo="iql_ir"), 0)).__name__
        == "IQL"
    )
    with pytest.raises(ValueError, match="iql_ir needs an env with use_intermediate_reward=True"):
        make_model("iql_ir", make_env("SpeakerListenerZone-v0", 2, 0), 0)
