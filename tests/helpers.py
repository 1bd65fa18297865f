"""What several test files share: envs, a log capture, observation sequences, greedy rollouts and a
check that stored episodes are true episodes of the maze.

Imported as ``import helpers`` / ``from helpers import ...``: pyproject's pytest ``pythonpath``
puts ``tests/`` on ``sys.path`` (the test files themselves are imported with
``--import-mode=importlib``, so that two of them may share a basename in different folders).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.vec_env import VecEnv

import sb3_ctd  # noqa: F401  (registers the environments)
from sb3_ctd.channel.protocol import ChannelProtocol
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import AGENTS, GOAL_DOWN, GOAL_UP, LEFT, NOOP, RIGHT, Maze, MazeState
from sb3_ctd.registry import constructor_parameters, get_algorithm, make_env

SPBMAZE_ID = "sb3_ctd/SPBMaze-v0"
#: I(A; O) in bits on a noiseless live channel under uniform p(a): the entropy of the token,
#: H(5/7, 1/7, 1/7) (five actions send nothing, each hint its own token): 1.1488.
MI_NOISELESS = -5 / 7 * math.log2(5 / 7) - 2 / 7 * math.log2(1 / 7)
#: SPBMaze: both agents to their booths (sender RIGHT x3, receiver LEFT x2)
TO_BOOTHS = [(RIGHT, LEFT), (RIGHT, LEFT), (RIGHT, NOOP)]
#: SPBMaze with both agents starting on their booths (the channel live from the first step)
ON_BOOTHS = PBMazeConfig.spbmaze(sender_start=(7, 1), receiver_start=(0, 1))
#: small networks for the learners' quick runs
TINY_NETS = {"lstm_hidden_size": 8, "hidden_size": 8}
#: a short warm-up and small batches for CTDUL's quick runs (its DIAL replay takes the main batch size)
QUICK_CTDUL = {"learning_starts": 50, "batch_size": 4}
#: the same for DIAL's, whose DIAL batch is its own parameter
QUICK_DIAL = {**QUICK_CTDUL, "dial_batch_size": 4}


def spbmaze(**overrides: Any) -> gym.Env:
    """A fresh SPBMaze (``gym.make``), config fields overridden by keyword."""
    return gym.make(SPBMAZE_ID, **overrides)


def spbmaze_vec(n_envs: int = 1, seed: int | None = None, algo: str | None = None) -> VecEnv:
    """A VecEnv of ``n_envs`` monitored SPBMazes (the registry's ``make_env``), with the env
    overrides of the registered algorithm ``algo``."""
    return make_env("SPBMaze-v0", n_envs, seed=seed, algo=algo)


def on_booths() -> gym.Env:
    """SPBMaze with both agents starting on their booths (the channel given)."""
    return gym.make("sb3_ctd/PBMaze-v0", config=ON_BOOTHS)


def reset_with_goal(env: gym.Env, goal: str) -> tuple[dict, dict]:
    """Reset with the first seed whose goal is ``goal`` (the goal is drawn at reset)."""
    for seed in range(100):
        obs, info = env.reset(seed=seed)
        if info["goal"] == goal:
            return obs, info
    raise AssertionError("no seed gives that goal")


def quick_overrides(name: str, **extra: Any) -> dict[str, Any]:
    """Hyper-parameters that make the registered algorithm ``name`` cheap to train a few hundred
    steps: tiny networks, a short warm-up, small batches; a CTDUL entry switches to utilization
    after 8 episodes, so that both of its stages run."""
    params = constructor_parameters(get_algorithm(name).cls)
    overrides: dict[str, Any] = {"policy_kwargs": dict(TINY_NETS), "learning_starts": 50, "batch_size": 4}
    if "dial_batch_size" in params:
        overrides["dial_batch_size"] = 4
    if "n_discovery_episodes" in params:
        overrides.update(n_discovery_episodes=8, switch="fixed")
    return {**overrides, **extra}


# ---------------------------------------------------------------------------- logs
class Capture(KVWriter):
    """Keeps every dumped row of the SB3 logger."""

    def __init__(self) -> None:
        self.rows: list[dict] = []

    def write(self, key_values, key_excluded, step=0) -> None:
        self.rows.append(dict(key_values))


def captured(model) -> Capture:
    """Route ``model``'s SB3 logger into a :class:`Capture` and return it."""
    capture = Capture()
    model.set_logger(Logger(folder=None, output_formats=[capture]))
    return capture


# ---------------------------------------------------------------------------- observations
def random_rollout(
    env: gym.Env, n_steps: int, seed: int = 0
) -> tuple[list[dict[str, np.ndarray]], np.ndarray]:
    """The observations of a random-action rollout of ``n_steps`` steps (resets included) and
    whether each one starts an episode."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    observations, starts, start = [], [], True
    for _ in range(n_steps):
        observations.append(obs)
        starts.append(start)
        obs, _, terminated, truncated, _ = env.step(rng.integers(0, 7, size=2))
        start = terminated or truncated
        if start:
            obs, _ = env.reset()
    return observations, np.array(starts)


def stack(observations: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """A list of per-step Dict observations as one Dict of arrays, agent -> (steps, obs_dim)."""
    return {a: np.stack([o[a] for o in observations]) for a in AGENTS}


def greedy_actions(model, observations: dict[str, np.ndarray], starts: np.ndarray) -> dict[str, np.ndarray]:
    """The greedy joint actions of ``model`` along a stacked observation sequence (one env), and
    its policy's distributions there."""
    state, actions, probs = None, [], []
    for t in range(len(starts)):
        obs = {a: observations[a][t : t + 1] for a in AGENTS}
        start = starts[t : t + 1]
        probs.append(model.policy.action_probabilities(obs, state=state, episode_start=start)[0][0])
        action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
        actions.append(action[0])
    return {"actions": np.array(actions), "probs": np.array(probs)}


def greedy_episodes(model, env: gym.Env, n_episodes: int, seed: int) -> list[tuple[float, int]]:
    """(return, length) of ``n_episodes`` greedy episodes on one env seeded once with ``seed``:
    what :func:`sb3_ctd.evaluate` must average, computed without it."""
    episodes = []
    obs, _ = env.reset(seed=seed)
    state, start = None, np.ones(1, dtype=bool)
    for _ in range(n_episodes):
        total, length, done = 0.0, 0, False
        while not done:
            batch = {a: obs[a][None] for a in AGENTS}
            action, state = model.predict(batch, state=state, episode_start=start, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action[0])
            total, length = total + float(reward), length + 1
            done = terminated or truncated
            start = np.array([done])
        episodes.append((total, length))
        obs, _ = env.reset()
    return episodes


# ---------------------------------------------------------------------------- stored episodes
def _state_of(maze: Maze, sender_obs: np.ndarray, receiver_obs: np.ndarray, t: int) -> MazeState:
    """The maze state an observation pair shows (the agents' cells, the goal, the token)."""
    n_s, n_r = maze.n_sender_cells, maze.n_receiver_cells
    sender = int(np.flatnonzero(sender_obs[2 * n_s : 3 * n_s])[0])
    receiver = int(np.flatnonzero(receiver_obs[2 * n_r : 3 * n_r])[0])
    goal = GOAL_UP if sender_obs[-2] == 1 else GOAL_DOWN
    values = (sender, receiver, goal, int(receiver_obs[-1]), t)
    return MazeState(*(np.array([v]) for v in values))


def assert_episodes_follow_the_maze(buffer, config: PBMazeConfig) -> int:
    """Every episode stored in ``buffer`` is a true episode of the maze: it starts in the maze's
    start state, each stored joint action leads from one stored observation pair to the next with
    the stored reward (the delivery draw read from the token of the next stored observation), and it ends
    exactly where the maze ends it (an exit or the episode limit). Returns the episodes checked."""
    maze = Maze.from_config(config)
    n = len(buffer)
    assert n > 0, "no episode stored"
    batch = buffer.get(np.arange(n))
    obs = {a: batch.observations[a].numpy() for a in AGENTS}
    actions, rewards = batch.actions.numpy(), batch.rewards.numpy()
    terminated, delivered = batch.terminated.numpy(), obs["receiver"][:, 1:, -1] != 0
    for i, length in enumerate(batch.lengths.tolist()):
        state = _state_of(maze, obs["sender"][i, 0], obs["receiver"][i, 0], 0)
        start = maze.reset_state(state.goal)
        assert [int(v[0]) for v in state] == [int(v[0]) for v in start], f"episode {i} starts elsewhere"
        sender_obs = maze.sender_observation(start.sender, start.goal)[0]
        np.testing.assert_array_equal(obs["sender"][i, 0], sender_obs)
        np.testing.assert_array_equal(obs["receiver"][i, 0], maze.receiver_observation(start.receiver, 0)[0])
        for t in range(length):
            uniform = np.array([0.0 if delivered[i, t] else np.nextafter(1.0, 0.0)])
            out = maze.step(state, actions[i, t, :1], actions[i, t, 1:], uniform)
            assert bool(out.delivered[0]) == bool(delivered[i, t]), (i, t)
            np.testing.assert_array_equal(
                obs["sender"][i, t + 1], maze.sender_observation(out.state.sender, out.state.goal)[0]
            )
            np.testing.assert_array_equal(
                obs["receiver"][i, t + 1], maze.receiver_observation(out.state.receiver, out.state.token)[0]
            )
            assert rewards[i, t] == np.float32(out.reward[0]), (i, t)
            assert bool(terminated[i, t]) == bool(out.terminated[0]), (i, t)
            ended = bool(out.terminated[0] or out.truncated[0])
            assert ended == (t == length - 1), f"episode {i} goes on after its end, or stops before it"
            state = out.state
    return n


def three_word_channel(**overrides: Any) -> ChannelProtocol:
    """A channel of three words heard one-hot in entries 1-3 of a receiver's observation."""
    kwargs: dict[str, Any] = dict(
        n_actions=(3, 5),
        message_actions=(0, 1, 2),
        token_index=1,
        token_values=((0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)),
        episode_limit=5,
        identity="three words",
        token_width=3,
    )
    return ChannelProtocol(**{**kwargs, **overrides})
