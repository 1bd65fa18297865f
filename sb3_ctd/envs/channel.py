"""PBMaze's side of the channel protocol (:mod:`sb3_ctd.channel.protocol`): its layout described
once, and its capabilities (exact MI, exact pi_0 belief with its HMM, the batched simulator,
global state, the receiver's cell as a key), over batches of the maze's states.

A PBMaze env's ``simulator_state`` is ``(maze, state)``: the maze of its episode (its decoy
layout, redrawn each episode with ``reinit_decoys``) and its :class:`MazeState`. A batch
(:class:`PBMazeStates`) keeps the rows of each maze together, so every capability steps each
decoy layout's rows in one batched call of the core.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from math import lcm
from typing import Any

import numpy as np
import torch as th

from sb3_ctd.channel.protocol import ChannelProtocol
from sb3_ctd.maze.belief import (
    fictitious_states_for_receiver,
    fictitious_states_for_sender,
    receiver_belief_init,
    receiver_belief_step,
)
from sb3_ctd.maze.config import CORRIDOR
from sb3_ctd.maze.core import ACTION_TOKEN, GOAL_NAMES, HINT_ACTIONS, N_ACTIONS, TOKEN_VALUES, Maze, MazeState
from sb3_ctd.maze.mi import mi_rewards


@dataclass(frozen=True)
class PBMazeStates:
    """A batch of PBMaze states: ``state`` (each field ``(n,)``) and the rows of each maze."""

    state: MazeState
    groups: tuple[tuple[Maze, np.ndarray], ...]

    def map(self, fn: Callable[[Maze, MazeState, np.ndarray], MazeState]) -> PBMazeStates:
        """A batch of the same rows: ``fn(maze, rows' states, rows)`` for each maze's rows."""
        if len(self.groups) == 1:
            maze, rows = self.groups[0]
            return PBMazeStates(fn(maze, self.state, rows), self.groups)
        parts = [(rows, fn(maze, _rows(self.state, rows), rows)) for maze, rows in self.groups]
        return PBMazeStates(_join(parts, len(self.state.t)), self.groups)

    def values(self, fn: Callable[[Maze, MazeState, np.ndarray], np.ndarray]) -> np.ndarray:
        """``fn(maze, rows' states, rows)`` (arrays with rows first) for each maze, in row order."""
        if len(self.groups) == 1:
            maze, rows = self.groups[0]
            return fn(maze, self.state, rows)
        parts = [(rows, fn(maze, _rows(self.state, rows), rows)) for maze, rows in self.groups]
        out = np.zeros((len(self.state.t), *parts[0][1].shape[1:]), dtype=parts[0][1].dtype)
        for rows, value in parts:
            out[rows] = value
        return out


def _rows(state: MazeState, rows: np.ndarray) -> MazeState:
    return MazeState(*(field[rows] for field in state))


def _join(parts: list[tuple[np.ndarray, MazeState]], n: int) -> MazeState:
    fields = []
    for k in range(len(MazeState._fields)):
        out = np.zeros(n, dtype=parts[0][1][k].dtype)
        for rows, state in parts:
            out[rows] = state[k]
        fields.append(out)
    return MazeState(*fields)


def stack_states(per_env: Sequence[tuple[Maze, MazeState]]) -> PBMazeStates:
    """The batch of the envs' ``simulator_state``, the envs of one decoy layout in one group."""
    groups: dict[Any, tuple[Maze, list[int]]] = {}
    for i, (maze, _) in enumerate(per_env):  # one group per layout (envs compile their own Maze)
        groups.setdefault((maze.config, maze.decoys), (maze, []))[1].append(i)
    state = MazeState(*map(np.stack, zip(*(s for _, s in per_env))))
    return PBMazeStates(state, tuple((maze, np.array(rows)) for maze, rows in groups.values()))


@dataclass(frozen=True)
class PBMazeMI:
    """The exact MI of PBMaze states (:mod:`sb3_ctd.maze.mi`)."""

    def token_tables(self, states: PBMazeStates) -> np.ndarray:
        return states.values(lambda m, s, _: m.tables.token_probabilities[s.sender, s.receiver])

    def mi(self, states: PBMazeStates) -> np.ndarray:
        return states.values(lambda m, s, _: mi_rewards(m)[s.sender, s.receiver])


class PBMazeBeliefTracker:
    """The exact pi_0 beliefs of both agents (:mod:`sb3_ctd.maze.belief`) for ``n_envs`` envs:
    the receiver's forward filter over the sender's cell, and the sender's last cell and action
    (its belief over the receiver's cell and token follows from them)."""

    def __init__(self, maze: Maze, n_envs: int) -> None:
        self.alpha = receiver_belief_init(maze, (n_envs,))
        self.receiver_prev = np.zeros(n_envs, dtype=np.int64)
        self.sender_prev = np.zeros(n_envs, dtype=np.int64)
        self.sender_action_prev = np.zeros(n_envs, dtype=np.int64)

    def sample(self, agent_index: int, states: PBMazeStates, rng: np.random.Generator) -> PBMazeStates:
        if agent_index == 0:
            return states.map(
                lambda m, s, rows: fictitious_states_for_sender(
                    m, s, self.sender_prev[rows], self.sender_action_prev[rows], rng
                )[0]
            )
        return states.map(
            lambda m, s, rows: fictitious_states_for_receiver(
                m, s, self.alpha[rows], self.receiver_prev[rows], rng
            )[0]
        )

    def advance(self, states: PBMazeStates, actions: np.ndarray) -> None:
        """Filter the receiver's belief to t (it was at t-1) and remember the real cells and action."""
        for maze, rows in states.groups:
            real = _rows(states.state, rows) if len(states.groups) > 1 else states.state
            alpha = receiver_belief_init(maze, (len(rows),))
            later = real.t > 0
            if later.any():
                alpha[later] = receiver_belief_step(
                    maze, self.alpha[rows][later], self.receiver_prev[rows][later], real.token[later]
                )
            self.alpha[rows] = alpha
            self.receiver_prev[rows] = real.receiver
            self.sender_prev[rows] = real.sender
            self.sender_action_prev[rows] = actions[rows, 0]


@dataclass(frozen=True)
class PBMazeSimulator:
    """PBMaze's dynamics over batches of its states (:meth:`Maze.step`): a step's only chance is
    whether a live hint is delivered, ``uniform < 1 - noise``, so :attr:`chance_points`, the
    least common denominator of the booths' delivery probabilities (each read as a fraction of
    denominator at most 10 000), integrates it exactly."""

    maze: Maze

    @property
    def chance_points(self) -> int:
        deliver = (Fraction(1.0 - b.noise).limit_denominator(10_000) for b in self.maze.config.booths)
        return lcm(1, *(fraction.denominator for fraction in deliver))

    def take(self, states: PBMazeStates, rows: np.ndarray) -> PBMazeStates:
        rows = np.asarray(rows, dtype=np.int64)
        groups = tuple((maze, np.flatnonzero(np.isin(rows, group))) for maze, group in states.groups)
        return PBMazeStates(_rows(states.state, rows), tuple(g for g in groups if len(g[1])))

    def step(
        self,
        states: PBMazeStates,
        sender_actions: np.ndarray,
        receiver_actions: np.ndarray,
        uniforms: np.ndarray,
    ) -> tuple[PBMazeStates, np.ndarray, np.ndarray]:
        results: dict[int, Any] = {}

        def step(maze: Maze, state: MazeState, rows: np.ndarray) -> MazeState:
            result = maze.step(state, sender_actions[rows], receiver_actions[rows], uniforms[rows])
            results[id(maze)] = result
            return result.state

        next_states = states.map(step)
        rewards = states.values(lambda m, s, _: results[id(m)].reward)
        ends = states.values(lambda m, s, _: results[id(m)].terminated | results[id(m)].truncated)
        return next_states, rewards, ends

    def observe(self, states: PBMazeStates, agent_index: int) -> np.ndarray:
        if agent_index == 0:
            return states.values(lambda m, s, _: m.sender_observation(s.sender, s.goal))
        return states.values(lambda m, s, _: m.receiver_observation(s.receiver, s.token))


@dataclass(frozen=True)
class PBMazeBelief:
    """The exact pi_0 belief of PBMaze and its simulator (:meth:`Maze.step`).

    The partner's private part (:meth:`private`), as :mod:`sb3_ctd.maze.belief` splits a state:
    for the receiver (1) as learner the sender's cell and the goal, ``sender * 2 + goal``
    (``n_sender_cells * 2`` values); for the sender (0) as learner the receiver's cell and its
    current token, ``receiver * 3 + token + 1`` (``n_receiver_cells * 3`` values). The rest of a
    state (the learner's own cell, the goal or the token it holds, ``t``) is what
    :meth:`with_private` keeps real, as ``fictitious_states_for_receiver`` / ``_sender`` do.

    The indices run over every cell of a room, walls included: a learned belief trained on the
    env's own states learns to give walls no mass, but a draw may still name one (an untrained
    model; with ``reinit_decoys`` a decoy cell of another layout, which the receiver cannot tell
    apart). :meth:`with_private` puts a cell that is no state of its row's layout (a wall of that
    row's decoy layout, an exit of the receiver's room) on the corridor cell of its column, so
    that every state it returns is one the simulator steps.
    """

    maze: Maze

    def tracker(self, n_envs: int) -> PBMazeBeliefTracker:
        return PBMazeBeliefTracker(self.maze, n_envs)

    def observe(self, states: PBMazeStates, agent_index: int) -> np.ndarray:
        return PBMazeSimulator(self.maze).observe(states, agent_index)

    def step(
        self,
        states: PBMazeStates,
        sender_actions: np.ndarray,
        receiver_actions: np.ndarray,
        rng: np.random.Generator,
    ) -> tuple[PBMazeStates, np.ndarray, np.ndarray]:
        uniforms = rng.random(len(states.state.t))
        return PBMazeSimulator(self.maze).step(states, sender_actions, receiver_actions, uniforms)

    def n_private(self, agent_index: int) -> int:
        if agent_index == 0:
            return self.maze.n_receiver_cells * len(TOKEN_VALUES)
        return self.maze.n_sender_cells * len(GOAL_NAMES)

    def private(self, states: PBMazeStates, agent_index: int) -> np.ndarray:
        s = states.state
        if agent_index == 0:
            return (s.receiver.astype(np.int64) * 3 + s.token.astype(np.int64) + 1).astype(np.int64)
        return s.sender.astype(np.int64) * 2 + s.goal.astype(np.int64)

    def with_private(self, states: PBMazeStates, agent_index: int, values: np.ndarray) -> PBMazeStates:
        values = np.asarray(values)
        n, limit = len(states.state.t), self.n_private(agent_index)
        if values.shape != (n,) or (n and (values.min() < 0 or values.max() >= limit)):
            raise ValueError(f"with_private: values must be ({n},) in [0, {limit}), got {values!r}")
        values = values.astype(np.int64)

        def replace(maze: Maze, s: MazeState, rows: np.ndarray) -> MazeState:
            v = values[rows]
            if agent_index == 0:
                cols = maze.config.receiver_length + 1
                cell = _on_floor(v // 3, maze.receiver_floor.ravel() & ~maze.is_exit, cols)
                token = (v % 3 - 1).astype(s.token.dtype)
                return s._replace(receiver=cell.astype(s.receiver.dtype), token=token)
            cell = _on_floor(v // 2, maze.sender_floor.ravel(), maze.config.sender_length)
            return s._replace(sender=cell.astype(s.sender.dtype), goal=(v % 2).astype(s.goal.dtype))

        return states.map(replace)


def _on_floor(cells: np.ndarray, floor: np.ndarray, cols: int) -> np.ndarray:
    """Each cell, or the corridor cell of its column where it is not on ``floor`` (flat, bool)."""
    return np.where(floor[cells], cells, CORRIDOR * cols + cells % cols)


@dataclass(frozen=True)
class PBMazeGlobalState:
    """:meth:`Maze.global_state` of PBMaze states (what ``PBMazeEnv.state()`` returns)."""

    maze: Maze

    @property
    def dim(self) -> int:
        return self.maze.state_dim

    def of(self, states: PBMazeStates) -> np.ndarray:
        return self.maze.global_state(states.state)

    def after_step(
        self, states: PBMazeStates, actions: np.ndarray, infos: Sequence[dict[str, Any]]
    ) -> np.ndarray:
        """From the step's ``info`` (positions after the step, whether the message was delivered)
        and the state acted in: a finished env has reset inside the VecEnv's step."""
        maze = self.maze
        delivered = np.array([bool(info["message_delivered"]) for info in infos])
        after = MazeState(
            np.array([maze.sender_cell(*info["sender_pos"]) for info in infos]),
            np.array([maze.receiver_cell(*info["receiver_pos"]) for info in infos]),
            np.array([GOAL_NAMES.index(info["goal"]) for info in infos]),
            (ACTION_TOKEN[actions[:, 0]] * delivered).astype(np.int8),
            states.state.t + 1,
        )
        return maze.global_state(after)


@dataclass(frozen=True)
class PBMazeListenerKey:
    """The receiver's cell in its observation's agent grid."""

    n_keys: int

    def __call__(self, receiver_obs: th.Tensor) -> th.Tensor:
        n = self.n_keys
        return receiver_obs[..., 2 * n : 3 * n].argmax(-1)


def pbmaze_channel(maze: Maze) -> ChannelProtocol:
    """The channel protocol of a PBMaze env of ``maze``'s config, with every capability."""
    return ChannelProtocol(
        n_actions=(N_ACTIONS, N_ACTIONS),
        message_actions=(int(HINT_ACTIONS[0]), int(HINT_ACTIONS[1])),
        token_index=maze.receiver_obs_dim - 1,
        token_values=tuple(float(v) for v in TOKEN_VALUES),
        episode_limit=maze.config.episode_limit,
        identity=maze.config,
        stack=stack_states,
        mi=PBMazeMI(),
        belief=PBMazeBelief(maze),
        simulator=PBMazeSimulator(maze),
        global_state=PBMazeGlobalState(maze),
        listener_key=PBMazeListenerKey(maze.n_receiver_cells),
    )
