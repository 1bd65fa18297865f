"""QMIX: the mixer's monotonicity, the double-Q mixed targets, a coordination game IQL misses,
the stored global states and clear errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from helpers import spbmaze, spbmaze_vec

from sb3_ctd import IQL, QMIX
from sb3_ctd.common.buffers import EpisodeBatch
from sb3_ctd.maze.core import AGENTS, Maze, MazeState
from sb3_ctd.qmix import QMixer


def test_mixer_weights_are_non_negative_and_q_tot_is_monotonic_in_every_agents_q():
    th.manual_seed(0)
    mixer = QMixer(state_dim=8, n_agents=2, embed_dim=32, hypernet_hidden_size=64)
    states = th.randn(512, 8) * 3
    qs = (th.randn(512, 2) * 5).requires_grad_(True)
    w1, w2 = mixer.weights(states)
    assert w1.shape == (512, 2, 32) and w2.shape == (512, 32)
    assert (w1 >= 0).all() and (w2 >= 0).all()
    grad = th.autograd.grad(mixer(qs, states).sum(), qs)[0]
    assert (grad >= 0).all() and (grad > 0).any()
    # and it is a function of the state, not only of the Q-values
    q = th.tensor([[1.0, 2.0]]).expand(2, 2)
    assert not th.isclose(*mixer(q, th.randn(2, 8)).unbind())


def test_the_mixer_and_its_target_are_trained_and_copied_with_the_policy():
    model = QMIX(
        "MlpLstmPolicy", spbmaze(), seed=0, learning_starts=10**6, batch_size=4, target_update_interval=2
    )
    pairs = model.policy.target_pairs()
    assert (model.policy.mixer, model.policy.mixer_target) in pairs
    mixer_params = {id(p) for p in model.policy.mixer.parameters()}
    assert mixer_params <= {id(p) for group in model.policy.optimizer.param_groups for p in group["params"]}
    model.learn(200)
    before = [p.clone() for p in model.policy.mixer.parameters()]
    model.train(1, 4)
    assert all(not th.equal(b, p) for b, p in zip(before, model.policy.mixer.parameters()))
    model.train(1, 4)
    for p, q in zip(model.policy.mixer.parameters(), model.policy.mixer_target.parameters(), strict=True):
        assert th.equal(p, q)
    assert model.learning_rate == 5e-4 and model.n_steps == 20  # QMIX's own defaults
    assert model.policy.mixing_embed_dim == 32 and model.policy.hypernet_hidden_size == 64


# ---------------------------------------------------------------------------- hand-made batches
def one_hot_batch(model, index: np.ndarray, actions: np.ndarray, rewards: np.ndarray) -> EpisodeBatch:
    """Episodes of ``index.shape[1] - 1`` steps whose observations and global states are one-hot
    codes ``index`` ``(B, T + 1)`` of a game state; every episode ends on its last step."""
    n, horizon = actions.shape[:2]
    obs = {}
    for agent in AGENTS:
        dim = model.observation_space[agent].shape[0]
        obs[agent] = th.nn.functional.one_hot(th.as_tensor(index), dim).float()
    states = th.nn.functional.one_hot(th.as_tensor(index), 8).float()
    dones = th.zeros(n, horizon, dtype=th.bool)
    dones[:, -1] = True
    return EpisodeBatch(
        observations=obs,
        actions=th.as_tensor(actions, dtype=th.long),
        rewards=th.as_tensor(rewards, dtype=th.float32),
        dones=dones,
        terminated=dones.clone(),
        mask=th.ones(n, horizon, dtype=th.bool),
        extras={"state": states[:, :-1], "next_state": states[:, 1:]},
        lengths=th.full((n,), horizon),
    )


def test_mixed_targets_are_double_q_on_the_target_mixer_against_a_hand_computation():
    model = QMIX("MlpLstmPolicy", spbmaze(), seed=1, n_steps=1, gamma=0.9)
    with th.no_grad():  # targets that differ from the online networks
        for p in model.policy.q_net_target.parameters():
            p.add_(0.3 * th.randn_like(p))
        for p in model.policy.mixer_target.parameters():
            p.add_(0.3 * th.randn_like(p))
    rng = np.random.default_rng(0)
    index = np.array([[0, 1, 2, 3], [4, 5, 6, 7]])
    actions = rng.integers(0, 7, size=(2, 3, 2))
    rewards = np.array([[0.0, 1.0, -0.5], [0.25, 0.0, 1.0]])
    batch = one_hot_batch(model, index, actions, rewards)
    online = {a: model._unroll(batch, a) for a in AGENTS}
    got = model._mixed_targets(batch, online)

    policy = model.policy
    expected = np.zeros((2, 3))
    for b in range(2):
        for t in range(3):
            expected[b, t] = rewards[b, t]
            if t == 2:  # the episode's last step: no bootstrap
                continue
            next_q = []
            for agent in AGENTS:
                seq = batch.observations[agent][b : b + 1].transpose(0, 1)
                best = int(policy.q_net[agent](seq).q_values[t + 1, 0].argmax())
                next_q.append(float(policy.q_net_target[agent](seq).q_values[t + 1, 0, best]))
            state = th.nn.functional.one_hot(th.tensor(index[b, t + 1]), 8).float()
            expected[b, t] += 0.9 * float(policy.mixer_target(th.tensor(next_q), state))
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-5, atol=1e-6)
    # the loss regresses the online mixer's value of the actions taken on them
    q_taken = model._chosen_q_values(batch, online)
    q_tot = policy.mixer(q_taken, batch.extras["state"])
    loss = model._losses(batch, online)["td_loss"]
    assert loss.item() == pytest.approx(0.5 * ((q_tot - got) ** 2).mean().item(), rel=1e-5)


def two_step_game(model) -> EpisodeBatch:
    """QMIX's two-step game (Rashid et al. 2018) over the 7 actions, action 1 against the rest.

    Step 1 (state 0): the sender's action 1 leads to state 2 ("2B"), any other to state 1 ("2A");
    reward 0. Step 2: in 2A every joint action pays 7; in 2B the pay-off is 8 if both play action 1,
    1 if one of them does, else 0. The data plays action 1 half of the time in 2B, the other six
    equally often; every action is tried in state 0. The optimum (8) needs the sender to choose
    2B, which pays 0.5 * 8 + 0.5 * 1 = 4.5 to a sender that plays action 1 against this partner:
    IQL, which values its actions against the partner's play, goes to 2A (7); QMIX's mixed value
    of 2B is that of the best joint action, 8.
    """
    half = [1] * 6 + [0, 2, 3, 4, 5, 6]  # action 1 half of the time
    rows = [(1, i % 7, b1, b2) for i, (b1, b2) in enumerate((b1, b2) for b1 in half for b2 in half)]
    rows += [
        (a1, (i + a1) % 7, half[i % 12], half[(5 * i) % 12]) for a1 in (0, 2, 3, 4, 5, 6) for i in range(12)
    ]
    a1, a2, b1, b2 = map(np.array, zip(*rows))
    branch = np.where(a1 == 1, 2, 1)
    index = np.stack([np.zeros_like(branch), branch, np.full_like(branch, 3)], axis=1)
    payoff = np.where(branch == 1, 7.0, (b1 == 1) * 1.0 + (b2 == 1) * 1.0 + ((b1 == 1) & (b2 == 1)) * 6.0)
    actions = np.stack([np.stack([a1, a2], -1), np.stack([b1, b2], -1)], axis=1)
    rewards = np.stack([np.zeros_like(payoff), payoff], axis=1)
    return one_hot_batch(model, index, actions, rewards)


def fit(model, batch: EpisodeBatch, updates: int) -> None:
    optimizer = model.policy.optimizer
    for i in range(updates):
        online = {a: model._unroll(batch, a) for a in AGENTS}
        loss = th.stack(list(model._losses(batch, online).values())).sum()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if i % 10 == 9:
            model.policy.update_targets()


def greedy(model, batch: EpisodeBatch, episode: int) -> dict[str, list[int]]:
    with th.no_grad():
        return {a: model._unroll(batch, a).q_values[episode, :2].argmax(-1).tolist() for a in AGENTS}


def test_qmix_solves_the_two_step_coordination_game_that_iql_misses():
    th.manual_seed(0)
    small = {"lstm_hidden_size": 32, "hidden_size": 32}
    kwargs = dict(seed=0, n_steps=1, gamma=0.99, learning_rate=3e-3, policy_kwargs=small)
    qmix = QMIX("MlpLstmPolicy", spbmaze(), **kwargs)
    batch = two_step_game(qmix)
    fit(qmix, batch, 250)
    to_2b = int(np.flatnonzero(batch.actions[:, 0, 0].numpy() == 1)[0])  # an episode through 2B
    acts = greedy(qmix, batch, to_2b)
    assert acts["sender"][0] == 1  # goes to 2B
    assert acts["sender"][1] == 1 and acts["receiver"][1] == 1  # and coordinates there: 8

    iql = IQL("MlpLstmPolicy", spbmaze(), **kwargs)
    fit(iql, batch, 100)
    assert greedy(iql, batch, 0)["sender"][0] != 1  # takes the safe 7 of 2A


# ---------------------------------------------------------------------------- rollout, API
def test_the_global_state_of_every_step_and_of_the_final_state_is_stored():
    model = QMIX("MlpLstmPolicy", spbmaze_vec(3, seed=0), seed=0, learning_starts=10**6)
    model.learn(120)
    buffer = model.replay_buffer
    assert len(buffer) >= 3
    for i in range(len(buffer)):
        n = buffer.lengths[i]
        states, nexts = buffer.storage["state"][i], buffer.storage["next_state"][i]
        np.testing.assert_array_equal(states[1:n], nexts[: n - 1])  # s_{t+1} is the next step's s
        assert states[0][-1] == 0 and nexts[n - 1][-1] == pytest.approx(n / 20)  # t / limit
        receiver_obs = buffer.storage["obs/receiver"][i]
        np.testing.assert_array_equal(nexts[:n, 6], receiver_obs[1 : n + 1, -1])  # the token seen
    # the final state is that of the env when its episode ended (checked against the core)
    maze = Maze.from_config(model.env_identity)
    first = MazeState(*(np.asarray(v) for v in (maze.sender_start, maze.receiver_start, 0, 0, 0)))
    start = maze.global_state(first)
    np.testing.assert_array_equal(
        buffer.storage["state"][0][0][[0, 1, 2, 3, 6, 7]], start[[0, 1, 2, 3, 6, 7]]
    )


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"policy_kwargs": {"mixing_embed_dim": 0}}, "mixing_embed_dim"),
        ({"policy_kwargs": {"hypernet_hidden_size": -3}}, "hypernet_hidden_size"),
        ({"n_steps": 0}, "n_steps"),
        ({"gamma": 2.0}, "gamma"),
    ],
)
def test_bad_hyper_parameters_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        QMIX("MlpLstmPolicy", spbmaze(), **kwargs)
