"""PBMaze: configuration, the pure batched core, and its Gymnasium / PettingZoo interfaces."""

from sb3_ctd.envs.config import Booth, PBMazeConfig
from sb3_ctd.envs.core import ACTION_NAMES, N_ACTIONS, TOKEN_VALUES, Maze, MazeState
from sb3_ctd.envs.pbmaze import PBMazeEnv, make_mpbmaze, make_spbmaze

__all__ = [
    "ACTION_NAMES",
    "N_ACTIONS",
    "TOKEN_VALUES",
    "Booth",
    "Maze",
    "MazeState",
    "PBMazeConfig",
    "PBMazeEnv",
    "make_mpbmaze",
    "make_spbmaze",
]
