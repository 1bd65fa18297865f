"""Hand-built SPBMaze pairs whose protocol measures are known (not a test file)."""

from __future__ import annotations

import numpy as np

from sb3_ctd.maze.core import DOWN, HINT_DOWN, HINT_UP, LEFT, NOOP, RIGHT, UP


class Pair:
    """The sender walks to its booth (3 steps right) and hints; the receiver waits on its booth,
    and once it hears a token walks the 4 cells to the junction and takes an exit.

    :param code: the sender's hint per goal: ``"truth"`` (HINT-UP for up), ``"lie"`` (the other),
        ``"up"`` (HINT-UP whatever the goal), ``"swapped"`` (= lie, another seed's convention).
    :param listen: the receiver takes the exit the token names (else always the up exit).
    :param receiver_code: ``"truth"``: token -1 means up; ``"swapped"``: token -1 means down.
    """

    def __init__(self, code: str = "truth", listen: bool = True, receiver_code: str = "truth"):
        self.code, self.listen, self.receiver_code = code, listen, receiver_code

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        n = len(obs["sender"])
        zeros = np.zeros(n, dtype=int)
        t, heard, heard_at = (zeros, zeros, zeros) if state is None else state
        t, heard = np.where(episode_start, 0, t), np.where(episode_start, 0, heard)
        token = obs["receiver"][:, -1].astype(int)
        heard_at = np.where((heard == 0) & (token != 0), t, heard_at)
        heard = np.where(token != 0, token, heard)
        goal_up = obs["sender"][:, -2] == 1
        says_up = {"truth": goal_up, "lie": ~goal_up, "swapped": ~goal_up, "up": np.ones(n, bool)}[self.code]
        sender = np.where(t < 3, RIGHT, np.where(says_up, HINT_UP, HINT_DOWN))
        minus_means_up = self.receiver_code == "truth"
        exit_ = np.where((heard < 0) == minus_means_up, UP, DOWN) if self.listen else np.full(n, UP)
        walk = np.where(t - heard_at < 4, RIGHT, exit_)
        receiver = np.where(heard != 0, walk, np.where(t < 2, LEFT, NOOP))
        return np.stack([sender, receiver], axis=1), (t + 1, heard, heard_at)


class OneTokenPair:
    """A protocol that hints for one goal only: the sender walks to its booth and says HINT-DOWN
    for the down goal and nothing for up; the receiver waits on its booth and leaves for the down
    exit once it hears +1, for the up exit if it has heard no +1 by step 6."""

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        n = len(obs["sender"])
        zeros = np.zeros(n, dtype=int)
        t, decided, decided_at = (zeros, zeros, zeros) if state is None else state
        t, decided = np.where(episode_start, 0, t), np.where(episode_start, 0, decided)
        token = obs["receiver"][:, -1].astype(int)
        # decided: 0 waiting, 1 down (heard +1), -1 up (heard no +1 by step 6)
        now = np.where(token == 1, 1, np.where(t >= 6, -1, 0))
        decided_at = np.where((decided == 0) & (now != 0), t, decided_at)
        decided = np.where(decided == 0, now, decided)
        goal_up = obs["sender"][:, -2] == 1
        sender = np.where(t < 3, RIGHT, np.where(goal_up, NOOP, HINT_DOWN))
        walk = np.where(t - decided_at < 4, RIGHT, np.where(decided > 0, DOWN, UP))
        receiver = np.where(decided != 0, walk, np.where(t < 2, LEFT, NOOP))
        return np.stack([sender, receiver], axis=1), (t + 1, decided, decided_at)
