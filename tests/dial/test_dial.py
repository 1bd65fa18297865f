"""DIAL and CTDUL: the live message's gradient path, the DRU, the hints, both replays, the stages."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import sb3_ctd  # noqa: F401  (registers the environments)
from sb3_ctd import CTDUL, DIAL
from sb3_ctd.common.cnet import hints_from_messages
from sb3_ctd.ctdul.ctdul import delivery_bonuses, first_deliveries
from sb3_ctd.dial.dial import dru, with_live_tokens

TINY = {"learning_starts": 50, "batch_size": 4, "dial_batch_size": 4}


def spbmaze() -> gym.Env:
    return gym.make("sb3_ctd/SPBMaze-v0")


def on_booths() -> gym.Env:
    """SPBMaze with both agents starting on their booths (the channel given)."""
    config = spbmaze().unwrapped.config.replace(sender_start=(7, 1), receiver_start=(0, 1))
    return gym.make("sb3_ctd/PBMaze-v0", config=config)


def filled_dial(steps: int = 400, **kwargs) -> DIAL:
    """A DIAL model whose DIAL replay holds delivered episodes (random play from the booths)."""
    model = DIAL("MlpLstmPolicy", on_booths(), seed=0, **{**TINY, **kwargs})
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
    th.manual_seed(0)
    noisy = dru(th.zeros(20_000), sigma=2.0)
    assert noisy.abs().max() < 1 and abs(noisy.mean()) < 0.02 and noisy.std() > 0.5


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


def test_delivery_bonuses_on_the_delivery_or_on_the_exit_after_it():
    delivered = th.tensor([[0, 1, 1, 0, 0], [0, 0, 0, 0, 0], [0, 0, 1, 0, 0], [0, 0, 0, 1, 0]]).bool()
    # episode 0 exits after its delivery, 1 unheard, 2 is truncated, 3 on the delivery's own step
    terminated = th.tensor([[0, 0, 0, 1, 0], [0, 0, 1, 0, 0], [0, 0, 0, 0, 0], [0, 0, 0, 1, 0]]).bool()
    on_delivery = delivery_bonuses(delivered, terminated, 0.5)
    assert on_delivery.tolist() == [[0, 0.5, 0, 0, 0], [0] * 5, [0, 0, 0.5, 0, 0], [0, 0, 0, 0.5, 0]]
    early = delivery_bonuses(delivered, terminated, 0.5, episode_limit=10)
    th.testing.assert_close(early[:, 1:4].sum(dim=1), th.tensor([0.45, 0.0, 0.4, 0.35]))
    at_exit = delivery_bonuses(delivered, terminated, 0.5, episode_limit=10, at_exit=True)
    expected = th.zeros(4, 5)
    expected[0, 3] = 0.45
    th.testing.assert_close(at_exit, expected)


def test_first_deliveries():
    delivered = th.tensor([[False, True, True, False], [False, False, False, False]])
    assert first_deliveries(delivered).tolist() == [[0, 1, 0, 0], [0, 0, 0, 0]]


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


# ---------------------------------------------------------------------------- CTDUL
def test_ctdul_switches_after_its_fixed_discovery_and_resumes_in_its_stage(tmp_path):
    model = CTDUL("MlpLstmPolicy", spbmaze(), seed=0, n_discovery_episodes=20, switch="fixed", **TINY)
    model.learn(150)
    assert model.stage == "discovery" and not model.policy.message_hints and model.exploration_rate == 0
    model.learn(600, reset_num_timesteps=False)
    assert model.stage == "utilization" and model.switch_episode == 20
    assert model.policy.message_hints and model.exploration_rate == pytest.approx(0.3, abs=0.01)
    assert not model._fictitious_targets
    model.save(tmp_path / "ctdul.zip")
    loaded = CTDUL.load(tmp_path / "ctdul.zip", env=spbmaze())
    assert loaded.stage == "utilization" and loaded.switch_episode == 20 and loaded.policy.message_hints


def test_ctdul_targets_and_rewards_change_with_the_stage():
    model = CTDUL(
        "MlpLstmPolicy", on_booths(), seed=0, n_discovery_episodes=10**6, early_delivery=False, **TINY
    )
    model.learning_starts = 10**6
    model.learn(400)
    batch = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    assert batch.extras["message_delivered"].any()  # random play from the booths delivers
    discovery = model._rewards(batch)
    th.testing.assert_close(discovery, batch.rewards + 2.0 * batch.extras["mi"])
    assert model._target_outputs(batch, 0).shape == batch.rewards.shape  # OBL's bootstrap per step
    model.start_utilization()
    delivered = batch.extras["message_delivered"] & batch.mask
    th.testing.assert_close(model._rewards(batch), batch.rewards + 0.5 * first_deliveries(delivered))
    model.early_delivery = True
    left = 1 - th.arange(batch.rewards.shape[1]) / 20
    th.testing.assert_close(model._rewards(batch), batch.rewards + 0.5 * first_deliveries(delivered) * left)
    model.bonus_at_exit = True
    exits = batch.terminated & batch.mask
    paid = delivery_bonuses(delivered, exits, 0.5, episode_limit=20, at_exit=True)
    assert paid.sum() > 0 and (paid[~exits] == 0).all()
    th.testing.assert_close(model._rewards(batch), batch.rewards + paid)
    assert model._target_outputs(batch, 0).shape == (*batch.rewards.shape, 7)  # Q-values of o_{t+1}


def test_ctdul_pays_the_mi_reward_after_the_switch_to_whom_it_is_told():
    model = CTDUL(
        "MlpLstmPolicy", on_booths(), seed=0, n_discovery_episodes=10**6, delivery_bonus=0.0, **TINY
    )
    model.learning_starts = 10**6
    model.learn(400)
    batch = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    assert (batch.extras["mi"] > 0).any()
    model.start_utilization()
    model.utilization_beta = 0.1
    paid = batch.rewards + 0.1 * batch.extras["mi"]
    for agent_index in (None, 0, 1):
        th.testing.assert_close(model._rewards(batch, agent_index), paid)
    model.utilization_mi_agents = "sender"
    th.testing.assert_close(model._rewards(batch, 0), paid)
    th.testing.assert_close(model._rewards(batch, 1), batch.rewards)
    # and the sender's TD targets see it, the receiver's do not
    q_online = th.zeros(*batch.rewards.shape[:1], batch.rewards.shape[1] + 1, 7)
    target_q = th.zeros(*batch.rewards.shape, 7)
    sender, receiver = (model._double_q_targets(batch, k, q_online, target_q, 1) for k in (0, 1))
    th.testing.assert_close(sender - receiver, 0.1 * batch.extras["mi"])
    with pytest.raises(ValueError, match="utilization_mi_agents"):
        CTDUL("MlpLstmPolicy", on_booths(), utilization_mi_agents="receiver", **TINY)


def test_ctdul_auto_switch_waits_for_consistent_greedy_deliveries():
    model = CTDUL(
        "MlpLstmPolicy",
        spbmaze(),
        seed=0,
        switch_check_freq=5,
        switch_patience=2,
        switch_threshold=0.5,
        **TINY,
    )
    fractions = iter([0.6, 0.2, 0.7, 0.9])
    model.greedy_delivery_fraction = lambda: next(fractions)
    model.learn(1500, callback=None)
    assert model.stage == "utilization"
    assert model._switch_checks == [0.6, 0.2, 0.7, 0.9] and model.switch_episode == 20


def test_ctdul_discovery_epsilon_decays_after_the_warm_up_and_gives_way_to_utilization_epsilon():
    model = CTDUL(
        "MlpLstmPolicy",
        spbmaze(),
        seed=0,
        n_discovery_episodes=20,
        switch="fixed",
        discovery_initial_eps=0.4,
        discovery_final_eps=0.1,
        discovery_eps_decay=1e-3,
        **TINY,
    )
    assert model.exploration_rate == 0.4
    model.learn(100)
    assert model.stage == "discovery"
    steps = model.num_timesteps - model.learning_starts
    assert model.exploration_rate == pytest.approx(max(0.1, 0.4 - 1e-3 * steps))
    model.learn(600, reset_num_timesteps=False)
    assert model.stage == "utilization"
    steps = model.num_timesteps - model._switch_timestep
    assert model.exploration_rate == pytest.approx(max(0.05, 0.3 - 2e-6 * steps))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"switch": "sometimes"},
        {"discovery_targets": "qmix"},
        {"switch_threshold": 1.5},
        {"delivery_bonus": -1},
        {"discovery_initial_eps": 1.5},
        {"discovery_eps_decay": -1e-5},
    ],
)
def test_bad_ctdul_settings_are_named(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        CTDUL("MlpLstmPolicy", spbmaze(), **kwargs)


@pytest.mark.parametrize(
    "kwargs", [{"dru_sigma": -1.0}, {"dial_buffer_size": 0}, {"message_scale": float("nan")}]
)
def test_bad_dial_settings_are_named(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        DIAL("MlpLstmPolicy", spbmaze(), **kwargs)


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


def test_mirrored_exits_are_true_episodes_of_the_other_goal():
    """Replayed through the simulator with the other goal, the relabelled actions give exactly the
    relabelled observations and rewards."""
    from sb3_ctd.dial.dial import mirrored_exits
    from sb3_ctd.maze.core import Maze

    model = filled_dial(steps=6000)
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


def test_mirrored_exits_reach_the_senders_message_head():
    model = filled_dial(steps=6000, dru_sigma=0.0, mirror_exits=True)
    batch = model.dial_replay_buffer.get(np.arange(len(model.dial_replay_buffer)))
    model.policy.q_net.zero_grad()
    losses = model._mirror_losses(batch)
    assert set(losses) == {"dial_mirror_receiver_td_loss"}
    losses["dial_mirror_receiver_td_loss"].backward()
    assert model.policy.q_net["sender"].message.weight.grad.abs().sum() > 0


def test_mi_value_heads_learn_the_mi_return_and_ctdul_drops_them_at_the_switch(tmp_path):
    model = CTDUL(
        "MlpLstmPolicy",
        on_booths(),
        seed=0,
        n_discovery_episodes=10**6,
        policy_kwargs={"mi_value_head": True},
        **TINY,
    )
    model.learning_starts = 10**6
    model.learn(400)
    batch = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    online = {agent: model._unroll(batch, agent) for agent in ("sender", "receiver")}
    losses = model._losses(batch, online)
    # the MI head's target: the discounted MI reward to the episode's end, step by step
    mi, mask = (2.0 * batch.extras["mi"]).numpy(), batch.mask.numpy()
    returns = np.zeros_like(mi)
    for t in reversed(range(mi.shape[1])):
        later = returns[:, t + 1] if t + 1 < mi.shape[1] else 0.0
        returns[:, t] = mask[:, t] * (mi[:, t] + model.gamma * later * (~batch.dones[:, t].numpy()))
    taken = online["receiver"].mi_q_values[:, :-1].gather(-1, batch.actions[..., 1:2]).squeeze(-1)
    expected = 0.5 * (((taken.detach().numpy() - returns) ** 2) * mask).sum() / mask.sum()
    assert losses["receiver_mi_value_loss"].item() == pytest.approx(expected, rel=1e-5)
    assert {"sender_mi_value_loss", "sender_mi_loss"} <= set(losses)
    model.start_utilization()
    assert not model.policy.mi_in_q_values
    assert not any("mi" in name for name in model._losses(batch, online))
    model.save(tmp_path / "ctdul.zip")
    assert not CTDUL.load(tmp_path / "ctdul.zip").policy.mi_in_q_values  # the stage's Q-values


def test_a_learner_without_the_mi_reward_refuses_mi_value_heads():
    with pytest.raises(ValueError, match="MI value head"):
        DIAL("MlpLstmPolicy", on_booths(), policy_kwargs={"mi_value_head": True}, **TINY)


def test_ctdul_sets_its_utilization_replay_ratio_at_the_switch_and_keeps_it_when_reloaded(tmp_path):
    model = CTDUL("MlpLstmPolicy", on_booths(), seed=0, utilization_gradient_steps=3, **TINY)
    assert model.gradient_steps == 1
    model.start_utilization()
    assert model.gradient_steps == 3
    model.save(tmp_path / "ctdul.zip")
    assert CTDUL.load(tmp_path / "ctdul.zip").gradient_steps == 3
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="utilization_gradient_steps"):
            CTDUL("MlpLstmPolicy", on_booths(), utilization_gradient_steps=bad, **TINY)
