"""DIAL: the live message's gradient path, the DRU, the hints, both replays, the mirrored exits."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th
from helpers import QUICK_DIAL, on_booths, spbmaze

from sb3_ctd import DIAL
from sb3_ctd.common.cnet import hints_from_messages
from sb3_ctd.dial.dial import dru, with_live_tokens


def filled_dial(steps: int = 400, **kwargs) -> DIAL:
    """A DIAL model whose DIAL replay holds delivered episodes (random play from the booths)."""
    model = DIAL("MlpLstmPolicy", on_booths(), seed=0, **{**QUICK_DIAL, **kwargs})
    model.learning_starts = 10**6  # random play only: fill the replays without training
    model.learn(steps)
    assert len(model.dial_replay_buffer) > 0
    return model


def message_head_gradient(model: DIAL, batch) -> th.Tensor:
    model.policy.q_net.zero_grad()
    online = model._dial_unroll(batch)
    loss = model._td_losses(batch, online, model.dial_replay_buffer)["receiver_td_loss"]
    loss.backward()
    grad = model.policy.q_net["sender"].message.weight.grad
    return th.zeros(1) if grad is None else grad.abs().sum()


def test_the_receivers_loss_trains_the_senders_message_head_through_delivered_steps_only():
    model = filled_dial(dru_sigma=0.0)
    batch = model.dial_replay_buffer.get(np.arange(len(model.dial_replay_buffer)))
    assert batch.extras["message_delivered"].any()
    assert message_head_gradient(model, batch) > 0
    no_flags = batch._replace(extras={**batch.extras, "message_delivered": th.zeros_like(batch.mask)})
    assert message_head_gradient(model, no_flags) == 0.0


def test_live_tokens_replace_exactly_the_step_after_each_delivery():
    obs = th.zeros(1, 4, 3)
    obs[0, 2, -1] = 1.0  # the stored token after step 1
    delivered = th.tensor([[False, True, False]])
    live = th.tensor([[0.3, -0.7, 0.9]], requires_grad=True)
    out = with_live_tokens(obs, delivered, live)
    assert out[0, :, -1].tolist() == pytest.approx([0.0, 0.0, -0.7, 0.0])
    assert th.equal(out[..., :-1], obs[..., :-1])
    out[0, :, -1].sum().backward()
    assert live.grad.tolist() == [[0.0, 1.0, 0.0]]


def test_dru_in_training_and_at_execution():
    m = th.tensor([-3.0, -0.1, 0.2, 4.0])
    th.testing.assert_close(dru(m, sigma=0.0), 2 * th.sigmoid(m) - 1)
    th.testing.assert_close(dru(m, sigma=0.0, scale=5.0), 2 * th.sigmoid(5 * m) - 1)
    assert dru(m, sigma=2.0, training=False).tolist() == [-1.0, -1.0, 1.0, 1.0]
    # in training, 2 sigmoid(m + e) - 1 with e ~ N(0, 2^2): its mean and sd by quadrature over e
    z = np.linspace(-10, 10, 200_001)
    density = np.exp(-(z**2) / 2) / math.sqrt(2 * math.pi) * (z[1] - z[0])
    th.manual_seed(0)
    for m in (0.0, 1.0):
        values = 2 / (1 + np.exp(-(m + 2.0 * z))) - 1
        mean = (values * density).sum()
        sd = math.sqrt(((values - mean) ** 2 * density).sum())
        noisy = dru(th.full((20_000,), m), sigma=2.0)
        assert noisy.abs().max() < 1
        # 20 000 draws: the standard errors are under 0.005
        assert noisy.mean().item() == pytest.approx(mean, abs=0.015)
        assert noisy.std().item() == pytest.approx(sd, abs=0.015)


def test_hints_follow_the_sign_of_the_message_and_other_actions_stay():
    actions = np.array([5, 6, 5, 6, 0, 4])
    messages = np.array([0.5, 0.5, -0.5, -0.5, 0.5, -0.5])
    np.testing.assert_array_equal(hints_from_messages(actions, messages), [6, 6, 5, 5, 0, 4])


def test_a_dial_model_hints_by_its_message_in_predict_and_rollout():
    model = filled_dial()
    obs, _ = spbmaze().reset(seed=0)
    with th.no_grad():  # the Q-head picks HINT-UP, the message says down
        model.policy.q_net["sender"].advantage.bias.copy_(th.tensor([0, 0, 0, 0, 0, 100.0, 0]))
        model.policy.q_net["sender"].message.bias.fill_(10.0)
    action, _ = model.predict(obs, deterministic=True)
    assert action[0] == 6
    model.policy.message_hints = False
    assert model.predict(obs, deterministic=True)[0][0] == 5


def test_save_and_load_keep_both_replays(tmp_path):
    model = filled_dial()
    model.save(tmp_path / "dial.zip")
    model.save_replay_buffer(tmp_path / "replay.pkl")
    assert (tmp_path / "replay.dial.pkl").exists()
    loaded = DIAL.load(tmp_path / "dial.zip", env=on_booths())
    loaded.load_replay_buffer(tmp_path / "replay.pkl")
    assert len(loaded.dial_replay_buffer) == len(model.dial_replay_buffer)
    assert len(loaded.replay_buffer) == len(model.replay_buffer)
    assert loaded.policy.message_hints


def test_a_checkpoint_of_a_dial_model_holds_both_replays(tmp_path):
    from sb3_ctd.common.callbacks import EpisodeCheckpointCallback

    model = filled_dial()
    callback = EpisodeCheckpointCallback(tmp_path / "checkpoint", 10)
    callback.init_callback(model)
    callback.save()
    names = sorted(p.name for p in (tmp_path / "checkpoint").iterdir())
    assert names == ["model.zip", "replay.dial.pkl", "replay.pkl", "state.json"]
    loaded = DIAL.load(tmp_path / "checkpoint" / "model.zip", env=on_booths())
    loaded.load_replay_buffer(tmp_path / "checkpoint" / "replay.pkl")
    assert len(loaded.dial_replay_buffer) == len(model.dial_replay_buffer) > 0


@pytest.fixture(scope="module")
def mirroring() -> DIAL:
    """A DIAL model with mirrored exits whose replays hold 6 000 steps of random play from the booths."""
    return filled_dial(steps=6000, dru_sigma=0.0, mirror_exits=True)


def test_mirrored_exits_are_true_episodes_of_the_other_goal(mirroring):
    """Replayed through the simulator with the other goal, the relabelled actions give exactly the
    relabelled observations and rewards."""
    from sb3_ctd.dial.dial import mirrored_exits
    from sb3_ctd.maze.core import Maze

    model = mirroring
    maze = Maze.from_config(model.maze_config)
    batch = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    mirrored = mirrored_exits(maze, batch)
    assert mirrored is not None and 0 < len(mirrored.lengths) < len(batch.lengths)
    goals = mirrored.observations["sender"][:, 0, -2:].argmax(-1).numpy()  # [1, 0]: up
    for i in range(len(mirrored.lengths)):
        state = maze.reset_state(np.array(goals[i]))
        length = int(mirrored.lengths[i])
        for t in range(length + 1):
            for agent, obs in (
                ("sender", maze.sender_observation(state.sender, state.goal)),
                ("receiver", maze.receiver_observation(state.receiver, state.token)),
            ):
                np.testing.assert_array_equal(mirrored.observations[agent][i, t].numpy(), obs)
            if t == length:
                break
            a_s, a_r = mirrored.actions[i, t].numpy()
            result = maze.step(state, np.array(a_s), np.array(a_r), np.array(0.0))
            assert result.reward == pytest.approx(float(mirrored.rewards[i, t]))
            state = result.state
        assert result.terminated


def test_mirrored_exits_reach_the_senders_message_head(mirroring):
    model = mirroring
    batch = model.dial_replay_buffer.get(np.arange(len(model.dial_replay_buffer)))
    model.policy.q_net.zero_grad()
    losses = model._mirror_losses(batch)
    assert set(losses) == {"dial_mirror_receiver_td_loss"}
    losses["dial_mirror_receiver_td_loss"].backward()
    assert model.policy.q_net["sender"].message.weight.grad.abs().sum() > 0


@pytest.mark.parametrize(
    "kwargs", [{"dru_sigma": -1.0}, {"dial_buffer_size": 0}, {"message_scale": float("nan")}]
)
def test_bad_dial_settings_are_named(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        DIAL("MlpLstmPolicy", spbmaze(), **kwargs)


def test_a_learner_without_the_mi_reward_refuses_mi_value_heads():
    with pytest.raises(ValueError, match="MI value head"):
        DIAL("MlpLstmPolicy", on_booths(), policy_kwargs={"mi_value_head": True}, **QUICK_DIAL)
