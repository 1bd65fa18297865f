"""The protocol measures on hand-built SPBMaze policies whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest
from scripted_pairs import OneTokenPair, Pair

from sb3_ctd.analysis.protocol import (
    CODE_CARRIERS,
    CODE_DROP,
    PairedPolicy,
    causal_influence,
    code_carrier,
    cross_play,
    interventions,
    play,
    signalling,
)
from sb3_ctd.envs.interventions import ChannelIntervention, intervened_token
from sb3_ctd.envs.pbmaze import PBMazeEnv
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import DOWN, HINT_DOWN, HINT_UP, LEFT, NOOP, RIGHT, UP

SPBMAZE = PBMazeConfig.spbmaze()
N = 200


def test_the_intervention_wrapper_changes_only_heard_tokens():
    rng = np.random.default_rng(0)
    assert intervened_token(1, "negated", None, rng) == -1
    assert intervened_token(-1, "constant", 1, rng) == 1
    assert intervened_token(1, "intact", None, rng) == 1
    assert {intervened_token(1, "noise", None, rng) for _ in range(50)} == {-1, 1}
    env = ChannelIntervention(PBMazeEnv(SPBMAZE), "negated")
    obs, info = env.reset(seed=0)
    assert info["heard_token"] == 0 and obs["receiver"][-1] == 0
    with pytest.raises(ValueError, match="mode"):
        ChannelIntervention(PBMazeEnv(SPBMAZE), "loud")
    with pytest.raises(ValueError, match="token"):
        ChannelIntervention(PBMazeEnv(SPBMAZE), "constant", 0)
    with pytest.raises(ValueError, match="token"):
        ChannelIntervention(PBMazeEnv(SPBMAZE), "negated", 1)


def test_the_noise_is_independent_of_the_goal_drawn_from_the_same_seed():
    records = play(Pair(), SPBMAZE, N, mode="noise")
    first = [(r.goal == "up") == (r.heard[0] == -1) for r in records]
    assert 0.4 < np.mean(first) < 0.6  # the noise's first draw is not the goal's


def _scripted_run(env, seed):
    """Sender 3 steps right to its booth, then HINT-UP, HINT-DOWN, NOOP in turn; receiver 2 steps
    left to its booth, then waits: per step the reward, the info and the token the receiver hears."""
    obs, info = env.reset(seed=seed)
    steps, done, t = [], False, 0
    while not done:
        sender = RIGHT if t < 3 else (HINT_UP, HINT_DOWN, NOOP)[t % 3]
        was_live = info["channel_live"]
        obs, reward, terminated, truncated, info = env.step(np.array([sender, LEFT if t < 2 else NOOP]))
        steps.append((reward, info["goal"], was_live, int(obs["receiver"][-1])))
        done, t = terminated or truncated, t + 1
    return steps


def test_the_delayed_channel_shifts_the_tokens_over_live_steps_by_the_drawn_delay():
    delays = set()
    for seed in range(30):
        env = ChannelIntervention(PBMazeEnv(SPBMAZE), "delayed", max_delay=3)
        delayed, plain = _scripted_run(env, seed), _scripted_run(PBMazeEnv(SPBMAZE), seed)
        assert [s[:3] for s in delayed] == [s[:3] for s in plain]  # rewards, goal, liveness: the env's
        live = [s[3] for s in plain if s[2]]
        assert {-1, 0, 1} <= set(live) and len(live) > 4
        d = env.delay
        assert d in (1, 2, 3) and d == _delay_of(seed)  # the seed's, reproducibly
        assert [s[3] for s in delayed if s[2]] == [0] * d + live[:-d]  # silence first, values kept
        assert all(s[3] == 0 for s in delayed if not s[2])  # non-live steps: the env's silence
        delays.add(d)
    assert delays == {1, 2, 3}


def _delay_of(seed):
    """The delay a fresh delayed wrapper draws when reset with ``seed``."""
    env = ChannelIntervention(PBMazeEnv(SPBMAZE), "delayed")
    env.reset(seed=seed)
    return env.delay


def test_max_delay_is_an_int_of_the_delayed_mode_only():
    assert ChannelIntervention(PBMazeEnv(SPBMAZE), "delayed").max_delay == 3
    env = ChannelIntervention(PBMazeEnv(SPBMAZE), "delayed", max_delay=1)
    env.reset(seed=0)
    assert env.delay == 1
    for bad in (0, -2, 1.5, True, "2"):
        with pytest.raises(ValueError, match="max_delay must be an int >= 1"):
            ChannelIntervention(PBMazeEnv(SPBMAZE), "delayed", max_delay=bad)
    for mode in ("intact", "noise", "negated"):
        with pytest.raises(ValueError, match="max_delay"):
            ChannelIntervention(PBMazeEnv(SPBMAZE), mode, max_delay=2)
    with pytest.raises(ValueError, match="max_delay"):
        ChannelIntervention(PBMazeEnv(SPBMAZE), "constant", 1, max_delay=2)
    with pytest.raises(ValueError, match="not a per-token intervention"):
        intervened_token(1, "delayed", None, np.random.default_rng(0))


def test_a_perfect_pair_signals_one_bit_and_listens():
    signals = signalling(Pair(), SPBMAZE, N)
    assert signals["mi_bits"] == pytest.approx(1.0, abs=0.01) and signals["consistency"] == 1.0
    assert signals["token_distribution"]["up"] == {"-1": 1.0, "+1": 0.0}
    assert signals["convention"] == {"up": -1, "down": 1} and signals["delivery_fraction"] == 1.0
    returns = interventions(Pair(), SPBMAZE, N)
    assert returns["intact"] == 1.0 and returns["negated"] == -0.5
    assert returns["constant"] == pytest.approx(0.25, abs=0.1)
    assert returns["noise"] == pytest.approx(0.25, abs=0.1)
    # a constant -1 sends every receiver up: right for the up goals only
    ups = np.mean([r.goal == "up" for r in play(Pair(), SPBMAZE, N)])
    assert returns["constant_-1"] == pytest.approx(ups * 1.0 + (1 - ups) * -0.5)
    influence = causal_influence(Pair(), SPBMAZE, N)
    assert influence["exit_change"] == 1.0 and influence["kl_bits"] is None  # scripted: no probabilities


def test_silence_is_part_of_the_message_for_a_one_token_protocol():
    """A sender that hints for one goal only encodes the other by silence: replacing the delivered
    token alone would leave that information in place, so the constant and noise interventions
    replace the token after every live step."""
    signals = signalling(OneTokenPair(), SPBMAZE, N)
    assert signals["convention"] == {"up": None, "down": 1} and signals["delivery_fraction"] < 0.6
    returns = interventions(OneTokenPair(), SPBMAZE, N)
    assert returns["intact"] == 1.0
    assert returns["constant"] == pytest.approx(0.25, abs=0.1) and returns["noise"] == pytest.approx(
        0.25, abs=0.1
    )
    assert returns["negated"] == pytest.approx(0.25, abs=0.1)  # down's +1 becomes -1: everyone goes up


def test_a_sender_that_always_says_the_same_token_carries_no_information():
    signals = signalling(Pair(code="up"), SPBMAZE, N)
    assert signals["mi_bits"] == 0.0 and signals["consistency"] == 1.0
    returns = interventions(Pair(code="up"), SPBMAZE, N)
    for value in returns.values():
        assert value == pytest.approx(0.25, abs=0.1)


def test_a_receiver_that_ignores_the_channel_is_not_moved_by_it():
    returns = interventions(Pair(listen=False), SPBMAZE, 50)
    ups = np.mean([r.goal == "up" for r in play(Pair(), SPBMAZE, 50)])
    for value in returns.values():  # always the up exit, whatever it hears
        assert value == pytest.approx(ups * 1.0 + (1 - ups) * -0.5)
    assert causal_influence(Pair(listen=False), SPBMAZE, 50)["exit_change"] == 0.0


class TimingPair:
    """A timing code: the sender says HINT-DOWN once on its booth whatever the goal, reaching it at
    once for the up goal and 2 steps late for down; the receiver waits on its booth and takes the
    up exit if its first token comes by step 5 (the up goal's token comes at step 4), else down."""

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        n = len(obs["sender"])
        t, heard_at = (np.zeros(n, dtype=int),) * 2 if state is None else state
        t, heard_at = np.where(episode_start, 0, t), np.where(episode_start, 0, heard_at)
        heard_at = np.where((heard_at == 0) & (obs["receiver"][:, -1] != 0), t, heard_at)
        wait = np.where(obs["sender"][:, -2] == 1, 0, 2)
        sender = np.where(t < wait, NOOP, np.where(t < wait + 3, RIGHT, HINT_DOWN))
        walk = np.where(t - heard_at < 4, RIGHT, np.where(heard_at <= 5, UP, DOWN))
        receiver = np.where(heard_at > 0, walk, np.where(t < 2, LEFT, NOOP))
        return np.stack([sender, receiver], axis=1), (t + 1, heard_at)


def test_code_carrier_tells_a_token_code_from_a_timing_code():
    assert code_carrier({"intact": 1.0, "constant": 0.25, "delayed": 1.0}) == "token"
    assert code_carrier({"intact": 1.0, "constant": 1.0, "delayed": 0.5}) == "timing"
    assert code_carrier({"intact": 1.0, "constant": 0.25, "delayed": 0.7}) == "both"
    assert code_carrier({"intact": 0.25, "constant": 0.25, "delayed": 0.3, "noise": -0.5}) == "none"
    assert CODE_DROP == 0.2 and set(CODE_CARRIERS) == {"token", "timing", "both", "none"}
    # the edge: a drop of exactly CODE_DROP counts (1.0 - 0.8 is 0.19999999999999996 in floats)
    assert code_carrier({"intact": 1.0, "constant": 0.8, "delayed": 0.81}) == "token"
    assert code_carrier({"intact": 1.0, "constant": 0.81, "delayed": 0.8}) == "timing"
    assert code_carrier({"intact": 1.0, "constant": 0.9, "delayed": 0.9}, drop=0.1) == "both"
    with pytest.raises(ValueError, match="drop"):
        code_carrier({"intact": 1.0, "constant": 1.0, "delayed": 1.0}, drop=0.0)


def test_a_timing_code_survives_a_constant_token_and_not_a_delay():
    timing = interventions(TimingPair(), SPBMAZE, N)
    assert timing["intact"] == timing["constant"] == timing["noise"] == timing["negated"] == 1.0
    # a delay of 1 keeps the up goal's token by step 5, 2 or 3 sends it down: 0.5 x 1 + 0.5 x 0
    assert timing["delayed"] == pytest.approx(0.5, abs=0.1) and code_carrier(timing) == "timing"
    token = interventions(Pair(), SPBMAZE, N)
    assert token["delayed"] == 1.0 and code_carrier(token) == "token"  # it waits for the token
    # silence by step 6 means up: a delayed +1 past the deadline reads as up
    assert code_carrier(interventions(OneTokenPair(), SPBMAZE, N)) == "both"
    assert code_carrier(interventions(Pair(listen=False), SPBMAZE, 50)) == "none"


def test_cross_play_of_two_conventions():
    truth, swapped = Pair(), Pair(code="swapped", receiver_code="swapped")
    result = cross_play([truth, swapped], SPBMAZE, 50)
    assert result["returns"][0][0] == result["returns"][1][1] == 1.0
    assert result["returns"][0][1] == result["returns"][1][0] == -0.5  # each hears the other's code negated
    assert result["conventions"] == [{"up": -1, "down": 1}, {"up": 1, "down": -1}]
    assert result["shared_convention"] == 0.0
    same = cross_play([truth, Pair()], SPBMAZE, 50)
    assert same["shared_convention"] == 1.0 and same["returns"][0][1] == 1.0


def test_a_model_policy_reports_the_receivers_kl(tmp_path):
    from importlib.resources import files

    from sb3_ctd.common.policies import MlpLstmPolicy

    policy = MlpLstmPolicy.load(files("sb3_ctd.data").joinpath("ctdul_spbmaze.zip"), device="cpu")
    influence = causal_influence(policy, SPBMAZE, 20)
    assert influence["kl_bits"] is not None and influence["kl_bits"] > 0.1
    assert 0.0 <= influence["action_change"] <= 1.0


def test_paired_policy_takes_each_agent_from_its_policy():
    paired = PairedPolicy(Pair(code="up"), Pair(listen=False))
    obs = {"sender": np.zeros((1, 10)), "receiver": np.zeros((1, 10))}
    actions, state = paired.predict(obs, None, np.ones(1, bool))
    assert actions.tolist() == [[RIGHT, LEFT]] and len(state) == 2


def test_analyze_writes_the_json_and_the_figure_of_the_shipped_policy_and_a_model(tmp_path):
    import json
    from importlib.resources import files

    from sb3_ctd import IQL
    from sb3_ctd.analysis.report import analyze, load_policy, write_report
    from sb3_ctd.registry import make_env

    shipped = files("sb3_ctd.data").joinpath("ctdul_spbmaze.zip")
    model = IQL("MlpLstmPolicy", make_env("SPBMaze-v0", 2, seed=0), seed=0)
    model.save(tmp_path / "iql.zip")
    policy, maze = load_policy(tmp_path / "iql.zip")
    assert maze == SPBMAZE and policy.predict is not None
    result = analyze([str(shipped), tmp_path / "iql.zip"], n_episodes=20)
    assert result["per_model"][0]["interventions"]["intact"] == 1.0
    assert result["per_model"][0]["interventions"]["negated"] == -0.5
    mean_intact = (1.0 + result["per_model"][1]["interventions"]["intact"]) / 2
    assert result["interventions"]["intact"] == pytest.approx(mean_intact)
    assert len(result["cross_play"]["returns"]) == 2 and result["cross_play"]["returns"][0][0] == 1.0
    for entry in result["per_model"]:
        assert entry["code_carrier"] == code_carrier(entry["interventions"])
    assert result["per_model"][0]["code_carrier"] == "token"  # the shipped policy: -1 up, +1 down
    carriers = [m["code_carrier"] for m in result["per_model"]]
    assert result["code_carriers"] == {c: carriers.count(c) / 2 for c in CODE_CARRIERS}
    json_path, png_path = write_report(result, tmp_path / "out")
    assert json.loads(json_path.read_text())["interventions"] == result["interventions"]
    assert png_path.stat().st_size > 10_000


def test_load_policy_refuses_what_is_not_a_policy(tmp_path):
    from sb3_ctd.analysis.report import load_policy

    with pytest.raises(ValueError, match="no such file"):
        load_policy(tmp_path / "missing.zip")
    (tmp_path / "text.zip").write_text("not a zip")
    with pytest.raises(ValueError, match="not a model or policy zip"):
        load_policy(tmp_path / "text.zip")


def test_sb3_ctd_analyze_on_the_shipped_policy(tmp_path, capsys):
    import json
    from importlib.resources import files

    from sb3_ctd.cli import main

    shipped = str(files("sb3_ctd.data").joinpath("ctdul_spbmaze.zip"))
    assert main(["analyze", shipped, "--episodes", "20", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "intact 1.00" in out and "negated -0.50" in out and "code carried by token 100%" in out
    assert f"{shipped}: code carried by token (intact 1.00, constant 0.25" in out
    assert f"{shipped}: goal up, token -1: return greedy 1.00, guided to the exit 1.00;" in out
    result = json.loads((tmp_path / "analysis.json").read_text())
    assert result["interventions"]["intact"] == 1.0 and "cross_play" not in result
    assert main(["analyze", str(tmp_path / "missing.zip"), "--out", str(tmp_path)]) == 2
    assert "no such file" in capsys.readouterr().err
