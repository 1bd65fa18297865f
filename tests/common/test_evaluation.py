"""evaluate() on scripted policies whose answers are known, and on models whose answers are set."""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import MI_NOISELESS, on_booths, spbmaze
from scripted_pairs import Pair
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

import sb3_ctd
from sb3_ctd import IQL, MIRewardWrapper, PBMazeConfig, PBMazeEnv, evaluate
from sb3_ctd.maze.core import DOWN, HINT_DOWN, HINT_UP, LEFT, NOOP, RIGHT, UP

KEYS = {
    "mean_return",
    "std_return",
    "mean_shaped_return",
    "mean_length",
    "steps_to_booth",
    "optimal_steps_to_booth",
    "booth_visits",
    "channel_live_fraction",
    "sender_policy_at_booth",
    "delivery_fraction",
    "delivery_exit_fraction",
    "correct_after_delivery",
    "token_exit",
    "sender_message",
    "n_episodes",
}


class Scripted:
    """Open-loop joint policy: step t of an episode plays ``sender[t]`` and ``receiver[t]`` (the
    last entry repeats). The recurrent state is the step counter, reset by ``episode_start``."""

    def __init__(self, sender: Sequence[int], receiver: Sequence[int]):
        self.sender, self.receiver = list(sender), list(receiver)

    def steps(self, obs, state, episode_start) -> np.ndarray:
        n = len(obs["sender"])
        return np.zeros(n, dtype=int) if state is None else np.where(episode_start, 0, state)

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        t = self.steps(obs, state, episode_start)
        last_s, last_r = len(self.sender) - 1, len(self.receiver) - 1
        actions = [[self.sender[min(k, last_s)], self.receiver[min(k, last_r)]] for k in t]
        return np.array(actions), t + 1


class ScriptedWithPolicy(Scripted):
    """Also reports a distribution that depends on the goal (read from the sender's observation,
    whose last two entries are the goal) and on the parity of the step, so averages are checkable."""

    def __init__(self, sender, receiver, dists: dict[tuple[str, int], np.ndarray]):
        super().__init__(sender, receiver)
        self.dists = dists

    def action_probabilities(self, obs, state=None, episode_start=None):
        t = self.steps(obs, state, episode_start)
        goals = np.where(obs["sender"][:, -2] == 1, "up", "down")
        probs = np.stack(
            [np.stack([self.dists[goal, k % 2], np.full(7, 1 / 7)]) for goal, k in zip(goals, t)]
        )
        return probs, t + 1


def goals_of(env_id: str, seed: int, n: int) -> list[str]:
    """The goals of ``n`` consecutive episodes of an env seeded once with ``seed``."""
    env = gym.make(env_id)
    goals = [env.reset(seed=seed)[1]["goal"]]
    goals += [env.reset()[1]["goal"] for _ in range(n - 1)]
    return goals


def test_sender_walking_to_the_booth_in_three_steps():
    result = evaluate(Scripted([RIGHT, RIGHT, RIGHT, NOOP], [NOOP]), spbmaze(), n_eval_episodes=6)
    assert set(result) == KEYS | {"mean_length"}
    assert result["steps_to_booth"] == 3
    assert result["optimal_steps_to_booth"] == 3
    assert result["booth_visits"] == {"booth": 18.0}  # post-step states 3..20 of 20
    assert result["channel_live_fraction"] == 0.0  # the receiver never went to its booth
    assert result["sender_policy_at_booth"] == {"up": None, "down": None}
    assert result["mean_return"] == result["std_return"] == 0.0  # truncated, no reward
    assert result["mean_length"] == 20 and result["n_episodes"] == 6
    assert result["delivery_fraction"] == 0.0


def test_an_mi_shaped_env_reports_the_task_return_and_the_shaped_one_apart():
    # both agents on their booths from post-step 3, then NO-OP to the limit: no task reward, while
    # the MI reward pays beta * I in each of the 17 live states acted in (t = 3..19)
    policy = Scripted([RIGHT, RIGHT, RIGHT, NOOP], [LEFT, LEFT, NOOP])
    result = evaluate(policy, MIRewardWrapper(spbmaze(), beta=2.0), n_eval_episodes=3)
    assert result["mean_return"] == result["std_return"] == 0.0
    assert result["mean_shaped_return"] == pytest.approx(17 * 2.0 * MI_NOISELESS)
    plain = evaluate(policy, spbmaze(), n_eval_episodes=3)
    assert plain["mean_shaped_return"] == plain["mean_return"] == 0.0
    # an exit's reward is task reward: on a VecEnv, the receiver hears nothing, leaves its booth
    # after one live state (t = 3) and exits UP at step 8 (+1 or -0.5 by goal)
    exits = Scripted([RIGHT, RIGHT, RIGHT, NOOP], [LEFT, LEFT, NOOP, RIGHT, RIGHT, RIGHT, RIGHT, UP])
    shaped = evaluate(exits, DummyVecEnv([lambda: MIRewardWrapper(spbmaze())] * 2), 8, seed=5)
    # env i is seeded 5 + i and plays 4 of the 8 episodes; each pays +1 for goal up, -0.5 for down
    goals = goals_of("sb3_ctd/SPBMaze-v0", 5, 4) + goals_of("sb3_ctd/SPBMaze-v0", 6, 4)
    returns = [1.0 if goal == "up" else -0.5 for goal in goals]
    assert 0 < returns.count(1.0) < 8  # both goals occur, so the mean tells them apart
    assert shaped["mean_length"] == 8 and shaped["mean_return"] == pytest.approx(np.mean(returns))
    assert shaped["mean_shaped_return"] - shaped["mean_return"] == pytest.approx(2.0 * MI_NOISELESS)


def test_live_channel_fraction_and_deliveries_by_hand():
    # the receiver reaches its booth (0, 1) after 2 LEFTs, the sender its booth after 3 RIGHTs, so the
    # post-step states 3..20 are live: 18 of 20; the sender hints from step 4 on, on a live channel
    policy = Scripted([RIGHT, RIGHT, RIGHT, HINT_UP], [LEFT, LEFT, NOOP])
    result = evaluate(policy, spbmaze(), n_eval_episodes=4)
    assert result["channel_live_fraction"] == pytest.approx(18 / 20)
    assert result["delivery_fraction"] == 1.0
    # without action_probabilities: the frequencies of the actions taken in live states
    assert result["sender_policy_at_booth"]["up"] == [0, 0, 0, 0, 0, 1, 0]


def test_sender_policy_is_averaged_over_the_live_states_acted_in():
    # states acted in with the channel live: after steps 3..19, i.e. t = 3..19 (17 states: 9 odd, 8 even)
    odd, even = np.eye(7)[HINT_UP], np.eye(7)[HINT_DOWN]
    dists = {("up", 1): odd, ("up", 0): even, ("down", 1): np.eye(7)[UP], ("down", 0): np.eye(7)[DOWN]}
    policy = ScriptedWithPolicy([RIGHT, RIGHT, RIGHT, NOOP], [LEFT, LEFT, NOOP], dists)
    result = evaluate(policy, spbmaze(), n_eval_episodes=10, seed=3)
    assert result["channel_live_fraction"] == pytest.approx(0.9)
    np.testing.assert_allclose(result["sender_policy_at_booth"]["up"], (9 * odd + 8 * even) / 17)
    np.testing.assert_allclose(
        result["sender_policy_at_booth"]["down"], (9 * np.eye(7)[UP] + 8 * np.eye(7)[DOWN]) / 17
    )


def test_receiver_exiting_up_returns_by_goal_and_the_sender_never_reaches_a_booth():
    # RIGHT, RIGHT to the junction (4, 1), then UP into the UP exit: 3 steps, +1 or -0.5
    result = evaluate(Scripted([NOOP], [RIGHT, RIGHT, UP]), spbmaze(), n_eval_episodes=12, seed=5)
    returns = np.array([1.0 if g == "up" else -0.5 for g in goals_of("sb3_ctd/SPBMaze-v0", 5, 12)])
    assert 0 < np.mean(returns == 1.0) < 1  # both goals occur, so the check means something
    assert result["mean_return"] == pytest.approx(returns.mean())
    assert result["std_return"] == pytest.approx(returns.std())
    assert result["mean_length"] == 3
    assert result["steps_to_booth"] == 20  # never on a booth: the episode limit
    assert result["booth_visits"] == {"booth": 0.0}


def test_booth_visits_on_mpbmaze():
    # from (3, 1): UP to the noisy booth (3, 0) for post-steps 1-3, DOWN, RIGHT to the costly booth
    # (4, 1) for post-steps 5-6, then LEFT x3 to the perfect booth (1, 1) from post-step 9 to 20
    plan = [UP, NOOP, NOOP, DOWN, RIGHT, NOOP, LEFT, LEFT, LEFT, NOOP]
    result = evaluate(Scripted(plan, [NOOP]), gym.make("sb3_ctd/MPBMaze-v0"), n_eval_episodes=3)
    assert result["booth_visits"] == {"perfect": 12.0, "costly": 2.0, "noisy": 3.0}
    assert result["steps_to_booth"] == 1
    assert result["optimal_steps_to_booth"] == 1


def test_perfect_booth_reached_at_step_two_and_kept_scores_19_of_20():
    result = evaluate(Scripted([LEFT, LEFT, NOOP], [NOOP]), gym.make("sb3_ctd/MPBMaze-v0"), n_eval_episodes=2)
    assert result["booth_visits"] == {"perfect": 19.0, "costly": 0.0, "noisy": 0.0}
    assert result["steps_to_booth"] == 2


def test_starting_on_a_booth_counts_zero_steps():
    env = PBMazeEnv(PBMazeConfig.spbmaze(sender_start=(7, 1)))
    result = evaluate(Scripted([NOOP], [NOOP]), env, n_eval_episodes=2)
    assert result["steps_to_booth"] == 0 and result["booth_visits"] == {"booth": 20.0}


@pytest.mark.parametrize("n_envs", [1, 3])
def test_vec_envs_and_wrapped_envs_give_the_same_metrics(n_envs):
    policy = Scripted([RIGHT, RIGHT, RIGHT, HINT_DOWN], [LEFT, LEFT, NOOP])
    single = evaluate(policy, Monitor(spbmaze()), n_eval_episodes=7)
    vec_env = VecMonitor(DummyVecEnv([spbmaze] * n_envs))  # a VecEnvWrapper on top, too
    vectorised = evaluate(policy, vec_env, n_eval_episodes=7)
    assert vectorised["n_episodes"] == 7
    for key in ("steps_to_booth", "channel_live_fraction", "booth_visits", "delivery_fraction"):
        assert vectorised[key] == single[key], key


def test_seeded_evaluations_repeat_and_seeds_differ():
    policy = Scripted([NOOP], [RIGHT, RIGHT, DOWN])
    env = spbmaze()
    first, again = evaluate(policy, env, 30, seed=1), evaluate(policy, env, 30, seed=1)
    assert first == again
    assert evaluate(policy, env, 30, seed=2)["mean_return"] != first["mean_return"]


def test_a_model_is_evaluated_through_its_policy_distribution():
    model = IQL("MlpLstmPolicy", on_booths(), seed=0)  # live from the start
    advantages = th.tensor([0.0, 0.5, 1.0, 0.0, -0.5, 0.25, 0.75])
    with th.no_grad():  # a sender whose Q-values are the same in every state: A - mean(A)
        head = model.policy.q_net["sender"]
        for layer in (head.value, head.advantage):
            layer.weight.zero_()
        head.value.bias.zero_()
        head.advantage.bias.copy_(advantages)
    result = evaluate(model, on_booths(), n_eval_episodes=4)
    # the Boltzmann distribution at the policy's temperature, not the greedy action's frequencies
    expected = th.softmax(advantages / model.policy.temperature, -1).numpy()
    assert expected.max() < 0.9
    for goal in ("up", "down"):
        np.testing.assert_allclose(result["sender_policy_at_booth"][goal], expected, rtol=1e-5)
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        evaluate(model, gym.make("sb3_ctd/MPBMaze-v0"), n_eval_episodes=1)


def test_non_pbmaze_envs_and_bad_counts_are_refused():
    with pytest.raises(ValueError, match="PBMaze"):
        evaluate(Scripted([0], [0]), gym.make("CartPole-v1"), n_eval_episodes=1)
    with pytest.raises(ValueError, match="n_eval_episodes"):
        evaluate(Scripted([0], [0]), spbmaze(), n_eval_episodes=0)


def test_package_exports():
    for name in ("IQL", "OBL", "CTDL", "evaluate", "CTDEvalCallback"):
        assert name in sb3_ctd.__all__ and hasattr(sb3_ctd, name)


@pytest.mark.parametrize("lie", [False, True])
def test_utilization_metrics_of_a_protocol_by_hand(lie):
    # a closed-loop protocol (scripted_pairs.Pair): the sender hints the goal, or the other one
    metrics = evaluate(Pair(code="lie" if lie else "truth"), spbmaze(), n_eval_episodes=20, seed=0)
    assert metrics["delivery_fraction"] == 1.0 and metrics["delivery_exit_fraction"] == 1.0
    assert metrics["correct_after_delivery"] == (0.0 if lie else 1.0)
    assert metrics["mean_return"] == (-0.5 if lie else 1.0)
    table = metrics["token_exit"]
    assert sum(table.values()) == 20 and table["-1/down"] == table["+1/up"] == 0
    assert table["-1/up"] > 0 and table["+1/down"] > 0
    assert metrics["sender_message"] == {"up": None, "down": None}  # a scripted policy sends none


def test_utilization_metrics_without_deliveries():
    metrics = evaluate(Scripted([NOOP], [RIGHT, RIGHT, UP]), spbmaze(), n_eval_episodes=4)
    assert metrics["delivery_exit_fraction"] == 0.0 and metrics["correct_after_delivery"] is None
    assert sum(metrics["token_exit"].values()) == 0


def test_a_models_sender_message_is_averaged_per_goal_on_the_live_channel():
    model = IQL("MlpLstmPolicy", gym.make("sb3_ctd/SPBMaze-v0"), seed=0)
    with th.no_grad():
        model.policy.q_net["sender"].message.weight.zero_()
        model.policy.q_net["sender"].message.bias.fill_(0.7)
    metrics = evaluate(model, on_booths(), n_eval_episodes=6)
    assert metrics["sender_message"]["up"] == pytest.approx(0.7) == metrics["sender_message"]["down"]
