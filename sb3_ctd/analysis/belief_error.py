"""How far a learned pi_0 belief is from the exact one, on the histories a trained pair visits.

OBL's learned belief (``OBL(..., belief="learned")``, :mod:`sb3_ctd.obl.learned_belief`) gives,
at each step of agent k's history, a categorical over the partner's private part of the state
(the channel protocol's ``private`` index; on PBMaze
:class:`~sb3_ctd.envs.channel.PBMazeBelief`). :func:`belief_error` plays greedy episodes of the
model on its PBMaze and compares it, step by step, with the exact pi_0 belief of the same history
(:mod:`sb3_ctd.maze.belief`) in total variation:

- the receiver (1) as learner: ``p(S_t, g | tau) = 1/2 alpha_t(S_t)`` for each goal
  (:func:`receiver_exact`, from the forward filter);
- the sender (0) as learner: ``p(R_t, o_t | tau) = sum_r p(R_{t-1} = r, R_t | alive)
  P(o_t | S_{t-1}, r, a_{t-1})``, the receiver's pair posterior and the delivery law of the sender's
  real previous cell and action (:func:`sender_exact`: the law ``fictitious_states_for_sender``
  draws from).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from sb3_ctd.envs.pbmaze import PBMazeEnv
from sb3_ctd.maze.belief import receiver_belief_init, receiver_belief_step, receiver_pair_posterior
from sb3_ctd.maze.core import ACTION_TOKEN, Maze

#: A learned belief over whole histories: ``(agent_index, observations (E, T, d), previous own
#: actions (E, T), -1 first) -> (E, T, n_private)`` (:meth:`LearnedBelief.history_probabilities`).
HistoryBelief = Callable[[int, np.ndarray, np.ndarray], np.ndarray]


def receiver_exact(alpha: np.ndarray) -> np.ndarray:
    """The receiver's exact belief over the sender's cell and the goal, ``(..., nS * 2)`` at index
    ``cell * 2 + goal``, from ``alpha_t (..., nS)`` (the goal a fair coin under pi_0)."""
    return np.repeat(np.asarray(alpha, dtype=float), 2, axis=-1) / 2.0


def sender_exact(maze: Maze, t: np.ndarray, sender_prev: np.ndarray, sender_action: np.ndarray) -> np.ndarray:
    """The sender's exact belief over the receiver's cell and token, ``(..., nR * 3)`` at index
    ``cell * 3 + token + 1``, at times ``t (...)`` given its real cell and action at t-1 (ignored
    where t = 0: the receiver on its start, no token)."""
    t = np.asarray(t, dtype=np.int64)
    first = t == 0
    prev = np.where(first, 0, np.asarray(sender_prev, dtype=np.int64))
    action = np.where(first, 0, np.asarray(sender_action, dtype=np.int64))
    n_r = maze.n_receiver_cells
    pairs = receiver_pair_posterior(maze, np.maximum(t, 1))  # (..., R_{t-1}, R_t)
    p = maze.p_deliver[prev[..., None], np.arange(n_r), action[..., None]]  # (..., R_{t-1})
    delivered = np.einsum("...pc,...p->...c", pairs, p)
    out = np.zeros((*t.shape, n_r, 3))
    out[..., 1] = pairs.sum(axis=-2) - delivered
    column = np.asarray(ACTION_TOKEN[action], dtype=np.int64) + 1
    out += delivered[..., None] * (np.arange(3) == column[..., None, None])
    start = np.zeros((n_r, 3))
    start[maze.receiver_start, 1] = 1.0
    out = np.where(first[..., None, None], start, out)
    return out.reshape(*t.shape, n_r * 3)


def total_variation(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``1/2 sum |p - q|`` over the last axis."""
    return 0.5 * np.abs(np.asarray(p, dtype=float) - np.asarray(q, dtype=float)).sum(axis=-1)


def greedy_histories(model: Any, n_episodes: int = 50, seed: int = 0) -> dict[int, dict[str, np.ndarray]]:
    """``n_episodes`` greedy episodes of ``model`` on a fresh PBMaze of its task (episode e reset
    with seed ``seed + e``), as each agent's histories and the exact pi_0 belief at every
    non-terminal step: per agent index, ``obs (E, T, d)``, ``prev (E, T)`` (its previous own
    action, -1 first), ``exact (E, T, n_private)`` and ``mask (E, T)``."""
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    envs = [PBMazeEnv(model.env_identity) for _ in range(n_episodes)]
    observations = [env.reset(seed=seed + e)[0] for e, env in enumerate(envs)]
    steps: list[list[tuple[Any, np.ndarray]]] = [[] for _ in envs]  # (state, joint action) per step
    running = np.ones(n_episodes, dtype=bool)
    state, start = None, np.ones(n_episodes, dtype=bool)
    while running.any():
        batch = {name: np.stack([obs[name] for obs in observations]) for name in observations[0]}
        actions, state = model.predict(batch, state=state, episode_start=start, deterministic=True)
        start = np.zeros(n_episodes, dtype=bool)
        for e in np.flatnonzero(running):
            steps[e].append((envs[e].maze_state, np.asarray(actions[e])))
            observations[e], _, terminated, truncated, _ = envs[e].step(actions[e])
            running[e] = not (terminated or truncated)
    limit = model.env_identity.episode_limit
    out: dict[int, dict[str, np.ndarray]] = {}
    for k in range(2):
        rows = [_agent_history(env.maze, episode, k) for env, episode in zip(envs, steps)]
        out[k] = {
            name: np.stack([_pad(row[name], limit) for row in rows]) for name in ("obs", "prev", "exact")
        }
        out[k]["mask"] = np.stack([np.arange(limit) < len(row["prev"]) for row in rows])
    return out


def _agent_history(maze: Maze, episode: list[tuple[Any, np.ndarray]], k: int) -> dict[str, np.ndarray]:
    """One episode's observations, previous actions and exact beliefs of agent k, ``(L, ...)``."""
    states = [s for s, _ in episode]
    actions = np.stack([a for _, a in episode])
    prev = np.concatenate([[-1], actions[:-1, k]]).astype(np.int64)
    if k == 0:
        cells = np.array([s.sender for s in states])
        obs = maze.sender_observation(cells, np.array([s.goal for s in states]))
        times = np.arange(len(states))
        exact = sender_exact(maze, times, np.concatenate([[0], cells[:-1]]), np.maximum(prev, 0))
        return {"obs": obs, "prev": prev, "exact": exact}
    cells = np.array([s.receiver for s in states])
    obs = maze.receiver_observation(cells, np.array([s.token for s in states]))
    alpha = [receiver_belief_init(maze)]
    for t in range(1, len(states)):
        alpha.append(receiver_belief_step(maze, alpha[-1], cells[t - 1], states[t].token))
    return {"obs": obs, "prev": prev, "exact": receiver_exact(np.stack(alpha))}


def _pad(values: np.ndarray, length: int) -> np.ndarray:
    """``values (L, ...)`` followed by zeros up to ``length`` steps (masked)."""
    out = np.zeros((length, *values.shape[1:]), dtype=values.dtype)
    out[: len(values)] = values
    return out


def belief_error(
    model: Any, n_episodes: int = 50, seed: int = 0, probabilities: HistoryBelief | None = None
) -> dict[str, float]:
    """The total variation between the learned and the exact pi_0 belief of each agent, over the
    non-terminal steps of ``n_episodes`` greedy episodes of ``model`` (:func:`greedy_histories`).

    :param model: a trained model with a PBMaze env identity (``OBL(..., belief="learned")``, CTDL).
    :param probabilities: the belief to measure over whole histories (:data:`HistoryBelief`);
        default the model's learned one, ``model.belief_model.history_probabilities``.
    :return: ``mean_tv`` (over both agents' steps), ``mean_tv/sender``, ``mean_tv/receiver``,
        ``max_tv`` and ``n_steps`` (steps per agent).
    """
    if probabilities is None:
        belief_model = getattr(model, "belief_model", None)
        if belief_model is None:
            raise ValueError("belief_error measures a learned belief: pass a model with belief='learned'")
        probabilities = belief_model.history_probabilities
    histories = greedy_histories(model, n_episodes, seed)
    tv = {}
    for k, h in histories.items():
        tv[k] = total_variation(probabilities(k, h["obs"], h["prev"]), h["exact"])[h["mask"]]
    both = np.concatenate([tv[0], tv[1]])
    return {
        "mean_tv": float(both.mean()),
        "mean_tv/sender": float(tv[0].mean()),
        "mean_tv/receiver": float(tv[1].mean()),
        "max_tv": float(both.max()),
        "n_steps": float(len(tv[0])),
    }
