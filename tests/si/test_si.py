"""SI: the social-influence reward against hand computations, 0 on a dead channel, wired into the
sender's targets only, stored by the rollout; clear errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th
from helpers import ON_BOOTHS, spbmaze

from sb3_ctd import SI
from sb3_ctd.common.buffers import EpisodeBatch
from sb3_ctd.common.rollout import StepContext
from sb3_ctd.envs.pbmaze import PBMazeEnv
from sb3_ctd.maze.core import AGENTS, HINT_DOWN, HINT_UP, LEFT, NOOP, RIGHT, Maze
from sb3_ctd.registry import make_env
from sb3_ctd.si import influence_reward


def live_table(noise: float = 0.0) -> np.ndarray:
    """``p(token | sender action)`` on a live channel: HINT-UP sends -1, HINT-DOWN +1."""
    table = np.zeros((7, 3))
    table[:, 0] = 1.0
    table[HINT_UP] = [noise, 1 - noise, 0.0]
    table[HINT_DOWN] = [noise, 0.0, 1 - noise]
    return table


def hand_kl(receiver: np.ndarray, sender: np.ndarray, table: np.ndarray, actual: int) -> float:
    marginal = [0.0] * 7
    for a in range(7):
        for tau in range(3):
            for b in range(7):
                marginal[b] += sender[a] * table[a, tau] * receiver[tau, b]
    return sum(p * math.log(p / m) for p, m in zip(receiver[actual], marginal))


def test_influence_reward_matches_a_hand_computation_where_the_token_matters():
    rng = np.random.default_rng(0)
    receiver = rng.dirichlet(np.ones(7), size=3)  # the receiver's next policy after tokens 0, -1, +1
    sender = rng.dirichlet(np.ones(7))
    for noise, actual in [(0.0, 1), (0.0, 2), (0.0, 0), (0.3, 1)]:
        table = live_table(noise)
        got = influence_reward(receiver[None], sender[None], table[None], np.array([actual]))
        assert got.shape == (1,)
        assert got[0] == pytest.approx(hand_kl(receiver, sender, table, actual), rel=1e-5)
        assert got[0] > 0
    # a receiver that ignores the token is not influenced
    same = np.repeat(receiver[:1], 3, axis=0)
    assert influence_reward(same[None], sender[None], live_table()[None], np.array([1]))[0] == pytest.approx(
        0, abs=1e-7
    )


def test_influence_reward_is_exactly_zero_on_a_dead_channel():
    rng = np.random.default_rng(1)
    receiver = rng.dirichlet(np.ones(7), size=(5, 3))  # the policy depends on the token...
    sender = rng.dirichlet(np.ones(7), size=5)
    dead = np.zeros((5, 7, 3))
    dead[..., 0] = 1.0  # ...but no action sends one
    got = influence_reward(receiver, sender, dead, np.zeros(5, dtype=int))
    assert got.dtype == np.float32 and np.all(got == 0.0)


def test_the_learner_computes_the_influence_of_a_hint_through_the_receivers_recurrent_state():
    model = SI("MlpLstmPolicy", spbmaze(), seed=0)
    with th.no_grad():  # make the receiver's policy depend strongly on its token
        model.policy.q_net["receiver"].lstm.weight_ih_l0[:, -1].mul_(60.0)
        model.policy.q_net["receiver"].advantage.weight.mul_(40.0)
    policy = model.policy
    env = PBMazeEnv()
    obs, info = env.reset(seed=0)
    state = policy.initial_state(1)
    plan = [(RIGHT, LEFT), (RIGHT, LEFT), (RIGHT, NOOP), (HINT_UP, NOOP)]
    rewards = []
    for action in plan:
        obs_t = {k: th.as_tensor(v[None]) for k, v in obs.items()}
        with th.no_grad():
            q_values, messages, after = policy.step(obs_t, state)
        actions = np.array([action])
        context = StepContext({k: v[None] for k, v in obs.items()}, state, after, q_values, messages, actions)
        # the token table of the state acted in, from the env's MI source, as the rollout reads it
        model._token_tables = model.channel.mi.token_tables(model.channel.stack([env.simulator_state]))
        obs, _, _, _, info = env.step(actions[0])
        rewards.append(float(model._influence(context, [info], obs["receiver"][None])[0]))
        state, acted = after, (q_values, after)
    assert rewards[:3] == [0.0, 0.0, 0.0]  # off the channel: exactly 0
    assert info["message_delivered"] and obs["receiver"][-1] == -1

    # by hand, through the recurrent predict API: the receiver's next policy after each token
    q_values, after = acted
    sender = th.softmax(q_values["sender"][0], -1).numpy()
    receiver = []
    for token in (0, -1, 1):
        next_obs = {k: v[None].copy() for k, v in obs.items()}
        next_obs["receiver"][0, -1] = token
        probs, _ = policy.action_probabilities(next_obs, (after.h.numpy(), after.c.numpy()))
        receiver.append(probs[0, 1])
    receiver = np.array(receiver)
    assert np.abs(receiver[1] - receiver[0]).max() > 0.05  # the token matters
    expected = hand_kl(receiver, sender, live_table(), actual=1)
    assert rewards[3] == pytest.approx(expected, rel=1e-4)
    assert rewards[3] > 1e-3


def test_only_the_senders_targets_carry_the_influence_reward():
    model = SI("MlpLstmPolicy", spbmaze(), seed=0, n_steps=1, gamma=0.5, si_coef=5.0)
    n, horizon = 2, 3
    dones = th.zeros(n, horizon, dtype=th.bool)
    dones[:, -1] = True
    influence = th.tensor([[0.2, 0.0, 0.1], [0.0, 0.4, 0.0]])
    batch = EpisodeBatch(
        observations={},
        actions=th.zeros(n, horizon, 2, dtype=th.long),
        rewards=th.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, -0.5]]),
        dones=dones,
        terminated=dones.clone(),
        mask=th.ones(n, horizon, dtype=th.bool),
        extras={"si_reward": influence},
        lengths=th.full((n,), horizon),
    )
    q_online = th.randn(n, horizon + 1, 7)
    target_q = th.randn(n, horizon, 7)
    sender = model._td_targets(batch, AGENTS.index("sender"), q_online, target_q)
    receiver = model._td_targets(batch, AGENTS.index("receiver"), q_online, target_q)
    th.testing.assert_close(sender - receiver, 5.0 * influence)
    best = target_q.gather(-1, q_online[:, 1:].argmax(-1, keepdim=True)).squeeze(-1)
    th.testing.assert_close(receiver, batch.rewards + 0.5 * best * (~dones))


def test_rollout_stores_the_influence_on_live_steps_and_exactly_zero_elsewhere():
    env = make_env("PBMaze-v0", 2, seed=0, env_kwargs={"config": ON_BOOTHS}, algo="si")
    model = SI("MlpLstmPolicy", env, seed=0, learning_starts=10**6)
    with th.no_grad():  # a receiver whose policy depends on its token
        model.policy.q_net["receiver"].lstm.weight_ih_l0[:, -1].mul_(60.0)
    model.learn(300)
    buffer = model.replay_buffer
    batch = buffer.get(np.arange(len(buffer)))
    rewards = batch.extras["si_reward"].numpy()
    maze = Maze.from_config(model.env_identity)
    n_s, n_r = maze.n_sender_cells, maze.n_receiver_cells
    sender = batch.observations["sender"][:, :-1, 2 * n_s : 3 * n_s].argmax(-1).numpy()
    receiver = batch.observations["receiver"][:, :-1, 2 * n_r : 3 * n_r].argmax(-1).numpy()
    live = maze.live[sender, receiver]  # the state acted in
    mask = batch.mask.numpy()
    final = np.arange(mask.shape[1])[None] == batch.lengths.numpy()[:, None] - 1
    # off the channel, and on an episode's last step (no next policy to influence): exactly 0
    assert (rewards[~live | final | ~mask] == 0).all()
    influenced = live & mask & ~final
    assert influenced.sum() > 50 and (rewards[influenced] > 0).mean() > 0.9


@pytest.mark.parametrize(
    "kwargs, match", [({"si_coef": -1.0}, "si_coef"), ({"si_coef": float("nan")}, "si_coef")]
)
def test_bad_hyper_parameters_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SI("MlpLstmPolicy", spbmaze(), **kwargs)
