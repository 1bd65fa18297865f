"""Greedy evaluation on any cheap-talk env of the channel protocol (PBMaze has its own, richer
one, :func:`~sb3_ctd.common.evaluation.evaluate`): the task return and how often the channel is
live and heard, read from the step's ``info["channel_live"]`` and the receiver's token slot."""

from __future__ import annotations

from typing import Any, cast

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from sb3_ctd.channel.protocol import AGENTS, channel_of


def start_episodes(
    vec_env: VecEnv, n_eval_episodes: int, seed: int | None
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Each env's fixed share of ``n_eval_episodes`` (so that short episodes are not
    over-represented, as SB3 does) and the first observations, the envs reseeded with ``seed``."""
    n_envs = vec_env.num_envs
    targets = np.array([(n_eval_episodes + i) // n_envs for i in range(n_envs)])
    if seed is not None:
        vec_env.seed(seed)
    return targets, cast(dict[str, np.ndarray], vec_env.reset())


def evaluate_channel(
    model: Any, vec_env: VecEnv, n_eval_episodes: int, deterministic: bool = True, seed: int | None = None
) -> dict[str, Any]:
    """``n_eval_episodes`` episodes of ``model`` (each env a fixed share; reseeded with ``seed``):
    ``mean_return`` and ``std_return`` (of the task reward: ``info["task_reward"]`` where the env
    shapes its reward), ``mean_length``, ``channel_live_fraction`` (per episode, of its steps whose
    message would reach the receiver, averaged), ``live_episode_fraction`` (episodes with a live
    step), ``heard_fraction`` (episodes in which the receiver heard a token) and ``n_episodes``."""
    channel = channel_of(vec_env, "evaluation")
    n_envs = vec_env.num_envs
    targets, observation = start_episodes(vec_env, n_eval_episodes, seed)
    counts = np.zeros(n_envs, dtype=int)
    state, episode_start = None, np.ones(n_envs, dtype=bool)
    ret, length, live, heard = (np.zeros(n_envs) for _ in range(4))
    episodes: list[tuple[float, float, float, bool]] = []
    while (counts < targets).any():
        actions, state = model.predict(
            observation, state=state, episode_start=episode_start, deterministic=deterministic
        )
        step_observation, rewards, dones, infos = vec_env.step(actions)
        observation = cast(dict[str, np.ndarray], step_observation)
        for i in range(n_envs):
            if counts[i] >= targets[i]:
                continue
            receiver = infos[i]["terminal_observation"][AGENTS[1]] if dones[i] else observation[AGENTS[1]][i]
            ret[i] += float(infos[i].get("task_reward", rewards[i]))
            length[i] += 1
            live[i] += bool(infos[i].get("channel_live", False))
            heard[i] = heard[i] or bool(channel.heard(np.asarray(receiver)))
            if dones[i]:
                episodes.append((ret[i], length[i], live[i] / length[i], bool(heard[i])))
                counts[i] += 1
                ret[i] = length[i] = live[i] = heard[i] = 0
        episode_start = dones
    returns = np.array([e[0] for e in episodes])
    return {
        "mean_return": float(returns.mean()),
        "std_return": float(returns.std()),
        "mean_length": float(np.mean([e[1] for e in episodes])),
        "channel_live_fraction": float(np.mean([e[2] for e in episodes])),
        "live_episode_fraction": float(np.mean([e[2] > 0 for e in episodes])),
        "heard_fraction": float(np.mean([e[3] for e in episodes])),
        "n_episodes": len(episodes),
    }
