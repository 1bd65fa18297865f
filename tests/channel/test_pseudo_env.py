"""The pseudo-environment MI: stepping copies of a state for every sender action gives PBMaze's
exact channel on every pair of cells."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sb3_ctd.channel.pseudo_env import PseudoEnvMI
from sb3_ctd.envs.channel import PBMazeSimulator, PBMazeStates, pbmaze_channel
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import Maze, MazeState
from sb3_ctd.maze.mi import mi_rewards


def _every_pair(maze: Maze) -> tuple[PBMazeStates, np.ndarray, np.ndarray]:
    """Every (sender floor cell, receiver floor cell) pair at t = 0, goal up, nothing heard."""
    senders = np.flatnonzero(maze.sender_floor.ravel())
    receivers = np.flatnonzero(maze.receiver_floor.ravel() & ~maze.is_exit)
    s, r = (a.ravel() for a in np.meshgrid(senders, receivers, indexing="ij"))
    zeros = np.zeros(len(s), dtype=np.int64)
    state = MazeState(s, r, zeros, zeros.astype(np.int8), zeros)
    return PBMazeStates(state, ((maze, np.arange(len(s))),)), s, r


@pytest.mark.parametrize(
    ("config", "chance_points"),
    [
        (PBMazeConfig.spbmaze(), 1),
        (PBMazeConfig.mpbmaze(noise=0.5), 2),
        (PBMazeConfig.mpbmaze(noise=0.3), 10),
    ],
)
def test_the_pseudo_environment_mi_is_the_exact_mi_on_every_pair_of_cells(config, chance_points):
    maze = Maze.from_config(config)
    channel = pbmaze_channel(maze)
    assert channel.simulator.chance_points == chance_points  # the booths' delivery chances, exactly
    states, s, r = _every_pair(maze)
    pseudo = PseudoEnvMI(channel)
    np.testing.assert_allclose(pseudo.mi(states), mi_rewards(maze)[s, r], atol=1e-6, rtol=0)
    np.testing.assert_allclose(pseudo.token_tables(states), maze.tables.token_probabilities[s, r], atol=1e-9)
    assert pseudo.mi(states).max() > 0.4  # the live channel is among the pairs


def test_the_simulator_takes_rows_with_repeats_across_decoy_layouts():
    config = PBMazeConfig.spbmaze()
    maze = Maze.from_config(config)
    states, _, _ = _every_pair(maze)
    sim = PBMazeSimulator(maze)
    taken = sim.take(states, np.array([3, 3, 0]))
    assert taken.state.sender.tolist() == [states.state.sender[3]] * 2 + [states.state.sender[0]]
    np.testing.assert_array_equal(sim.observe(taken, 1)[0], sim.observe(states, 1)[3])


def test_the_pseudo_environment_needs_a_simulator():
    channel = dataclasses.replace(pbmaze_channel(Maze.from_config(PBMazeConfig.spbmaze())), simulator=None)
    with pytest.raises(ValueError, match="needs the env's simulator capability"):
        PseudoEnvMI(channel)
