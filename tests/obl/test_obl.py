"""OBL's fictitious transitions (rollout time) and targets (training time), on cases with known
answers, and its Boltzmann behaviour policy."""

import numpy as np
import pytest
import torch as th
from helpers import spbmaze, spbmaze_vec

from sb3_ctd.common.buffers import EpisodeBatch
from sb3_ctd.ctdl import CTDL
from sb3_ctd.maze.core import AGENTS, Maze
from sb3_ctd.obl import OBL

N_SENDER_CELLS = 24  # SPBMaze: 3 x 8
N_RECEIVER_CELLS = 15  # 3 x (4 + 1)


@pytest.fixture(scope="module")
def rollout_model():
    """An OBL model after 8 000 steps of rollouts (untrained: learning starts later)."""
    th.manual_seed(0)
    env = spbmaze_vec(4, seed=0)
    model = OBL("MlpLstmPolicy", env, seed=0, learning_starts=10**6, buffer_size=100_000)
    model.learn(8000)
    return model


def _episodes(model):
    buffer = model.replay_buffer
    return buffer.get(np.arange(len(buffer)))


def test_sender_fictitious_observations_are_its_real_ones(rollout_model):
    """The sender's observations never depend on the receiver: o'_{t+1} = o_{t+1} (docs/design.md, OBL)."""
    batch = _episodes(rollout_model)
    fict = batch.extras["fict_obs/sender"][:, :, 0]
    real_next = batch.observations["sender"][:, 1:]
    mask = batch.mask
    assert th.equal(fict[mask], real_next[mask])


def test_receiver_fictitious_cell_is_real_and_token_comes_from_the_belief(rollout_model):
    batch = _episodes(rollout_model)
    fict = batch.extras["fict_obs/receiver"][:, :, 0]
    real_next = batch.observations["receiver"][:, 1:]
    mask = batch.mask
    grids = slice(0, 3 * N_RECEIVER_CELLS)  # wall, booth, agent grids: the receiver's own cell
    assert th.equal(fict[..., grids][mask], real_next[..., grids][mask])
    # a fictitious token needs the real receiver on its booth when it acted (the sender is drawn
    # from the belief, the receiver is real) ...
    maze = Maze.from_config(rollout_model.env_identity)
    cells = batch.observations["receiver"][:, :-1, 2 * N_RECEIVER_CELLS : 3 * N_RECEIVER_CELLS].argmax(-1)
    heard = (fict[..., -1] != 0) & mask
    assert heard.sum() >= 10 and (cells[heard] == maze.receiver_booth).all()
    # ... and it is not the real one: the real deliveries and the fictitious ones mostly differ
    real = (real_next[..., -1] != 0) & mask
    assert real.sum() >= 10 and (real & heard).sum() < 0.5 * min(real.sum(), heard.sum())


def test_receiver_fictitious_exit_reward_ignores_the_real_goal(rollout_model):
    """Under the receiver's belief the goal is a fair coin: exiting pays 1.0 or -0.5 equally often,
    whatever the real goal was (this is what keeps OBL from reading conventions into tokens)."""
    batch = _episodes(rollout_model)
    exits = batch.extras["fict_dones/receiver"][..., 0] & batch.terminated & batch.mask
    rewards = batch.extras["fict_rewards/receiver"][..., 0][exits]
    real_rewards = batch.rewards[exits]
    n = len(rewards)
    assert n >= 100
    assert set(np.round(rewards.numpy(), 3).tolist()) <= {1.0, -0.5}
    tolerance = 4 * np.sqrt(0.25 / n)
    assert abs((rewards > 0).float().mean().item() - 0.5) < tolerance
    agree = ((rewards > 0) == (real_rewards > 0)).float().mean().item()
    assert abs(agree - 0.5) < tolerance


def test_receiver_own_exit_ends_its_fictitious_episode(rollout_model):
    batch = _episodes(rollout_model)
    really_exited = batch.terminated & batch.mask
    assert batch.extras["fict_dones/receiver"][..., 0][really_exited].all()


def test_time_limit_is_a_fictitious_terminal(rollout_model):
    batch = _episodes(rollout_model)
    last_allowed = th.arange(batch.mask.shape[1]) == 19
    at_limit = batch.mask & last_allowed[None, :]
    for agent in ("sender", "receiver"):
        assert batch.extras[f"fict_dones/{agent}"][..., 0][at_limit].all()
    before_limit = batch.mask & (th.arange(batch.mask.shape[1]) == 18)[None, :]
    assert batch.extras["fict_dones/sender"][..., 1][before_limit & ~batch.terminated].all()


def _hand_batch(model, rewards, dones, mi):
    """One episode of 2 steps with fictitious fields set by hand."""
    maze = Maze.from_config(model.env_identity)
    obs_s = maze.sender_observation(np.array([28 % 24, 29 % 24, 30 % 24]), np.zeros(3, dtype=int))
    obs_r = maze.receiver_observation(np.array([7, 6, 5]), np.zeros(3, dtype=int))
    fict_s = np.stack([obs_s[1:], obs_s[1:]], axis=1)
    fict_r = np.stack([obs_r[1:], obs_r[1:]], axis=1)
    t = th.as_tensor
    extras = {
        "fict_obs/sender": t(fict_s)[None],
        "fict_obs/receiver": t(fict_r)[None],
        "fict_rewards/sender": t(rewards, dtype=th.float32)[None],
        "fict_rewards/receiver": t(rewards, dtype=th.float32)[None],
        "fict_dones/sender": t(dones)[None],
        "fict_dones/receiver": t(dones)[None],
        "fict_mi/sender": t(mi, dtype=th.float32)[None],
        "fict_mi/receiver": t(mi, dtype=th.float32)[None],
    }
    return (
        EpisodeBatch(
            observations={"sender": t(obs_s)[None], "receiver": t(obs_r)[None]},
            actions=th.zeros(1, 2, 2, dtype=th.long),
            rewards=th.zeros(1, 2),
            dones=t([[False, True]]),
            terminated=t([[False, False]]),
            mask=t([[True, True]]),
            extras=extras,
            lengths=t([2]),
        ),
        obs_s,
        fict_s,
    )


@pytest.mark.parametrize("beta", [0.0, 2.0])
def test_fictitious_target_by_hand(beta):
    env = spbmaze()
    model = CTDL("MlpLstmPolicy", env, seed=0, beta=beta)
    rewards = np.array([[0.5, -0.25], [0.125, 1.0]])
    mi = np.array([[0.0, 1.1], [0.3, 0.0]])
    dones = np.array([[False, False], [True, False]])
    batch, obs_s, fict_s = _hand_batch(model, rewards, dones, mi)
    target = model._td_targets(batch, 0, None, model._target_outputs(batch, 0))[0]

    net = model.policy.q_net_target["sender"]
    g = model.gamma
    # t = 0: branch off after the real o_0, read o'_1 then o'_2, bootstrap max Qhat.
    with th.no_grad():
        _, state = net.lstm(th.as_tensor(obs_s[:1])[:, None])
        out = net(th.as_tensor(fict_s[0])[:, None], state)
    shaped = rewards + beta * mi
    expected_0 = shaped[0, 0] + g * (shaped[0, 1] + g * out.q_values[1, 0].max().item())
    # t = 1: the first fictitious step is terminal: only r'_1 counts.
    expected_1 = shaped[1, 0]
    assert target[0].item() == pytest.approx(expected_0, rel=1e-5)
    assert target[1].item() == pytest.approx(expected_1, rel=1e-6)


def test_second_fictitious_terminal_stops_after_two_rewards():
    env = spbmaze()
    model = OBL("MlpLstmPolicy", env, seed=0)
    rewards = np.array([[0.5, -0.25], [0.0, 0.0]])
    dones = np.array([[False, True], [False, True]])
    batch, _, _ = _hand_batch(model, rewards, dones, np.zeros((2, 2)))
    target = model._td_targets(batch, 1, None, model._target_outputs(batch, 1))[0]
    assert target[0].item() == pytest.approx(0.5 + model.gamma * -0.25, rel=1e-6)
    assert target[1].item() == pytest.approx(0.0, abs=1e-7)


class _ScriptedOBL(OBL):
    """OBL whose behaviour policy plays a fixed joint-action script (to set up known histories)."""

    script = [(1, 0), (1, 0), (1, 4), (5, 4), (4, 4)]

    def _select_actions(self, q_values):
        step = getattr(self, "_step", 0)
        self._step = step + 1
        return np.array([self.script[min(step, len(self.script) - 1)]])


def test_receiver_belief_tracks_a_delivered_token():
    """Both agents reach their booths, the sender hints: the token at t=4 puts the receiver's belief
    on the booth cell, and its fictitious states at t=4 have the sender there."""
    env = spbmaze_vec(1, seed=0)
    model = _ScriptedOBL("MlpLstmPolicy", env, seed=0, learning_starts=0, gradient_steps=0)
    model.learn(5)
    booth = Maze.from_config(model.env_identity).sender_cell(7, 1)
    alpha = model._belief.alpha[0]
    assert alpha[booth] == pytest.approx(1.0)
    assert model._last_obs["receiver"][0, -1] == 0  # the token was transient
    before = model._collector.data["obs/receiver"][0, 4, -1]
    assert before == -1.0  # HINT-UP at t=3 was delivered


# ---------------------------------------------------------------------------- behaviour
def test_obl_behaviour_is_pure_boltzmann_by_default_with_no_exploration_draws():
    """Without epsilon the behaviour draws exactly what pi_1 draws (the CTD results stay reproducible)."""
    model = OBL("MlpLstmPolicy", spbmaze(), seed=0)
    assert model.exploration_rate == 0.0
    q = {a: th.randn(50, 7) for a in AGENTS}
    state = model._rng.bit_generator.state
    pure = model._exploit_actions(q)
    model._rng.bit_generator.state = state
    np.testing.assert_array_equal(model._select_actions(q), pure)


def test_obl_epsilon_mixes_uniform_play_into_its_boltzmann_behaviour():
    eps = {"exploration_initial_eps": 0.5, "exploration_final_eps": 0.2, "exploration_decay": 1e-4}
    model = OBL("MlpLstmPolicy", spbmaze(), seed=0, temperature=1e-3, **eps)  # pi_1 ~ greedy
    q = {a: th.randn(5000, 7) for a in AGENTS}
    greedy = np.stack([q[a].argmax(-1).numpy() for a in AGENTS], axis=1)
    for steps, rate in [(1000, 0.5), (2000, 0.4), (10**6, 0.2)]:
        model.num_timesteps = steps
        assert model.exploration_rate == pytest.approx(rate)
        assert np.mean(model._select_actions(q) != greedy) == pytest.approx(rate * 6 / 7, abs=0.02)


def test_obl_fictitious_partner_stays_pure_pi_1_under_epsilon():
    """Epsilon changes the real behaviour only: the pi_1 draws of fictitious steps ignore it."""
    eps = {"exploration_initial_eps": 1.0, "exploration_final_eps": 1.0}
    model = OBL("MlpLstmPolicy", spbmaze(), seed=0, temperature=1e-3, **eps)
    model.num_timesteps = 10**6
    q = th.rand(5000, 7) + 2 * th.nn.functional.one_hot(th.randint(0, 7, (5000,)), 7)  # a clear best
    np.testing.assert_array_equal(model._sample(q), q.argmax(-1).numpy())
    # epsilon 1: a uniform action, the greedy one 1 time in 7
    uniform = model._select_actions({a: q for a in AGENTS}) != q.argmax(-1).numpy()[:, None]
    assert np.mean(uniform) == pytest.approx(6 / 7, abs=0.02)
