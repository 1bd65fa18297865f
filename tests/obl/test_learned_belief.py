"""OBL's learned pi_0 belief (``belief="learned"``): the channel protocol's private parts on PBMaze,
the model along real episodes, its pi_0 games, its fictitious states, and saving it."""

import numpy as np
import pytest
import torch as th
from helpers import TINY_NETS, spbmaze_vec

from sb3_ctd.analysis import belief_error
from sb3_ctd.ctdl import CTDL
from sb3_ctd.envs.channel import PBMazeBelief, stack_states
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import N_ACTIONS, Maze, MazeState
from sb3_ctd.obl import OBL
from sb3_ctd.obl.learned_belief import BeliefSettings, LearnedBeliefTracker, simulate_pi0

N_SENDER_CELLS = 24  # SPBMaze: 3 x 8
N_RECEIVER_CELLS = 15  # 3 x (4 + 1)
QUICK = {"learning_starts": 200, "batch_size": 8, "policy_kwargs": dict(TINY_NETS)}


def _random_states(maze: Maze, n: int, seed: int) -> MazeState:
    """States reached by uniform random play for a random number of steps (non-terminal ones kept)."""
    rng = np.random.default_rng(seed)
    state = maze.reset_state(rng.integers(0, 2, n))
    stop = rng.integers(0, 12, n)
    for step in range(12):
        nxt = maze.step(state, rng.integers(0, N_ACTIONS, n), rng.integers(0, N_ACTIONS, n), rng.random(n))
        move = (step < stop) & ~nxt.terminated
        state = MazeState(*(np.where(move, a, b) for a, b in zip(nxt.state, state)))
    return state


CONFIG = PBMazeConfig.spbmaze()
LAYOUTS = (Maze.from_config(CONFIG), Maze.from_config(CONFIG, ((3, 0), (5, 2))))


def _mixed(seed: int):
    """80 random states, odd rows of one decoy layout and even rows of another (two groups)."""
    parts = [_random_states(maze, 40, seed + i) for i, maze in enumerate(LAYOUTS)]
    rows = [(LAYOUTS[i % 2], MazeState(*(f[i // 2] for f in parts[i % 2]))) for i in range(80)]
    return stack_states(rows)


@pytest.fixture(scope="module")
def mixed_states():
    return PBMazeBelief(LAYOUTS[0]), _mixed(0)


def _starts(maze: Maze, n: int):
    """A batch of ``n`` initial states, goals alternating."""
    start = maze.reset_state(np.arange(n) % 2)
    return stack_states([(maze, MazeState(*(f[i] for f in start))) for i in range(n)])


def _equal(a: MazeState, b: MazeState) -> bool:
    return all(np.array_equal(x, y) and x.dtype == y.dtype for x, y in zip(a, b))


# ---------------------------------------------------------------------------- the protocol
def test_pbmaze_private_parts_have_the_sizes_of_the_partner_rooms():
    belief = PBMazeBelief(Maze.from_config(PBMazeConfig.spbmaze()))
    assert belief.n_private(0) == N_RECEIVER_CELLS * 3  # receiver cell x token, for the sender
    assert belief.n_private(1) == N_SENDER_CELLS * 2  # sender cell x goal, for the receiver


@pytest.mark.parametrize("k", [0, 1])
def test_with_private_of_private_is_the_states(mixed_states, k):
    belief, states = mixed_states
    assert len(states.groups) == 2
    values = belief.private(states, k)
    assert values.dtype == np.int64 and values.min() >= 0 and values.max() < belief.n_private(k)
    assert _equal(belief.with_private(states, k, values).state, states.state)


@pytest.mark.parametrize("k", [0, 1])
def test_with_private_writes_the_drawn_part_and_keeps_the_learners(mixed_states, k):
    belief, states = mixed_states
    donors = _mixed(7)  # other states of the same rows' layouts
    drawn = belief.private(donors, k)
    out = belief.with_private(states, k, drawn).state
    real = states.state
    if k == 1:  # the receiver knows its cell, its token and t; the sender's cell and the goal are drawn
        kept, replaced = ("receiver", "token", "t"), ("sender", "goal")
    else:
        kept, replaced = ("sender", "goal", "t"), ("receiver", "token")
    for name in kept:
        np.testing.assert_array_equal(getattr(out, name), getattr(real, name))
    for name in replaced:
        np.testing.assert_array_equal(getattr(out, name), getattr(donors.state, name))
    np.testing.assert_array_equal(belief.private(belief.with_private(states, k, drawn), k), drawn)


def test_with_private_puts_a_cell_that_is_no_state_on_the_corridor(mixed_states):
    belief, states = mixed_states
    maze = belief.maze
    n = len(states.state.t)
    wall = maze.sender_cell(1, 0)  # a wall in both layouts
    out = belief.with_private(states, 1, np.full(n, wall * 2 + 1)).state
    np.testing.assert_array_equal(out.sender, maze.sender_cell(1, 1))
    np.testing.assert_array_equal(out.goal, 1)
    exit_up = maze.receiver_cell(4, 0)
    out = belief.with_private(states, 0, np.full(n, exit_up * 3 + 2)).state
    np.testing.assert_array_equal(out.receiver, maze.receiver_cell(4, 1))  # the junction
    np.testing.assert_array_equal(out.token, 1)
    # every value gives a state of its row's layout
    for k in (0, 1):
        for value in range(belief.n_private(k)):
            fake = belief.with_private(states, k, np.full(n, value))
            for m, rows in fake.groups:
                s = MazeState(*(f[rows] for f in fake.state))
                assert m.sender_floor.ravel()[s.sender].all()
                assert (m.receiver_floor.ravel()[s.receiver] & ~m.is_exit[s.receiver]).all()
    with pytest.raises(ValueError, match="with_private"):
        belief.with_private(states, 0, np.full(n, belief.n_private(0)))


# ---------------------------------------------------------------------------- the model
def test_a_bad_belief_or_belief_kwargs_is_refused_in_one_line():
    env = spbmaze_vec(1, seed=0)
    with pytest.raises(ValueError, match="belief must be one of"):
        OBL("MlpLstmPolicy", env, belief="approximate")
    with pytest.raises(ValueError, match="belief='learned'"):
        OBL("MlpLstmPolicy", env, belief_kwargs={"hidden_size": 8})
    with pytest.raises(ValueError, match="unknown"):
        OBL("MlpLstmPolicy", env, belief="learned", belief_kwargs={"hidden": 8})
    with pytest.raises(ValueError, match="batch_size must be an int > 0"):
        OBL("MlpLstmPolicy", env, belief="learned", belief_kwargs={"batch_size": 0})
    assert BeliefSettings.of(None).hidden_size == 64


@pytest.fixture(scope="module")
def learned():
    """An OBL with a learned belief after 1 500 steps on 4 SPBMazes (about 90 episodes)."""
    th.manual_seed(0)
    model = OBL("MlpLstmPolicy", spbmaze_vec(4, seed=0), seed=0, belief="learned", **QUICK)
    return model.learn(1500)


def test_the_learned_belief_trains_on_simulated_pi0_games(learned):
    replay = learned._belief_replay
    assert replay.size[0] == replay.size[1] > 0
    fresh = OBL("MlpLstmPolicy", spbmaze_vec(1, seed=0), seed=1, belief="learned", **QUICK).belief_model
    for k in (0, 1):
        mask = replay.data[k]["mask"][: replay.size[k]]
        assert mask[:, 0].all() and (np.diff(mask.astype(int), axis=1) <= 0).all()  # a prefix
        assert learned.belief_model.net(k).head.out_features == (45, 48)[k]
        game = tuple(th.as_tensor(a[: replay.size[k]]) for a in replay.data[k].values())
        with th.no_grad():  # its cross-entropy on the games is well below an untrained model's
            assert learned.belief_model.loss(k, *game) < 0.7 * fresh.loss(k, *game)


def test_learned_fictitious_observations_keep_the_learners_real_parts(learned):
    batch = learned.replay_buffer.get(np.arange(len(learned.replay_buffer)))
    mask = batch.mask
    # the sender's observations never depend on the receiver: o'_{t+1} = o_{t+1}
    fict_sender = batch.extras["fict_obs/sender"][:, :, 0]
    assert th.equal(fict_sender[mask], batch.observations["sender"][:, 1:][mask])
    # the receiver's cell (its wall, booth and agent grids) is its real one
    grids = slice(0, 3 * N_RECEIVER_CELLS)
    fict = batch.extras["fict_obs/receiver"][:, :, 0]
    assert th.equal(fict[..., grids][mask], batch.observations["receiver"][:, 1:][..., grids][mask])


def test_learned_draws_keep_the_learners_real_parts(learned):
    real = learned.channel.states(learned.env)
    rng = np.random.default_rng(0)
    tracker = learned._belief
    assert isinstance(tracker, LearnedBeliefTracker)
    for k, kept in ((0, ("sender", "goal", "t")), (1, ("receiver", "token", "t"))):
        fict = tracker.sample(k, real, rng).state
        for name in kept:
            np.testing.assert_array_equal(getattr(fict, name), getattr(real.state, name))


def test_the_tracker_follows_each_env_history_as_the_whole_history_model_does(learned):
    """Stepped along real episodes (episode starts reset it), the tracker's categorical is the
    model's over the whole history so far."""
    model, belief = learned.belief_model, learned.channel.belief
    maze = Maze.from_config(learned.env_identity)
    rng = np.random.default_rng(3)
    n, steps = 5, 8
    tracker = LearnedBeliefTracker(model, belief, n)
    states = _starts(maze, n)
    obs, prev, stepped = {0: [], 1: []}, {0: [], 1: []}, {0: [], 1: []}
    last = np.full((n, 2), -1)
    tracker.start(np.ones(n, dtype=bool))
    for _ in range(steps):
        actions = rng.integers(0, N_ACTIONS, (n, 2))
        for k in (0, 1):
            stepped[k].append(tracker.probabilities(k, states))
            obs[k].append(belief.observe(states, k))
            prev[k].append(last[:, k])
        tracker.advance(states, actions)
        states, _, _ = belief.step(states, actions[:, 0], actions[:, 1], rng)
        last = actions
    for k in (0, 1):
        whole = model.history_probabilities(k, np.stack(obs[k], 1), np.stack(prev[k], 1))
        np.testing.assert_allclose(np.stack(stepped[k], 1), whole, atol=1e-5)
    tracker.start(np.array([True, False, False, False, False]))
    first = model.history_probabilities(0, belief.observe(states, 0)[:, None], np.full((n, 1), -1))[:, 0]
    np.testing.assert_allclose(tracker.probabilities(0, states)[0], first[0], atol=1e-5)


def test_simulated_games_start_from_the_given_states_and_mask_after_their_end():
    maze = Maze.from_config(PBMazeConfig.spbmaze())
    belief = PBMazeBelief(maze)
    n = 64
    states = _starts(maze, n)
    rng = np.random.default_rng(0)
    script = [1, 1, 2]  # the receiver: RIGHT, RIGHT to the junction, UP into the exit

    def act(o, step):
        step = 0 if step is None else step
        return np.full(len(o), script[min(step, 2)]), step + 1

    obs, prev, targets, mask = simulate_pi0(belief, states, 1, act, N_ACTIONS, 20, rng)
    assert obs.shape == (n, 20, belief.observe(states, 1).shape[1])
    np.testing.assert_array_equal(obs[:, 0], belief.observe(states, 1))
    np.testing.assert_array_equal(targets[:, 0], belief.private(states, 1))
    assert (prev[:, 0] == -1).all() and (prev[:, 1:3] == [1, 1]).all()
    assert mask[:, :3].all() and not mask[:, 3:].any()  # it exits at its third step
    # the sender is the partner: it plays pi_0, its cells at t = 2 spread over the corridor
    sender_cells = targets[:, 2] // 2
    assert len(np.unique(sender_cells)) >= 3


# ---------------------------------------------------------------------------- saving and CTDL
def test_save_and_load_round_trip_the_belief_exactly(learned, tmp_path):
    path = tmp_path / "obl.zip"
    learned.save(path)
    env = spbmaze_vec(4, seed=0)
    loaded = OBL.load(path, env=env)
    assert loaded.belief == "learned"
    state, again = learned.belief_model.state_dict(), loaded.belief_model.state_dict()
    assert state.keys() == again.keys() and all(th.equal(state[k], again[k]) for k in state)
    saved_opt = learned.belief_model.optimizer.state_dict()
    loaded_opt = loaded.belief_model.optimizer.state_dict()
    assert saved_opt["param_groups"] == loaded_opt["param_groups"]
    for key, values in saved_opt["state"].items():
        assert all(th.equal(v, loaded_opt["state"][key][name]) for name, v in values.items())
    without_env = OBL.load(path).belief_model.state_dict()  # its sizes were saved with it
    assert all(th.equal(state[k], without_env[k]) for k in state)
    # it goes on learning: new pi_0 games, then belief updates
    loaded.learn(400)
    assert loaded._belief_replay.size[0] > 0
    assert any(not th.equal(state[k], loaded.belief_model.state_dict()[k]) for k in state)


def test_an_exact_obl_saves_no_belief_model(tmp_path):
    model = OBL("MlpLstmPolicy", spbmaze_vec(1, seed=0), seed=0, **QUICK)
    assert model.belief_model is None
    assert model._get_torch_save_params()[0] == ["policy", "policy.optimizer"]
    model.save(tmp_path / "obl.zip")
    assert OBL.load(tmp_path / "obl.zip").belief == "exact"


def test_ctdl_takes_the_learned_belief_through_its_keywords():
    model = CTDL("MlpLstmPolicy", spbmaze_vec(2, seed=0), seed=0, belief="learned", **QUICK)
    model.learn(600)
    assert model.belief_model is not None and model._belief_replay.size[0] > 0
    names = model._get_torch_save_params()[0]
    assert "belief_model" in names and "belief_model.optimizer" in names


@pytest.mark.slow
def test_ctdl_learned_belief_is_within_the_acceptance_bar_of_the_exact_one():
    """CTDL with the learned belief, about 1 000 SPBMaze episodes: mean TV to the exact pi_0 belief
    over the greedy policy's histories at most 0.1 (the issue's bar)."""
    model = CTDL("MlpLstmPolicy", spbmaze_vec(4, seed=0), seed=0, belief="learned")
    model.learn(20_000)
    error = belief_error(model)
    assert error["mean_tv"] <= 0.1, error
