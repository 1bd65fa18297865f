"""One cache of each derived table per Maze (``maze.tables``, ``mi_rewards``, ``belief_tables``),
read by the env, the belief and the MI."""

from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest

from sb3_ctd.envs.pbmaze import PBMazeEnv
from sb3_ctd.maze import belief as bl
from sb3_ctd.maze.config import Booth, PBMazeConfig
from sb3_ctd.maze.core import HINT_UP, LEFT, NOOP, RIGHT, Maze, MazeTables
from sb3_ctd.maze.mi import mi_heatmap, mi_reward_table, mi_rewards

NOISY = PBMazeConfig.spbmaze(booths=(Booth((7, 1), noise=0.3), Booth((5, 0), cost=0.2, name="alcove")))


def all_cells(maze: Maze) -> list[np.ndarray]:
    return np.broadcast_arrays(
        np.arange(maze.n_sender_cells)[:, None], np.arange(maze.n_receiver_cells)[None, :]
    )


def test_tables_are_built_on_first_use_once_per_maze():
    maze = Maze.from_config(NOISY)
    assert "tables" not in vars(maze)  # nothing is computed until asked for
    tables = maze.tables
    assert isinstance(tables, MazeTables) and maze.tables is tables
    assert "token_probabilities" not in vars(tables)
    assert tables.token_probabilities is tables.token_probabilities
    assert mi_rewards(maze) is mi_rewards(maze) and bl.belief_tables(maze) is bl.belief_tables(maze)
    other = Maze.from_config(NOISY)
    assert other.tables is not tables and mi_rewards(other) is not mi_rewards(maze)
    assert bl.belief_tables(other) is not bl.belief_tables(maze)


def test_tables_hold_what_the_pure_functions_compute_and_are_read_only():
    maze = Maze.from_config(NOISY)
    tables = maze.tables
    np.testing.assert_array_equal(mi_rewards(maze), mi_reward_table(maze))
    np.testing.assert_array_equal(tables.token_probabilities, maze.token_probabilities(*all_cells(maze)))
    for array in (mi_rewards(maze), tables.token_probabilities, bl.belief_tables(maze).sender_transition):
        with pytest.raises(ValueError, match="read-only"):
            array[(0,) * array.ndim] = 1.0


def test_the_env_the_belief_and_the_heat_map_read_the_maze_tables():
    env = PBMazeEnv(NOISY)
    env.reset(seed=0)
    maze = env.maze
    state = env.maze_state
    *_, info = env.step((HINT_UP, LEFT))
    s, r = int(state.sender), int(state.receiver)
    assert info["mi"] == mi_rewards(maze)[s, r]
    np.testing.assert_array_equal(info["mi_table"], maze.tables.token_probabilities[s, r])
    # the info holds its own copy (users may keep or change it), the cache stays untouched
    assert not np.shares_memory(info["mi_table"], maze.tables.token_probabilities)
    heat = mi_heatmap(NOISY)
    best = mi_rewards(maze).max(axis=1).reshape(maze.sender_floor.shape)
    np.testing.assert_array_equal(heat[maze.sender_floor], best[maze.sender_floor])


def test_redrawn_decoy_layouts_read_their_own_tables_and_free_them():
    env = PBMazeEnv(PBMazeConfig.spbmaze(reinit_decoys=True, decoys=3))
    env.reset(seed=0)
    first = env.maze
    layouts = {first.decoys}
    for seed in range(1, 20):
        env.reset(seed=seed)
        layouts.add(env.maze.decoys)
    assert len(layouts) > 1 and env.maze.tables is not first.tables
    walk = [(RIGHT, NOOP)] * 3
    for action in walk:
        *_, info = env.step(action)
    assert info["mi"] == mi_rewards(env.maze)[env.maze.sender_cell(6, 1), env.maze.receiver_start]
    gone = weakref.ref(first)
    del first
    gc.collect()
    assert gone() is None  # an episode's layout and its tables go when the env moves on


def test_token_probabilities_per_state_sum_to_one_and_hints_carry_the_noise():
    maze = Maze.from_config(NOISY)
    table = maze.tables.token_probabilities
    np.testing.assert_allclose(table.sum(-1), 1.0)
    s, r = maze.sender_cell(7, 1), maze.receiver_booth
    assert table[s, r, HINT_UP].tolist() == pytest.approx([0.3, 0.7, 0.0])
    assert table[s, r, NOOP].tolist() == [1.0, 0.0, 0.0]
