"""PBMazeEnv: the central Gymnasium env driven through its public API, and its info dict (quick to
deep-copy, as SB3's DummyVecEnv does every step). Its agreement with the core, step for step, is
in ``test_pbmaze_matches_core.py``."""

from __future__ import annotations

import copy
import json
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from helpers import MI_NOISELESS, TO_BOOTHS, reset_with_goal
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_ctd  # noqa: F401  (registers the environments)
from sb3_ctd.envs.pbmaze import PBMazeEnv, Position, StepInfo
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import DOWN, GOAL_DOWN, GOAL_UP, HINT_DOWN, HINT_UP, LEFT, NOOP, RIGHT, UP
from sb3_ctd.registry import make_env

RESET_KEYS = {"sender_pos", "receiver_pos", "goal", "channel_live", "booth"}
STEP_KEYS = RESET_KEYS | {"mi", "mi_table", "message_delivered"}
#: p(token | action) off the channel: every action sends nothing
DEAD_TABLE = [[1.0, 0.0, 0.0]] * 7


def play(env: PBMazeEnv, actions) -> list[tuple]:
    return [env.step(np.array(a)) for a in actions]


def token(obs: dict) -> float:
    return obs["receiver"][-1]


@pytest.mark.parametrize("goal", ["up", "down"])
def test_info_keys_and_values_on_reset_and_step(goal):
    env = PBMazeEnv()
    obs, info = reset_with_goal(env, goal)
    assert set(info) == RESET_KEYS
    assert info["sender_pos"] == (4, 1) and info["receiver_pos"] == (2, 1)
    assert info["channel_live"] is False and info["booth"] is None
    # the goal the info names is the one the sender sees: its last two entries, one-hot (up, down)
    assert info["goal"] == goal and obs["sender"][-2:].tolist() == ([1, 0] if goal == "up" else [0, 1])
    assert env.maze_state.goal == (GOAL_UP if goal == "up" else GOAL_DOWN)
    _, _, _, _, info = env.step(np.array([RIGHT, LEFT]))
    assert set(info) == STEP_KEYS
    assert info["sender_pos"] == (5, 1) and info["receiver_pos"] == (1, 1) and info["goal"] == goal
    # off the channel: no MI, no message, every action's token is 0
    assert info["mi"] == 0.0 and type(info["mi"]) is float  # a float: infos go into JSON logs
    assert info["message_delivered"] is False and info["mi_table"].tolist() == DEAD_TABLE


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
    assert token(obs) == -1 and info["message_delivered"]
    assert info["mi"] == pytest.approx(MI_NOISELESS, abs=1e-12)
    table = info["mi_table"].tolist()
    assert table[HINT_UP] == [0, 1, 0] and table[HINT_DOWN] == [0, 0, 1] and table[NOOP] == [1, 0, 0]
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
    # mi: the state acted in, live; channel_live: the state after the step, which is not
    assert info["receiver_pos"] == (1, 1) and not info["channel_live"]
    assert info["mi"] == pytest.approx(MI_NOISELESS, abs=1e-12)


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
    reset_with_goal(env, "down")
    # sender (4, 1) of x 0..7, receiver (2, 1) of x 0..4, goal down, token 0, t 0 of 20
    np.testing.assert_allclose(env.state(), [4 / 7, 0.5, 0.5, 0.5, 0.0, 1.0, 0.0, 0.0], rtol=1e-6)
    env.step((RIGHT, LEFT))
    env.step((RIGHT, LEFT))
    env.step((RIGHT, NOOP))
    env.step((HINT_UP, NOOP))  # delivered: the token -1 is in the state after the step
    np.testing.assert_allclose(env.state(), [1.0, 0.5, 0.0, 0.5, 0.0, 1.0, -1.0, 4 / 20], rtol=1e-6)
    assert env.state().dtype == np.float32 and env.state_space.contains(env.state())
    env.reset(seed=0)
    text = env.render()
    assert text.splitlines()[1] == "....S..B#b.R.."
    image = PBMazeEnv(render_mode="rgb_array")
    image.reset(seed=0)
    assert image.render().shape == (3 * 24, (8 + 1 + 5) * 24, 3)
    with pytest.raises(ValueError, match="render_mode"):
        PBMazeEnv(render_mode="human")


# ---------------------------------------------------------------------------- the info dict
def step_info() -> StepInfo:
    env = PBMazeEnv()
    env.reset(seed=0)
    return env.step((RIGHT, LEFT))[4]


def test_info_is_a_plain_dict_of_the_same_keys_and_values():
    info = step_info()
    assert isinstance(info, dict) and isinstance(info, StepInfo)
    assert info["sender_pos"] == (5, 1) and info["receiver_pos"] == (1, 1)
    assert isinstance(info["sender_pos"], tuple) and info["sender_pos"].x == 5
    plain = json.loads(json.dumps({k: v for k, v in info.items() if k != "mi_table"}))
    assert plain["sender_pos"] == [5, 1] and plain["goal"] == info["goal"]
    assert pickle.loads(pickle.dumps(info))["mi_table"].tolist() == info["mi_table"].tolist()


def test_deep_copy_shares_only_what_cannot_change():
    info = step_info()
    info["terminal_observation"] = {"sender": np.zeros(3)}  # what a VecEnv adds in place
    info["episode"] = {"r": 1.0, "l": 3}  # what Monitor adds
    copied = copy.deepcopy(info)
    assert type(copied) is StepInfo and copied.keys() == info.keys()
    assert copied["sender_pos"] is info["sender_pos"] and copied["goal"] is info["goal"]
    for key in ("mi_table", "terminal_observation", "episode"):
        assert copied[key] is not info[key]
    assert not np.shares_memory(copied["mi_table"], info["mi_table"])
    assert copied["terminal_observation"]["sender"] is not info["terminal_observation"]["sender"]
    np.testing.assert_array_equal(copied["mi_table"], info["mi_table"])
    assert copied["episode"] == info["episode"]
    copied["mi_table"][:] = 7.0  # the copy is independent of the original
    assert info["mi_table"].max() == 1.0
    assert copy.deepcopy(Position(1, 2)) == (1, 2)


def test_a_dummy_vec_env_reports_the_same_infos():
    venv = make_env("SPBMaze-v0", n_envs=2, seed=0)
    venv.reset()
    central = PBMazeEnv()
    central.reset(seed=0)  # make_env (SB3's make_vec_env) seeds env i with seed + i
    _, _, _, infos = venv.step(np.array([(RIGHT, LEFT), (NOOP, NOOP)]))
    *_, expected = central.step((RIGHT, LEFT))
    assert infos[0]["sender_pos"] == expected["sender_pos"] and infos[0]["goal"] == expected["goal"]
    np.testing.assert_array_equal(infos[0]["mi_table"], expected["mi_table"])
