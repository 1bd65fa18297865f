"""Gymnasium wrappers that let single-agent tools (SB3's PPO, DQN, ...) train on PBMaze.

- :class:`SingleAgentView`: one agent as a plain env, its partner driven by a fixed policy;
- :class:`JointActionWrapper`: ``MultiDiscrete([7, 7])`` as ``Discrete(49)`` for DQN;
- :class:`MIRewardWrapper`: the paper's MI reward ``beta * I(A^1; O^2)`` added to the team reward.

They read only the observation, the reward and the env's ``info`` keys, so they stack in any
order that keeps ``info`` flowing (e.g. ``MIRewardWrapper(JointActionWrapper(env))``).
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from numbers import Real
from typing import Any, Protocol, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_ctd.envs.actions import as_action
from sb3_ctd.envs.pbmaze import PBMazeEnv
from sb3_ctd.maze.core import AGENTS, N_ACTIONS


class SupportsPredict(Protocol):
    """What SingleAgentView needs of a model partner: SB3's ``predict``."""

    def predict(
        self, observation: np.ndarray, *args: Any, deterministic: bool = False, **kwargs: Any
    ) -> Any: ...


#: A partner policy: ``obs -> action`` or a model with SB3's ``predict(obs, deterministic=...)``.
Partner = Callable[[np.ndarray], Any] | SupportsPredict


def _check_central(env: gym.Env, wrapper: str) -> None:
    """The wrappers that split or join actions need the central env's spaces underneath."""
    obs_space, act_space = env.observation_space, env.action_space
    if not (
        isinstance(obs_space, spaces.Dict)
        and set(obs_space.spaces) == set(AGENTS)
        and isinstance(act_space, spaces.MultiDiscrete)
        and act_space.nvec.tolist() == [N_ACTIONS, N_ACTIONS]
    ):
        raise ValueError(
            f"{wrapper} needs the central PBMaze env (Dict(sender, receiver) observations, "
            f"MultiDiscrete([7, 7]) actions), got {obs_space} and {act_space}"
        )


class SingleAgentView(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """One agent of the central env as a plain gymnasium env; the other is a fixed partner.

    The observation is the agent's own flat ``Box``, the action ``Discrete(7)``; the reward is the
    team reward and ``info`` passes through unchanged (so :class:`MIRewardWrapper` works on top).

    :param env: the central env (``PBMazeEnv`` or ``gym.make("sb3_ctd/...")``).
    :param agent: ``"sender"`` or ``"receiver"``: the agent this view controls.
    :param partner: drives the other agent from *its own* observation: a callable ``obs -> action``,
        an SB3 model (``predict(obs, deterministic=True)``; a recurrent one such as RecurrentPPO gets
        its state carried over the episode), or None for uniformly random actions seeded by
        ``reset(seed=...)``.
    """

    def __init__(self, env: gym.Env, agent: str, partner: Partner | None = None) -> None:
        if agent not in AGENTS:
            raise ValueError(f"agent must be one of {AGENTS}, got {agent!r}")
        _check_central(env, "SingleAgentView")
        predict = getattr(partner, "predict", None)
        if partner is not None and predict is None and not callable(partner):
            raise ValueError(
                f"partner must be None, a callable obs -> action or a model with .predict(), "
                f"got {type(partner).__name__}"
            )
        # the partner may be a large model: record it by reference, not by deep copy
        gym.utils.RecordConstructorArgs.__init__(self, agent=agent, partner=partner, _disable_deepcopy=True)
        gym.Wrapper.__init__(self, env)
        self.agent = agent
        self.partner_agent = AGENTS[1 - AGENTS.index(agent)]
        self.partner = partner
        self.observation_space = cast(spaces.Dict, env.observation_space)[agent]  # checked above
        self.action_space = spaces.Discrete(N_ACTIONS)
        self._predict = predict
        self._recurrent = predict is not None and "state" in inspect.signature(predict).parameters
        self._partner_rng: np.random.Generator | None = None
        self._partner_obs: np.ndarray | None = None
        self._partner_state: Any = None
        self._episode_start = np.ones(1, dtype=bool)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None or self._partner_rng is None:
            # a child of the seed, not the seed itself: the env's own generator is seeded with it and
            # would otherwise draw the very same numbers as the partner
            self._partner_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
        self._partner_obs = obs[self.partner_agent]
        self._partner_state = None
        self._episode_start[:] = True
        return obs[self.agent], info

    def step(self, action):
        if self._partner_obs is None:
            raise RuntimeError("call reset() before step()")
        own = as_action(action, N_ACTIONS)
        other = self._partner_action(self._partner_obs)
        joint = (own, other) if self.agent == "sender" else (other, own)
        obs, reward, terminated, truncated, info = self.env.step(joint)
        self._partner_obs = obs[self.partner_agent]
        return obs[self.agent], reward, terminated, truncated, info

    def _partner_action(self, obs: np.ndarray) -> int:
        if self.partner is None:
            assert self._partner_rng is not None  # drawn by reset(), which step() requires
            return int(self._partner_rng.integers(N_ACTIONS))
        if self._predict is None:  # no .predict(): a callable obs -> action (checked in __init__)
            partner = cast(Callable[[np.ndarray], Any], self.partner)
            return as_action(partner(obs), N_ACTIONS, "partner action")
        if self._recurrent:
            action, self._partner_state = self._predict(
                obs, state=self._partner_state, episode_start=self._episode_start, deterministic=True
            )
            self._episode_start[:] = False
        else:
            action, _ = self._predict(obs, deterministic=True)
        return as_action(action, N_ACTIONS, "partner action")


class JointActionWrapper(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """The joint action as ``Discrete(49)``, ``a = 7 * sender + receiver``, for SB3's DQN.

    Observations stay ``Dict(sender, receiver)`` (use ``"MultiInputPolicy"``).
    """

    def __init__(self, env: gym.Env) -> None:
        _check_central(env, "JointActionWrapper")
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ActionWrapper.__init__(self, env)
        self.action_space = spaces.Discrete(N_ACTIONS * N_ACTIONS)

    def action(self, action: Any) -> tuple[int, int]:
        return divmod(as_action(action, N_ACTIONS * N_ACTIONS), N_ACTIONS)


class MIRewardWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Adds the paper's MI reward ``beta * info["mi"]`` (bits, uniform ``p(a)``) to every step.

    ``info["mi"]`` is precomputed per state by the env, so the wrapper is one addition a step.
    The unshaped reward is kept in ``info["task_reward"]`` so that evaluation can report the task
    return of an agent trained on the shaped one.

    :param env: a PBMaze env (a :class:`~sb3_ctd.envs.pbmaze.PBMazeEnv` underneath: the central
        env, a :class:`JointActionWrapper` or a :class:`SingleAgentView`), whose ``step`` info
        carries ``"mi"``; any other env is refused here, not at its first step.
    :param beta: weight of the MI reward (2.0 in the paper).
    """

    #: what an MI-shaping learner looks for, so as not to add the MI reward twice
    adds_mi_reward = True

    def __init__(self, env: gym.Env, beta: float = 2.0) -> None:
        if isinstance(beta, bool) or not isinstance(beta, Real) or not math.isfinite(beta):
            raise ValueError(f"beta must be a finite float, got {beta!r}")
        if not isinstance(env.unwrapped, PBMazeEnv):
            raise ValueError(
                f"MIRewardWrapper needs a PBMaze env (its info['mi']), got {type(env.unwrapped).__name__}"
            )
        gym.utils.RecordConstructorArgs.__init__(self, beta=beta)
        gym.Wrapper.__init__(self, env)
        self.beta = float(beta)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["task_reward"] = reward
        return obs, reward + self.beta * info["mi"], terminated, truncated, info


__all__ = ["AGENTS", "JointActionWrapper", "MIRewardWrapper", "SingleAgentView", "as_action"]
