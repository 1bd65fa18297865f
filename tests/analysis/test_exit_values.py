"""The receiver's value of the goal's exit after each token, on pairs whose answer is known."""

from __future__ import annotations

from importlib.resources import files

import numpy as np
import pytest
from scripted_pairs import Pair

from sb3_ctd.analysis.exit_values import exit_distances, exit_values, exit_values_of, guide_move
from sb3_ctd.common.policies import MlpLstmPolicy
from sb3_ctd.envs.pbmaze import PBMazeEnv
from sb3_ctd.maze.config import PBMazeConfig

SPBMAZE = PBMazeConfig.spbmaze()


class ConstantQ(Pair):
    """A scripted pair whose receiver reports the same Q-value for every action."""

    value = 0.25

    def q_values(self, obs, state=None, episode_start=None):
        return np.full((len(obs["sender"]), 2, 7), self.value), state


@pytest.mark.parametrize("goal", [0, 1])
def test_the_guide_reaches_the_goals_exit_in_the_fewest_moves(goal):
    maze = PBMazeEnv(SPBMAZE).maze
    distances = exit_distances(maze, goal)
    paid = np.flatnonzero(maze.exit_reward[:, goal] > 0)
    assert len(paid) == 1 and distances[paid[0]] == 0 and (distances[maze.is_exit] >= 0).all()
    floor = maze.receiver_floor.ravel() & ~maze.is_exit  # an exit ends the episode
    for cell in np.flatnonzero(floor & (distances > 0)):
        walked, moves = int(cell), 0
        while distances[walked] > 0:
            walked = int(maze.receiver_next[walked, guide_move(maze, distances, walked)])
            moves += 1
            assert not maze.is_exit[walked] or walked in paid  # never through the other exit
        assert walked in paid and moves == distances[cell]


def test_a_receiver_that_ignores_the_token_is_guided_to_the_right_exit():
    rows = {(r.goal, r.token): r for r in exit_values(ConstantQ(listen=False), SPBMAZE, 20)}
    assert set(rows) == {("up", -1), ("down", 1)} and sum(r.episodes for r in rows.values()) == 20
    assert rows["up", -1].greedy_return == 1.0 and rows["down", 1].greedy_return == -0.5
    for row in rows.values():
        assert row.guided_return == 1.0 and row.q_walk == row.q_exit == ConstantQ.value


def test_the_shipped_policy_values_both_exits_near_their_return():
    policy = MlpLstmPolicy.load(files("sb3_ctd.data").joinpath("ctdul_spbmaze.zip"), device="cpu")
    rows = exit_values(policy, SPBMAZE, 20)
    assert {(r.goal, r.token) for r in rows} == {("up", -1), ("down", 1)}
    for row in rows:
        assert row.greedy_return == row.guided_return == 1.0
        assert row.q_exit is not None and row.q_exit > 0.8


def test_a_policy_without_q_values_is_refused_or_skipped():
    with pytest.raises(ValueError, match="q_values"):
        exit_values(Pair(), SPBMAZE, 5)
    assert exit_values_of(Pair(), SPBMAZE, 5) is None
    with pytest.raises(ValueError, match="n_episodes"):
        exit_values(ConstantQ(), SPBMAZE, 0)
