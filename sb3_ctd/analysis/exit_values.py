"""What the receiver thinks the goal's exit is worth after each token (a Q-learner's diagnosis).

A pair that ends "one token understood" has a receiver that takes the right exit after one token
and waits on its booth after the other. Two failures look alike from outside: the receiver does
not tell the second token apart, or it does but values the way to the goal's exit after it too
low to take it, and greedy play never goes there to correct the value. :func:`exit_values` tells
them apart. It plays greedy episodes of PBMaze with the pair and, in a second play with the same
seeds, *guides* the receiver along a shortest path to the goal's exit from the step after it
first hears a token (the sender still acts greedily), reading the receiver's Q-value of every
guided move. The guided return shows what the walk earns; the Q-values show what the receiver
expects of it. A receiver that knows the way values the move into the exit near 1; a receiver
that undervalues it holds a value greedy play has stopped updating.

The measure reads the maze's shortest paths and the goal, as every analysis may; it needs a
policy with ``q_values`` (:class:`~sb3_ctd.common.policies.MlpLstmPolicy`). Under value
decomposition the receiver's Q-values are its share of the team's.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from sb3_ctd.envs.pbmaze import PBMazeEnv
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import DOWN, GOAL_NAMES, LEFT, Maze, steps_between

#: The receiver's moves the guide chooses among (LEFT, RIGHT, UP, DOWN).
MOVES = tuple(range(LEFT, DOWN + 1))


class QPolicy(Protocol):
    """A recurrent pair with SB3's ``predict`` and the Q-values behind it."""

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ) -> tuple[np.ndarray, Any]: ...

    def q_values(
        self, observation: Any, state: Any = None, episode_start: Any = None
    ) -> tuple[np.ndarray, Any]: ...


@dataclass(frozen=True)
class ExitValue:
    """The episodes of one goal in which the receiver first heard ``token`` (None: no token).

    ``greedy_return`` and ``guided_return`` are the mean task returns of the greedy and the
    guided play; ``q_walk`` is the receiver's mean Q-value of the guided moves, ``q_exit`` that of
    the move into the exit (over the guided walks that reached it); None without a token."""

    goal: str
    token: int | None
    episodes: int
    greedy_return: float
    guided_return: float
    q_walk: float | None
    q_exit: float | None


@dataclass
class GuidedEpisode:
    """One played episode: its goal, the first token the receiver heard (None: none), the task
    return, the receiver's Q-value of each move it made after that token and whether it ended in
    an exit."""

    goal: str
    token: int | None = None
    task_return: float = 0.0
    q_moves: list[float] = field(default_factory=list)
    exited: bool = False


def exit_distances(maze: Maze, goal: int) -> np.ndarray:
    """Fewest receiver moves from every receiver cell to the exit that pays ``goal`` (-1: none)."""
    targets = np.flatnonzero(maze.exit_reward[:, goal] > 0)
    return np.array(
        [steps_between(maze.receiver_next, cell, targets) for cell in range(maze.n_receiver_cells)]
    )


def guide_move(maze: Maze, distances: np.ndarray, cell: int) -> int:
    """The first of :data:`MOVES` that brings the receiver one step nearer the exit of ``distances``."""
    reachable = [m for m in MOVES if distances[maze.receiver_next[cell, m]] >= 0]
    return min(reachable, key=lambda m: distances[maze.receiver_next[cell, m]])


def play_guided(
    policy: QPolicy, config: PBMazeConfig, seeds: Sequence[int], guide: bool
) -> list[GuidedEpisode]:
    """One episode per seed, played side by side (one ``predict`` per step for all), the receiver
    guided to the goal's exit after its first token when ``guide``."""
    envs = [PBMazeEnv(config) for _ in seeds]
    resets = [env.reset(seed=seed) for env, seed in zip(envs, seeds)]
    observations = [obs for obs, _ in resets]
    episodes = [GuidedEpisode(goal=info["goal"]) for _, info in resets]
    distances = [exit_distances(env.maze, GOAL_NAMES.index(e.goal)) for env, e in zip(envs, episodes)]
    running = np.ones(len(envs), dtype=bool)
    state, start = None, np.ones(len(envs), dtype=bool)
    while running.any():
        batch = {name: np.stack([obs[name] for obs in observations]) for name in observations[0]}
        q, _ = policy.q_values(batch, state, start)
        actions, state = policy.predict(batch, state, start, deterministic=True)
        actions, start = np.array(actions), np.zeros(len(envs), dtype=bool)
        for k in np.flatnonzero(running):
            env, episode = envs[k], episodes[k]
            if episode.token is not None:
                if guide:
                    actions[k, 1] = guide_move(env.maze, distances[k], int(env.maze_state.receiver))
                episode.q_moves.append(float(q[k, 1, actions[k, 1]]))
            obs, reward, terminated, truncated, _ = env.step(actions[k])
            observations[k] = obs
            episode.task_return += float(reward)
            episode.exited = bool(terminated)
            token = int(obs["receiver"][-1])  # the receiver's observation ends with the token it hears
            if episode.token is None and token:
                episode.token = token
            running[k] = not (terminated or truncated)
    return episodes


def exit_values(
    policy: QPolicy, config: PBMazeConfig, n_episodes: int = 100, seed: int = 0
) -> list[ExitValue]:
    """The pair's :class:`ExitValue` per (goal, first heard token), over ``n_episodes`` greedy
    episodes reset with seeds ``seed``, ``seed + 1``, ... and their guided replays.

    A guided replay follows its greedy episode to the step the token is heard (same seed, same
    actions); each pair is grouped by the greedy episode's first token."""
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    if not callable(getattr(policy, "q_values", None)):
        raise ValueError("exit_values needs a policy with q_values (a Q-learner's MlpLstmPolicy)")
    seeds = range(seed, seed + n_episodes)
    groups: dict[tuple[str, int | None], list[tuple[GuidedEpisode, GuidedEpisode]]] = {}
    for greedy, guided in zip(
        play_guided(policy, config, seeds, False), play_guided(policy, config, seeds, True)
    ):
        groups.setdefault((greedy.goal, greedy.token), []).append((greedy, guided))
    out = []
    for (goal, token), rows in sorted(groups.items(), key=lambda item: (item[0][0], item[0][1] or 0)):
        walks = [g.q_moves for _, g in rows if g.q_moves]
        exits = [g.q_moves[-1] for _, g in rows if g.q_moves and g.exited]
        out.append(
            ExitValue(
                goal=goal,
                token=token,
                episodes=len(rows),
                greedy_return=float(np.mean([greedy.task_return for greedy, _ in rows])),
                guided_return=float(np.mean([guided.task_return for _, guided in rows])),
                q_walk=float(np.mean([x for q in walks for x in q])) if walks else None,
                q_exit=float(np.mean(exits)) if exits else None,
            )
        )
    return out


def exit_values_of(
    policy: Any, config: PBMazeConfig, n_episodes: int = 100, seed: int = 0
) -> list[dict[str, Any]] | None:
    """:func:`exit_values` as plain dicts for a report, or None for a policy without Q-values."""
    if not callable(getattr(policy, "q_values", None)):
        return None
    return [asdict(row) for row in exit_values(policy, config, n_episodes, seed)]
