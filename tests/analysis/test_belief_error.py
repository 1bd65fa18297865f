"""The exact pi_0 beliefs ``belief_error`` compares with (against Monte-Carlo draws of the exact
fictitious samplers), the total variation, and ``belief_error`` itself (0 for the exact belief)."""

from __future__ import annotations

import numpy as np
import pytest
from scripted_pairs import Pair

from sb3_ctd.analysis import belief_error
from sb3_ctd.analysis.belief_error import greedy_histories, receiver_exact, sender_exact, total_variation
from sb3_ctd.envs.channel import PBMazeBelief, PBMazeStates
from sb3_ctd.maze.belief import (
    fictitious_states_for_receiver,
    fictitious_states_for_sender,
    receiver_belief,
    receiver_belief_step,
)
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import HINT_DOWN, HINT_UP, LEFT, NOOP, Maze, MazeState

SPBMAZE = PBMazeConfig.spbmaze()
N_DRAWS = 100_000


def _batch(maze: Maze, state: MazeState) -> PBMazeStates:
    return PBMazeStates(state, ((maze, np.arange(len(state.t))),))


def _close_to_draws(exact: np.ndarray, draws: np.ndarray) -> None:
    """The histogram of ``draws`` is ``exact`` up to 5 standard errors (and an absolute 1e-3)."""
    freq = np.bincount(draws, minlength=len(exact)) / len(draws)
    tolerance = 5 * np.sqrt(exact * (1 - exact) / len(draws)) + 1e-3
    assert np.all(np.abs(freq - exact) <= tolerance), np.abs(freq - exact).max()
    assert np.all(freq[exact == 0] == 0)  # what the exact law excludes is never drawn


@pytest.mark.parametrize("config", [SPBMAZE, PBMazeConfig.mpbmaze(noise=0.5)], ids=["spbmaze", "mpbmaze"])
@pytest.mark.parametrize("t", [1, 3, 6])
@pytest.mark.parametrize("action", [HINT_UP, HINT_DOWN, LEFT])
def test_the_sender_exact_belief_is_the_law_of_its_fictitious_states(config, t, action):
    maze = Maze.from_config(config)
    belief = PBMazeBelief(maze)
    rng = np.random.default_rng(t * 10 + action)
    for booth in np.flatnonzero(maze.booth_id >= 0):  # from each booth (noisy on MPBMaze)
        exact = sender_exact(maze, np.array(t), np.array(booth), np.array(action))
        assert exact.shape == (maze.n_receiver_cells * 3,)
        assert exact.sum() == pytest.approx(1.0) and exact.min() >= 0
        n = N_DRAWS
        real = MazeState(*(np.full(n, v) for v in (booth, maze.receiver_start, 1, 0, t)))
        real = real._replace(token=real.token.astype(np.int8))
        fict, _, _ = fictitious_states_for_sender(maze, real, np.full(n, booth), np.full(n, action), rng)
        _close_to_draws(exact, belief.private(_batch(maze, fict), 0))
        if action != LEFT and t >= 3:  # the receiver can be on its booth at t - 1: the token is heard
            assert exact.reshape(-1, 3)[:, [0, 2]].sum() > 0


def test_the_sender_exact_belief_at_the_start_is_the_receivers_start():
    maze = Maze.from_config(SPBMAZE)
    exact = sender_exact(maze, np.zeros(3, int), np.zeros(3, int), np.full(3, HINT_UP))
    assert (exact[:, maze.receiver_start * 3 + 1] == 1).all() and (exact.sum(-1) == 1).all()


def test_the_receiver_exact_belief_is_the_law_of_its_fictitious_states():
    """The receiver walks to its booth and stays; it hears -1 at t = 4 (the sender hinted there at
    3): its exact belief puts the sender on the booth, each goal 1/2."""
    maze = Maze.from_config(SPBMAZE)
    belief = PBMazeBelief(maze)
    start, booth = maze.receiver_start, maze.receiver_booth
    cells = np.array([[start, start - 1, booth, booth, booth, booth]])
    tokens = np.array([[0, 0, 0, 0, -1, 0]])
    alpha = receiver_belief(maze, cells, tokens)[0]
    rng = np.random.default_rng(0)
    for t in range(1, 6):
        exact = receiver_exact(alpha[t])
        stepped = receiver_belief_step(maze, alpha[t - 1], cells[0, t - 1], tokens[0, t])
        np.testing.assert_allclose(exact, receiver_exact(stepped))
        assert exact.sum() == pytest.approx(1.0)
        np.testing.assert_allclose(exact[0::2], exact[1::2])  # the goal is a fair coin under pi_0
        n = N_DRAWS
        real = MazeState(*(np.full(n, v) for v in (0, cells[0, t], 0, tokens[0, t], t)))
        real = real._replace(token=real.token.astype(np.int8))
        fict, _, _ = fictitious_states_for_receiver(
            maze, real, np.tile(alpha[t - 1], (n, 1)), np.full(n, cells[0, t - 1]), rng
        )
        _close_to_draws(exact, belief.private(_batch(maze, fict), 1))
    on_booth = maze.sender_cell(*SPBMAZE.booths[0].position)
    assert receiver_exact(alpha[4])[on_booth * 2 : on_booth * 2 + 2].sum() == pytest.approx(1.0)


def test_total_variation():
    p = np.array([[0.5, 0.5, 0.0], [1.0, 0.0, 0.0]])
    q = np.array([[0.5, 0.5, 0.0], [0.0, 0.25, 0.75]])
    np.testing.assert_allclose(total_variation(p, q), [0.0, 1.0])
    assert total_variation(p[0], [0.25, 0.25, 0.5]) == pytest.approx(0.5)


# ---------------------------------------------------------------------------- belief_error
class ScriptedPair(Pair):
    """The hand-built pair (the sender hints from its booth at t = 3), on SPBMaze."""

    env_identity = SPBMAZE


def exact_from_observations(k: int, obs: np.ndarray, prev: np.ndarray) -> np.ndarray:
    """The exact pi_0 belief decoded from SPBMaze histories (an oracle for ``probabilities``)."""
    maze = Maze.from_config(SPBMAZE)
    if k == 0:
        n = maze.n_sender_cells
        cells = obs[..., 2 * n : 3 * n].argmax(-1)
        previous = np.concatenate([np.zeros_like(cells[:, :1]), cells[:, :-1]], axis=1)
        t = np.broadcast_to(np.arange(obs.shape[1]), cells.shape)
        return sender_exact(maze, t, previous, np.maximum(prev, 0))
    n = maze.n_receiver_cells
    cells, tokens = obs[..., 2 * n : 3 * n].argmax(-1), obs[..., -1].astype(int)
    return receiver_exact(receiver_belief(maze, cells, tokens))


def test_greedy_histories_are_the_played_episodes():
    histories = greedy_histories(ScriptedPair(), n_episodes=6, seed=0)
    for k in (0, 1):
        h = histories[k]
        assert h["obs"].shape[:2] == h["prev"].shape == h["mask"].shape == (6, 20)
        assert h["mask"][:, 0].all()
        np.testing.assert_allclose(h["exact"][h["mask"]].sum(-1), 1.0)
    prev = histories[0]["prev"]
    assert (prev[:, 0] == -1).all() and np.isin(prev[:, 4], [HINT_UP, HINT_DOWN]).all()
    assert (histories[1]["prev"][:, 3] == NOOP).all()
    assert (histories[1]["obs"][:, 4, -1] != 0).all()  # the receiver heard the hint at t = 4


def test_belief_error_of_the_exact_belief_is_zero():
    error = belief_error(ScriptedPair(), n_episodes=8, probabilities=exact_from_observations)
    assert error["mean_tv"] == pytest.approx(0.0, abs=1e-12)
    assert error["max_tv"] == pytest.approx(0.0, abs=1e-12)
    assert error["mean_tv/sender"] == pytest.approx(0.0, abs=1e-12)
    assert error["mean_tv/receiver"] == pytest.approx(0.0, abs=1e-12)
    assert error["n_steps"] > 8


def test_belief_error_of_a_uniform_belief_is_large():
    def uniform(k, obs, prev):
        n = (15 * 3, 24 * 2)[k]
        return np.full((*prev.shape, n), 1.0 / n)

    error = belief_error(ScriptedPair(), n_episodes=4, probabilities=uniform)
    assert 0.5 < error["mean_tv"] <= 1.0 and error["max_tv"] <= 1.0
    assert error["mean_tv"] == pytest.approx((error["mean_tv/sender"] + error["mean_tv/receiver"]) / 2)


def test_belief_error_needs_a_learned_belief():
    with pytest.raises(ValueError, match="belief='learned'"):
        belief_error(ScriptedPair())
