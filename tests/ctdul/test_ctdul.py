"""CTDUL: the two stages (the switch, its targets, rewards and exploration), the
delivery bonus and the MI value heads dropped at the switch."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from helpers import QUICK_CTDUL, on_booths, spbmaze

from sb3_ctd import CTDUL
from sb3_ctd.common.docs import init_parameters
from sb3_ctd.common.targets import lambda_returns, n_step_returns
from sb3_ctd.ctdul.compat import REMOVED_OPTIONS
from sb3_ctd.ctdul.rewards import first_steps, listener_bonuses, listener_keys, one_shot_bonuses


def test_one_shot_bonuses_pay_the_first_high_mi_step_by_the_time_left():
    high = th.tensor([[0, 1, 1, 0, 0], [0, 0, 0, 0, 0], [0, 0, 1, 0, 0], [0, 0, 0, 1, 0]]).bool()
    paid = one_shot_bonuses(first_steps(high), 0.5, episode_limit=10)
    expected = th.zeros(4, 5)
    expected[0, 1], expected[2, 2], expected[3, 3] = 0.45, 0.4, 0.35  # 0.5 x (1 - step / 10), once
    th.testing.assert_close(paid, expected)
    from_origin = one_shot_bonuses(first_steps(high), 0.5, episode_limit=10, origin=2)
    expected[0, 1], expected[2, 2], expected[3, 3] = 0.5, 0.5, 0.5 * (1 - 1 / 8)  # full until step 2
    th.testing.assert_close(from_origin, expected)


def test_first_steps():
    flags = th.tensor([[False, True, True, False], [False, False, False, False]])
    assert first_steps(flags).tolist() == [[0, 1, 0, 0], [0, 0, 0, 0]]


def test_listener_keys_pair_the_last_heard_token_with_the_cell():
    tokens = th.tensor([0, 0, 2, 0, 1, 0])  # token ids: 0 silence, 1 the token -1, 2 the token +1
    # o_1: no token yet; o_2: +1 on cell 1; o_3: +1 remembered on cell 2; o_4, o_5: -1 on cell 3
    cells = th.tensor([0, 1, 1, 2, 3, 3])
    assert listener_keys(tokens, cells, 2).tolist() == [-1, 3, 5, 6, 6]
    batched = listener_keys(th.stack([tokens, tokens]), th.stack([cells, cells]), 2)
    assert batched.shape == (2, 5)  # batch-first
    assert listener_keys(tokens, cells, 3).tolist() == [-1, 4, 7, 9, 9]  # three words: 3 keys per cell
    counts = th.zeros(8)
    counts[3], counts[6] = 4.0, 100.0
    paid = listener_bonuses(listener_keys(tokens, cells, 2), counts, 0.1)
    th.testing.assert_close(paid, th.tensor([0.0, 0.05, 0.1, 0.01, 0.01]))  # 0.1 / sqrt(max(N, 1))


def test_the_listener_bonus_counts_utilization_steps_and_pays_the_receiver_only():
    model = CTDUL("MlpLstmPolicy", on_booths(), seed=0, listener_bonus=0.2, **QUICK_CTDUL)
    model.learning_starts = 10**6
    model.learn(100)
    assert model.listener_counts is None  # discovery: nothing counted
    model.start_utilization()
    before = len(model.replay_buffer)
    model.learn(400, reset_num_timesteps=False)
    batch = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    key = model.channel.listener_key
    n_cells = key.n_keys
    receiver = batch.observations["receiver"]
    keys = listener_keys(model.channel.token_ids(receiver), key(receiver), 2)
    counted = (keys >= 0) & batch.mask  # the steps of the stored episodes, not their padding
    after_switch = keys[before:][counted[before:]].numpy()
    assert model.listener_counts is not None and len(after_switch) > 0
    np.testing.assert_array_equal(model.listener_counts, np.bincount(after_switch, minlength=2 * n_cells))
    paid = model._rewards(batch, 1) - model._rewards(batch, 0)
    counts = th.as_tensor(model.listener_counts, dtype=th.float32)
    th.testing.assert_close(paid, listener_bonuses(keys, counts, 0.2) * batch.mask)
    assert paid.max() > 0 and (paid[keys < 0] == 0).all()


def test_ctdul_switches_after_its_fixed_discovery_and_resumes_in_its_stage(tmp_path):
    model = CTDUL("MlpLstmPolicy", spbmaze(), seed=0, n_discovery_episodes=20, switch="fixed", **QUICK_CTDUL)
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
    model = CTDUL("MlpLstmPolicy", on_booths(), seed=0, n_discovery_episodes=10**6, **QUICK_CTDUL)
    model.learning_starts = 10**6
    model.learn(400)
    batch = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    high = (batch.extras["mi"] >= model.high_mi) & batch.mask
    assert high[:, 0].all()  # on_booths: both agents start on their booths, the channel live
    assert model.mi_origin == 0  # the earliest high-MI step seen
    discovery = model._rewards(batch)
    th.testing.assert_close(discovery, batch.rewards + 2.0 * batch.extras["mi"])
    assert model._target_outputs(batch, 0).shape == batch.rewards.shape  # OBL's bootstrap per step
    model.start_utilization()
    left = 1 - th.arange(batch.rewards.shape[1]) / 20
    for agent_index in (None, 0, 1):  # the same team reward for both, no MI reward after the switch
        th.testing.assert_close(
            model._rewards(batch, agent_index), batch.rewards + 0.5 * first_steps(high) * left
        )
    model.mi_origin = 2  # as if high MI had been reached 2 steps in at the earliest
    from_origin = 1 - (th.arange(batch.rewards.shape[1]) - 2).clamp_min(0) / 18
    th.testing.assert_close(model._rewards(batch), batch.rewards + 0.5 * first_steps(high) * from_origin)
    assert model._target_outputs(batch, 0).shape == (*batch.rewards.shape, 7)  # Q-values of o_{t+1}
    q_online = th.randn(*batch.rewards.shape[:1], batch.rewards.shape[1] + 1, 7)
    target_q = th.randn(*batch.rewards.shape, 7)
    model.iql_lambda = 0.8
    next_value = target_q.gather(-1, q_online[:, 1:].argmax(-1, keepdim=True)).squeeze(-1)
    want = lambda_returns(model._rewards(batch, 0), batch.dones, next_value, model.gamma, 0.8)
    th.testing.assert_close(model._td_targets(batch, 0, q_online, target_q), want)


def test_without_mi_ctdul_uses_no_mi_derived_signal():
    """beta = kappa = 0 (OBL+DIAL): no MI stored, no bonus, a fixed switch, DIAL's own replay rule."""
    model = CTDUL(
        "MlpLstmPolicy", on_booths(), seed=0, beta=0.0, kappa=0.0, n_discovery_episodes=30, **QUICK_CTDUL
    )
    model.switch_check_freq = 5
    model.greedy_high_mi_fraction = lambda: pytest.fail("the switch read MI")  # type: ignore[method-assign]
    model.learn(1500)
    assert model.stage == "utilization" and model.switch_episode == 30  # the fixed switch
    batch = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    assert "mi" not in batch.extras and model.mi_origin is None
    assert model.listener_counts is not None  # the listener bonus is not MI-derived: it stays
    th.testing.assert_close(model._rewards(batch, 0), batch.rewards)  # no one-shot bonus
    dial = model.utilization_part.dial.replay.get(np.arange(len(model.utilization_part.dial.replay)))
    assert model.channel.heard(dial.observations["receiver"][:, 1:]).any(-1).all()  # DIAL's rule


def test_dials_replay_holds_the_episodes_in_which_high_mi_was_observed():
    model = CTDUL("MlpLstmPolicy", spbmaze(), seed=0, n_discovery_episodes=10**6, **QUICK_CTDUL)
    model.learn(1500)
    stored = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    high = ((stored.extras["mi"] >= model.high_mi) & stored.mask).any(-1)
    assert 0 < int(high.sum()) < len(high)  # some episodes reach a booth pair, some do not
    assert len(model.utilization_part.dial.replay) == int(high.sum())
    dial = model.utilization_part.dial.replay.get(np.arange(len(model.utilization_part.dial.replay)))
    assert ((dial.extras["mi"] >= model.high_mi) & dial.mask).any(-1).all()


def test_ctdul_takes_only_its_documented_parameters():
    params = init_parameters(CTDUL)
    assert "final_learning_rate" not in params and "temperature" not in params and "kwargs" not in params
    assert ":param iql_lambda:" in CTDUL.__doc__ and ":param final_learning_rate:" not in CTDUL.__doc__
    assert len(params) <= 39  # the API budget (36; the learned MI, belief, utilization kwargs): DQN takes 25
    names = ("bonus_at_exit", "iql_n_steps", "mirror_exits", "dial_batch_size", "bonus_from_fastest", "dial")
    for removed in names:
        with pytest.raises(TypeError, match=removed):
            CTDUL("MlpLstmPolicy", spbmaze(), **{removed: 1})
    model = CTDUL("MlpLstmPolicy", spbmaze(), buffer_size=2000, batch_size=8)
    dial = model.utilization_part.dial  # DIAL's replay sized and sampled as the main one
    assert (dial.replay.capacity, dial.batch_size) == (2000 // 20, 8)


@pytest.mark.parametrize(("name", "value"), [("bonus_at_exit", True), ("utilization_beta", 0.05)])
def test_a_model_trained_with_a_removed_option_is_refused_by_name(tmp_path, name, value):
    model = CTDUL("MlpLstmPolicy", spbmaze(), seed=0, **QUICK_CTDUL)
    del model.sb3_ctd_version  # as version 0.1 saved it, with an option it had removed
    setattr(model, name, value)
    model.save(tmp_path / "old.zip")
    with pytest.raises(ValueError, match=f"trained with {name}={value!r}"):
        CTDUL.load(tmp_path / "old.zip")


def test_ctdul_auto_switch_waits_for_consistent_greedy_high_mi():
    model = CTDUL(
        "MlpLstmPolicy",
        spbmaze(),
        seed=0,
        switch_patience=2,
        switch_threshold=0.5,
        **QUICK_CTDUL,
    )
    model.switch_check_freq = 5  # a class attribute, here set on the model
    fractions = iter([0.6, 0.2, 0.7, 0.9])
    model.greedy_high_mi_fraction = lambda: next(fractions)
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
        discovery_exploration=(0.4, 0.1, 1e-3),
        **QUICK_CTDUL,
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
        {"listener_bonus": -0.1},
        {"discovery_exploration": (1.5, 0.0, 0.0)},
        {"discovery_exploration": (0.4, 0.1, -1e-5)},
        {"discovery_exploration": 0.4},
        {"iql_lambda": 1.2},
    ],
)
def test_bad_ctdul_settings_are_named(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        CTDUL("MlpLstmPolicy", spbmaze(), **kwargs)


def test_mi_value_heads_learn_the_mi_return_and_ctdul_drops_them_at_the_switch(tmp_path):
    model = CTDUL(
        "MlpLstmPolicy",
        on_booths(),
        seed=0,
        n_discovery_episodes=10**6,
        policy_kwargs={"mi_value_head": True},
        **QUICK_CTDUL,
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


def test_a_model_saved_with_the_earlier_options_loads_as_this_version_trains(tmp_path):
    model = CTDUL("MlpLstmPolicy", spbmaze(), seed=0, **QUICK_CTDUL)
    del model.discovery_exploration, model.sb3_ctd_version
    vars(model).update(  # as version 0.1 saved it: n-step targets and three discovery epsilons
        iql_n_steps=20,
        iql_lambda=None,
        utilization_gradient_steps=None,
        discovery_initial_eps=0.4,
        discovery_final_eps=0.05,
        discovery_eps_decay=3.5e-5,
    )
    model.save(tmp_path / "old.zip")
    loaded = CTDUL.load(tmp_path / "old.zip")
    assert loaded.iql_lambda == 1.0 and loaded.discovery_exploration == (0.4, 0.05, 3.5e-5)
    assert not hasattr(loaded, "iql_n_steps") and not hasattr(loaded, "discovery_initial_eps")
    assert loaded.listener_bonus == 0.0  # trained without it, it goes on without it
    model.bonus_from_fastest = False  # the default of the version before the bonus counted from the fastest
    model.save(tmp_path / "from_start.zip")
    with pytest.warns(UserWarning, match="trained with bonus_from_fastest=False"):
        loaded = CTDUL.load(tmp_path / "from_start.zip")
    assert not hasattr(loaded, "bonus_from_fastest") and loaded.listener_bonus == 0.0
    CTDUL("MlpLstmPolicy", spbmaze(), seed=0, listener_bonus=0.3, **QUICK_CTDUL).save(tmp_path / "new.zip")
    assert CTDUL.load(tmp_path / "new.zip").listener_bonus == 0.3  # this version's model keeps its own
    del model.bonus_from_fastest
    for name, value in (("iql_n_steps", 5), ("utilization_gradient_steps", 2), ("mirror_exits", True)):
        setattr(model, name, value)
        model.save(tmp_path / "other.zip")
        with pytest.raises(ValueError, match=f"trained with {name}={value!r}"):
            CTDUL.load(tmp_path / "other.zip")
        setattr(model, name, REMOVED_OPTIONS[name])


def test_lambda_one_targets_equal_the_monte_carlo_targets_of_earlier_versions():
    model = CTDUL(
        "MlpLstmPolicy", on_booths(), seed=0, n_discovery_episodes=10**6, iql_lambda=1.0, **QUICK_CTDUL
    )
    model.learning_starts = 10**6
    model.learn(200)
    model.start_utilization()
    batch = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    q_online = th.randn(batch.rewards.shape[0], batch.rewards.shape[1] + 1, 7)
    target_q = th.randn(*batch.rewards.shape, 7)
    next_value = target_q.gather(-1, q_online[:, 1:].argmax(-1, keepdim=True)).squeeze(-1)
    monte_carlo = n_step_returns(model._rewards(batch), batch.dones, next_value, model.gamma, 20)
    got = model._td_targets(batch, 0, q_online, target_q)
    th.testing.assert_close(got[batch.mask], monte_carlo[batch.mask])
