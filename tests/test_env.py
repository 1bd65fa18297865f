"""PBMazeEnv: the central Gymnasium env, driven through its public API, and its agreement with the core."""

from __future__ import annotations

import copy
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_ctd  # noqa: F401  (registers the environments)
from sb3_ctd.envs.pbmaze import PBMazeEnv
from sb3_ctd.maze.config import Booth, PBMazeConfig
from sb3_ctd.maze.core import DOWN, HINT_DOWN, HINT_UP, LEFT, NOOP, RIGHT, UP

RESET_KEYS = {"sender_pos", "receiver_pos", "goal", "channel_live", "booth"}
STEP_KEYS = RESET_KEYS | {"mi", "mi_table", "message_delivered"}
MI_NOISELESS = 1.1488
#: SPBMaze: both agents to their booths (sender RIGHT x3, receiver LEFT x2)
TO_BOOTHS = [(RIGHT, LEFT), (RIGHT, LEFT), (RIGHT, NOOP)]


def reset_with_goal(env: PBMazeEnv, goal: str) -> tuple[dict, dict]:
    """Reset with the first seed whose goal is ``goal`` (the goal is drawn at reset)."""
    for seed in range(100):
        obs, info = env.reset(seed=seed)
        if info["goal"] == goal:
            return obs, info
    raise AssertionError("no seed gives that goal")


def play(env: PBMazeEnv, actions) -> list[tuple]:
    return [env.step(np.array(a)) for a in actions]


def token(obs: dict) -> float:
    return obs["receiver"][-1]


def test_info_keys_on_reset_and_step():
    env = PBMazeEnv()
    _, info = env.reset(seed=0)
    assert set(info) == RESET_KEYS
    assert info["sender_pos"] == (4, 1) and info["receiver_pos"] == (2, 1)
    assert info["goal"] in ("up", "down") and info["channel_live"] is False and info["booth"] is None
    _, _, _, _, info = env.step(np.array([RIGHT, LEFT]))
    assert set(info) == STEP_KEYS
    assert info["mi_table"].shape == (7, 3) and isinstance(info["mi"], float)
    assert isinstance(info["message_delivered"], bool)


@pytest.mark.parametrize(
    ("goal", "exit_action", "reward"),
    [("up", UP, 1.0), ("up", DOWN, -0.5), ("down", DOWN, 1.0), ("down", UP, -0.5)],
)
def test_exits_end_the_episode_with_their_reward(goal, exit_action, reward):
    env = PBMazeEnv()
    reset_with_goal(env, goal)
    steps = play(
        env, [(NOOP, RIGHT), (NOOP, RIGHT), (NOOP, exit_action)]
    )  # (2, 1) -> junction (4, 1) -> exit
    assert [s[2] for s in steps] == [False, False, True] and not any(s[3] for s in steps)
    obs, r, _, _, info = steps[-1]
    assert r == reward and [s[1] for s in steps[:2]] == [0.0, 0.0]
    exit_cell = (4, 0) if exit_action == UP else (4, 2)
    assert info["receiver_pos"] == exit_cell  # the final observation shows the receiver on the exit
    n_r = env.maze.n_receiver_cells
    assert obs["receiver"][2 * n_r + env.maze.receiver_cell(*exit_cell)] == 1
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.array([NOOP, NOOP]))


def test_truncation_at_the_episode_limit():
    env = PBMazeEnv(PBMazeConfig.spbmaze(episode_limit=5))
    env.reset(seed=0)
    steps = play(env, [(NOOP, NOOP)] * 5)
    assert [s[3] for s in steps] == [False] * 4 + [True]
    assert not any(s[2] for s in steps) and all(s[1] == 0 for s in steps)


def test_exit_on_the_last_allowed_step_is_terminated_not_truncated():
    env = PBMazeEnv()
    reset_with_goal(env, "up")
    steps = play(env, [(NOOP, NOOP)] * 17 + [(NOOP, RIGHT), (NOOP, RIGHT), (NOOP, UP)])
    assert len(steps) == env.config.episode_limit
    _, reward, terminated, truncated, _ = steps[-1]
    assert terminated and not truncated and reward == 1.0
    assert not any(s[2] or s[3] for s in steps[:-1])


def test_hint_is_delivered_only_on_a_live_channel_and_the_token_is_transient():
    env = PBMazeEnv()
    env.reset(seed=0)
    # on the way: the sender hints before reaching its booth, nothing arrives
    obs, _, _, _, info = env.step(np.array([HINT_UP, LEFT]))
    assert token(obs) == 0 and not info["message_delivered"] and info["mi"] == 0
    steps = play(env, [(RIGHT, LEFT), (RIGHT, NOOP), (RIGHT, NOOP)])
    obs, _, _, _, info = steps[-1]
    assert info["sender_pos"] == (7, 1) and info["receiver_pos"] == (0, 1)
    assert info["channel_live"] and info["booth"] == "booth" and info["mi"] == 0  # mi: the state acted in
    obs, _, _, _, info = env.step(np.array([HINT_UP, NOOP]))
    assert (
        token(obs) == -1 and info["message_delivered"] and info["mi"] == pytest.approx(MI_NOISELESS, abs=1e-4)
    )
    assert info["mi_table"][HINT_UP].tolist() == [0, 1, 0] and info["mi_table"][HINT_DOWN].tolist() == [
        0,
        0,
        1,
    ]
    assert info["mi_table"][NOOP].tolist() == [1, 0, 0]
    obs, _, _, _, info = env.step(np.array([HINT_DOWN, NOOP]))
    assert token(obs) == 1
    obs, _, _, _, info = env.step(np.array([NOOP, NOOP]))  # a phone call is heard once
    assert token(obs) == 0 and not info["message_delivered"]
    # the receiver on its booth but the sender off it: nothing
    play(env, [(LEFT, NOOP)])
    obs, _, _, _, info = env.step(np.array([HINT_DOWN, NOOP]))
    assert token(obs) == 0 and not info["message_delivered"] and info["mi"] == 0


def test_hint_sent_on_the_booths_is_delivered_even_if_the_receiver_steps_off():
    env = PBMazeEnv()
    env.reset(seed=0)
    play(env, TO_BOOTHS)
    obs, _, _, _, info = env.step(np.array([HINT_DOWN, RIGHT]))
    assert info["message_delivered"] and token(obs) == 1
    assert info["receiver_pos"] == (1, 1) and not info["channel_live"] and info["mi"] > 1


def test_cost_on_every_step_on_a_costly_booth():
    env = PBMazeEnv(PBMazeConfig.mpbmaze())
    env.reset(seed=0)
    assert env.step(np.array([RIGHT, NOOP]))[1] == 0  # onto the costly booth: decided before the move
    assert env.step(np.array([NOOP, NOOP]))[1] == pytest.approx(-0.4)  # standing on it costs
    _, reward, _, _, info = env.step(np.array([HINT_UP, LEFT]))
    assert reward == pytest.approx(-0.4) and info["booth"] == "costly"
    assert env.step(np.array([LEFT, NOOP]))[1] == pytest.approx(-0.4)  # the step off still pays
    assert env.step(np.array([NOOP, NOOP]))[1] == 0


def test_cost_on_every_hint_on_a_costly_booth():
    env = PBMazeEnv(PBMazeConfig.mpbmaze(booth_cost_per="hint"))
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.array([RIGHT, NOOP]))  # onto the costly booth (4, 1)
    assert info["booth"] == "costly" and reward == 0 and not info["channel_live"]
    _, reward, _, _, info = env.step(np.array([HINT_UP, LEFT]))  # not live: still costs
    assert reward == pytest.approx(-0.4) and not info["message_delivered"] and info["channel_live"]
    obs, reward, _, _, info = env.step(np.array([HINT_DOWN, NOOP]))  # live: costs and is delivered
    assert reward == pytest.approx(-0.4) and info["message_delivered"] and token(obs) == 1
    assert env.step(np.array([NOOP, NOOP]))[1] == 0  # no hint, no cost


def test_intermediate_reward():
    env = PBMazeEnv(PBMazeConfig.spbmaze(use_intermediate_reward=True))
    env.reset(seed=0)
    assert [s[1] for s in play(env, TO_BOOTHS)] == [0, 0, 0]
    rewards = [s[1] for s in play(env, [(NOOP, NOOP), (HINT_UP, RIGHT), (NOOP, NOOP)])]
    assert rewards == [1.0, 1.0, 0.0]  # decided on the state acted in: the step off still pays


def test_decoys_do_nothing_and_are_visible():
    env = PBMazeEnv()
    obs, _ = env.reset(seed=0)
    n_s = env.maze.n_sender_cells
    for x, y in ((0, 0), (2, 2)):
        cell = env.maze.sender_cell(x, y)
        assert obs["sender"][n_s + cell] == 1 and obs["sender"][cell] == 0  # booth channel, not a wall
    steps = play(env, [(LEFT, LEFT), (LEFT, LEFT), (LEFT, NOOP), (LEFT, NOOP), (UP, NOOP)])
    assert steps[-1][4]["sender_pos"] == (0, 0) and steps[-1][4]["booth"] is None
    assert not steps[-1][4]["channel_live"]
    for hint in (HINT_UP, HINT_DOWN):
        obs, reward, _, _, info = env.step(np.array([hint, NOOP]))
        assert token(obs) == 0 and not info["message_delivered"] and info["mi"] == 0 and reward == 0


def test_decoys_are_redrawn_with_reinit_decoys():
    config = PBMazeConfig.spbmaze(reinit_decoys=True, decoys=4)
    env = PBMazeEnv(config)
    n_s = env.maze.n_sender_cells
    layouts, walls = set(), set()
    for seed in range(40):
        obs, _ = env.reset(seed=seed)
        decoys = env.maze.decoys
        assert len(set(decoys)) == 4 and (7, 1) not in decoys and config.sender_start not in decoys
        booth_channel = obs["sender"][n_s : 2 * n_s]
        marked = {env.maze.sender_xy(c) for c in np.flatnonzero(booth_channel)}
        assert marked == set(decoys) | {(7, 1)}
        layouts.add(decoys)
        walls.add(obs["sender"][:n_s].tobytes())
    assert len(layouts) > 10 and len(walls) > 1  # alcove decoys change the wall channel
    assert len({env.reset(seed=3)[0]["sender"].tobytes() for _ in range(3)}) == 1  # same seed, same layout


def test_a_noisy_booth_drops_messages_at_its_rate():
    noise = 0.3
    env = PBMazeEnv(PBMazeConfig.mpbmaze(noise=noise))
    env.reset(seed=0)
    delivered = []
    for _ in range(60):
        env.reset()
        play(env, [(UP, LEFT)])  # the noisy booth (3, 0) and the receiver's booth, in one step
        for _ in range(env.config.episode_limit - 1):
            obs, _, _, _, info = env.step(np.array([HINT_UP, NOOP]))
            assert info["booth"] == "noisy" and token(obs) == -info["message_delivered"]
            assert info["mi"] == pytest.approx(0.6701, abs=1e-4)
            delivered.append(info["message_delivered"])
    n, p = len(delivered), 1 - noise
    assert abs(np.mean(delivered) - p) < 4 * np.sqrt(p * (1 - p) / n)


@pytest.mark.parametrize(
    ("config", "noisy_path"),
    [
        (PBMazeConfig.spbmaze(), False),
        (
            PBMazeConfig.spbmaze(booths=(Booth((7, 1), cost=0.2, noise=0.5),), use_intermediate_reward=True),
            True,
        ),
        (PBMazeConfig.mpbmaze(noise=0.3), False),  # its noisy booth is an alcove, off the biased walk
        (PBMazeConfig.spbmaze(reinit_decoys=True, decoys=3), False),
    ],
    ids=["spb", "noisy-costly-ir", "mpb", "reinit"],
)
def test_env_agrees_with_the_batched_core_step_for_step(config, noisy_path):
    """Random trajectories: the env and ``Maze.step`` fed the same uniforms give the same everything."""
    env = PBMazeEnv(config)
    rng = np.random.default_rng(0)
    # biased towards the booths (sender right, receiver left) so that the channel is used often
    p_sender, p_receiver = [0.05, 0.35, 0.05, 0.05, 0.1, 0.2, 0.2], [0.3, 0.25, 0.1, 0.1, 0.15, 0.05, 0.05]
    delivered = dropped = exits = 0
    for episode in range(40):
        obs, _ = env.reset(seed=episode)
        maze, state = env.maze, env.maze_state
        done = False
        while not done:
            action = np.array([rng.choice(7, p=p_sender), rng.choice(7, p=p_receiver)])
            # the env draws its drop uniform from np_random only when 0 < p < 1; a copy sees the same draw
            uniform = copy.deepcopy(env.np_random).random()
            out = maze.step(state, action[0], action[1], uniform)
            obs, reward, terminated, truncated, info = env.step(action)
            dropped += bool(maze.p_deliver[state.sender, state.receiver, action[0]] > 0 and not out.delivered)
            state = out.state
            assert tuple(map(int, env.maze_state)) == tuple(map(int, state))
            assert reward == pytest.approx(float(out.reward))
            assert (terminated, truncated) == (out.terminated, out.truncated)
            assert info["message_delivered"] == out.delivered
            assert np.array_equal(obs["sender"], maze.sender_observation(state.sender, state.goal))
            assert np.array_equal(obs["receiver"], maze.receiver_observation(state.receiver, state.token))
            delivered += info["message_delivered"]
            exits += terminated
            done = terminated or truncated
    assert delivered > 0 and exits > 0  # the trajectories did reach the channel and the exits
    assert (dropped > 0) == noisy_path  # the env's own random draws were exercised where there is noise


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [
        ("sb3_ctd/SPBMaze-v0", {}),
        ("sb3_ctd/MPBMaze-v0", {}),
        ("sb3_ctd/PBMaze-v0", {"config": PBMazeConfig.spbmaze(reinit_decoys=True, decoys=2)}),
    ],
    ids=["spb", "mpb", "reinit"],
)
def test_gymnasium_and_sb3_env_checkers(env_id, kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(gym.make(env_id, **kwargs).unwrapped)
        sb3_check_env(gym.make(env_id, **kwargs).unwrapped)


def test_registered_ids_build_the_presets():
    assert gym.make("sb3_ctd/SPBMaze-v0").unwrapped.config == PBMazeConfig.spbmaze()
    assert gym.make("sb3_ctd/MPBMaze-v0").unwrapped.config == PBMazeConfig.mpbmaze(noise=0.5)
    assert gym.make("sb3_ctd/MPBMaze-v0", noise=0.1).unwrapped.config == PBMazeConfig.mpbmaze(noise=0.1)
    custom = PBMazeConfig.spbmaze(episode_limit=7)
    assert gym.make("sb3_ctd/PBMaze-v0", config=custom).unwrapped.config is custom
    assert gym.make(
        "sb3_ctd/SPBMaze-v0", use_intermediate_reward=True
    ).unwrapped.config.use_intermediate_reward


@pytest.mark.parametrize(
    "config", [PBMazeConfig.mpbmaze(noise=0.5), PBMazeConfig.spbmaze(reinit_decoys=True, decoys=3)]
)
def test_same_seed_same_trajectory(config):
    def trajectory(seed: int) -> list:
        env = PBMazeEnv(config)
        obs, info = env.reset(seed=seed)
        actions = np.random.default_rng(1).integers(7, size=(60, 2))
        out = [(obs["sender"].tobytes(), obs["receiver"].tobytes(), info["goal"])]
        for action in actions:
            obs, reward, terminated, truncated, info = env.step(action)
            out.append(
                (obs["sender"].tobytes(), obs["receiver"].tobytes(), reward, info["message_delivered"])
            )
            if terminated or truncated:
                obs, info = env.reset()
                out.append((obs["sender"].tobytes(), info["goal"]))
        return out

    assert trajectory(7) == trajectory(7)
    assert trajectory(7) != trajectory(8)


BAD_ACTIONS = {
    "three actions": np.array([1, 2, 3]),
    "one action": [1],
    "2x2 array": np.zeros((2, 2), dtype=int),
    "scalar": 3,
    "sender out of range": np.array([7, 0]),
    "receiver negative": (0, -1),
    "not ints": np.array([1.5, 0.0]),
    "strings": ("a", "b"),
    "None": None,
    "None in a pair": (None, 1),
    "bool array": np.array([True, False]),
    "bool in a pair": (True, 0),
    "numpy bool in a pair": (np.True_, 0),
    "float in a pair": (1.5, 0),
    "nan in a pair": (0, float("nan")),
    "array in a pair": (np.array([1]), 2),
    "list in a pair": ([1], 2),
    "three in a tuple": (1, 2, 3),
    "object array": np.array([1, 2], dtype=object),
    "dict": {0: 1, 1: 2},
    "range": range(2),
}


@pytest.mark.parametrize("action", BAD_ACTIONS.values(), ids=BAD_ACTIONS.keys())
def test_bad_actions_raise_value_error(action):
    env = PBMazeEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)
    assert env.maze_state.t == 0  # a rejected step does not advance the episode


@pytest.mark.parametrize(
    "action",
    [np.array([1, 2]), [1, 2], (np.int64(1), np.int32(2)), np.array([1.0, 2.0]), (1.0, np.float32(2))],
)
def test_good_action_forms(action):
    env = PBMazeEnv()
    env.reset(seed=0)
    assert env.step(action)[4]["sender_pos"] == (5, 1)


def test_state_and_render():
    env = PBMazeEnv(render_mode="ansi")
    env.reset(seed=0)
    state = env.state()
    assert state.shape == env.state_space.shape and env.state_space.contains(state)
    text = env.render()
    assert text.splitlines()[1] == "....S..B#b.R.."
    image = PBMazeEnv(render_mode="rgb_array")
    image.reset(seed=0)
    assert image.render().shape == (3 * 24, (8 + 1 + 5) * 24, 3)
    with pytest.raises(ValueError, match="render_mode"):
        PBMazeEnv(render_mode="human")
