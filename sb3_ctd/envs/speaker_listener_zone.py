"""MPE's speaker-listener with a reception zone: the speaker's word reaches the listener only while
the listener is inside a zone it cannot see.

Built on ``mpe2.simple_speaker_listener_v4`` (the ``mpe`` extra: ``pip install "sb3-ctd[mpe]"``):
its world, dynamics, observations and reward are mpe2's, stepped by mpe2 itself. The one change:
the listener's communication slot (the last 3 entries of its observation) is zero unless, when the
word was spoken (at the start of the step), the listener was within ``radius`` of the *relay
point*. The relay point is landmark ``relay_landmark``'s position plus ``relay_offset`` (or, with
``relay_landmark=None``, the fixed point ``relay_offset``): mpe2's listener observes its velocity,
the landmarks relative to itself and the word, never its own position, so a zone at a fixed point
of the arena could only be found by chance, while one anchored to a landmark can be walked to. The
zone is in no observation. With a radius that covers the arena (``radius >= 3`` around any point
of it) the env is mpe2's, observation for observation and reward for reward.

Two interfaces, like PBMaze: :func:`parallel_env` (PettingZoo, agents ``speaker_0`` and
``listener_0``) and :class:`SpeakerListenerZoneEnv` (``sb3_ctd/SpeakerListenerZone-v0``, one
centrally controlled Gymnasium env: ``Dict`` observations ``sender``/``receiver``, joint
``MultiDiscrete([3, 5])`` actions, the team reward), which implements the channel protocol
(:mod:`sb3_ctd.envs.zone_channel`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from sb3_ctd.envs.zone_channel import ZoneStates, zone_channel
from sb3_ctd.envs.zone_config import (
    COMM_INDEX,
    LISTENER,
    N_MOVES,
    N_WORDS,
    SPEAKER,
    ZoneConfig,
    in_zone,
    shaped_rewards,
)

try:
    from mpe2 import simple_speaker_listener_v4
except ImportError as error:  # pragma: no cover - depends on the install
    raise ImportError('the speaker-listener zone env needs mpe2: pip install "sb3-ctd[mpe]"') from error


class ZoneParallelEnv(ParallelEnv):
    """The PettingZoo parallel env: mpe2's speaker-listener with the listener's word zeroed
    outside the zone. ``infos[agent]["channel_live"]``: whether the step's word reached the
    listener (it was in the zone when the word was spoken); ``infos[agent]["task_reward"]``:
    mpe2's reward (the reward paid too, unless the config adds an intermediate reward).

    :param config: the zone (None: :class:`ZoneConfig`'s defaults); or its fields as keywords.
    :param render_mode: mpe2's (``"rgb_array"`` or ``"human"``).
    """

    metadata = {"name": "speaker_listener_zone_v0", "render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(self, config: ZoneConfig | None = None, render_mode: str | None = None, **fields: Any):
        if config is not None and fields:
            raise ValueError("give the zone as config= or as its fields, not both")
        self.config = config if config is not None else ZoneConfig(**fields)
        self._env = simple_speaker_listener_v4.parallel_env(
            max_cycles=self.config.max_cycles, continuous_actions=False, render_mode=render_mode
        )
        self.possible_agents = list(self._env.possible_agents)
        self.agents: list[str] = []
        self.render_mode = render_mode
        self._observations: dict[str, np.ndarray] = {}

    @property
    def world(self) -> Any:
        """mpe2's world of the current episode."""
        return self._env.unwrapped.world

    def observation_space(self, agent: str) -> spaces.Space:
        return self._env.observation_space(agent)

    def action_space(self, agent: str) -> spaces.Space:
        return self._env.action_space(agent)

    def listener_in_zone(self) -> bool:
        """Whether the listener is in the zone now (a word spoken now would reach it)."""
        world = self.world
        landmarks = np.array([lm.state.p_pos for lm in world.landmarks])
        return bool(in_zone(self.config, world.agents[1].state.p_pos, landmarks))

    def reset(self, seed: int | None = None, options: dict | None = None):
        observations, infos = self._env.reset(seed=seed, options=options)
        self.agents = list(self._env.agents)
        self._observations = observations
        return observations, {agent: {**infos.get(agent, {}), "channel_live": False} for agent in self.agents}

    def step(self, actions: dict[str, Any]):
        live = self.listener_in_zone()
        observations, rewards, terminations, truncations, infos = self._env.step(actions)
        if not live and LISTENER in observations:
            observations = {**observations, LISTENER: observations[LISTENER].copy()}
            observations[LISTENER][COMM_INDEX:] = 0.0
        self.agents = list(self._env.agents)
        self._observations = observations
        infos = {
            agent: {**info, "channel_live": live, "task_reward": float(rewards[agent])}
            for agent, info in infos.items()
        }
        rewards = {agent: float(shaped_rewards(self.config, r, live)) for agent, r in rewards.items()}
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """The global state: both agents' last observations (mpe2's ``state()``, with the
        listener's word as it heard it)."""
        if not self._observations:
            raise RuntimeError("the zone env has no state before reset()")
        return np.concatenate([self._observations[SPEAKER], self._observations[LISTENER]]).astype(np.float32)

    def render(self) -> Any:
        return self._env.render()

    def close(self) -> None:
        self._env.close()


def parallel_env(**kwargs: Any) -> ZoneParallelEnv:
    """:class:`ZoneParallelEnv` (PettingZoo's ``parallel_env`` convention)."""
    return ZoneParallelEnv(**kwargs)


class SpeakerListenerZoneEnv(gym.Env):
    """The zone env centrally controlled (``sb3_ctd/SpeakerListenerZone-v0``): ``Dict``
    observations ``{"sender": speaker's (3,), "receiver": listener's (11,)}``, joint actions
    ``MultiDiscrete([3, 5])`` (the word, the listener's move), mpe2's shared reward, the episode
    truncated after ``max_cycles`` steps; the channel protocol in :attr:`channel`.

    ``info``: ``channel_live`` (the step's word reached the listener), ``goal`` (the goal
    landmark), ``listener_pos`` (its position after the step), ``distance`` (to the goal) and,
    after a step, ``task_reward`` (mpe2's reward, without any intermediate reward).

    :param config: the zone (None: :class:`ZoneConfig`'s defaults); or its fields as keywords.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config: ZoneConfig | None = None, render_mode: str | None = None, **fields: Any):
        self._env = ZoneParallelEnv(config, render_mode=render_mode, **fields)
        self.config = self._env.config
        self.render_mode = render_mode
        self.observation_space = spaces.Dict(
            sender=self._env.observation_space(SPEAKER), receiver=self._env.observation_space(LISTENER)
        )
        self.action_space = spaces.MultiDiscrete([N_WORDS, N_MOVES])
        self.channel = zone_channel(self.config)
        self._obs: dict[str, np.ndarray] = {}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(2**31))  # mpe2 draws from its own generator
        observations, _ = self._env.reset(seed=seed, options=options)
        self._obs = observations
        return self._joint(observations), self._info(False)

    def step(self, action):
        action = np.asarray(action)
        if action.shape != (2,) or not self.action_space.contains(action.astype(np.int64)):
            raise ValueError(f"the zone env takes a joint action [word in 0-2, move in 0-4], got {action!r}")
        actions = {SPEAKER: int(action[0]), LISTENER: int(action[1])}
        observations, rewards, terminations, truncations, infos = self._env.step(actions)
        self._obs = observations
        live = bool(infos[LISTENER]["channel_live"])
        return (
            self._joint(observations),
            float(rewards[LISTENER]),
            bool(terminations[LISTENER]),
            bool(truncations[LISTENER]),
            {**self._info(live), "task_reward": infos[LISTENER]["task_reward"]},
        )

    def _joint(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {
            "sender": observations[SPEAKER].astype(np.float32),
            "receiver": observations[LISTENER].astype(np.float32),
        }

    def _info(self, live: bool) -> dict[str, Any]:
        world = self._env.world
        goal = world.landmarks.index(world.agents[0].goal_b)
        pos = world.agents[1].state.p_pos.copy()
        distance = float(np.linalg.norm(pos - world.landmarks[goal].state.p_pos))
        return {"channel_live": live, "goal": goal, "listener_pos": pos, "distance": distance}

    @property
    def simulator_state(self) -> ZoneStates:
        """The current state as a batch of one (:class:`~sb3_ctd.envs.zone_channel.ZoneStates`)."""
        world = self._env.world
        speaker, listener = world.agents
        heard = self._obs[LISTENER][COMM_INDEX:].astype(np.float64) if self._obs else np.zeros(N_WORDS)
        said = np.asarray(
            speaker.state.c if speaker.state.c is not None else np.zeros(N_WORDS), dtype=np.float64
        )
        return ZoneStates(
            listener.state.p_pos[None].copy(),
            listener.state.p_vel[None].copy(),
            np.array([lm.state.p_pos for lm in world.landmarks])[None],
            np.array([world.landmarks.index(speaker.goal_b)]),
            said[None].copy(),
            heard[None].copy(),
            np.array([self._env._env.unwrapped.steps]),
        )

    def state(self) -> np.ndarray:
        """The global state (:class:`ZoneParallelEnv`'s)."""
        return self._env.state()

    def render(self) -> Any:
        return self._env.render()

    def close(self) -> None:
        self._env.close()
