"""PBMazeParallelEnv: the PettingZoo API, and that it is exactly the central env underneath."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.test import parallel_api_test, parallel_seed_test

from sb3_ctd.envs.parallel import PBMazeParallelEnv
from sb3_ctd.envs.pbmaze import PBMazeEnv
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import HINT_DOWN, LEFT, NOOP, RIGHT, UP

AGENTS = ["sender", "receiver"]
CONFIGS = {
    "spb": PBMazeConfig.spbmaze(),
    "mpb": PBMazeConfig.mpbmaze(noise=0.3),
    "reinit": PBMazeConfig.spbmaze(reinit_decoys=True, decoys=3),
}


@pytest.mark.parametrize("config", CONFIGS.values(), ids=CONFIGS.keys())
def test_parallel_api_test(config):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the API test warns on missing or extra keys
        parallel_api_test(PBMazeParallelEnv(config), num_cycles=200)


def test_parallel_seed_test():
    parallel_seed_test(lambda: PBMazeParallelEnv(PBMazeConfig.mpbmaze(noise=0.5)))


def test_spaces_metadata_and_state():
    env = PBMazeParallelEnv()
    assert env.metadata["name"] == "pbmaze_v0" and env.metadata["is_parallelizable"]
    assert env.metadata["render_modes"] == ["ansi", "rgb_array"]
    assert env.possible_agents == AGENTS and env.agents == []
    central = PBMazeEnv()
    for agent in AGENTS:
        assert env.observation_space(agent) is env.observation_space(agent)
        assert isinstance(env.observation_space(agent), spaces.Box)
        assert env.observation_space(agent) == central.observation_space[agent]
        assert env.action_space(agent) == spaces.Discrete(7)
    obs, infos = env.reset(seed=0)
    assert env.agents == AGENTS and set(obs) == set(infos) == set(AGENTS)
    goal_up = infos["sender"]["goal"] == "up"
    # sender (4, 1) of x 0..7, receiver (2, 1) of x 0..4, the goal one-hot, token 0, t 0
    expected = [4 / 7, 0.5, 0.5, 0.5, float(goal_up), float(not goal_up), 0.0, 0.0]
    np.testing.assert_allclose(env.state(), expected, rtol=1e-6)
    np.testing.assert_array_equal(env.state(), central.maze.global_state(env.env.maze_state))
    with pytest.raises(ValueError, match="agent"):
        env.observation_space("listener")
    with pytest.raises(ValueError, match="agent"):
        env.action_space(0)


def test_shared_reward_per_agent_flags_and_infos_then_agents_leave():
    env = PBMazeParallelEnv()
    for seed in range(100):
        _, infos = env.reset(seed=seed)
        if infos["sender"]["goal"] == "up":
            break
    for receiver_action in (RIGHT, RIGHT):
        obs, rewards, terms, truncs, infos = env.step({"sender": NOOP, "receiver": receiver_action})
        assert rewards == {"sender": 0.0, "receiver": 0.0} and env.agents == AGENTS
        assert terms == truncs == {"sender": False, "receiver": False}
    obs, rewards, terms, truncs, infos = env.step({"sender": NOOP, "receiver": UP})
    assert rewards == {"sender": 1.0, "receiver": 1.0}
    assert terms == {"sender": True, "receiver": True} and truncs == {"sender": False, "receiver": False}
    assert infos["sender"] == infos["receiver"] and infos["sender"] is not infos["receiver"]
    assert infos["receiver"]["receiver_pos"] == (4, 0) and "mi_table" in infos["sender"]
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"sender": NOOP, "receiver": NOOP})


def test_truncation_empties_agents():
    env = PBMazeParallelEnv(PBMazeConfig.spbmaze(episode_limit=3))
    env.reset(seed=0)
    truncs = [env.step({"sender": NOOP, "receiver": NOOP})[3] for _ in range(3)]
    assert [t["sender"] for t in truncs] == [False, False, True] and env.agents == []


def test_steps_are_the_central_env_steps():
    """Same seed and actions: observations, rewards, flags, infos and state equal the central env's."""
    config = PBMazeConfig.mpbmaze(noise=0.5)
    par, central = PBMazeParallelEnv(config), PBMazeEnv(config)
    rng = np.random.default_rng(0)
    for seed in range(5):
        obs, infos = par.reset(seed=seed)
        cobs, cinfo = central.reset(seed=seed)
        assert all(np.array_equal(obs[a], cobs[a]) for a in AGENTS) and infos["sender"] == cinfo
        while par.agents:
            a_s, a_r = (int(a) for a in rng.integers(7, size=2))
            obs, rewards, terms, truncs, infos = par.step({"sender": a_s, "receiver": a_r})
            cobs, r, te, tr, cinfo = central.step((a_s, a_r))
            assert all(np.array_equal(obs[a], cobs[a]) for a in AGENTS)
            assert rewards["sender"] == r and terms["receiver"] == te and truncs["sender"] == tr
            assert infos["receiver"]["message_delivered"] == cinfo["message_delivered"]
            assert infos["sender"]["mi"] == cinfo["mi"]
            assert np.array_equal(par.state(), central.state())


def test_the_token_reaches_the_receiver_observation():
    env = PBMazeParallelEnv()
    env.reset(seed=0)
    for a_s, a_r in [(RIGHT, LEFT), (RIGHT, LEFT), (RIGHT, NOOP), (HINT_DOWN, NOOP)]:
        obs, *_, infos = env.step({"sender": a_s, "receiver": a_r})
    assert obs["receiver"][-1] == 1 and infos["receiver"]["message_delivered"]


BAD_ACTIONS = {
    "missing receiver": {"sender": NOOP},
    "unknown agent": {"sender": NOOP, "receiver": NOOP, "listener": NOOP},
    "out of range": {"sender": 7, "receiver": NOOP},
    "negative": {"sender": NOOP, "receiver": -1},
    "not an int": {"sender": 1.5, "receiver": NOOP},
    "bool": {"sender": True, "receiver": NOOP},
    "numpy bool": {"sender": NOOP, "receiver": np.False_},
    "None": {"sender": None, "receiver": NOOP},
    "string": {"sender": "LEFT", "receiver": NOOP},
    "wrong shape": {"sender": np.array([1, 2]), "receiver": NOOP},
    "not a dict": [NOOP, NOOP],
}


@pytest.mark.parametrize("actions", BAD_ACTIONS.values(), ids=BAD_ACTIONS.keys())
def test_bad_actions_raise_value_error(actions):
    env = PBMazeParallelEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="actions"):
        env.step(actions)
    assert env.agents == AGENTS  # a rejected step does not advance the episode
    assert env.env.maze_state.t == 0


def test_reset_seeding_and_render():
    def run(seed: int) -> list:
        env = PBMazeParallelEnv(PBMazeConfig.mpbmaze(noise=0.5), render_mode="ansi")
        env.reset(seed=seed)
        frames = [env.render()]
        for _ in range(15):
            if not env.agents:
                env.reset()
            env.step({"sender": HINT_DOWN if len(frames) % 2 else UP, "receiver": LEFT})
            frames.append(env.render())
        return frames

    frames = run(3)
    assert frames == run(3)
    # the frames are the central env's after the same steps
    central = PBMazeEnv(PBMazeConfig.mpbmaze(noise=0.5), render_mode="ansi")
    central.reset(seed=3)
    expected, done = [central.render()], False
    for _ in range(15):
        if done:
            central.reset()
        *_, terminated, truncated, _ = central.step((HINT_DOWN if len(expected) % 2 else UP, LEFT))
        done = terminated or truncated
        expected.append(central.render())
    assert frames == expected and len(set(frames)) > 1
    image = PBMazeParallelEnv(render_mode="rgb_array")
    image.reset(seed=0)
    picture = PBMazeEnv(render_mode="rgb_array")
    picture.reset(seed=0)
    np.testing.assert_array_equal(image.render(), picture.render())
    assert image.render().shape == (3 * 24, (8 + 1 + 5) * 24, 3)
