"""The env's scalar step is the core's ``Maze.step``: every state, every joint action, every outcome
(and the ``maze_state`` setter that puts an episode in a chosen state, which the check needs), and
random trajectories of whole episodes, the env's own random draws included.

The env keeps a table-driven fast path of its own, so this checks it exhaustively against the one
source of truth for the dynamics: each state an episode can be in (sender cell, receiver cell,
goal, token, step), each of the 49 joint actions, with a fixed uniform for the delivery draw.
"""

from __future__ import annotations

import copy
import itertools

import numpy as np
import pytest

from sb3_ctd.envs.pbmaze import PBMazeEnv
from sb3_ctd.maze.config import Booth, PBMazeConfig
from sb3_ctd.maze.core import N_ACTIONS, NOOP, Maze, MazeState
from sb3_ctd.maze.mi import mi_rewards

CONFIGS = {
    # a noisy costly booth, an alcove booth, intermediate reward: every reward term at once
    "spb-noisy-costly-ir": PBMazeConfig.spbmaze(
        booths=(Booth((7, 1), cost=0.2, noise=0.5), Booth((5, 0), cost=0.1, noise=0.25, name="alcove")),
        use_intermediate_reward=True,
        episode_limit=6,
    ),
    "mpb-cost-per-hint": PBMazeConfig.mpbmaze(noise=0.3, booth_cost_per="hint", episode_limit=4),
}


class FixedUniform:
    """Stands in for the env's generator: its delivery draw is ``value``, the uniform the core is given."""

    def __init__(self) -> None:
        self.value = 0.0
        self.draws = 0

    def random(self) -> float:
        self.draws += 1
        return self.value


def states(maze: Maze) -> list[tuple[int, int, int, int, int]]:
    """Every state before an episode's end; ``t`` only matters at the limit, so three steps do."""
    senders = np.flatnonzero(maze.sender_floor.ravel())
    receivers = np.flatnonzero(maze.receiver_floor.ravel() & ~maze.is_exit)
    limit = maze.config.episode_limit
    steps = sorted({0, limit - 2, limit - 1} - {-1})
    return list(itertools.product(senders, receivers, (0, 1), (-1, 0, 1), steps))


@pytest.mark.parametrize("config", CONFIGS.values(), ids=CONFIGS.keys())
def test_every_state_and_joint_action_steps_as_the_core(config):
    env = PBMazeEnv(config)
    env.reset(seed=0)
    maze = env.maze
    draws = FixedUniform()
    env.np_random = draws
    grid = list(itertools.product(states(maze), range(N_ACTIONS), range(N_ACTIONS)))
    uniforms = np.random.default_rng(0).random(len(grid))
    rows = []
    for ((s, r, goal, token, t), a_s, a_r), uniform in zip(grid, uniforms.tolist()):
        draws.value = uniform
        env.maze_state = MazeState(s, r, goal, token, t)
        obs, reward, terminated, truncated, info = env.step((a_s, a_r))
        rows.append(
            (s, r, goal, token, t, a_s, a_r, *map(int, env.maze_state), reward, terminated, truncated)
            + (info["message_delivered"], info["mi"], obs["sender"], obs["receiver"], info["mi_table"])
        )
    columns = list(zip(*rows))
    start = MazeState(*(np.array(c) for c in columns[:5]))
    a_s, a_r = np.array(columns[5]), np.array(columns[6])
    out = maze.step(start, a_s, a_r, uniforms)

    assert np.array_equal(np.stack(columns[7:12], axis=1), np.stack(out.state, axis=1))
    np.testing.assert_allclose(columns[12], out.reward, rtol=0, atol=1e-12)
    assert np.array_equal(columns[13], out.terminated) and np.array_equal(columns[14], out.truncated)
    assert np.array_equal(columns[15], out.delivered)
    np.testing.assert_array_equal(columns[16], mi_rewards(maze)[start.sender, start.receiver])
    np.testing.assert_array_equal(
        np.stack(columns[17]), maze.sender_observation(out.state.sender, start.goal)
    )
    np.testing.assert_array_equal(
        np.stack(columns[18]), maze.receiver_observation(out.state.receiver, out.state.token)
    )
    np.testing.assert_array_equal(
        np.stack(columns[19]), maze.tables.token_probabilities[start.sender, start.receiver]
    )
    # the grid did reach every outcome: deliveries, drops, exits, truncations, costs, bonuses
    p = maze.p_deliver[start.sender, start.receiver, a_s]
    assert out.delivered.any() and ((p > 0) & ~out.delivered).any()
    assert out.terminated.any() and out.truncated.any()
    assert (
        maze.step_reward.take((start.sender * maze.n_receiver_cells + start.receiver) * N_ACTIONS + a_s) < 0
    ).any()
    # the env draws its uniform only when delivery is uncertain, as its fast path promises
    assert draws.draws == int(((p > 0) & (p < 1)).sum())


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


def test_maze_state_setter_starts_from_the_given_state():
    env = PBMazeEnv()
    env.reset(seed=0)
    maze = env.maze
    booth = maze.sender_cell(7, 1)
    env.maze_state = MazeState(booth, maze.receiver_booth, 1, 0, 19)
    assert tuple(map(int, env.maze_state)) == (booth, maze.receiver_booth, 1, 0, 19)
    obs, _, terminated, truncated, info = env.step((NOOP, NOOP))
    assert info["channel_live"] and info["goal"] == "down" and truncated and not terminated
    env.maze_state = MazeState(booth, maze.receiver_start, 0, 1, 0)  # a finished episode restarts
    obs, *_ = env.step((NOOP, NOOP))
    assert obs["receiver"][-1] == 0


@pytest.mark.parametrize(
    ("state", "match"),
    [
        ((0 * 8 + 3, 7, 0, 0, 0), "sender"),  # a wall
        ((12, 4, 0, 0, 0), "receiver"),  # the up exit
        ((12, 7, 2, 0, 0), "goal"),
        ((12, 7, 0, 2, 0), "token"),
        ((12, 7, 0, 0, 20), "t"),
        ((12, 7, 0, 0, -1), "t"),
    ],
)
def test_maze_state_setter_rejects_states_no_episode_is_in(state, match):
    env = PBMazeEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.maze_state = MazeState(*state)
