"""The loader: a saved sb3-ctd model, built with the registered class it was saved from."""

from __future__ import annotations

import zipfile
from pathlib import Path

import gymnasium as gym
from stable_baselines3.common.vec_env import VecEnv

from sb3_ctd.common.base import RecurrentMultiAgentAlgorithm
from sb3_ctd.common.save_util import read_saved_data, saved_algorithm
from sb3_ctd.registry.algorithms import algorithm_class


def load_model(path: str | Path, env: VecEnv | gym.Env | None = None) -> RecurrentMultiAgentAlgorithm:
    """Load a saved sb3-ctd model with the class it was saved from (``_algorithm`` in its data).

    Raises ``ValueError`` with a one-line reason for a missing, corrupt or foreign file.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such model file")
    try:
        data = read_saved_data(path)
    except (zipfile.BadZipFile, KeyError, ValueError) as error:
        raise ValueError(f"{path}: not a readable SB3 model file ({error})") from error
    name = data.get("_algorithm")
    if not isinstance(name, str):
        raise ValueError(f"{path}: a {saved_algorithm(path)} model, not an sb3-ctd model")
    return algorithm_class(name).load(path, env=env, device="cpu")
