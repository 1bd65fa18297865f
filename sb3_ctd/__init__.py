"""sb3-ctd: cheap talk discovery and utilization (Lo et al., ICLR 2023) for Stable-Baselines3.

Importing the package registers ``sb3_ctd/SPBMaze-v0``, ``sb3_ctd/MPBMaze-v0``, ``sb3_ctd/PBMaze-v0``
and ``sb3_ctd/SpeakerListenerZone-v0`` (MPE's speaker-listener with a reception zone; the ``mpe`` extra).
"""

import gymnasium as gym

from sb3_ctd.common.callbacks import CTDEvalCallback
from sb3_ctd.common.evaluation import evaluate
from sb3_ctd.ctdl import CTDL
from sb3_ctd.ctdul import CTDUL
from sb3_ctd.dial import DIAL
from sb3_ctd.envs import (
    Booth,
    JointActionWrapper,
    Maze,
    MIRewardWrapper,
    PBMazeConfig,
    PBMazeEnv,
    PBMazeParallelEnv,
    SingleAgentView,
)
from sb3_ctd.iql import IQL, IQLMI
from sb3_ctd.maa2c import MAA2C
from sb3_ctd.maze.mi import mi_heatmap, mutual_information
from sb3_ctd.obl import OBL
from sb3_ctd.qmix import QMIX
from sb3_ctd.si import SI
from sb3_ctd.version import __version__


def _register() -> None:
    specs = {
        "sb3_ctd/SPBMaze-v0": "sb3_ctd.envs.pbmaze:make_spbmaze",
        "sb3_ctd/MPBMaze-v0": "sb3_ctd.envs.pbmaze:make_mpbmaze",
        "sb3_ctd/PBMaze-v0": "sb3_ctd.envs.pbmaze:PBMazeEnv",
        "sb3_ctd/SpeakerListenerZone-v0": "sb3_ctd.envs.speaker_listener_zone:SpeakerListenerZoneEnv",
    }
    for env_id, entry_point in specs.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point)


_register()

__all__ = [
    "Booth",
    "CTDEvalCallback",
    "CTDL",
    "CTDUL",
    "DIAL",
    "IQL",
    "IQLMI",
    "JointActionWrapper",
    "MAA2C",
    "MIRewardWrapper",
    "Maze",
    "OBL",
    "PBMazeConfig",
    "PBMazeEnv",
    "PBMazeParallelEnv",
    "QMIX",
    "SI",
    "SingleAgentView",
    "__version__",
    "evaluate",
    "mi_heatmap",
    "mutual_information",
]
