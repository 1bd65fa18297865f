"""The one source of truth for PBMaze's dynamics: pure, batched numpy.

A :class:`Maze` is compiled once from a :class:`~sb3_ctd.maze.config.PBMazeConfig`. Its tables are
derived from three primitives — :func:`move` (walls), the delivery probability (the channel) and the
reward terms — so that the Gymnasium env, the PettingZoo env, the exact MI and the OBL belief all
step the very same maze. States are struct-of-arrays (:class:`MazeState`) of cell indices, so one
call steps any number of states without a Python loop.

Cells are indexed row-major in each room: ``sender cell = y * sender_length + x`` and
``receiver cell = y * (receiver_length + 1) + x`` (the receiver's room includes the junction).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

from sb3_ctd.maze.cache import read_only
from sb3_ctd.maze.config import CORRIDOR, ROWS, Cell, PBMazeConfig

#: The two agents, in the order of joint actions ``(sender, receiver)``.
AGENTS = ("sender", "receiver")
ACTION_NAMES = ("LEFT", "RIGHT", "UP", "DOWN", "NO-OP", "HINT-UP", "HINT-DOWN")
LEFT, RIGHT, UP, DOWN, NOOP, HINT_UP, HINT_DOWN = range(7)
N_ACTIONS = 7
#: The sender's two hint actions.
HINT_ACTIONS = (HINT_UP, HINT_DOWN)
#: Token values in the order of the columns of ``mi_table`` (``info["mi_table"]``).
TOKEN_VALUES = (0, -1, 1)
GOAL_NAMES = ("up", "down")
GOAL_UP, GOAL_DOWN = 0, 1

_DX = np.array([-1, 1, 0, 0, 0, 0, 0])
_DY = np.array([0, 0, -1, 1, 0, 0, 0])
#: The token each action sends on a live channel (0: the action sends nothing).
ACTION_TOKEN = np.array([0, 0, 0, 0, 0, -1, 1], dtype=np.int8)


class MazeState(NamedTuple):
    """A batch of PBMaze states (every field an array of the same shape)."""

    sender: np.ndarray  # sender cell index
    receiver: np.ndarray  # receiver cell index
    goal: np.ndarray  # 0 = up, 1 = down
    token: np.ndarray  # -1, 0, +1: the receiver's token in the current observation
    t: np.ndarray  # steps taken so far


class StepResult(NamedTuple):
    state: MazeState
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    delivered: np.ndarray


def steps_between(next_table: np.ndarray, start: int, targets: Sequence[int] | np.ndarray) -> int:
    """Fewest moves through ``next_table`` (``[cells, actions]`` -> next cell) from cell ``start``
    to any cell in ``targets`` (-1 if none is reachable)."""
    reached = np.zeros(len(next_table), dtype=bool)
    reached[start] = True
    goal = np.zeros_like(reached)
    goal[np.asarray(targets)] = True
    for steps in range(len(next_table) + 1):
        if (reached & goal).any():
            return steps
        grown = reached.copy()
        grown[next_table[reached].ravel()] = True
        if (grown == reached).all():
            return -1
        reached = grown
    return -1


def move(
    floor: np.ndarray, x: np.ndarray, y: np.ndarray, action: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Move agents on a boolean ``floor[y, x]`` grid; a move into a wall or off the grid stays put."""
    rows, cols = floor.shape
    nx = np.asarray(x) + _DX[action]
    ny = np.asarray(y) + _DY[action]
    inside = (nx >= 0) & (nx < cols) & (ny >= 0) & (ny < rows)
    ok = inside & floor[np.clip(ny, 0, rows - 1), np.clip(nx, 0, cols - 1)]
    return np.where(ok, nx, x), np.where(ok, ny, y)


def _floor(length: int, open_cells: list[Cell]) -> np.ndarray:
    floor = np.zeros((ROWS, length), dtype=bool)
    floor[CORRIDOR, :] = True
    for x, y in open_cells:
        floor[y, x] = True
    return floor


def _mask(length: int, cells: list[Cell] | tuple[Cell, ...]) -> np.ndarray:
    mask = np.zeros((ROWS, length), dtype=bool)
    for x, y in cells:
        mask[y, x] = True
    return mask


class MazeTables:
    """The core's derived tables of one :class:`Maze`, each computed on first use and then kept.

    Only what the dynamics themselves define lives here (``p(token | sender action)`` of every
    state); the MI reward (:func:`sb3_ctd.maze.mi.mi_rewards`) and the pi_0 belief kernels
    (:func:`sb3_ctd.maze.belief.belief_tables`) are kept per maze by their own modules. The cache
    lives and dies with its maze, so a redrawn decoy layout never reads another layout's tables.
    All arrays are read-only.
    """

    def __init__(self, maze: Maze) -> None:
        self._maze = maze

    @cached_property
    def token_probabilities(self) -> np.ndarray:
        """``p(token | sender action)`` of every state, ``[nS, nR, 7, 3]`` (``Maze.token_probabilities``)."""
        maze = self._maze
        cells = np.broadcast_arrays(
            np.arange(maze.n_sender_cells)[:, None], np.arange(maze.n_receiver_cells)[None, :]
        )
        return read_only(maze.token_probabilities(*cells))


@dataclass(frozen=True, eq=False)
class Maze:
    """Compiled tables of one PBMaze layout (one decoy layout; see :meth:`with_decoys`).

    The tables below are built eagerly (the dynamics need them all); the token probabilities are
    built on demand in :attr:`tables`.
    """

    config: PBMazeConfig
    decoys: tuple[Cell, ...]
    sender_floor: np.ndarray  # bool [3, Ls]
    receiver_floor: np.ndarray  # bool [3, Lr + 1] (exits are floor: entering one ends the episode)
    sender_booth_mask: np.ndarray  # bool [3, Ls]: functional booths and decoys (the booth channel)
    receiver_booth_mask: np.ndarray  # bool [3, Lr + 1]
    booth_id: np.ndarray  # int [nS]: functional booth index under each sender cell, -1 if none
    sender_next: np.ndarray  # int [nS, 7]
    receiver_next: np.ndarray  # int [nR, 7]
    p_deliver: np.ndarray  # float [nS, nR, 7]: probability the action's token reaches the receiver
    step_reward: np.ndarray  # float [nS, nR, 7]: -booth cost + intermediate reward (decided before moves)
    exit_reward: np.ndarray  # float [nR, 2]: reward for entering cell r with goal g (0 if no exit)
    is_exit: np.ndarray  # bool [nR]
    live: np.ndarray  # bool [nS, nR]: sender on a functional booth, receiver on its booth

    @classmethod
    def from_config(cls, config: PBMazeConfig, decoys: tuple[Cell, ...] | None = None) -> Maze:
        if decoys is None:
            decoys = () if isinstance(config.decoys, int) else tuple(config.decoys)
        ls, lr = config.sender_length, config.receiver_length
        booth_cells = [b.position for b in config.booths]
        sender_floor = _floor(ls, booth_cells + list(decoys))
        exits = [(lr, 0), (lr, 2)]
        receiver_floor = _floor(lr + 1, [config.receiver_booth, *exits])
        n_s, n_r = ROWS * ls, ROWS * (lr + 1)

        booth_id = np.full(n_s, -1, dtype=np.int64)
        for i, (x, y) in enumerate(booth_cells):
            booth_id[y * ls + x] = i
        cost = np.array([b.cost for b in config.booths] + [0.0])[booth_id]
        noise = np.array([b.noise for b in config.booths] + [1.0])[booth_id]

        def next_table(floor: np.ndarray) -> np.ndarray:
            rows, cols = floor.shape
            cell = np.arange(rows * cols)[:, None]
            nx, ny = move(floor, cell % cols, cell // cols, np.arange(N_ACTIONS)[None, :])
            return ny * cols + nx

        receiver_on_booth = np.zeros(n_r, dtype=bool)
        rbx, rby = config.receiver_booth
        receiver_on_booth[rby * (lr + 1) + rbx] = True
        on_booth = booth_id >= 0
        live = on_booth[:, None] & receiver_on_booth[None, :]
        is_hint = ACTION_TOKEN != 0
        p_deliver = live[:, :, None] * is_hint[None, None, :] * (1.0 - noise)[:, None, None]
        charged = is_hint if config.booth_cost_per == "hint" else np.ones(N_ACTIONS, dtype=bool)
        booth_cost = np.where(on_booth[:, None] & charged[None, :], cost[:, None], 0.0)
        ir = config.intermediate_reward if config.use_intermediate_reward else 0.0
        step_reward = -booth_cost[:, None, :] + ir * live[:, :, None]

        is_exit = np.zeros(n_r, dtype=bool)
        exit_reward = np.zeros((n_r, 2))
        up_exit, down_exit = 0 * (lr + 1) + lr, 2 * (lr + 1) + lr
        is_exit[[up_exit, down_exit]] = True
        exit_reward[up_exit] = (config.correct_reward, config.wrong_reward)
        exit_reward[down_exit] = (config.wrong_reward, config.correct_reward)

        arrays = dict(
            sender_floor=sender_floor,
            receiver_floor=receiver_floor,
            sender_booth_mask=_mask(ls, booth_cells + list(decoys)),
            receiver_booth_mask=_mask(lr + 1, [config.receiver_booth]),
            booth_id=booth_id,
            sender_next=next_table(sender_floor),
            receiver_next=next_table(receiver_floor),
            p_deliver=p_deliver,
            step_reward=step_reward,
            exit_reward=exit_reward,
            is_exit=is_exit,
            live=live,
        )
        for a in arrays.values():
            a.setflags(write=False)
        return cls(config=config, decoys=tuple(decoys), **arrays)

    @cached_property
    def tables(self) -> MazeTables:
        """This maze's derived tables, computed once each on first use (see :class:`MazeTables`)."""
        return MazeTables(self)

    def with_decoys(self, decoys: tuple[Cell, ...]) -> Maze:
        """The same maze with decoys on other cells (they change the sender's walls and booth channel)."""
        return Maze.from_config(self.config, tuple(decoys))

    # ------------------------------------------------------------------ sizes and cells
    @property
    def n_sender_cells(self) -> int:
        return self.sender_floor.size

    @property
    def n_receiver_cells(self) -> int:
        return self.receiver_floor.size

    def sender_cell(self, x: int, y: int) -> int:
        return y * self.config.sender_length + x

    def receiver_cell(self, x: int, y: int) -> int:
        return y * (self.config.receiver_length + 1) + x

    def sender_xy(self, cell: int) -> Cell:
        return int(cell) % self.config.sender_length, int(cell) // self.config.sender_length

    def receiver_xy(self, cell: int) -> Cell:
        cols = self.config.receiver_length + 1
        return int(cell) % cols, int(cell) // cols

    @property
    def sender_start(self) -> int:
        return self.sender_cell(*self.config.sender_start)

    @property
    def receiver_start(self) -> int:
        return self.receiver_cell(*self.config.receiver_start)

    @property
    def receiver_booth(self) -> int:
        return self.receiver_cell(*self.config.receiver_booth)

    def shortest_steps(self, start: int, targets: Sequence[int] | np.ndarray) -> int:
        """Fewest sender actions from cell ``start`` to any cell in ``targets`` (-1 if unreachable)."""
        return steps_between(self.sender_next, start, targets)

    def steps_to_booths(self) -> dict[str, int]:
        """Shortest sender path from the start to each functional booth, on this maze's walls."""
        cfg = self.config
        return {
            name: self.shortest_steps(self.sender_start, [self.sender_cell(*b.position)])
            for name, b in zip(cfg.booth_names, cfg.booths)
        }

    @property
    def optimal_steps_to_booth(self) -> int:
        """Fewest sender actions from the start to any functional booth."""
        return min(self.steps_to_booths().values())

    @cached_property
    def fastest_delivery_step(self) -> int:
        """The earliest step (0-based) on which a hint can be delivered: both agents on their booths,
        the sender on its nearest reachable one (-1: no booth or the receiver's booth unreachable)."""
        reachable = [s for s in self.steps_to_booths().values() if s >= 0]
        receiver = steps_between(self.receiver_next, self.receiver_start, [self.receiver_booth])
        return max(min(reachable), receiver) if reachable and receiver >= 0 else -1

    # ------------------------------------------------------------------ dynamics
    def reset_state(self, goal: np.ndarray) -> MazeState:
        """Initial states (both agents on their starts, token 0, t 0) for the given goals."""
        goal = np.asarray(goal, dtype=np.int64)
        zeros = np.zeros_like(goal)
        return MazeState(
            sender=zeros + self.sender_start,
            receiver=zeros + self.receiver_start,
            goal=goal,
            token=zeros.astype(np.int8),
            t=zeros,
        )

    def token_probabilities(self, sender: np.ndarray, receiver: np.ndarray) -> np.ndarray:
        """``p(token | sender action)`` for each state, shape ``(..., 7, 3)``, tokens ``(0, -1, +1)``.

        The receiver's next observation depends on the sender's action only through the token, so
        this table is all the exact mutual information needs.
        """
        p = self.p_deliver[sender, receiver]  # (..., 7)
        out = np.zeros(p.shape + (3,))
        out[..., 0] = 1.0 - p
        out[..., 1] = np.where(ACTION_TOKEN == -1, p, 0.0)
        out[..., 2] = np.where(ACTION_TOKEN == 1, p, 0.0)
        return out

    def step(
        self,
        state: MazeState,
        sender_action: np.ndarray,
        receiver_action: np.ndarray,
        drop_uniform: np.ndarray,
    ) -> StepResult:
        """Step a batch of states with joint actions.

        :param drop_uniform: uniforms in [0, 1), one per state; a live hint is delivered when it is
            below the delivery probability ``1 - noise``. Passing them in keeps the core pure.
        """
        s, r = state.sender, state.receiver
        a_s, a_r = np.asarray(sender_action), np.asarray(receiver_action)
        # flat indices and ``take``: cheaper than multi-dimensional fancy indexing on big batches
        sra = (s * self.n_receiver_cells + r) * N_ACTIONS + a_s  # into the [nS, nR, 7] tables
        delivered = np.asarray(drop_uniform) < self.p_deliver.take(sra)
        token = (ACTION_TOKEN.take(a_s) * delivered).astype(np.int8, copy=False)
        next_s = self.sender_next.take(s * N_ACTIONS + a_s)
        next_r = self.receiver_next.take(r * N_ACTIONS + a_r)
        terminated = self.is_exit.take(next_r)
        reward = self.step_reward.take(sra) + self.exit_reward.take(next_r * 2 + state.goal)
        t = state.t + 1
        truncated = (t >= self.config.episode_limit) & ~terminated
        return StepResult(
            MazeState(next_s, next_r, state.goal, token, t), reward, terminated, truncated, delivered
        )

    # ------------------------------------------------------------------ observations
    @property
    def sender_obs_dim(self) -> int:
        return 3 * self.n_sender_cells + 2

    @property
    def receiver_obs_dim(self) -> int:
        return 3 * self.n_receiver_cells + 1

    def sender_observation(self, sender: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Flat float32 observations ``[wall grid, booth grid, agent grid, goal one-hot]``."""
        sender, goal = np.broadcast_arrays(np.asarray(sender), np.asarray(goal))
        n = self.n_sender_cells
        obs = np.zeros(sender.shape + (self.sender_obs_dim,), dtype=np.float32)
        obs[..., :n] = ~self.sender_floor.ravel()
        obs[..., n : 2 * n] = self.sender_booth_mask.ravel()
        np.put_along_axis(obs, (2 * n + sender)[..., None], 1.0, axis=-1)
        np.put_along_axis(obs, (3 * n + goal)[..., None], 1.0, axis=-1)
        return obs

    def receiver_observation(self, receiver: np.ndarray, token: np.ndarray) -> np.ndarray:
        """Flat float32 observations ``[wall grid, booth grid, agent grid, token]``; exits are openings."""
        receiver, token = np.broadcast_arrays(np.asarray(receiver), np.asarray(token))
        n = self.n_receiver_cells
        obs = np.zeros(receiver.shape + (self.receiver_obs_dim,), dtype=np.float32)
        obs[..., :n] = ~self.receiver_floor.ravel()
        obs[..., n : 2 * n] = self.receiver_booth_mask.ravel()
        np.put_along_axis(obs, (2 * n + receiver)[..., None], 1.0, axis=-1)
        obs[..., 3 * n] = token
        return obs

    @property
    def state_dim(self) -> int:
        return 8

    def global_state(self, state: MazeState) -> np.ndarray:
        """Normalised ``[sender x, y, receiver x, y, goal up, goal down, token, t / limit]`` (float32)."""
        cfg = self.config
        sx, sy = state.sender % cfg.sender_length, state.sender // cfg.sender_length
        cols = cfg.receiver_length + 1
        rx, ry = state.receiver % cols, state.receiver // cols
        goal = np.asarray(state.goal)
        out = np.stack(
            [
                sx / max(cfg.sender_length - 1, 1),
                sy / 2.0,
                rx / cfg.receiver_length,
                ry / 2.0,
                goal == GOAL_UP,
                goal == GOAL_DOWN,
                state.token,
                state.t / cfg.episode_limit,
            ],
            axis=-1,
        )
        return out.astype(np.float32)

    def draw_decoys(self, rng: np.random.Generator) -> tuple[Cell, ...]:
        """New decoy cells: among the sender's cells that are neither a functional booth nor the start."""
        cfg = self.config
        taken = {b.position for b in cfg.booths} | {cfg.sender_start}
        free = [(x, y) for y in range(ROWS) for x in range(cfg.sender_length) if (x, y) not in taken]
        idx = rng.choice(len(free), size=cfg.n_decoys, replace=False)
        return tuple(free[i] for i in sorted(idx))
