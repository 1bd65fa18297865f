"""The speaker-listener zone env's side of the channel protocol: a batched copy of mpe2's
speaker-listener dynamics (:class:`ZoneSimulator`, held to mpe2's step for step by the tests), the
pseudo-environment MI over it, OBL's exact pi_0 belief and the global state.

A state (:class:`ZoneStates`) is what the two agents' next observations and rewards depend on:
the listener's position and velocity, the landmarks, the goal, the word the speaker said last,
what the listener hears now and the step. The speaker sits still and is in no observation.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from sb3_ctd.channel.protocol import ChannelProtocol
from sb3_ctd.channel.pseudo_env import PseudoEnvMI
from sb3_ctd.envs.zone_config import LISTENER_OBS_DIM, N_MOVES, N_WORDS, ZoneConfig, in_zone, shaped_rewards


def _mpe2_constants() -> tuple[float, float, float, float, np.ndarray]:
    """``dt``, damping, the listener's acceleration and mass, and the landmarks' colours, read from
    mpe2's own scenario (one source for them)."""
    from mpe2.simple_speaker_listener.simple_speaker_listener import Scenario

    scenario = Scenario()
    world = scenario.make_world()
    scenario.reset_world(world, np.random.default_rng(0))
    listener = world.agents[1]
    accel = 5.0 if listener.accel is None else float(listener.accel)  # mpe2's sensitivity
    colours = np.array([lm.color for lm in world.landmarks])
    return float(world.dt), float(world.damping), accel, float(listener.mass), colours


DT, DAMPING, ACCEL, MASS, LANDMARK_COLOURS = _mpe2_constants()
#: mpe2's discrete moves: no-op, left, right, down, up.
MOVES = np.array([[0.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])


class ZoneStates(NamedTuple):
    """A batch of zone-env states, rows first."""

    pos: np.ndarray  # (n, 2) the listener's position
    vel: np.ndarray  # (n, 2) its velocity
    landmarks: np.ndarray  # (n, 3, 2)
    goal: np.ndarray  # (n,) the goal landmark
    said: np.ndarray  # (n, 3) the speaker's last word, one-hot (0 before it spoke)
    heard: np.ndarray  # (n, 3) what the listener hears now
    t: np.ndarray  # (n,) steps taken


def stack_zone_states(per_env: Sequence[ZoneStates]) -> ZoneStates:
    """The batch of the envs' ``simulator_state`` (each a batch of one)."""
    return ZoneStates(*(np.concatenate(field) for field in zip(*per_env)))


def observe(states: ZoneStates, agent_index: int) -> np.ndarray:
    """mpe2's observations: the speaker's is the goal's colour, the listener's its velocity, the
    landmarks relative to it and what it hears."""
    if agent_index == 0:
        return LANDMARK_COLOURS[states.goal].astype(np.float32)
    relative = (states.landmarks - states.pos[:, None, :]).reshape(len(states.t), -1)
    return np.concatenate([states.vel, relative, states.heard], axis=1).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class ZoneSimulator:
    """mpe2's speaker-listener step over a batch (its ``World.step`` for this scenario: no
    collisions, no noise), the zone applied: deterministic, so one chance point."""

    config: ZoneConfig

    @property
    def chance_points(self) -> int:
        return 1

    def take(self, states: ZoneStates, rows: np.ndarray) -> ZoneStates:
        return ZoneStates(*(field[np.asarray(rows, dtype=np.int64)] for field in states))

    def step(
        self,
        states: ZoneStates,
        sender_actions: np.ndarray,
        receiver_actions: np.ndarray,
        uniforms: np.ndarray,
    ) -> tuple[ZoneStates, np.ndarray, np.ndarray]:
        live = in_zone(self.config, states.pos, states.landmarks)
        said = np.eye(N_WORDS)[np.asarray(sender_actions)]
        pos = states.pos + states.vel * DT
        vel = states.vel * (1 - DAMPING)
        vel = vel + (MOVES[np.asarray(receiver_actions)] * ACCEL / MASS) * DT
        goal_pos = states.landmarks[np.arange(len(states.t)), states.goal]
        rewards = shaped_rewards(self.config, -np.sum(np.square(pos - goal_pos), axis=-1), live)
        t = states.t + 1
        after = ZoneStates(pos, vel, states.landmarks, states.goal, said, said * live[:, None], t)
        return after, rewards, t >= self.config.max_cycles

    def observe(self, states: ZoneStates, agent_index: int) -> np.ndarray:
        return observe(states, agent_index)

    def initial(self, n: int, goal: np.ndarray, rng: np.random.Generator) -> ZoneStates:
        """``n`` fresh episodes' states with the goals ``goal``, drawn as mpe2's ``reset_world``
        draws positions (uniform in the arena, at rest)."""
        pos = rng.uniform(-1, 1, (n, 2))
        landmarks = rng.uniform(-1, 1, (n, 3, 2))
        zeros = np.zeros((n, N_WORDS))
        return ZoneStates(
            pos, np.zeros((n, 2)), landmarks, np.asarray(goal), zeros, zeros.copy(), np.zeros(n, int)
        )


class ZoneBeliefTracker:
    """Each env's history that OBL's exact pi_0 belief needs: the speaker's words so far."""

    def __init__(self, simulator: ZoneSimulator, n_envs: int) -> None:
        self.simulator = simulator
        self.words = np.zeros((n_envs, simulator.config.max_cycles), dtype=np.int64)

    def sample(self, agent_index: int, states: ZoneStates, rng: np.random.Generator) -> ZoneStates:
        """The speaker (0) knows the goal and its words, nothing of the listener: a fresh world
        (listener and landmarks drawn as at reset) played to step t with its real words and a
        uniform pi_0 listener. The listener (1) knows all but the goal and the word it did not
        hear: under pi_0 the speaker's words are independent of the goal, so both are uniform
        (a word it heard is kept)."""
        n = len(states.t)
        if agent_index == 1:
            goal = rng.integers(0, 3, n)
            unheard = ~np.any(states.heard, axis=-1)
            said = np.where(unheard[:, None], np.eye(N_WORDS)[rng.integers(0, N_WORDS, n)], states.said)
            return states._replace(goal=goal, said=said)
        sampled = self.simulator.initial(n, states.goal, rng)
        for step in range(int(states.t.max(initial=0))):
            moving = states.t > step
            after, _, _ = self.simulator.step(
                sampled, self.words[:, step], rng.integers(0, N_MOVES, n), np.zeros(n)
            )
            sampled = ZoneStates(*(np.where(_rows_mask(moving, a), a, b) for a, b in zip(after, sampled)))
        return sampled

    def advance(self, states: ZoneStates, actions: np.ndarray) -> None:
        rows = np.arange(len(states.t))
        within = states.t < self.words.shape[1]
        self.words[rows[within], states.t[within]] = actions[within, 0]


def _rows_mask(rows: np.ndarray, field: np.ndarray) -> np.ndarray:
    """``rows`` ``(n,)`` shaped to broadcast against a field ``(n, ...)``."""
    return rows.reshape(-1, *([1] * (field.ndim - 1)))


@dataclasses.dataclass(frozen=True)
class ZoneBelief:
    """OBL's exact pi_0 belief on the zone env (:class:`ZoneBeliefTracker`) and its simulator.

    The partner's private part for a learned belief exists for the listener (1) only: the goal and
    the speaker's last word, ``goal * 3 + word`` (9 values); the speaker's partner, the listener,
    is continuous (its position and the landmarks), which no categorical belief covers.
    """

    simulator: ZoneSimulator

    def tracker(self, n_envs: int) -> ZoneBeliefTracker:
        return ZoneBeliefTracker(self.simulator, n_envs)

    def observe(self, states: ZoneStates, agent_index: int) -> np.ndarray:
        return observe(states, agent_index)

    def step(
        self,
        states: ZoneStates,
        sender_actions: np.ndarray,
        receiver_actions: np.ndarray,
        rng: np.random.Generator,
    ) -> tuple[ZoneStates, np.ndarray, np.ndarray]:
        return self.simulator.step(states, sender_actions, receiver_actions, np.zeros(len(states.t)))

    def _listener_only(self, agent_index: int) -> None:
        if agent_index != 1:
            raise ValueError(
                "the speaker's partner on the zone env is continuous (the listener's position and the "
                "landmarks): a learned categorical belief covers the listener's belief only"
            )

    def n_private(self, agent_index: int) -> int:
        self._listener_only(agent_index)
        return 3 * N_WORDS

    def private(self, states: ZoneStates, agent_index: int) -> np.ndarray:
        self._listener_only(agent_index)
        return (states.goal * N_WORDS + states.said.argmax(-1)).astype(np.int64)

    def with_private(self, states: ZoneStates, agent_index: int, values: np.ndarray) -> ZoneStates:
        self._listener_only(agent_index)
        values = np.asarray(values, dtype=np.int64)
        if values.shape != states.t.shape or values.min(initial=0) < 0 or values.max(initial=0) >= 9:
            raise ValueError(f"with_private: values must be ({len(states.t)},) in [0, 9), got {values!r}")
        heard = np.any(states.heard, axis=-1)
        said = np.where(heard[:, None], states.said, np.eye(N_WORDS)[values % N_WORDS])
        return states._replace(goal=values // N_WORDS, said=said)


@dataclasses.dataclass(frozen=True)
class ZoneGlobalState:
    """Both agents' observations of a state, concatenated (mpe2's ``state()``)."""

    simulator: ZoneSimulator

    @property
    def dim(self) -> int:
        return 3 + LISTENER_OBS_DIM

    def of(self, states: ZoneStates) -> np.ndarray:
        return np.concatenate([observe(states, 0), observe(states, 1)], axis=1)

    def after_step(
        self, states: ZoneStates, actions: np.ndarray, infos: Sequence[dict[str, Any]]
    ) -> np.ndarray:
        """The step replayed on the simulator (deterministic): the state it ended in, also where
        the env has since reset."""
        after, _, _ = self.simulator.step(states, actions[:, 0], actions[:, 1], np.zeros(len(states.t)))
        return self.of(after)


def zone_channel(config: ZoneConfig) -> ChannelProtocol:
    """The zone env's channel protocol: three words heard one-hot in the listener's last three
    entries, the pseudo-environment MI, OBL's exact belief and the global state."""
    simulator = ZoneSimulator(config)
    words = tuple(tuple(float(v) for v in row) for row in np.vstack([np.zeros(N_WORDS), np.eye(N_WORDS)]))
    channel = ChannelProtocol(
        n_actions=(N_WORDS, N_MOVES),
        message_actions=tuple(range(N_WORDS)),
        token_index=LISTENER_OBS_DIM - N_WORDS,
        token_values=words,
        episode_limit=config.max_cycles,
        identity=config,
        token_width=N_WORDS,
        stack=stack_zone_states,
        simulator=simulator,
        belief=ZoneBelief(simulator),
        global_state=ZoneGlobalState(simulator),
    )
    return dataclasses.replace(channel, mi=PseudoEnvMI(channel))
