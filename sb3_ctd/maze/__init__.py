"""PBMaze's pure maths: the validated config, the batched core dynamics, the exact MI and the exact
pi_0 belief. Imports run one way: ``config -> core -> {mi, belief}``; the Gymnasium and PettingZoo
envs (:mod:`sb3_ctd.envs`) and the learners read these modules, never the reverse."""

from sb3_ctd.maze.config import Booth, PBMazeConfig
from sb3_ctd.maze.core import ACTION_NAMES, N_ACTIONS, TOKEN_VALUES, Maze, MazeState
from sb3_ctd.maze.mi import mi_heatmap, mi_rewards, mutual_information

__all__ = [
    "ACTION_NAMES",
    "Booth",
    "Maze",
    "MazeState",
    "N_ACTIONS",
    "PBMazeConfig",
    "TOKEN_VALUES",
    "mi_heatmap",
    "mi_rewards",
    "mutual_information",
]
