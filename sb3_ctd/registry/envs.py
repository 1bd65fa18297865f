"""The env factory: sb3-ctd's env ids and the training envs of a registered algorithm (its env
overrides applied, e.g. ``iql_ir``'s intermediate reward)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv

import sb3_ctd  # noqa: F401  (registers the environments)
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.registry.algorithms import get_algorithm

_ENV_NAMESPACE = "sb3_ctd/"


def resolve_env_id(env_id: str) -> str:
    """``env_id`` if registered, else the sb3-ctd env of that name (``SPBMaze-v0``)."""
    if env_id in gym.registry:
        return env_id
    if _ENV_NAMESPACE + env_id in gym.registry:
        return _ENV_NAMESPACE + env_id
    ours = ", ".join(name for name in gym.registry if name.startswith(_ENV_NAMESPACE))
    raise ValueError(f"unknown env id {env_id!r}; sb3-ctd's envs are: {ours}")


def env_kwargs_for(env_kwargs: Mapping[str, Any] | None, algo: str | None) -> dict[str, Any]:
    """``env_kwargs`` with the algorithm's env overrides applied (a ``config`` dict, e.g. from the
    command line, becomes a :class:`PBMazeConfig`); a kwarg that contradicts an override is an
    error, not silently lost."""
    kwargs = dict(env_kwargs or {})
    overrides = dict(get_algorithm(algo).env_overrides) if algo else {}
    for key, value in overrides.items():
        if key in kwargs and kwargs[key] != value:
            raise ValueError(f"{algo} trains with {key}={value!r}; the env kwargs ask for {kwargs[key]!r}")
    if isinstance(kwargs.get("config"), Mapping):  # fields not given keep PBMazeConfig's defaults
        kwargs["config"] = PBMazeConfig.from_dict({**PBMazeConfig().to_dict(), **kwargs["config"]})
    if isinstance(kwargs.get("config"), PBMazeConfig):
        kwargs["config"] = kwargs["config"].replace(**overrides)
    else:
        kwargs.update(overrides)
    return kwargs


def make_env(
    env_id: str,
    n_envs: int = 1,
    seed: int | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    algo: str | None = None,
) -> VecEnv:
    """A ``DummyVecEnv`` of ``n_envs`` monitored envs (SB3's ``make_vec_env``), with the env
    overrides of ``algo`` (None: the task as given, e.g. for evaluation)."""
    env_id = resolve_env_id(env_id)
    kwargs = env_kwargs_for(env_kwargs, algo)
    try:
        return make_vec_env(env_id, n_envs=n_envs, seed=seed, env_kwargs=kwargs)
    except (TypeError, gym.error.Error) as error:
        raise ValueError(f"cannot make {env_id} with {kwargs}: {error}") from error
