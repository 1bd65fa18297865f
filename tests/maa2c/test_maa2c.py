"""MAA2C: n-step returns and advantages against a hand computation, the policy gradient's sign,
the on-policy batches and their behaviour probabilities, the critic saved, and clear errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from helpers import spbmaze, spbmaze_vec
from torch import nn

from sb3_ctd import MAA2C
from sb3_ctd.common.buffers import EpisodeBatch
from sb3_ctd.maze.core import AGENTS
from sb3_ctd.registry import make_env, make_model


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


def test_updates_follow_on_policy_batches():
    env = make_env("SPBMaze-v0", 4, seed=0, algo="maa2c")
    model = make_model("maa2c", env, seed=0, batch_size=8, learning_starts=100)
    seen = []
    train = model.train

    def spy(gradient_steps, batch_size):
        seen.append(len(model.rollout_buffer))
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


@pytest.mark.parametrize("warm_up", [True, False])
def test_the_behaviour_probabilities_are_the_policys_mixed_with_epsilon(warm_up):
    """log mu(a_t) stored with each step: uniform in the warm-up, else (1 - eps) pi(a_t) + eps / 7,
    with pi the softmax of the actor's output, here recomputed by unrolling the stored episodes."""
    kwargs = {"exploration_initial_eps": 0.5, "exploration_final_eps": 0.5, "batch_size": 6}
    kwargs["learning_starts"] = 10**6 if warm_up else 0
    model = MAA2C("MlpLstmPolicy", spbmaze_vec(2, seed=0), seed=0, **kwargs)
    batches = []
    model.train = lambda gradient_steps, batch_size: batches.append(model.rollout_buffer.sample(6, None))
    model.learn(200)  # no update runs: the policy that played is the initial one
    batch = batches[0]
    stored = batch.extras["behaviour_log_prob"].numpy()
    mask = batch.mask.numpy()
    for k, agent in enumerate(AGENTS):
        with th.no_grad():
            probs = model.policy.probabilities(model._unroll(batch, agent).q_values[:, :-1]).numpy()
        taken = np.take_along_axis(probs, batch.actions[..., k : k + 1].numpy(), -1)[..., 0]
        expected = np.log(np.full_like(taken, 1 / 7) if warm_up else 0.5 * taken + 0.5 / 7)
        np.testing.assert_allclose(stored[..., k][mask], expected[mask], rtol=1e-5)
        assert warm_up or np.ptp(expected[mask]) > 1e-3  # pi is not uniform: the check tells them apart


def test_a_saved_model_keeps_its_critic_both_learning_rates_and_adams_state(tmp_path):
    model = MAA2C("MlpLstmPolicy", spbmaze_vec(2, seed=0), seed=0, batch_size=4, learning_starts=0)
    model.learn(400)
    assert model._n_updates > 0
    model.save(tmp_path / "maa2c.zip")
    again = MAA2C.load(tmp_path / "maa2c.zip")
    for a, b in zip(model.policy.state_dict().values(), again.policy.state_dict().values(), strict=True):
        assert th.equal(a, b)
    assert again.critic_learning_rate == 1e-4 and again.policy.critic_hidden_size == 32
    groups = again.policy.optimizer.param_groups
    assert len(groups) == 2 and {id(p) for p in groups[1]["params"]} == {
        id(p) for p in again.policy.critic.parameters()
    }
    saved, loaded = model.policy.optimizer.state_dict()["state"], again.policy.optimizer.state_dict()["state"]
    assert saved and saved.keys() == loaded.keys()
    for key in saved:
        assert th.equal(saved[key]["exp_avg_sq"], loaded[key]["exp_avg_sq"])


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
