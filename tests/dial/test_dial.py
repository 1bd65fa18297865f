"""DIAL: the live message's gradient path, the DRU, the hints, both replays."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th
from helpers import QUICK_DIAL, on_booths, spbmaze, three_word_channel

from sb3_ctd import DIAL
from sb3_ctd.common.cnet import hints_from_messages
from sb3_ctd.dial.dial import dru, live_tokens, with_live_tokens


def filled_dial(steps: int = 400, **kwargs) -> DIAL:
    """A DIAL model whose DIAL replay holds delivered episodes (random play from the booths)."""
    model = DIAL("MlpLstmPolicy", on_booths(), seed=0, **{**QUICK_DIAL, **kwargs})
    model.learning_starts = 10**6  # random play only: fill the replays without training
    model.learn(steps)
    assert len(model.dial_replay_buffer) > 0
    return model


def message_head_gradient(model: DIAL, batch) -> th.Tensor:
    model.policy.q_net.zero_grad()
    online = model.dial_part.unroll(batch)
    loss = model._td_losses(batch, online, model.dial_replay_buffer)["receiver_td_loss"]
    loss.backward()
    grad = model.policy.q_net["sender"].message.weight.grad
    return th.zeros(1) if grad is None else grad.abs().sum()


def test_the_receivers_loss_trains_the_senders_message_head_through_heard_steps_only():
    model = filled_dial(dru_sigma=0.0)
    batch = model.dial_replay_buffer.get(np.arange(len(model.dial_replay_buffer)))
    receiver = batch.observations["receiver"]
    assert (receiver[:, 1:, -1] != 0).any(-1).all()  # DIAL's replay: every episode heard a token
    assert message_head_gradient(model, batch) > 0
    silent = receiver.clone()
    silent[..., -1] = 0.0  # the same episodes with nothing heard
    unheard = batch._replace(observations={**batch.observations, "receiver": silent})
    assert message_head_gradient(model, unheard) == 0.0


def test_live_tokens_replace_exactly_the_step_after_each_delivery():
    obs = th.zeros(1, 4, 3)
    obs[0, 2, -1] = 1.0  # the stored token after step 1
    delivered = th.tensor([[False, True, False]])
    live = th.tensor([[0.3, -0.7, 0.9]], requires_grad=True)
    out = with_live_tokens(obs, delivered, live.unsqueeze(-1), slice(2, 3))
    assert out[0, :, -1].tolist() == pytest.approx([0.0, 0.0, -0.7, 0.0])
    assert th.equal(out[..., :-1], obs[..., :-1])
    out[0, :, -1].sum().backward()
    assert live.grad.tolist() == [[0.0, 1.0, 0.0]]


def test_a_wider_token_slot_is_replaced_whole_and_a_k_word_message_weights_the_tokens():
    channel = three_word_channel()
    obs = th.zeros(1, 3, 5)
    obs[0, :, 0] = 7.0  # an entry before the slot and one after it stay
    obs[0, :, 4] = -7.0
    obs[0, 2, 3] = 1.0  # stored: the third word heard after step 1
    messages = th.tensor([[[5.0, 0.0, 0.0], [0.0, 0.0, 5.0]]], requires_grad=True)
    tokens = live_tokens(messages, channel, sigma=0.0, scale=1.0)
    th.testing.assert_close(tokens, th.softmax(messages, -1))  # one-hot tokens: the weights
    out = with_live_tokens(obs, th.tensor([[False, True]]), tokens, channel.token_slot)
    th.testing.assert_close(out[0, 2, 1:4], th.softmax(messages[0, 1], -1))
    assert out[0, 1, 1:4].tolist() == [0.0, 0.0, 0.0] and th.equal(out[..., [0, 4]], obs[..., [0, 4]])
    hard = live_tokens(messages, channel, sigma=0.0, scale=1.0, straight_through=True)
    assert hard.tolist() == [[[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]]
    hard[0, 1, 2].backward()
    assert messages.grad.abs().sum() > 0  # the softmax's gradient
    actions = hints_from_messages(np.array([0, 2, 1]), messages.detach().numpy()[0][[0, 1, 1]], (0, 1, 2))
    assert actions.tolist() == [0, 2, 2]  # each message action becomes its message's largest entry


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
    np.testing.assert_array_equal(hints_from_messages(actions, messages, (5, 6)), [6, 6, 5, 5, 0, 4])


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
    from sb3_ctd.common.checkpoints import EpisodeCheckpointCallback

    model = filled_dial()
    callback = EpisodeCheckpointCallback(tmp_path / "checkpoint", 10)
    callback.init_callback(model)
    callback.save()
    names = sorted(p.name for p in (tmp_path / "checkpoint").iterdir())
    assert names == ["model.zip", "replay.dial.pkl", "replay.pkl", "state.json"]
    loaded = DIAL.load(tmp_path / "checkpoint" / "model.zip", env=on_booths())
    loaded.load_replay_buffer(tmp_path / "checkpoint" / "replay.pkl")
    assert len(loaded.dial_replay_buffer) == len(model.dial_replay_buffer) > 0


@pytest.mark.parametrize(
    "kwargs", [{"dru_sigma": -1.0}, {"dial_buffer_size": 0}, {"message_scale": float("nan")}]
)
def test_bad_dial_settings_are_named(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        DIAL("MlpLstmPolicy", spbmaze(), **kwargs)


def test_a_learner_without_the_mi_reward_refuses_mi_value_heads():
    with pytest.raises(ValueError, match="MI value head"):
        DIAL("MlpLstmPolicy", on_booths(), policy_kwargs={"mi_value_head": True}, **QUICK_DIAL)
