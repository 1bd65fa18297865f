"""Exact MI I(A^1; O^2): reference values, a brute-force check, the torch gradient, the heat map."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pytest
import torch
from helpers import MI_NOISELESS

from sb3_ctd.maze.config import Booth, PBMazeConfig
from sb3_ctd.maze.core import HINT_DOWN, HINT_UP, N_ACTIONS, Maze, MazeState
from sb3_ctd.maze.mi import (
    mi_heatmap,
    mi_reward_table,
    mutual_information,
    mutual_information_torch,
    state_mi,
)

SPB = Maze.from_config(PBMazeConfig.spbmaze())
LOG2_3 = math.log2(3)


def test_noiseless_live_channel_gives_1_1488_bits():
    mi = state_mi(SPB, np.array(SPB.sender_cell(7, 1)), np.array(SPB.receiver_booth))
    assert float(mi) == pytest.approx(1.1488, abs=1e-4)
    # closed form for uniform p(a): H(O) - 0 with p(token) = (5/7, 1/7, 1/7)
    assert float(mi) == pytest.approx(-(5 / 7) * math.log2(5 / 7) - 2 / 7 * math.log2(1 / 7), abs=1e-12)


@pytest.mark.parametrize(
    ("noise", "expected"), [(0.0, 1.1488), (0.1, 0.9455), (0.3, 0.6701), (0.5, 0.4488), (1.0, 0.0)]
)
def test_noisy_booth_reference_values(noise, expected):
    maze = Maze.from_config(PBMazeConfig.mpbmaze(noise=noise))
    assert float(
        state_mi(maze, np.array(maze.sender_cell(3, 0)), np.array(maze.receiver_booth))
    ) == pytest.approx(expected, abs=1e-4)


@pytest.mark.parametrize(
    "config", [PBMazeConfig.spbmaze(), PBMazeConfig.mpbmaze(noise=0.3)], ids=["spb", "mpb"]
)
def test_mi_is_zero_exactly_off_the_channel_and_the_booths_value_on_it(config):
    maze = Maze.from_config(config)
    table = mi_reward_table(maze)
    assert table.shape == (maze.n_sender_cells, maze.n_receiver_cells)
    assert (table[~maze.live] == 0).all()
    # on the channel: the reference value of the sender's booth (1.1488 noiseless, 0.6701 at 0.3)
    reference = {0.0: MI_NOISELESS, 0.3: 0.6701}
    live = np.argwhere(maze.live)
    assert len(live) == len(config.booths)  # one live state per booth: the receiver on its own
    for s, r in live:
        booth = config.booths[maze.booth_id[s]]
        assert maze.receiver_xy(r) == config.receiver_booth
        assert table[s, r] == pytest.approx(reference[booth.noise], abs=1e-4)


def brute_force_mi(maze: Maze, sender: int, receiver: int, policy: np.ndarray, receiver_action: int) -> float:
    """MI between the sender's action and the receiver's whole next observation, by enumeration.

    Independent of the token tables: the delivery probability comes from the config, every outcome
    is stepped through the core and its observation compared as bytes.
    """
    cfg = maze.config
    sender_xy, receiver_xy = maze.sender_xy(sender), maze.receiver_xy(receiver)
    booth = next((b for b in cfg.booths if b.position == sender_xy), None)
    live = booth is not None and receiver_xy == cfg.receiver_booth
    state = MazeState(*(np.array([v]) for v in (sender, receiver, 0, 0, 0)))
    p_obs_given_a = []
    for a in range(N_ACTIONS):
        q = (1.0 - booth.noise) if live and a in (HINT_UP, HINT_DOWN) else 0.0
        dist: dict[bytes, float] = defaultdict(float)
        for uniform, weight in ((0.0, q), (np.nextafter(1.0, 0.0), 1.0 - q)):  # delivered, dropped
            if weight > 0:
                nxt = maze.step(state, np.array([a]), np.array([receiver_action]), np.array([uniform])).state
                dist[maze.receiver_observation(nxt.receiver, nxt.token).tobytes()] += weight
        p_obs_given_a.append(dist)
    marginal: dict[bytes, float] = defaultdict(float)
    for p_a, dist in zip(policy, p_obs_given_a):
        for o, p in dist.items():
            marginal[o] += p_a * p
    return sum(
        p_a * p * math.log2(p / marginal[o])
        for p_a, dist in zip(policy, p_obs_given_a)
        for o, p in dist.items()
        if p_a > 0 and p > 0
    )


@pytest.mark.parametrize(
    "config",
    [
        PBMazeConfig.mpbmaze(noise=0.3),
        PBMazeConfig.spbmaze(
            booths=(Booth((7, 1), noise=0.2), Booth((6, 0), noise=0.7)), receiver_booth=(2, 2)
        ),
    ],
    ids=["mpb", "two-noisy-booths"],
)
def test_mi_matches_brute_force_enumeration(config):
    maze = Maze.from_config(config)
    rng = np.random.default_rng(0)
    live_states = np.argwhere(maze.live)
    states = [tuple(s) for s in live_states] + [
        (rng.integers(maze.n_sender_cells), rng.integers(maze.n_receiver_cells)) for _ in range(20)
    ]
    for s, r in states:
        for policy in [np.full(N_ACTIONS, 1 / N_ACTIONS), *rng.dirichlet(np.ones(N_ACTIONS), size=3)]:
            expected = brute_force_mi(
                maze, int(s), int(r), policy, receiver_action=int(rng.integers(N_ACTIONS))
            )
            got = mutual_information(maze.token_probabilities(np.array(s), np.array(r)), policy)
            assert float(got) == pytest.approx(expected, abs=1e-9)
    assert any(maze.live[s, r] for s, r in states)


def test_default_policy_is_uniform_and_batches():
    maze = Maze.from_config(PBMazeConfig.mpbmaze(noise=0.1))
    tables = maze.token_probabilities(
        np.arange(maze.n_sender_cells)[:, None], np.arange(maze.n_receiver_cells)[None]
    )
    uniform = np.full(tables.shape[:-1], 1 / N_ACTIONS)
    assert np.allclose(mutual_information(tables), mutual_information(tables, uniform))
    assert np.allclose(mutual_information(tables), mi_reward_table(maze))


def test_torch_gradient_matches_finite_differences():
    maze = Maze.from_config(PBMazeConfig.mpbmaze(noise=0.3))
    tables = torch.as_tensor(
        maze.token_probabilities(
            np.array([maze.sender_cell(3, 0), maze.sender_cell(1, 1)]), np.array([maze.receiver_booth] * 2)
        )
    )
    logits = torch.randn(2, N_ACTIONS, dtype=torch.float64, generator=torch.Generator().manual_seed(0))

    def mi(z: torch.Tensor) -> torch.Tensor:
        return mutual_information_torch(tables, torch.softmax(z, -1)).sum()

    z = logits.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(mi(z), z)
    eps = 1e-6
    numeric = torch.zeros_like(logits)
    for idx in np.ndindex(*logits.shape):
        step = torch.zeros_like(logits)
        step[idx] = eps
        numeric[idx] = (mi(logits + step) - mi(logits - step)) / (2 * eps)
    assert torch.allclose(grad, numeric, atol=1e-7)
    assert grad.abs().max() > 1e-3  # not a vacuous zero gradient
    # off the channel the MI and its gradient are exactly zero (finite, no NaN from log 0)
    off = torch.as_tensor(
        maze.token_probabilities(np.array(maze.sender_cell(2, 1)), np.array(maze.receiver_booth))
    )
    z = logits[0].clone().requires_grad_(True)
    value = mutual_information_torch(off, torch.softmax(z, -1))
    (grad_off,) = torch.autograd.grad(value, z)
    assert value.item() == 0 and torch.equal(grad_off, torch.zeros_like(grad_off))


def test_maximum_is_log2_3_with_a_third_on_each_hint():
    tables = torch.as_tensor(
        SPB.token_probabilities(np.array(SPB.sender_cell(7, 1)), np.array(SPB.receiver_booth))
    )
    best = torch.tensor([1 / 15] * 5 + [1 / 3, 1 / 3], dtype=torch.float64)
    assert mutual_information_torch(tables, best).item() == pytest.approx(LOG2_3, abs=1e-12)
    # gradient ascent from the uniform policy finds it
    z = torch.zeros(N_ACTIONS, dtype=torch.float64, requires_grad=True)
    optim = torch.optim.Adam([z], lr=0.1)
    for _ in range(500):
        optim.zero_grad()
        (-mutual_information_torch(tables, torch.softmax(z, -1))).backward()
        optim.step()
    policy = torch.softmax(z, -1).detach()
    assert mutual_information_torch(tables, policy).item() == pytest.approx(LOG2_3, abs=1e-4)
    assert policy[HINT_UP].item() == pytest.approx(1 / 3, abs=1e-2) and policy[
        HINT_DOWN
    ].item() == pytest.approx(1 / 3, abs=1e-2)
    # and no policy beats it
    random = torch.as_tensor(np.random.default_rng(0).dirichlet(np.ones(N_ACTIONS) * 0.5, size=2000))
    assert mutual_information_torch(tables, random).max().item() <= LOG2_3 + 1e-12


def test_heatmap_values_walls_and_decoys():
    spb = mi_heatmap(PBMazeConfig.spbmaze())
    assert spb.shape == (3, 8)
    floor = {(0, 0), (2, 2)} | {(x, 1) for x in range(8)}
    for (y, x), v in np.ndenumerate(spb):
        if (x, y) not in floor:
            assert np.isnan(v)
        elif (x, y) == (7, 1):
            assert v == pytest.approx(1.1488, abs=1e-4)
        else:
            assert v == 0  # decoys (0, 0), (2, 2) included
    mpb = mi_heatmap(PBMazeConfig.mpbmaze(noise=0.5))
    assert np.isnan(mpb).sum() == 15 - 6
    assert mpb[1, 1] == pytest.approx(1.1488, abs=1e-4) and mpb[1, 4] == pytest.approx(1.1488, abs=1e-4)
    assert mpb[0, 3] == pytest.approx(0.4488, abs=1e-4)
    assert mpb[1, 0] == mpb[1, 2] == mpb[1, 3] == 0
