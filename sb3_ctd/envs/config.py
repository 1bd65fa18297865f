"""The path of :class:`~sb3_ctd.maze.config.PBMazeConfig` and :class:`~sb3_ctd.maze.config.Booth`
in sb3-ctd 0.1.0: model files saved by that version pickle their maze config under it, so it stays
importable. New code imports :mod:`sb3_ctd.maze.config`."""

from sb3_ctd.maze.config import Booth, PBMazeConfig

__all__ = ["Booth", "PBMazeConfig"]
