"""Evaluation of PBMaze policies: the paper's discovery metrics next to the return.

The paper judges cheap talk discovery by where the greedy sender goes (steps to its first
functional booth, steps spent on each booth) and what it does there (its action distribution on a
live channel), not only by the return, which stays at random guessing until the channel is used.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Protocol, cast

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.utils import check_for_correct_spaces
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_ctd.common.channel_evaluation import evaluate_channel, start_episodes
from sb3_ctd.envs.pbmaze import is_pbmaze, maze_config
from sb3_ctd.maze.core import ACTION_NAMES, ACTION_TOKEN, GOAL_NAMES, N_ACTIONS, Maze


class RecurrentPredictor(Protocol):
    """What :func:`evaluate` drives: SB3's recurrent ``predict`` on batched joint observations.

    ``predict`` gets the VecEnv's observation (agent -> ``(n_envs, obs_dim)``), the state it
    returned last time (None at first) and the envs whose episode starts now; it returns joint
    actions ``(n_envs, 2)`` and the next state. An optional ``action_probabilities(obs, state,
    episode_start) -> (probs (n_envs, 2, 7), state)`` gives the policy's distribution.
    """

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]: ...


@dataclass
class _Episode:
    """Running statistics of one episode; ``observe`` sees the info of each post-step state."""

    first_booth: int | None  # actions before the sender first stood on a functional booth
    goal: str = ""
    length: int = 0
    ret: float = 0.0  # the task return
    shaped_ret: float = 0.0  # the return the env paid (the task return unless a wrapper shapes it)
    live: int = 0
    delivered: bool = False
    token: int = 0  # the last token delivered (-1 HINT-UP, +1 HINT-DOWN; 0: none)
    exit: str | None = None  # the exit the receiver took ("up", "down"; None: no exit)
    visits: Counter = field(default_factory=Counter)

    @classmethod
    def start(cls, info: dict[str, Any]) -> _Episode:
        return cls(first_booth=0 if info["booth"] is not None else None, goal=info["goal"])

    def observe(self, reward: float, info: dict[str, Any], sender_action: int, done: bool) -> None:
        self.length += 1
        if info["message_delivered"]:
            self.token = int(ACTION_TOKEN[sender_action])
        if done and not info.get("TimeLimit.truncated", False):
            self.exit = GOAL_NAMES[0] if info["receiver_pos"][1] == 0 else GOAL_NAMES[1]
        self.ret += info.get("task_reward", reward)
        self.shaped_ret += reward
        if info["booth"] is not None:
            self.visits[info["booth"]] += 1
            if self.first_booth is None:
                self.first_booth = self.length
        self.live += bool(info["channel_live"])
        self.delivered |= bool(info["message_delivered"])


def evaluate(
    model: BaseAlgorithm | RecurrentPredictor,
    env: gym.Env | VecEnv,
    n_eval_episodes: int = 100,
    deterministic: bool = True,
    seed: int | None = 0,
) -> dict[str, Any]:
    """Run ``model``'s recurrent policy for ``n_eval_episodes`` episodes and return the metrics.

    :param model: an sb3-ctd algorithm, or any object with the recurrent ``predict`` of
        :class:`RecurrentPredictor` (scripted policies for tests and baselines).
    :param env: a PBMaze env (possibly wrapped) or a VecEnv of them; a VecEnv is stepped in
        lockstep with one batched ``predict`` per step, each env playing its share of the episodes.
    :param deterministic: greedy actions (the paper's evaluation) or sampled ones.
    :param seed: the env is seeded with it first (None: continue its generators), so that every
        evaluation of a run sees the same goals.
    :return: ``mean_return`` and ``std_return`` of the task return (under
        :class:`~sb3_ctd.envs.wrappers.MIRewardWrapper`, or any wrapper that keeps the unshaped
        reward in ``info["task_reward"]``, the sum of those), ``mean_shaped_return`` (the rewards
        the env paid, shaping included; the task return when nothing shapes it), ``mean_length``,
        ``steps_to_booth`` (actions before the sender first stands on a functional booth, 0 if it
        starts on one, the episode limit if it never does), ``optimal_steps_to_booth``,
        ``booth_visits`` (booth name -> post-step states per episode with the sender on it),
        ``channel_live_fraction`` (per episode, of post-step states), ``sender_policy_at_booth``
        (goal -> the sender's 7 action probabilities averaged over the states acted in with the
        channel live, None for a goal never live; without ``action_probabilities`` the
        frequencies of the actions it took there),
        ``delivery_fraction`` (episodes with a delivered message), ``delivery_exit_fraction``
        (episodes with a delivered message and then an exit), ``correct_after_delivery`` (of those,
        the fraction whose exit was the goal's; None without any), ``token_exit`` (``"-1/up"``
        -> count: the last token delivered and the exit taken, over those episodes),
        ``sender_message`` (goal -> the sender's mean real-valued message on the live channel; None
        for a goal never live or a model without messages) and ``n_episodes``.
    """
    if n_eval_episodes < 1:
        raise ValueError(f"n_eval_episodes must be >= 1, got {n_eval_episodes}")
    vec_env = env if isinstance(env, VecEnv) else DummyVecEnv([lambda: env])
    if not is_pbmaze(vec_env):  # another cheap-talk env: the metrics every env has
        return evaluate_channel(model, vec_env, n_eval_episodes, deterministic, seed)
    config = maze_config(vec_env, "evaluation")
    if isinstance(model, BaseAlgorithm):
        check_for_correct_spaces(vec_env, model.observation_space, model.action_space)
        action_probabilities = getattr(model.policy, "action_probabilities", None)
        sender_messages = getattr(model.policy, "sender_messages", None)
    else:
        action_probabilities = getattr(model, "action_probabilities", None)
        sender_messages = getattr(model, "sender_messages", None)

    n_envs = vec_env.num_envs
    # PBMaze's Dict observations: agent -> (n_envs, obs_dim)
    targets, observation = start_episodes(vec_env, n_eval_episodes, seed)
    counts = np.zeros(n_envs, dtype=int)
    # reset infos live on the innermost VecEnv (VecEnvWrappers keep empty ones of their own)
    innermost = vec_env.unwrapped
    infos = list(innermost.reset_infos)  # describe the states about to be acted in
    running = [_Episode.start(info) for info in infos]
    finished: list[_Episode] = []
    policy_sum = {goal: np.zeros(N_ACTIONS) for goal in GOAL_NAMES}
    policy_count = dict.fromkeys(GOAL_NAMES, 0)
    message_sum = dict.fromkeys(GOAL_NAMES, 0.0)
    state, episode_start = None, np.ones(n_envs, dtype=bool)
    while (counts < targets).any():
        live = [i for i in range(n_envs) if counts[i] < targets[i] and infos[i]["channel_live"]]
        if live and action_probabilities is not None:
            probs, _ = action_probabilities(observation, state, episode_start)
            sender_probs = np.asarray(probs)[:, 0]
        actions, state = model.predict(
            observation, state=state, episode_start=episode_start, deterministic=deterministic
        )
        if live and action_probabilities is None:
            sender_probs = np.eye(N_ACTIONS)[np.asarray(actions)[:, 0]]
        if live and sender_messages is not None:
            messages = sender_messages(observation, state, episode_start)
        for i in live:
            policy_sum[infos[i]["goal"]] += sender_probs[i]
            policy_count[infos[i]["goal"]] += 1
            if sender_messages is not None:
                message_sum[infos[i]["goal"]] += float(messages[i])
        step_observation, rewards, dones, step_infos = vec_env.step(actions)
        observation = cast(dict[str, np.ndarray], step_observation)
        for i in range(n_envs):
            infos[i] = step_infos[i]
            if counts[i] >= targets[i]:
                continue
            running[i].observe(
                float(rewards[i]), step_infos[i], int(np.asarray(actions)[i, 0]), bool(dones[i])
            )
            if dones[i]:
                finished.append(running[i])
                counts[i] += 1
                infos[i] = innermost.reset_infos[i]
                running[i] = _Episode.start(infos[i])
        episode_start = dones

    returns = np.array([e.ret for e in finished])
    limit = config.episode_limit
    return {
        "mean_return": float(returns.mean()),
        "std_return": float(returns.std()),
        "mean_shaped_return": float(np.mean([e.shaped_ret for e in finished])),
        "mean_length": float(np.mean([e.length for e in finished])),
        "steps_to_booth": float(
            np.mean([limit if e.first_booth is None else e.first_booth for e in finished])
        ),
        "optimal_steps_to_booth": Maze.from_config(config).optimal_steps_to_booth,
        "booth_visits": {
            name: float(np.mean([e.visits[name] for e in finished])) for name in config.booth_names
        },
        "channel_live_fraction": float(np.mean([e.live / e.length for e in finished])),
        "sender_policy_at_booth": {
            goal: (policy_sum[goal] / policy_count[goal]).tolist() if policy_count[goal] else None
            for goal in GOAL_NAMES
        },
        "delivery_fraction": float(np.mean([e.delivered for e in finished])),
        **utilization_metrics(finished),
        "sender_message": {
            goal: message_sum[goal] / policy_count[goal]
            if sender_messages is not None and policy_count[goal]
            else None
            for goal in GOAL_NAMES
        },
        "n_episodes": len(finished),
    }


def utilization_metrics(episodes: list[_Episode]) -> dict[str, Any]:
    """How the channel is used: the fraction of episodes in which a message was delivered and the
    receiver then left by an exit, the fraction of those whose exit was the correct one, and the
    token -> exit table (the last token delivered, the exit taken) of those episodes."""
    informed = [e for e in episodes if e.delivered and e.exit is not None]
    table = {f"{token:+d}/{exit_}": 0 for token in (-1, 1) for exit_ in GOAL_NAMES}
    for e in informed:
        table[f"{e.token:+d}/{e.exit}"] += 1
    return {
        "delivery_exit_fraction": len(informed) / len(episodes),
        "correct_after_delivery": float(np.mean([e.exit == e.goal for e in informed])) if informed else None,
        "token_exit": table,
    }


def flatten_metrics(metrics: dict[str, Any]) -> dict[str, float | None]:
    """One scalar per key (``booth_visits/<name>``, ``sender_policy_at_booth/<goal>/<action>``),
    with the same keys whether or not a goal was live, so that CSV columns stay fixed."""
    flat: dict[str, float | None] = {}
    for key, value in metrics.items():
        if key == "sender_policy_at_booth":
            for goal, probs in value.items():
                for name, p in zip(ACTION_NAMES, probs or [None] * N_ACTIONS):
                    flat[f"{key}/{goal}/{name}"] = p
        elif isinstance(value, dict):
            flat.update({f"{key}/{name}": v for name, v in value.items()})
        else:
            flat[key] = value
    return flat
