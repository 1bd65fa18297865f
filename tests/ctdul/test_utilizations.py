"""CTDUL's utilization learners: the straight-through DRU, the positive-listening bias, value
decomposition under DIAL, and their parameters."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from helpers import QUICK_CTDUL, on_booths

from sb3_ctd import CTDUL
from sb3_ctd.ctdul.utilization import UTILIZATIONS, positive_listening_loss
from sb3_ctd.dial.dial import dru


def test_the_straight_through_dru_feeds_the_sign_and_passes_the_sigmoids_gradient():
    messages = th.tensor([-0.3, 0.0, 0.05, 2.0], requires_grad=True)
    hard = dru(messages, sigma=0.0, scale=5.0, straight_through=True)
    assert hard.tolist() == [-1.0, -1.0, 1.0, 1.0]  # what the receiver hears at execution
    hard.sum().backward()
    st_grad = messages.grad.clone()
    messages.grad = None
    dru(messages, sigma=0.0, scale=5.0).sum().backward()
    th.testing.assert_close(st_grad, messages.grad)  # the soft DRU's gradient
    soft = dru(messages, sigma=0.0, scale=5.0)
    assert (soft.abs() < 1).all()


def _utilizing(utilization: str, steps: int = 600, **kwargs) -> CTDUL:
    model = CTDUL(
        "MlpLstmPolicy",
        on_booths(),
        seed=0,
        utilization=utilization,
        switch="fixed",
        n_discovery_episodes=10,
        **QUICK_CTDUL,
        **kwargs,
    )
    model.learn(steps)
    assert model.stage == "utilization"
    return model


@pytest.mark.parametrize("name", ["dial_st", "dial_pl", "vdn_dial"])
def test_each_utilization_learner_trains_after_the_switch_and_saves_its_parameters(name, tmp_path):
    model = _utilizing(name, utilization_kwargs={"weight": 0.2} if name == "dial_pl" else None)
    batch = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    online = {agent: model._unroll(batch, agent) for agent in ("sender", "receiver")}
    losses = model._losses(batch, online)
    assert all(bool(th.isfinite(loss)) for loss in losses.values())
    expected = {"dial_st": "sender_td_loss", "dial_pl": "positive_listening_loss", "vdn_dial": "team_td_loss"}
    assert expected[name] in losses
    model.save(tmp_path / "model.zip")
    loaded = CTDUL.load(tmp_path / "model.zip")
    assert type(loaded.utilization_part) is UTILIZATIONS[name]
    if name == "dial_pl":
        assert loaded.utilization_part.weight == 0.2
    assert loaded.utilization_part.dial.straight_through == (name == "dial_st")


def test_the_positive_listening_loss_pushes_the_receiver_away_from_its_silent_policy():
    model = _utilizing("dial_pl")
    batch = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    heard = model.channel.heard(batch.observations["receiver"][:, 1:]) & batch.mask
    assert heard.any()  # on their booths, the agents hear tokens
    q_values = model._unroll(batch, "receiver").q_values
    loss = positive_listening_loss(model, batch, q_values, temperature=0.1)
    assert loss is not None and -2.0 <= loss.item() < 0.0  # minus an L1 distance of policies
    loss.backward()
    grads = [p.grad for p in model.policy.q_net["receiver"].parameters() if p.grad is not None]
    assert grads and any(bool(g.abs().sum() > 0) for g in grads)
    silent = batch.observations["receiver"].clone()
    silent[..., model.channel.token_index] = 0.0
    silent_batch = batch._replace(observations={**batch.observations, "receiver": silent})
    assert positive_listening_loss(model, silent_batch, q_values, 0.1) is None  # nothing heard


def test_the_team_td_loss_with_a_zero_receiver_is_the_senders_td_loss():
    model = _utilizing("vdn_dial", listener_bonus=0.0)
    receiver = model.policy.q_net["receiver"]
    with th.no_grad():
        for head in (receiver.value, receiver.advantage):
            head.weight.zero_()
            head.bias.zero_()
    model.policy.q_net_target["receiver"].load_state_dict(receiver.state_dict())
    model.replay_buffer.clear_cache()  # the targets were cached before the receiver was zeroed
    batch = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    online = {agent: model._unroll(batch, agent) for agent in ("sender", "receiver")}
    team = model.utilization_part.team_td_loss(batch, online)["team_td_loss"]
    sender = model._td_losses(batch, online)["sender_td_loss"]  # IQL's Q(lambda) on the same rewards
    assert team.item() == pytest.approx(sender.item(), rel=1e-5)


@pytest.mark.parametrize(
    ("name", "kwargs", "match"),
    [
        ("dial_pl", {"wieght": 0.1}, "takes weight, temperature, straight_through, not wieght"),
        ("dial_pl", {"weight": -1.0}, "weight"),
        ("dial_pl", {"temperature": 0.0}, "temperature must be > 0"),
        ("dial_st", {"straight_through": False}, "takes no parameters"),
        ("dial", {"straight_through": 1}, "straight_through must be a bool"),
    ],
)
def test_bad_utilization_kwargs_are_refused_in_one_line(name, kwargs, match):
    with pytest.raises(ValueError, match=match):
        CTDUL("MlpLstmPolicy", on_booths(), utilization=name, utilization_kwargs=kwargs, **QUICK_CTDUL)
