"""PBMaze as a PettingZoo ``ParallelEnv`` (agents ``"sender"`` and ``"receiver"``).

A thin view of :class:`~sb3_ctd.envs.pbmaze.PBMazeEnv`: every step is the central env's step, so
the dynamics, the seeding and the ``info`` keys are the same in both APIs.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, cast

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from sb3_ctd.envs.actions import as_action
from sb3_ctd.envs.pbmaze import PBMazeEnv
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import AGENTS, N_ACTIONS


class PBMazeParallelEnv(ParallelEnv[str, np.ndarray, int]):
    """The phone-booth maze with one ``Discrete(7)`` action and one flat ``Box`` observation per agent.

    Both agents get the shared team reward and the central env's ``info`` dict; both leave
    ``agents`` together when the episode ends. :meth:`state` is the central env's global state,
    for centralised learners (QMIX, MAA2C).

    The agents see rooms of different sizes, so their observations differ in length (74 and 46
    entries in SPBMaze). SuperSuit's vector envs need one observation space for all agents:
    ``pad_observations=True`` gives both a ``Box`` of the longer length, the shorter observation
    zero-padded at its end (the same as ``supersuit.pad_observations_v0``). The recipe for
    training both agents with one SB3 policy (parameter sharing; each agent is one env of the
    VecEnv)::

        import supersuit as ss
        from stable_baselines3 import PPO

        env = PBMazeParallelEnv(pad_observations=True)
        venv = ss.pettingzoo_env_to_vec_env_v1(env)
        venv = ss.concat_vec_envs_v1(venv, 4, num_cpus=0, base_class="stable_baselines3")
        venv.venv.reset(seed=0)  # seeds the envs
        model = PPO("MlpPolicy", venv).learn(100_000)

    Seed the envs through ``venv.venv`` as above and torch with SB3's ``set_random_seed``, not with
    ``PPO(seed=...)``: that calls ``venv.seed()``, which SuperSuit's wrapper cannot do.
    ``examples/pettingzoo_supersuit_ppo.py`` runs the recipe end to end.

    :param config: the maze; SPBMaze when None.
    :param render_mode: ``"ansi"`` or ``"rgb_array"``.
    :param pad_observations: zero-pad the agents' observations to one length (for SuperSuit).
    """

    metadata = {
        "name": "pbmaze_v0",
        "render_modes": PBMazeEnv.metadata["render_modes"],
        "render_fps": PBMazeEnv.metadata["render_fps"],
        "is_parallelizable": True,
    }

    def __init__(
        self,
        config: PBMazeConfig | None = None,
        render_mode: str | None = None,
        pad_observations: bool = False,
    ) -> None:
        if not isinstance(pad_observations, bool):
            raise ValueError(f"pad_observations must be a bool, got {pad_observations!r}")
        #: the central env every step is delegated to
        self.env = PBMazeEnv(config, render_mode=render_mode)
        self.config = self.env.config
        self.render_mode = render_mode
        self.pad_observations = pad_observations
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        self.observation_spaces: dict[str, spaces.Box] = {
            a: cast(spaces.Box, self.env.observation_space[a])
            for a in AGENTS  # Box per agent
        }
        #: observation length of both agents (the longer one's) when padding, else None
        self._padded_dim: int | None = None
        if pad_observations:
            self._padded_dim = max(space.shape[0] for space in self.observation_spaces.values())
            padded = spaces.Box(-1.0, 1.0, (self._padded_dim,), np.float32)
            self.observation_spaces = dict.fromkeys(AGENTS, padded)
        self.action_spaces = {a: spaces.Discrete(N_ACTIONS) for a in AGENTS}
        self.state_space = self.env.state_space

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[self._check_agent(agent)]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self.action_spaces[self._check_agent(agent)]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.agents = self.possible_agents[:]
        return self._observations(obs), {a: dict(info) for a in AGENTS}

    def step(self, actions: Mapping[str, Any]):
        if not self.agents:
            raise RuntimeError("the episode is over: call reset() before step()")
        if not isinstance(actions, Mapping):
            raise ValueError(f"actions must be a dict {{agent: action}}, got {type(actions).__name__}")
        if set(actions) != set(AGENTS):
            missing = sorted(set(AGENTS) - set(actions))
            unknown = sorted(set(actions) - set(AGENTS), key=str)
            raise ValueError(
                f"actions must have exactly the keys {list(AGENTS)}: missing {missing}, unknown {unknown}"
            )
        joint = tuple(as_action(actions[a], N_ACTIONS, f"actions[{a!r}]") for a in AGENTS)
        obs, reward, terminated, truncated, info = self.env.step(joint)
        if terminated or truncated:
            self.agents = []
        return (
            self._observations(obs),
            {a: reward for a in AGENTS},
            {a: terminated for a in AGENTS},
            {a: truncated for a in AGENTS},
            {a: dict(info) for a in AGENTS},
        )

    def state(self) -> np.ndarray:
        return self.env.state()

    def render(self) -> str | np.ndarray | None:
        return self.env.render()

    def close(self) -> None:
        self.env.close()

    def _observations(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The central env's observations, zero-padded to one length if asked for."""
        if self._padded_dim is None:
            return obs
        out = {}
        for agent, o in obs.items():
            if o.shape[0] < self._padded_dim:
                o = np.concatenate([o, np.zeros(self._padded_dim - o.shape[0], dtype=o.dtype)])
            out[agent] = o
        return out

    def _check_agent(self, agent: str) -> str:
        if agent not in self.observation_spaces:
            raise ValueError(f"agent must be one of {self.possible_agents}, got {agent!r}")
        return agent
