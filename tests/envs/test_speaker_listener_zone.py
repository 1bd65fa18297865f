"""MPE's speaker-listener with a reception zone: the API checkers, mpe2 reproduced where the zone
covers the arena, the zone itself, the batched simulator against the env, the channel protocol."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

mpe2 = pytest.importorskip("mpe2", reason="the zone env needs the mpe extra (mpe2)")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from mpe2 import simple_speaker_listener_v4  # noqa: E402
from pettingzoo.test import parallel_api_test  # noqa: E402

from sb3_ctd.channel.pseudo_env import PseudoEnvMI  # noqa: E402
from sb3_ctd.envs.speaker_listener_zone import SpeakerListenerZoneEnv, parallel_env  # noqa: E402
from sb3_ctd.envs.zone_channel import ZoneSimulator, stack_zone_states  # noqa: E402
from sb3_ctd.envs.zone_config import LISTENER, SPEAKER, ZoneConfig, in_zone  # noqa: E402

WHOLE_ARENA = {"radius": 10.0}  # every listener position within reach of the relay point


def test_the_env_passes_pettingzoos_and_gymnasiums_checkers():
    parallel_api_test(parallel_env(), num_cycles=60)
    check_env(gym.make("sb3_ctd/SpeakerListenerZone-v0").unwrapped, skip_render_check=True)


def test_a_zone_over_the_whole_arena_is_mpe2s_env_step_for_step():
    ours, theirs = parallel_env(**WHOLE_ARENA), simple_speaker_listener_v4.parallel_env()
    rng = np.random.default_rng(0)
    for seed in range(3):
        a, _ = ours.reset(seed=seed)
        b, _ = theirs.reset(seed=seed)
        for _ in range(25):
            for agent in (SPEAKER, LISTENER):
                np.testing.assert_array_equal(a[agent], b[agent])
            actions = {SPEAKER: int(rng.integers(3)), LISTENER: int(rng.integers(5))}
            a, reward_a, _, trunc_a, info = ours.step(actions)
            b, reward_b, _, trunc_b, _ = theirs.step(actions)
            assert reward_a == reward_b and trunc_a == trunc_b and info[LISTENER]["channel_live"]
        assert all(trunc_a.values()) and not ours.agents


def test_the_listener_hears_the_word_only_when_it_was_in_the_zone():
    env = SpeakerListenerZoneEnv(radius=0.5)
    rng = np.random.default_rng(1)
    live_steps = silent_steps = 0
    for seed in range(20):
        env.reset(seed=seed)
        for _ in range(25):
            before = env.simulator_state
            was_in = bool(in_zone(env.config, before.pos, before.landmarks)[0])
            word = int(rng.integers(3))
            obs, _, _, truncated, info = env.step([word, int(rng.integers(5))])
            heard = obs["receiver"][8:]
            assert info["channel_live"] == was_in
            expected = np.eye(3)[word] if was_in else np.zeros(3)
            np.testing.assert_array_equal(heard, expected)
            live_steps, silent_steps = live_steps + was_in, silent_steps + (not was_in)
            if truncated:
                break
    assert live_steps > 0 and silent_steps > 0  # both cases met


def test_the_simulator_steps_as_the_env_does():
    env = SpeakerListenerZoneEnv()
    sim = ZoneSimulator(env.config)
    rng = np.random.default_rng(2)
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        state = env.simulator_state
        for agent, key in ((0, "sender"), (1, "receiver")):
            np.testing.assert_allclose(sim.observe(state, agent)[0], obs[key], atol=1e-6)
        for _ in range(25):
            action = np.array([rng.integers(3), rng.integers(5)])
            obs, reward, _, truncated, _ = env.step(action)
            state, rewards, ends = sim.step(state, action[:1], action[1:], np.zeros(1))
            np.testing.assert_allclose(sim.observe(state, 1)[0], obs["receiver"], atol=1e-6)
            assert rewards[0] == pytest.approx(reward, abs=1e-9) and bool(ends[0]) == truncated
            np.testing.assert_allclose(env.simulator_state.pos, state.pos, atol=1e-12)


def test_the_intermediate_reward_is_paid_on_live_steps_only_and_the_task_reward_kept():
    plain, shaped = (
        SpeakerListenerZoneEnv(radius=0.5),
        SpeakerListenerZoneEnv(radius=0.5, use_intermediate_reward=True),
    )
    sim = ZoneSimulator(shaped.config)
    rng = np.random.default_rng(3)
    live_steps = 0
    for seed in range(10):
        plain.reset(seed=seed)
        shaped.reset(seed=seed)
        for _ in range(25):
            action = np.array([rng.integers(3), rng.integers(5)])
            state = shaped.simulator_state
            _, task, _, _, _ = plain.step(action)
            _, paid, _, truncated, info = shaped.step(action)
            _, sim_paid, _ = sim.step(state, action[:1], action[1:], np.zeros(1))
            assert info["task_reward"] == pytest.approx(task, abs=1e-12)
            assert paid == pytest.approx(task + (1.0 if info["channel_live"] else 0.0), abs=1e-12)
            assert sim_paid[0] == pytest.approx(paid, abs=1e-9)
            live_steps += info["channel_live"]
            if truncated:
                break
    assert live_steps > 0


def test_the_pseudo_environment_mi_is_log2_3_in_the_zone_and_0_outside():
    env = SpeakerListenerZoneEnv(radius=0.5)
    states = []
    for seed in range(30):
        env.reset(seed=seed)
        states.append(env.simulator_state)
    batch = stack_zone_states(states)
    mi = env.channel.mi.mi(batch)
    inside = in_zone(env.config, batch.pos, batch.landmarks)
    assert inside.any() and (~inside).any()
    np.testing.assert_allclose(mi, np.where(inside, np.log2(3), 0.0), atol=1e-9)
    assert isinstance(env.channel.mi, PseudoEnvMI)


def test_the_channel_protocol_of_the_zone_env():
    channel = SpeakerListenerZoneEnv().channel
    assert channel.n_actions == (3, 5) and channel.message_actions == (0, 1, 2)
    assert channel.token_slot == slice(8, 11) and not channel.signed
    assert set(channel.capabilities) == {"mi", "belief", "simulator", "global_state"}
    obs = np.zeros((2, 11), dtype=np.float32)
    obs[1, 9] = 1.0
    assert channel.token_ids(obs).tolist() == [0, 2]


def test_obls_belief_keeps_what_each_agent_knows():
    env = SpeakerListenerZoneEnv(radius=0.5)
    belief = env.channel.belief
    tracker = belief.tracker(1)
    rng = np.random.default_rng(3)
    env.reset(seed=4)
    for _ in range(6):
        state = env.simulator_state
        action = np.array([[rng.integers(3), rng.integers(5)]])
        tracker.advance(state, action)
        env.step(action[0])
    state = env.simulator_state
    for agent in (0, 1):
        sample = tracker.sample(agent, state, rng)
        np.testing.assert_allclose(belief.observe(sample, agent), belief.observe(state, agent), atol=1e-6)
        assert sample.t.tolist() == state.t.tolist()
    goals = [tracker.sample(1, state, rng).goal[0] for _ in range(300)]
    assert set(goals) == {0, 1, 2}  # pi_0's words say nothing of the goal: uniform
    assert belief.n_private(1) == 9
    assert belief.with_private(state, 1, belief.private(state, 1)).goal.tolist() == state.goal.tolist()
    with pytest.raises(ValueError, match="listener's belief only"):
        belief.n_private(0)


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"radius": 0.0}, "radius must be a finite number > 0"),
        ({"radius": float("nan")}, "radius"),
        ({"relay_landmark": 3}, "relay_landmark must be 0, 1, 2 or None"),
        ({"relay_offset": (0.0,)}, "relay_offset must be two finite numbers"),
        ({"max_cycles": 0}, "max_cycles must be an int >= 1"),
        ({"use_intermediate_reward": 1}, "use_intermediate_reward must be a bool"),
        ({"intermediate_reward": float("inf")}, "intermediate_reward must be a finite number"),
    ],
)
def test_a_bad_zone_is_refused_in_one_line(fields, match):
    with pytest.raises(ValueError, match=match):
        ZoneConfig(**fields)


def test_a_bad_joint_action_is_refused():
    env = SpeakerListenerZoneEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="joint action"):
        env.step([3, 0])
