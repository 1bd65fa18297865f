"""The pure batched core (Maze): moves, walls, exits, channel, rewards, observations, invariants."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_ctd.maze.config import Booth, PBMazeConfig
from sb3_ctd.maze.core import (
    ACTION_TOKEN,
    DOWN,
    GOAL_DOWN,
    GOAL_UP,
    HINT_DOWN,
    HINT_UP,
    LEFT,
    N_ACTIONS,
    NOOP,
    RIGHT,
    UP,
    Maze,
    MazeState,
)

SPB = Maze.from_config(PBMazeConfig.spbmaze())


def state_at(maze: Maze, sender_xy, receiver_xy, goal=GOAL_UP, token=0, t=0, n=1) -> MazeState:
    """``n`` copies of one state, given by cells."""
    ones = np.ones(n, dtype=np.int64)
    return MazeState(
        ones * maze.sender_cell(*sender_xy),
        ones * maze.receiver_cell(*receiver_xy),
        ones * goal,
        (ones * token).astype(np.int8),
        ones * t,
    )


def step_all_actions(maze: Maze, sender_xy, receiver_xy, **kwargs):
    """Step the state with each of the 7 actions for both agents (action i for both in row i)."""
    state = state_at(maze, sender_xy, receiver_xy, n=N_ACTIONS, **kwargs)
    actions = np.arange(N_ACTIONS)
    return maze.step(state, actions, actions, np.zeros(N_ACTIONS))


def xy(maze: Maze, state: MazeState) -> tuple[list, list]:
    return [maze.sender_xy(c) for c in state.sender], [maze.receiver_xy(c) for c in state.receiver]


def test_every_action_from_the_corridor():
    out = step_all_actions(SPB, (4, 1), (2, 1))
    senders, receivers = xy(SPB, out.state)
    # LEFT, RIGHT, UP (wall), DOWN (wall), NO-OP, HINT-UP, HINT-DOWN: hints do not move
    assert senders == [(3, 1), (5, 1), (4, 1), (4, 1), (4, 1), (4, 1), (4, 1)]
    assert receivers == [(1, 1), (3, 1), (2, 1), (2, 1), (2, 1), (2, 1), (2, 1)]
    assert not out.terminated.any() and not out.truncated.any() and not out.delivered.any()
    assert (out.reward == 0).all() and (out.state.token == 0).all() and (out.state.t == 1).all()


def test_room_ends_are_walls():
    # the sender's left end, and its right end facing the wall between the rooms
    assert xy(SPB, step_all_actions(SPB, (0, 1), (0, 1)).state)[0][LEFT] == (0, 1)
    assert xy(SPB, step_all_actions(SPB, (7, 1), (0, 1)).state)[0][RIGHT] == (7, 1)
    # the receiver's left end faces the same wall
    assert xy(SPB, step_all_actions(SPB, (7, 1), (0, 1)).state)[1][LEFT] == (0, 1)


def test_booth_alcoves_are_enterable_and_plain_row_0_2_cells_are_walls():
    # SPBMaze decoys (0, 0) and (2, 2) are alcoves; (0, 2) and (2, 0) are wall
    up, down = (xy(SPB, step_all_actions(SPB, (x, 1), (2, 1)).state)[0] for x in (0, 2))
    assert (up[UP], up[DOWN]) == ((0, 0), (0, 1))
    assert (down[UP], down[DOWN]) == ((2, 1), (2, 2))
    back = xy(SPB, step_all_actions(SPB, (0, 0), (2, 1)).state)[0]
    assert back[DOWN] == (0, 1) and back[UP] == back[LEFT] == back[RIGHT] == (0, 0)  # an alcove is a dead end
    # MPBMaze's noisy booth (3, 0) is an alcove of a functional booth
    mpb = Maze.from_config(PBMazeConfig.mpbmaze())
    assert xy(mpb, step_all_actions(mpb, (3, 1), (1, 1)).state)[0][UP] == (3, 0)
    # the receiver's booth may be an alcove too
    alcove = Maze.from_config(PBMazeConfig.spbmaze(receiver_booth=(1, 0)))
    receivers = xy(alcove, step_all_actions(alcove, (4, 1), (1, 1)).state)[1]
    assert receivers[UP] == (1, 0) and receivers[DOWN] == (1, 1)


def test_junction_and_both_exits():
    lr = SPB.config.receiver_length
    assert xy(SPB, step_all_actions(SPB, (4, 1), (lr - 1, 1)).state)[1][RIGHT] == (lr, 1)  # the junction
    for goal, up_reward, down_reward in ((GOAL_UP, 1.0, -0.5), (GOAL_DOWN, -0.5, 1.0)):
        out = step_all_actions(SPB, (4, 1), (lr, 1), goal=goal)
        receivers = xy(SPB, out.state)[1]
        assert receivers[UP] == (lr, 0) and receivers[DOWN] == (lr, 2) and receivers[RIGHT] == (lr, 1)
        assert out.terminated.tolist() == [False, False, True, True, False, False, False]
        assert out.reward[UP] == up_reward and out.reward[DOWN] == down_reward
        assert not out.truncated.any()


def test_truncation_at_the_limit_but_an_exit_on_the_last_step_is_terminated():
    limit = SPB.config.episode_limit
    out = step_all_actions(SPB, (4, 1), (4, 1), t=limit - 1)
    assert out.truncated.tolist() == [True, True, False, False, True, True, True]
    assert out.terminated.tolist() == [False, False, True, True, False, False, False]
    assert not step_all_actions(SPB, (4, 1), (4, 1), t=limit - 2).truncated.any()


def test_delivery_needs_a_live_channel_and_sets_the_token():
    for sender_xy, receiver_xy, live in (
        ((7, 1), (0, 1), True),
        ((6, 1), (0, 1), False),
        ((7, 1), (1, 1), False),
    ):
        out = step_all_actions(SPB, sender_xy, receiver_xy)
        expected = (ACTION_TOKEN != 0) & live
        assert out.delivered.tolist() == expected.tolist()
        assert out.state.token.tolist() == (ACTION_TOKEN * expected).tolist()
    out = step_all_actions(SPB, (7, 1), (0, 1))
    assert out.state.token[HINT_UP] == -1 and out.state.token[HINT_DOWN] == 1
    # decided before the moves: the receiver stepping off its booth (RIGHT) still hears the hint
    state = state_at(SPB, (7, 1), (0, 1))
    moved = SPB.step(state, np.array([HINT_DOWN]), np.array([RIGHT]), np.zeros(1))
    assert (
        moved.delivered[0]
        and moved.state.token[0] == 1
        and SPB.receiver_xy(moved.state.receiver[0]) == (1, 1)
    )


def test_decoys_do_nothing():
    for decoy in SPB.decoys:
        out = step_all_actions(SPB, decoy, (0, 1))
        assert not out.delivered.any() and (out.reward == 0).all()
        assert SPB.p_deliver[SPB.sender_cell(*decoy)].max() == 0
        assert SPB.booth_id[SPB.sender_cell(*decoy)] == -1


@pytest.mark.parametrize("noise", [0.1, 0.3, 0.5])
def test_drop_rate_matches_noise_within_binomial_tolerance(noise):
    maze = Maze.from_config(PBMazeConfig.mpbmaze(noise=noise))
    n = 200_000
    state = state_at(maze, (3, 0), (0, 1), n=n)  # on the noisy booth, the receiver on its booth
    rng = np.random.default_rng(0)
    out = maze.step(state, np.full(n, HINT_UP), np.full(n, NOOP), rng.random(n))
    p = 1.0 - noise
    assert abs(out.delivered.mean() - p) < 4 * np.sqrt(p * (1 - p) / n)
    assert set(np.unique(out.state.token)) == {-1, 0}
    assert (out.state.token[out.delivered] == -1).all() and (out.state.token[~out.delivered] == 0).all()


def test_cost_on_every_step_on_a_costly_booth_live_or_not():
    maze = Maze.from_config(PBMazeConfig.mpbmaze())  # booth_cost_per="step", the default
    for receiver_xy in ((0, 1), (2, 1)):  # live, not live
        out = step_all_actions(maze, (4, 1), receiver_xy)
        assert out.reward.tolist() == pytest.approx([-0.4] * 7)  # whatever the action, LEFT off it too
    assert (step_all_actions(maze, (3, 1), (0, 1)).reward == 0).all()  # next to it: free
    assert step_all_actions(maze, (4, 1), (0, 1)).delivered[[HINT_UP, HINT_DOWN]].all()


def test_cost_per_hint_charges_only_hints_on_a_costly_booth_live_or_not():
    maze = Maze.from_config(PBMazeConfig.mpbmaze(booth_cost_per="hint"))
    for receiver_xy in ((0, 1), (2, 1)):  # live, not live
        out = step_all_actions(maze, (4, 1), receiver_xy)
        assert out.reward.tolist() == [0, 0, 0, 0, 0, -0.4, -0.4]


def test_intermediate_reward_on_every_live_step():
    maze = Maze.from_config(
        PBMazeConfig.mpbmaze(use_intermediate_reward=True, intermediate_reward=0.5, booth_cost_per="hint")
    )
    live = step_all_actions(maze, (4, 1), (0, 1))  # costly booth, live: decided before the moves
    assert live.reward.tolist() == pytest.approx([0.5, 0.5, 0.5, 0.5, 0.5, 0.1, 0.1])
    assert (step_all_actions(maze, (1, 1), (0, 1)).reward == 0.5).all()  # the perfect booth
    assert (step_all_actions(maze, (2, 1), (0, 1)).reward == 0).all()  # off the booths


def test_observations_show_walls_booths_agent_and_role_info():
    n_s, n_r = SPB.n_sender_cells, SPB.n_receiver_cells
    obs = SPB.sender_observation(np.array(SPB.sender_cell(0, 0)), np.array(GOAL_DOWN))
    assert obs.shape == (SPB.sender_obs_dim,) and obs.dtype == np.float32
    walls, booths, agent = obs[:n_s].reshape(3, 8), obs[n_s : 2 * n_s].reshape(3, 8), obs[2 * n_s : 3 * n_s]
    assert walls[1].sum() == 0 and walls[0, 0] == 0 and walls[2, 2] == 0 and walls.sum() == 16 - 2
    assert {(x, y) for y, x in zip(*np.nonzero(booths))} == {
        (0, 0),
        (2, 2),
        (7, 1),
    }  # decoys look like booths
    assert agent.sum() == 1 and agent[SPB.sender_cell(0, 0)] == 1
    assert obs[3 * n_s :].tolist() == [0, 1]  # goal down
    robs = SPB.receiver_observation(np.array(SPB.receiver_cell(4, 0)), np.array(-1))
    rwalls = robs[:n_r].reshape(3, 5)
    assert rwalls[0, 4] == 0 and rwalls[2, 4] == 0 and rwalls[0, 3] == 1  # exits are openings
    assert robs[2 * n_r + SPB.receiver_cell(4, 0)] == 1 and robs[-1] == -1


def test_global_state_is_normalised():
    state = state_at(SPB, (7, 1), (4, 2), goal=GOAL_DOWN, token=1, t=20)
    assert SPB.global_state(state)[0].tolist() == [1.0, 0.5, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0]
    assert SPB.global_state(state).shape == (1, SPB.state_dim)


def test_draw_decoys_avoids_booths_and_start():
    maze = Maze.from_config(PBMazeConfig.spbmaze(reinit_decoys=True, decoys=20))
    rng = np.random.default_rng(0)
    layouts = {maze.draw_decoys(rng) for _ in range(30)}
    assert len(layouts) > 1
    for decoys in layouts:
        assert len(set(decoys)) == 20 and (7, 1) not in decoys and (4, 1) not in decoys


def test_shortest_steps():
    assert SPB.shortest_steps(SPB.sender_start, [SPB.sender_cell(7, 1)]) == 3
    assert SPB.shortest_steps(SPB.sender_start, [SPB.sender_cell(2, 2)]) == 3
    assert SPB.shortest_steps(SPB.sender_start, [SPB.sender_cell(3, 0)]) == -1  # a wall


# ---------------------------------------------------------------------- property tests


@st.composite
def configs(draw) -> PBMazeConfig:
    """Random valid mazes: rooms, booths (costs, noise), decoys, starts, rewards."""
    ls, lr = draw(st.integers(1, 7)), draw(st.integers(1, 5))
    cells = [(x, y) for y in range(3) for x in range(ls)]
    booth_cells = draw(st.lists(st.sampled_from(cells), min_size=1, max_size=3, unique=True))
    booths = tuple(
        Booth(c, cost=draw(st.sampled_from([0.0, 0.4])), noise=draw(st.sampled_from([0.0, 0.3, 1.0])))
        for c in booth_cells
    )
    free = [c for c in cells if c not in booth_cells]
    decoys = draw(st.lists(st.sampled_from(free), max_size=2, unique=True)) if free else []
    receiver_booth = (draw(st.integers(0, lr - 1)), draw(st.integers(0, 2)))
    return PBMazeConfig(
        sender_length=ls,
        receiver_length=lr,
        sender_start=draw(st.sampled_from([(x, 1) for x in range(ls)] + booth_cells + decoys)),
        receiver_start=draw(st.sampled_from([(x, 1) for x in range(lr + 1)] + [receiver_booth])),
        booths=booths,
        receiver_booth=receiver_booth,
        decoys=tuple(decoys),
        correct_reward=draw(st.sampled_from([1.0, 2.0])),
        wrong_reward=draw(st.sampled_from([-0.5, -1.0])),
        use_intermediate_reward=draw(st.booleans()),
        episode_limit=draw(st.integers(1, 25)),
    )


@settings(max_examples=60, deadline=None)
@given(config=configs(), seed=st.integers(0, 2**31 - 1))
def test_core_invariants_on_random_mazes(config, seed):
    maze = Maze.from_config(config)
    rng = np.random.default_rng(seed)
    batch = 32
    state = maze.reset_state(rng.integers(2, size=batch))
    alive = np.ones(batch, dtype=bool)
    max_cost = max(b.cost for b in config.booths)
    ir = config.intermediate_reward if config.use_intermediate_reward else 0.0
    low = -max_cost + min(0.0, config.wrong_reward, config.correct_reward)
    high = ir + max(0.0, config.correct_reward, config.wrong_reward)
    for t in range(config.episode_limit):
        a_s, a_r = rng.integers(N_ACTIONS, size=(2, batch))
        out = maze.step(state, a_s, a_r, rng.random(batch))
        nxt = out.state
        assert maze.sender_floor.ravel()[nxt.sender].all() and maze.receiver_floor.ravel()[nxt.receiver].all()
        assert set(np.unique(nxt.token)) <= {-1, 0, 1}
        assert ((nxt.token != 0) == out.delivered).all()
        assert (out.delivered <= maze.live[state.sender, state.receiver]).all()
        assert ((low <= out.reward) & (out.reward <= high)).all()
        assert (out.terminated == maze.is_exit[nxt.receiver]).all()
        assert (out.truncated == ((t + 1 == config.episode_limit) & ~out.terminated)).all()
        assert not (out.terminated & out.truncated).any()
        assert (nxt.t == t + 1).all() and (nxt.goal == state.goal).all()
        alive &= ~(out.terminated | out.truncated)
        state = nxt
    assert not alive.any()  # every episode ends by the limit
