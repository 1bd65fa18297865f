"""PBMazeEnv: the phone-booth maze as one centrally controlled Gymnasium environment.

The env steps the compiled tables of :class:`~sb3_ctd.maze.core.Maze` with Python scalars (numpy
indexing costs more than the step itself); the tables are the same ones the batched core, the MI
and the belief use, and a test checks the scalar step against ``Maze.step`` on every state.
"""

from __future__ import annotations

import copy
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_ctd.channel.protocol import ChannelProtocol
from sb3_ctd.envs.actions import as_joint_action
from sb3_ctd.envs.channel import pbmaze_channel
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import ACTION_TOKEN, GOAL_NAMES, N_ACTIONS, Maze, MazeState
from sb3_ctd.maze.mi import mi_rewards


class Position(NamedTuple):
    """An ``(x, y)`` cell as ``info`` reports it: a tuple that is its own deep copy (it is immutable)."""

    x: int
    y: int

    def __deepcopy__(self, memo: dict) -> Position:
        return self


#: Value types a deep copy of :class:`StepInfo` may share: they cannot change.
_IMMUTABLE = frozenset({str, int, float, bool, type(None), Position})


class StepInfo(dict):
    """The ``info`` dict of :class:`PBMazeEnv`: a plain dict whose deep copy is quick.

    SB3's ``DummyVecEnv`` deep-copies every step's infos, and ``copy.deepcopy``'s generic walk
    over each key and value is slow next to the PBMaze step itself. This deep copy shares the
    immutable values (str, int, float, bool, None, positions) and deep-copies the rest
    (``mi_table`` and whatever wrappers add, such as a terminal observation), so the copy is as
    independent of the original as ``copy.deepcopy`` makes it.
    """

    def __deepcopy__(self, memo: dict) -> StepInfo:
        out = StepInfo()
        memo[id(self)] = out
        for key, value in self.items():
            out[key] = value if value.__class__ in _IMMUTABLE else copy.deepcopy(value, memo)
        return out


class PBMazeEnv(gym.Env):
    """The phone-booth maze of Lo et al. (2023), both agents controlled centrally.

    Observations are ``Dict(sender=Box, receiver=Box)`` (flat float32 vectors, see
    :meth:`Maze.sender_observation`), actions ``MultiDiscrete([7, 7])`` ordered
    ``(sender, receiver)``; the reward is the shared team reward. ``info`` carries
    ``sender_pos``, ``receiver_pos`` (``(x, y)`` tuples), ``goal`` (``"up"``/``"down"``),
    ``channel_live``, ``booth`` (the functional booth under the sender, or None) of the state after
    the step, and, on ``step``, of the state acted in: ``mi`` (its MI reward in bits),
    ``mi_table`` (its ``p(token | sender action)``, shape ``(7, 3)``, tokens ``TOKEN_VALUES``) and
    ``message_delivered``. ``info`` is a :class:`StepInfo`, a dict that deep-copies quickly.

    The learners read the env through its ``channel`` (the channel protocol, with every
    capability: :func:`~sb3_ctd.envs.channel.pbmaze_channel`) and ``simulator_state``; ``info``'s
    answers are for evaluation.

    :param config: the maze; SPBMaze when None.
    :param render_mode: ``"ansi"`` (text grid) or ``"rgb_array"`` (an image).
    """

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}
    observation_space: spaces.Dict
    action_space: spaces.MultiDiscrete

    def __init__(self, config: PBMazeConfig | None = None, render_mode: str | None = None) -> None:
        if config is None:
            config = PBMazeConfig.spbmaze()
        if not isinstance(config, PBMazeConfig):
            raise TypeError(f"config must be a PBMazeConfig, got {type(config).__name__}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        self.config = config
        self.render_mode = render_mode
        self._base_maze = Maze.from_config(config)
        m = self._base_maze
        self.observation_space = spaces.Dict(
            sender=spaces.Box(-1.0, 1.0, (m.sender_obs_dim,), np.float32),
            receiver=spaces.Box(-1.0, 1.0, (m.receiver_obs_dim,), np.float32),
        )
        self.action_space = spaces.MultiDiscrete([N_ACTIONS, N_ACTIONS])
        self.state_space = spaces.Box(-1.0, 1.0, (m.state_dim,), np.float32)
        self.channel: ChannelProtocol = pbmaze_channel(m)
        self._compile(m)
        self._s = self._r = self._goal = self._token = self._t = 0
        self._done = True

    # ------------------------------------------------------------------ tables
    def _compile(self, maze: Maze) -> None:
        """Cache the maze's tables as Python lists for the scalar step (numpy indexing is slower)."""
        self.maze = maze
        n_s, n_r = maze.n_sender_cells, maze.n_receiver_cells
        self._sender_next = maze.sender_next.tolist()
        self._receiver_next = maze.receiver_next.tolist()
        self._p_deliver = maze.p_deliver.tolist()
        self._step_reward = maze.step_reward.tolist()
        self._exit_reward = maze.exit_reward.tolist()
        self._is_exit = maze.is_exit.tolist()
        self._live = maze.live.tolist()
        self._action_token = ACTION_TOKEN.tolist()
        self._sender_obs = maze.sender_observation(np.arange(n_s)[:, None], np.arange(2)[None, :])
        self._receiver_obs = maze.receiver_observation(np.arange(n_r)[:, None], np.array([-1, 0, 1])[None, :])
        self._mi = mi_rewards(maze).tolist()
        tables = maze.tables.token_probabilities  # read-only: each step hands out a copy
        self._mi_table = [[tables[s, r] for r in range(n_r)] for s in range(n_s)]
        self._sender_xy = [Position(*maze.sender_xy(c)) for c in range(n_s)]
        self._receiver_xy = [Position(*maze.receiver_xy(c)) for c in range(n_r)]
        names = self.config.booth_names
        self._booth_name = [names[b] if b >= 0 else None for b in maze.booth_id.tolist()]

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if self.config.reinit_decoys:
            self._compile(self._base_maze.with_decoys(self._base_maze.draw_decoys(self.np_random)))
        self._s, self._r = self.maze.sender_start, self.maze.receiver_start
        self._goal = int(self.np_random.integers(2))
        self._token = self._t = 0
        self._done = False
        return self._obs(), self._info()

    def step(self, action):
        if self._done:
            raise RuntimeError("the episode is over: call reset() before step()")
        a_s, a_r = as_joint_action(action)
        s, r, goal = self._s, self._r, self._goal
        p = self._p_deliver[s][r][a_s]
        # the core's rule (delivered when a uniform is below p), drawing only when it can matter
        delivered = p > 0.0 and (p >= 1.0 or self.np_random.random() < p)
        self._token = self._action_token[a_s] if delivered else 0
        self._s = self._sender_next[s][a_s]
        self._r = next_r = self._receiver_next[r][a_r]
        self._t += 1
        terminated = self._is_exit[next_r]
        truncated = self._t >= self.config.episode_limit and not terminated
        self._done = terminated or truncated
        reward = self._step_reward[s][r][a_s] + self._exit_reward[next_r][goal]
        info = self._info()
        info["mi"] = self._mi[s][r]
        info["mi_table"] = self._mi_table[s][r].copy()
        info["message_delivered"] = delivered
        return self._obs(), reward, terminated, truncated, info

    def _obs(self) -> dict[str, np.ndarray]:
        return {
            "sender": self._sender_obs[self._s, self._goal].copy(),
            "receiver": self._receiver_obs[self._r, self._token + 1].copy(),
        }

    def _info(self) -> StepInfo:
        s, r = self._s, self._r
        return StepInfo(
            sender_pos=self._sender_xy[s],
            receiver_pos=self._receiver_xy[r],
            goal=GOAL_NAMES[self._goal],
            channel_live=self._live[s][r],
            booth=self._booth_name[s],
        )

    # ------------------------------------------------------------------ state access
    @property
    def maze_state(self) -> MazeState:
        """The current state in the core's representation (0-d arrays), for learners and tools."""
        return MazeState(
            np.asarray(self._s),
            np.asarray(self._r),
            np.asarray(self._goal),
            np.asarray(self._token, np.int8),
            np.asarray(self._t),
        )

    @maze_state.setter
    def maze_state(self, state: MazeState) -> None:
        """Put the episode in ``state`` (scalars or 0-d arrays): to probe a policy from a chosen state.

        The state must be one an episode can be in before its end: both agents on their floors, the
        receiver not on an exit, ``goal`` in {0, 1}, ``token`` in {-1, 0, 1}, ``0 <= t < limit``.
        """
        maze = self.maze
        s, r, goal, token, t = (int(v) for v in state)
        if not (0 <= s < maze.n_sender_cells and maze.sender_floor.flat[s]):
            raise ValueError(f"maze_state: sender cell {s} is not on the sender's floor")
        if not (0 <= r < maze.n_receiver_cells and maze.receiver_floor.flat[r]) or maze.is_exit[r]:
            raise ValueError(f"maze_state: receiver cell {r} is not on the receiver's floor (exits excluded)")
        if goal not in (0, 1) or token not in (-1, 0, 1):
            raise ValueError(f"maze_state: goal must be 0 or 1 and token -1, 0 or 1, got {goal} and {token}")
        if not 0 <= t < self.config.episode_limit:
            raise ValueError(f"maze_state: t must be in [0, {self.config.episode_limit}), got {t}")
        self._s, self._r, self._goal, self._token, self._t = s, r, goal, token, t
        self._done = False

    @property
    def simulator_state(self) -> tuple[Maze, MazeState]:
        """The channel protocol's opaque state: the episode's maze (its decoys) and its state."""
        return self.maze, self.maze_state

    def state(self) -> np.ndarray:
        """Global state vector for centralised learners (QMIX, MAA2C), see :meth:`Maze.global_state`."""
        return self.maze.global_state(self.maze_state)

    def render(self):
        from sb3_ctd.envs.render import render_ansi, render_rgb_array

        if self.render_mode == "ansi":
            return render_ansi(self.maze, self.maze_state)
        if self.render_mode == "rgb_array":
            return render_rgb_array(self.maze, self.maze_state)
        gym.logger.warn("render() called without a render_mode; pass render_mode='ansi' or 'rgb_array'")
        return None


def make_spbmaze(render_mode: str | None = None, **overrides: Any) -> PBMazeEnv:
    """``sb3_ctd/SPBMaze-v0``; keyword arguments override config fields (e.g. ``use_intermediate_reward``)."""
    return PBMazeEnv(PBMazeConfig.spbmaze(**overrides), render_mode=render_mode)


def make_mpbmaze(noise: float = 0.5, render_mode: str | None = None, **overrides: Any) -> PBMazeEnv:
    """``sb3_ctd/MPBMaze-v0`` with the noisy booth's ``noise`` (0.1, 0.3 or 0.5 in the paper)."""
    return PBMazeEnv(PBMazeConfig.mpbmaze(noise=noise, **overrides), render_mode=render_mode)


def is_pbmaze(env: Any) -> bool:
    """Whether a (wrapped) VecEnv's envs are PBMazes (they have a ``PBMazeConfig`` ``config``)."""
    try:
        return isinstance(env.get_attr("config", indices=0)[0], PBMazeConfig)
    except AttributeError:
        return False


def maze_config(env: Any, needed_by: str = "sb3-ctd", expected: PBMazeConfig | None = None) -> PBMazeConfig:
    """The PBMaze config under a (wrapped) VecEnv, or a ``ValueError`` saying that ``needed_by``
    needs a PBMaze (of the ``expected`` maze, where given: the fields that differ are named)."""
    try:
        config = env.get_attr("config", indices=0)[0]
    except AttributeError:
        config = None
    if not isinstance(config, PBMazeConfig):
        raise ValueError(
            f"{needed_by} needs a PBMaze environment (an env with a PBMazeConfig `config`), "
            f"e.g. gym.make('sb3_ctd/SPBMaze-v0')"
        )
    if expected is not None and config != expected:
        raise ValueError(
            f"the env's maze differs from the model's ({expected.difference(config)}): "
            f"{needed_by} simulates its own maze; build a new model for another one"
        )
    return config
