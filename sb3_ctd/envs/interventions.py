"""Interventions on the channel: what the receiver hears, replaced, to test whether it listens.

Lowe et al. (2019, "On the pitfalls of measuring emergent communication") ask whether a listener's
behaviour depends causally on the message. :class:`ChannelIntervention` answers it on any policy
of the centrally controlled env by changing the token the receiver hears (the last entry of its
observation). The channel's message on a step is its token, silence included: a sender may hint
for one goal and stay silent for the other, so the constant and noise interventions replace the
token after *every* step on which the channel was live (the sender on a functional booth, the
receiver on its booth), whatever the sender did; negation swaps the two hint tokens and leaves
silence silent. Those three change the token's value and keep its timing; the delayed
intervention keeps the values and changes the timing: after each live step the receiver hears
the token (silence included) of the live step ``d`` live steps earlier, ``d`` drawn once per
episode, so a code carried by *when* a token arrives breaks under it and survives a constant
token, and a code carried by *which* token does the opposite
(:func:`~sb3_ctd.analysis.protocol.code_carrier`). Nothing else changes: the sender's actions,
the rewards, the delivery noise and ``info`` stay as the env made them; ``info["heard_token"]``
says what the receiver was shown.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np

#: The spawn key of the wrapper's generator (any constant other than the env's own, which has none).
_NOISE_KEY = 0x4E4F
#: The interventions, by name.
INTERVENTIONS = ("intact", "constant", "noise", "negated", "delayed")
#: The longest delay of the delayed intervention, in live steps, unless told.
DEFAULT_MAX_DELAY = 3


class ChannelIntervention(gym.Wrapper):
    """Replace the token the receiver hears on a :class:`~sb3_ctd.envs.pbmaze.PBMazeEnv`.

    :param env: a PBMaze env with ``Dict`` observations (the central env, possibly wrapped).
    :param mode: ``"intact"`` (unchanged), ``"constant"`` (after every live step the receiver
        hears ``token``), ``"noise"`` (after every live step it hears -1 or +1 with probability
        1/2 each, from the wrapper's own generator, seeded by ``reset(seed=...)`` independently of
        the env's, which draws the goal from the same seed: the env's draws are untouched and the
        noise is not the goal), ``"negated"`` (every delivered token flipped, -1 <-> +1; silence
        stays silent) or ``"delayed"`` (after every live step it hears the token, silence
        included, that the env gave after the live step ``delay`` live steps earlier in the
        episode, and silence after the first ``delay`` live steps; ``delay`` is drawn at each
        reset uniformly from 1 to ``max_delay`` by the noise's generator; tokens still queued at
        the episode's end are never heard). After a step that was not live the receiver hears what
        the env gave (silence) in every mode.
    :param token: the constant token, -1 or +1 (``mode="constant"`` only).
    :param max_delay: the longest delay in live steps, an int >= 1 (``mode="delayed"`` only, where
        None means :data:`DEFAULT_MAX_DELAY`).
    """

    def __init__(
        self, env: gym.Env, mode: str = "intact", token: int | None = None, max_delay: int | None = None
    ):
        super().__init__(env)
        if mode not in INTERVENTIONS:
            raise ValueError(f"mode must be one of {INTERVENTIONS}, got {mode!r}")
        if (mode == "constant") != (token is not None):
            raise ValueError("token is the constant of mode='constant' (and only of it)")
        if token is not None and token not in (-1, 1):
            raise ValueError(f"token must be -1 or +1, got {token!r}")
        if max_delay is not None and mode != "delayed":
            raise ValueError(
                f"max_delay is the longest delay of mode='delayed' (and only of it), not of {mode!r}"
            )
        if mode == "delayed":
            max_delay = DEFAULT_MAX_DELAY if max_delay is None else max_delay
            if not isinstance(max_delay, int) or isinstance(max_delay, bool) or max_delay < 1:
                raise ValueError(f"max_delay must be an int >= 1, got {max_delay!r}")
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict) or "receiver" not in space.spaces:
            raise ValueError("ChannelIntervention needs the central PBMaze env (Dict observations)")
        self.mode, self.token, self.max_delay = mode, token, max_delay
        #: this episode's delay in live steps (``mode="delayed"`` after a reset, else None)
        self.delay: int | None = None
        self._queue: deque[int] = deque()  # the delayed tokens not yet heard, oldest first
        self._rng = np.random.default_rng()
        self._live = False  # whether the channel is live in the state about to be acted in

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            # a stream of its own: the env's generator, seeded by the same seed, draws the goal
            self._rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_NOISE_KEY,)))
        if self.max_delay is not None:  # delayed mode only: the other modes' draws stay as they were
            self.delay = int(self._rng.integers(1, self.max_delay + 1))
            self._queue.clear()
        obs, info = self.env.reset(seed=seed, options=options)
        self._live = bool(info["channel_live"])
        info["heard_token"] = int(obs["receiver"][-1])
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        heard = int(obs["receiver"][-1])
        replaces_live_step = self.mode in ("constant", "noise", "delayed") and self._live
        if replaces_live_step or (self.mode == "negated" and heard):
            if self.mode == "delayed":
                heard = self._delayed(heard)
            else:
                heard = intervened_token(heard, self.mode, self.token, self._rng)
            obs = {**obs, "receiver": obs["receiver"].copy()}
            obs["receiver"][-1] = heard
        self._live = bool(info["channel_live"])
        info["heard_token"] = heard
        return obs, reward, terminated, truncated, info

    def _delayed(self, token: int) -> int:
        """Queue the token of this live step and release the one of ``delay`` live steps ago
        (silence while fewer are queued)."""
        assert self.delay is not None, "call reset() before step()"
        self._queue.append(token)
        return self._queue.popleft() if len(self._queue) > self.delay else 0


def intervened_token(token: int, mode: str, constant: int | None, rng: np.random.Generator) -> int:
    """What the receiver hears after a live step whose token was ``token`` (-1, +1, or 0 for
    silence) under the intervention ``mode``, one of the per-token modes (``"delayed"`` is not:
    what it hears depends on the episode's earlier tokens)."""
    if mode == "intact":
        return token
    if mode == "constant":
        assert constant is not None
        return constant
    if mode == "negated":
        return -token
    if mode == "noise":
        return int(rng.choice((-1, 1)))
    raise ValueError(f"intervened_token: {mode!r} is not a per-token intervention")


class SwappedExits(gym.ObservationWrapper):
    """The maze with its exits swapped, as the agents see it: the sender is shown the other goal
    (its goal one-hot reversed), so the exit that pays for the goal it sees is the other one. A
    pair trained on the maze then delivers the wrong hint; re-learning the mapping measures how
    fast a protocol adapts. Rewards, dynamics and ``info`` (whose ``goal`` is the goal that pays)
    are the env's.

    :param env: a PBMaze env with ``Dict`` observations (the central env, possibly wrapped).
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict) or "sender" not in space.spaces:
            raise ValueError("SwappedExits needs the central PBMaze env (Dict observations)")

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        sender = observation["sender"].copy()
        sender[-2:] = sender[-2:][::-1].copy()  # the goal one-hot is the sender's last two entries
        return {**observation, "sender": sender}
