"""Scripted listeners on the speaker-listener zone env: how much return the words are worth.

Each listener steers to a target with the same controller (:func:`steer`) and the speaker says
the goal; they differ only in what the listener is told, so their returns bound what learners can
win by talk on a given zone:

- ``told the goal``: the listener steers to the goal from the first step (the channel always on:
  about the best any pair can do);
- ``landmarks' centroid``: it steers to the landmarks' mean and ignores the words (what a pair
  without talk can do);
- ``zone, then goal``: it steers to the relay point until it hears a word, then to the word's
  landmark (what discovering the zone and then using the words can earn on this zone).

These read the simulator's state (positions, the goal): they are references for experiments,
never learners.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_ctd.envs.speaker_listener_zone import SpeakerListenerZoneEnv
from sb3_ctd.envs.zone_channel import ACCEL, DAMPING, DT, MASS, MOVES
from sb3_ctd.envs.zone_config import COMM_INDEX, relay_points

#: The scripted listeners, by label.
SCRIPTED = ("told the goal", "landmarks' centroid", "zone, then goal")
#: Steps :func:`steer` looks ahead.
HORIZON = 3


def steer(pos: np.ndarray, vel: np.ndarray, target: np.ndarray, horizon: int = HORIZON) -> int:
    """The move (0-4) that, taken now and followed by ``horizon - 1`` no-ops of mpe2's dynamics,
    keeps the listener closest to ``target`` (the sum of squared distances, the task's own cost)."""
    costs = []
    for move in MOVES:
        p, v, cost = pos.copy(), vel.copy(), 0.0
        for step in range(horizon):
            p = p + v * DT
            v = v * (1 - DAMPING) + (move if step == 0 else 0.0) * ACCEL / MASS * DT
            cost += float(np.sum((p - target) ** 2))
        costs.append(cost)
    return int(np.argmin(costs))


def scripted_return(kind: str, env_kwargs: dict[str, Any], episodes: int, seed: int) -> dict[str, float]:
    """``kind``'s mean task return over ``episodes`` episodes (seeds ``seed``, ``seed + 1``, ...),
    its standard error and the fraction of its steps the channel was live."""
    if kind not in SCRIPTED:
        raise ValueError(f"unknown scripted listener {kind!r}; choose from {', '.join(SCRIPTED)}")
    env = SpeakerListenerZoneEnv(**env_kwargs)
    returns, live = [], []
    for episode in range(episodes):
        env.reset(seed=seed + episode)
        total, steps, heard_word = 0.0, 0, None
        for _ in range(env.config.max_cycles):
            state = env.simulator_state
            landmarks, goal = state.landmarks[0], int(state.goal[0])
            if kind == "told the goal":
                target = landmarks[goal]
            elif kind == "landmarks' centroid":
                target = landmarks.mean(0)
            else:
                target = relay_points(env.config, landmarks) if heard_word is None else landmarks[heard_word]
            observation, _, _, truncated, info = env.step([goal, steer(state.pos[0], state.vel[0], target)])
            word = observation["receiver"][COMM_INDEX:]
            if heard_word is None and word.any():
                heard_word = int(np.argmax(word))
            total += info["task_reward"]
            steps += info["channel_live"]
            if truncated:
                break
        returns.append(total)
        live.append(steps / env.config.max_cycles)
    return {
        "mean_return": float(np.mean(returns)),
        "sem_return": float(np.std(returns) / np.sqrt(len(returns))),
        "channel_live_fraction": float(np.mean(live)),
    }
