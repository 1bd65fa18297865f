"""CTDUL's automatic switch: how often the greedy policy reaches a state of high MI."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv


def check_env_of(env: VecEnv) -> DummyVecEnv:
    """A separate one-env VecEnv of the same task as ``env``'s first env (a copy of it)."""
    first = copy.deepcopy(env.get_attr("unwrapped", indices=0)[0])
    return DummyVecEnv([lambda: first])


def greedy_high_mi_fraction(model: Any, env: VecEnv, n_episodes: int, threshold: float, seed: int) -> float:
    """The fraction of ``n_episodes`` greedy episodes of the one-env ``env`` in which the agents
    act in a state whose MI reward (the learner's MI source: ``model.observed_mi``) is at least
    ``threshold`` bits: the paper's discovery, a policy that reaches high MI.

    :param model: an MI-shaping learner (``observed_mi``) with SB3's recurrent ``predict``.
    """
    env.seed(seed)
    obs = env.reset()
    state, starts = None, np.ones(1, dtype=bool)
    reached: list[bool] = []
    high = False
    while len(reached) < n_episodes:
        high |= bool((model.observed_mi(obs, env) >= threshold).any())
        actions, state = model.predict(obs, state=state, episode_start=starts, deterministic=True)
        obs, _, starts, _ = env.step(actions)
        if starts[0]:
            reached.append(high)
            high = False
    return float(np.mean(reached))
