"""A tiny cheap-talk env that is not PBMaze, written against the channel protocol alone.

The sender walks a corridor of ``LENGTH`` cells from cell 0 and sees the goal (0 or 1); only on
the last cell (the booth) do its two message actions reach the receiver, as the token -1 or +1
in its observation ``[1, token]``. The receiver waits or guesses the goal, which ends the
episode with reward 1 if right, 0 if wrong; ``LIMIT`` steps end it with 0. The env offers the
protocol's ``mi`` (exact), ``belief`` (the exact pi_0 belief: the receiver's forward filter over
the sender's cell; the sender knows the receiver's state) and ``listener_key`` capabilities.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces

from sb3_ctd.channel.protocol import ChannelProtocol
from sb3_ctd.channel.sampling import sample_categorical

LENGTH, LIMIT = 4, 8
LEFT, RIGHT, STAY, MESSAGE_A, MESSAGE_B = range(5)
WAIT, GUESS_0, GUESS_1 = range(3)
N_SENDER, N_RECEIVER = 5, 3
_MOVE = np.array([-1, 1, 0, 0, 0])
_TOKEN = np.array([0, 0, 0, -1, 1], dtype=np.int64)


class States(NamedTuple):
    """A batch of corridor states (each field ``(n,)``)."""

    cell: np.ndarray
    goal: np.ndarray
    token: np.ndarray  # what the receiver heard last step: -1, 0, +1
    t: np.ndarray


def step(states: States, a_s: np.ndarray, a_r: np.ndarray) -> tuple[States, np.ndarray, np.ndarray]:
    """The dynamics, batched: next states, rewards, episode ends."""
    live = states.cell == LENGTH - 1
    token = np.where(live, _TOKEN[a_s], 0)
    cell = np.clip(states.cell + _MOVE[a_s], 0, LENGTH - 1)
    guessed = a_r != WAIT
    reward = (guessed & (a_r - GUESS_0 == states.goal)).astype(np.float64)
    t = states.t + 1
    return States(cell, states.goal, token, t), reward, guessed | (t >= LIMIT)


def observe(states: States, agent_index: int) -> np.ndarray:
    if agent_index == 0:
        obs = np.zeros((len(states.t), LENGTH + 2), dtype=np.float32)
        obs[np.arange(len(states.t)), states.cell] = 1.0
        obs[np.arange(len(states.t)), LENGTH + states.goal] = 1.0
        return obs
    return np.stack([np.ones(len(states.t)), states.token], axis=1).astype(np.float32)


def token_tables(states: States) -> np.ndarray:
    """``p(token | sender action)``, columns (0, -1, +1)."""
    tables = np.zeros((len(states.t), N_SENDER, 3))
    tables[:, :, 0] = 1.0
    live = states.cell == LENGTH - 1
    for action, column in ((MESSAGE_A, 1), (MESSAGE_B, 2)):
        tables[live, action, 0] = 0.0
        tables[live, action, column] = 1.0
    return tables


def stack(per_env: list[States]) -> States:
    return States(*(np.concatenate(field) for field in zip(*per_env)))


class CorridorMI:
    def token_tables(self, states: States) -> np.ndarray:
        return token_tables(states)

    def mi(self, states: States) -> np.ndarray:
        # uniform over 5 actions on the booth: H(5/5... tokens (3/5, 1/5, 1/5)) bits, else 0
        p = np.array([0.6, 0.2, 0.2])
        live_mi = float(-(p * np.log2(p)).sum())
        return np.where(states.cell == LENGTH - 1, live_mi, 0.0)


class CorridorTracker:
    """The receiver's belief over the sender's cell under uniform sender play (pi_0)."""

    def __init__(self, n_envs: int) -> None:
        self.alpha = np.zeros((n_envs, LENGTH))
        self.alpha[:, 0] = 1.0

    def _now(self, states: States) -> np.ndarray:
        """alpha_t: the filter at t-1 advanced by the token heard at t (the start at t = 0)."""
        joint = self.alpha[:, :, None] * (token_tables_by_cell()[None] == states.token[:, None, None])
        alpha = np.zeros_like(self.alpha)
        for action in range(N_SENDER):
            nxt = np.clip(np.arange(LENGTH) + _MOVE[action], 0, LENGTH - 1)
            np.add.at(alpha.T, nxt, joint[:, :, action].T)
        alpha /= np.maximum(alpha.sum(-1, keepdims=True), 1e-12)
        start = np.zeros(LENGTH)
        start[0] = 1.0
        return np.where((states.t == 0)[:, None], start, alpha)

    def sample(self, agent_index: int, states: States, rng: np.random.Generator) -> States:
        if agent_index == 0:  # the receiver's state follows from the sender's own history
            return states
        cell = sample_categorical(self._now(states), rng)
        return States(cell, rng.integers(0, 2, len(states.t)), states.token, states.t)

    def advance(self, states: States, actions: np.ndarray) -> None:
        self.alpha = self._now(states)


def token_tables_by_cell() -> np.ndarray:
    """``(LENGTH, N_SENDER)``: the token each action sends from each cell."""
    out = np.zeros((LENGTH, N_SENDER), dtype=np.int64)
    out[LENGTH - 1] = _TOKEN
    return out


class CorridorBelief:
    def tracker(self, n_envs: int) -> CorridorTracker:
        return CorridorTracker(n_envs)

    def observe(self, states: States, agent_index: int) -> np.ndarray:
        return observe(states, agent_index)

    def step(self, states: States, a_s: np.ndarray, a_r: np.ndarray, rng: np.random.Generator):
        return step(states, np.asarray(a_s), np.asarray(a_r))


class OneKey:
    n_keys = 1

    def __call__(self, receiver_obs: th.Tensor) -> th.Tensor:
        return th.zeros(receiver_obs.shape[:-1], dtype=th.long, device=receiver_obs.device)


class CorridorEnv(gym.Env):
    """The corridor as a centrally controlled Gymnasium env (``Dict`` observations, joint actions)."""

    def __init__(self) -> None:
        self.observation_space = spaces.Dict(
            sender=spaces.Box(0.0, 1.0, (LENGTH + 2,), np.float32),
            receiver=spaces.Box(-1.0, 1.0, (2,), np.float32),
        )
        self.action_space = spaces.MultiDiscrete([N_SENDER, N_RECEIVER])
        self.channel = ChannelProtocol(
            n_actions=(N_SENDER, N_RECEIVER),
            message_actions=(MESSAGE_A, MESSAGE_B),
            token_index=1,
            token_values=(0.0, -1.0, 1.0),
            episode_limit=LIMIT,
            identity=f"corridor-{LENGTH}-{LIMIT}",
            stack=stack,
            mi=CorridorMI(),
            belief=CorridorBelief(),
            listener_key=OneKey(),
        )
        self._state = States(*(np.zeros(1, dtype=np.int64) for _ in range(4)))

    @property
    def simulator_state(self) -> States:
        return self._state

    def _obs(self) -> dict[str, np.ndarray]:
        return {"sender": observe(self._state, 0)[0], "receiver": observe(self._state, 1)[0]}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        zero = np.zeros(1, dtype=np.int64)
        self._state = States(zero, self.np_random.integers(0, 2, 1), zero, zero)
        return self._obs(), {}

    def step(self, action):
        a = np.asarray(action, dtype=np.int64).reshape(2)
        self._state, reward, done = step(self._state, a[:1], a[1:])
        terminated = bool(done[0]) and bool(a[1] != WAIT)
        truncated = bool(done[0]) and not terminated
        return self._obs(), float(reward[0]), terminated, truncated, {}
