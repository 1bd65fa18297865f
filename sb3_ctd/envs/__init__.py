"""PBMaze: configuration, the pure batched core, and its Gymnasium / PettingZoo interfaces."""

from sb3_ctd.envs.parallel import PBMazeParallelEnv
from sb3_ctd.envs.pbmaze import PBMazeEnv, make_mpbmaze, make_spbmaze
from sb3_ctd.envs.wrappers import JointActionWrapper, MIRewardWrapper, SingleAgentView
from sb3_ctd.maze.config import Booth, PBMazeConfig
from sb3_ctd.maze.core import ACTION_NAMES, N_ACTIONS, TOKEN_VALUES, Maze, MazeState
from sb3_ctd.maze.layouts import layout_names, layouts, random_layout

__all__ = [
    "ACTION_NAMES",
    "N_ACTIONS",
    "TOKEN_VALUES",
    "Booth",
    "JointActionWrapper",
    "MIRewardWrapper",
    "Maze",
    "MazeState",
    "PBMazeConfig",
    "PBMazeEnv",
    "PBMazeParallelEnv",
    "SingleAgentView",
    "layout_names",
    "layouts",
    "random_layout",
    "make_mpbmaze",
    "make_spbmaze",
]
