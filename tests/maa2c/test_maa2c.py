"""MAA2C: n-step returns and advantages against a hand computation, the policy gradient's sign,
the on-policy batches, save/load in a fresh process, recurrent predict and clear errors."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from torch import nn

import sb3_ctd  # noqa: F401  (registers the environments)
from sb3_ctd import MAA2C
from sb3_ctd.common.buffers import EpisodeBatch
from sb3_ctd.maze.core import AGENTS
from sb3_ctd.registry import make_env, make_model


def spbmaze() -> gym.Env:
    return gym.make("sb3_ctd/SPBMaze-v0")


class FirstCoordinate(nn.Module):
    """A scripted critic: ``V(s) = scale * s[0]``."""

    def __init__(self, scale: float):
        super().__init__()
        self.scale = scale

    def forward(self, states: th.Tensor) -> th.Tensor:
        return self.scale * states[..., 0]


def scripted_batch(
    model: MAA2C, rewards: list[list[float]], lengths: list[int], actions: np.ndarray
) -> EpisodeBatch:
    n, horizon = len(rewards), max(lengths)
    steps = th.arange(horizon)
    mask = steps[None] < th.tensor(lengths)[:, None]
    dones = steps[None] == th.tensor(lengths)[:, None] - 1
    states = th.zeros(n, horizon, 8)
    states[..., 0] = (steps + 1).float() / 10  # s_t[0] = (t + 1) / 10
    next_states = th.zeros(n, horizon, 8)
    next_states[..., 0] = (steps + 2).float() / 10
    obs = {a: th.zeros(n, horizon + 1, model.observation_space[a].shape[0]) for a in AGENTS}
    for a in AGENTS:
        obs[a][..., 0] = th.arange(horizon + 1).float()
    return EpisodeBatch(
        observations=obs,
        actions=th.as_tensor(actions, dtype=th.long),
        rewards=th.tensor([r + [0.0] * (horizon - len(r)) for r in rewards]),
        dones=dones,
        terminated=dones.clone(),
        mask=mask,
        extras={
            "state": states,
            "next_state": next_states,
            "behaviour_log_prob": th.full((n, horizon, 2), float(np.log(1 / 7))),
        },
        lengths=th.tensor(lengths),
    )


def test_n_step_returns_and_advantages_match_a_hand_computation():
    model = MAA2C("MlpLstmPolicy", spbmaze(), seed=0, n_steps=2, gamma=0.9, ent_coef=0.0)
    model.policy.critic = FirstCoordinate(1.0)  # V(s_t) = (t + 1) / 10
    model.policy.critic_target = FirstCoordinate(2.0)  # V'(s_{t+1}) = 2 (t + 2) / 10
    rewards = [[0.0, 1.0, 0.0, -0.5, 2.0], [0.5, 0.0, 1.0]]
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 7, size=(2, 5, 2))
    batch = scripted_batch(model, rewards, [5, 3], actions)

    expected = np.zeros((2, 5))
    for b, episode in enumerate(rewards):
        end = len(episode) - 1
        for t in range(len(episode)):
            g = sum(0.9**i * episode[t + i] for i in range(2) if t + i <= end)
            if t + 1 < end:  # no end inside the window: bootstrap V'(s_{t+2}) (the next state of t+1)
                g += 0.9**2 * 2.0 * (t + 3) / 10
            expected[b, t] = g
    returns = model._returns(batch)
    np.testing.assert_allclose(returns.numpy()[batch.mask.numpy()], expected[batch.mask.numpy()], rtol=1e-6)
    advantages = expected - (np.arange(5) + 1)[None] / 10

    online = {a: model._unroll(batch, a) for a in AGENTS}
    losses = model._losses(batch, online)
    mask = batch.mask.numpy()
    v = (np.arange(5) + 1)[None] / 10
    assert losses["critic_loss"].item() == pytest.approx(0.5 * ((expected - v) ** 2)[mask].mean(), rel=1e-5)
    for k, agent in enumerate(AGENTS):
        logp = th.log_softmax(online[agent].q_values[:, :-1], -1).detach().numpy()
        taken = np.take_along_axis(logp, actions[..., k : k + 1], -1)[..., 0]
        rho = np.exp(taken) * 7  # pi(a) / mu(a) with mu uniform
        hand = -(rho * taken * advantages)[mask].mean()
        assert losses[f"{agent}_actor_loss"].item() == pytest.approx(hand, rel=1e-4)


def bandit_batch(model: MAA2C, n: int, rng: np.random.Generator) -> EpisodeBatch:
    """One-step episodes, uniformly random actions: the sender's action 3 pays 1, the rest 0."""
    actions = rng.integers(0, 7, size=(n, 1, 2))
    rewards = [[float(a == 3)] for a in actions[:, 0, 0]]
    return scripted_batch(model, rewards, [1] * n, actions)


def test_the_policy_gradient_raises_the_probability_of_the_rewarded_action():
    model = MAA2C(
        "MlpLstmPolicy", spbmaze(), seed=0, ent_coef=0.0, learning_rate=1e-2, critic_learning_rate=1e-2
    )
    rng = np.random.default_rng(0)
    batch = bandit_batch(model, 256, rng)

    def probs(agent: str) -> np.ndarray:
        with th.no_grad():
            return th.softmax(model._unroll(batch, agent).q_values[0, 0], -1).numpy()

    before = {a: probs(a) for a in AGENTS}
    online = {a: model._unroll(batch, a) for a in AGENTS}
    loss = model._losses(batch, online)["sender_actor_loss"]
    logits = online["sender"].q_values
    grad = th.autograd.grad(loss, logits)[0][:, 0]  # d loss / d logits at the first step
    assert (grad[:, 3] < 0).all()  # descending the loss raises the rewarded action's logit
    for _ in range(30):
        online = {a: model._unroll(batch, a) for a in AGENTS}
        total = th.stack(list(model._losses(batch, online).values())).sum()
        model.policy.optimizer.zero_grad()
        total.backward()
        model.policy.optimizer.step()
    after = {a: probs(a) for a in AGENTS}
    assert after["sender"][3] > before["sender"][3] + 0.05
    assert after["sender"].argmax() == 3
    assert abs(after["receiver"][3] - before["receiver"][3]) < 0.05  # the receiver's action pays nothing


def test_updates_follow_on_policy_batches_with_the_behaviour_probabilities_stored():
    env = make_env("SPBMaze-v0", 4, seed=0, algo="maa2c")
    model = make_model("maa2c", env, seed=0, batch_size=8, learning_starts=100)
    seen = []
    train = model.train

    def spy(gradient_steps, batch_size):
        buffer = model.rollout_buffer
        seen.append(len(buffer))
        logp = buffer.storage["behaviour_log_prob"][: len(buffer)]
        mask = np.arange(buffer.max_length + 1)[None] < buffer.lengths[: len(buffer), None]
        # log mu: 1/7 in the warm-up, then (1 - eps) pi(a) + eps / 7 with eps >= 0.1
        assert (logp[mask] <= 1e-6).all() and (logp[mask] >= np.log(0.1 / 7) - 1e-6).all()
        return train(gradient_steps, batch_size)

    model.train = spy
    model.learn(600)
    assert seen and set(seen) == {8}
    assert model._n_updates == len(seen)
    assert len(model.rollout_buffer) < 8
    assert model.policy.optimizer.param_groups[1]["lr"] == 1e-4
    # the critic's target follows every update by default
    for p, q in zip(model.policy.critic.parameters(), model.policy.critic_target.parameters(), strict=True):
        assert th.equal(p, q)


PREDICT = textwrap.dedent(
    """
    import sys
    import numpy as np
    from sb3_ctd import MAA2C

    model = MAA2C.load(sys.argv[1])
    data = np.load(sys.argv[2])
    obs = {"sender": data["sender"], "receiver": data["receiver"]}
    actions, probs, state = [], [], None
    for t in range(len(data["starts"])):
        o = {k: v[t : t + 1] for k, v in obs.items()}
        start = data["starts"][t : t + 1]
        probs.append(model.policy.action_probabilities(o, state, start)[0])
        action, state = model.predict(o, state=state, episode_start=start, deterministic=True)
        actions.append(action)
    np.savez(sys.argv[3], actions=np.array(actions), probs=np.array(probs), h=state[0])
    """
)


def test_save_load_in_a_fresh_process_predicts_the_same(tmp_path):
    env = make_env("SPBMaze-v0", 2, seed=0)
    model = MAA2C("MlpLstmPolicy", env, seed=0, batch_size=4, learning_starts=0, learning_rate=1e-2)
    initial = [p.clone() for p in model.policy.parameters()]
    model.learn(400)
    assert any(not th.equal(a, b) for a, b in zip(initial, model.policy.parameters()))
    model.save(tmp_path / "maa2c.zip")

    rng = np.random.default_rng(0)
    one = spbmaze()
    observations, starts = {a: [] for a in AGENTS}, []
    obs, _ = one.reset(seed=0)
    for t in range(12):
        for a in AGENTS:
            observations[a].append(obs[a])
        starts.append(t == 0)
        obs, *_ = one.step(rng.integers(0, 7, size=2))
    data = {a: np.array(v) for a, v in observations.items()}
    np.savez(tmp_path / "data.npz", starts=np.array(starts), **data)
    actions, probs, state = [], [], None
    for t in range(12):
        o = {k: v[t : t + 1] for k, v in data.items()}
        start = np.array(starts[t : t + 1])
        probs.append(model.policy.action_probabilities(o, state, start)[0])
        action, state = model.predict(o, state=state, episode_start=start, deterministic=True)
        actions.append(action)
    assert np.array(actions).shape == (12, 1, 2) and state[0].shape == (2, 1, 128)

    (tmp_path / "predict.py").write_text(PREDICT)
    args = [sys.executable, str(tmp_path / "predict.py"), str(tmp_path / "maa2c.zip")]
    args += [str(tmp_path / "data.npz"), str(tmp_path / "out.npz")]
    subprocess.run(args, check=True, capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    loaded = np.load(tmp_path / "out.npz")
    np.testing.assert_array_equal(loaded["actions"], np.array(actions))
    np.testing.assert_allclose(loaded["probs"], np.array(probs), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(loaded["h"], state[0], rtol=1e-5, atol=1e-6)
    # and in this process: the critic, both learning rates and Adam's state come back
    again = MAA2C.load(tmp_path / "maa2c.zip")
    for a, b in zip(model.policy.state_dict().values(), again.policy.state_dict().values(), strict=True):
        assert th.equal(a, b)
    assert again.critic_learning_rate == 1e-4 and again.policy.critic_hidden_size == 32
    assert len(again.policy.optimizer.param_groups) == 2 and again.policy.optimizer.state_dict()["state"]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"critic_learning_rate": 0.0}, "critic_learning_rate"),
        ({"critic_learning_rate": "fast"}, "critic_learning_rate"),
        ({"ent_coef": -0.1}, "ent_coef"),
        ({"exploration_repeat": 2.0}, "exploration_repeat"),
        ({"policy_kwargs": {"critic_hidden_size": 0}}, "critic_hidden_size"),
        ({"n_steps": 0}, "n_steps"),
    ],
)
def test_bad_hyper_parameters_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MAA2C("MlpLstmPolicy", spbmaze(), **kwargs)


@pytest.mark.parametrize("name", ["buffer_size", "train_freq"])
def test_maa2c_is_on_policy_and_has_no_replay_parameters(name):
    """MAA2C extends the episode loop, not the Q-learning base: a replay's parameters are not its own."""
    from sb3_ctd.common.q_learning import RecurrentQAlgorithm

    assert not issubclass(MAA2C, RecurrentQAlgorithm)
    with pytest.raises(TypeError, match=name):
        MAA2C("MlpLstmPolicy", spbmaze(), **{name: 4})
    assert not hasattr(MAA2C("MlpLstmPolicy", spbmaze()), "replay_buffer")
