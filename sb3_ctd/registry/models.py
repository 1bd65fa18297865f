"""The model factory and the hyper-parameter introspection: a registered algorithm on an env, the
hyper-parameters its class chain takes, and those a built model records."""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_ctd.common.base import RecurrentMultiAgentAlgorithm
from sb3_ctd.common.docs import init_parameters
from sb3_ctd.envs.pbmaze import is_pbmaze, maze_config
from sb3_ctd.registry.algorithms import canonical_name, get_algorithm


def make_model(
    name: str, env: VecEnv | gym.Env, seed: int | None = None, **overrides: Any
) -> RecurrentMultiAgentAlgorithm:
    """The registered algorithm ``name`` on ``env``; ``overrides`` replace its hyper-parameters.

    The env must carry the algorithm's env overrides (build it with ``make_env(..., algo=name)``):
    ``iql_ir`` on a maze without the intermediate reward would silently be plain IQL.
    """
    name, spec = canonical_name(name), get_algorithm(name)
    check_hyperparameters(name, overrides)
    vec_env = env if isinstance(env, VecEnv) else None
    config: Any
    if vec_env is not None and is_pbmaze(vec_env):
        config = maze_config(vec_env)
    elif vec_env is not None:  # another env's config, where it has one (the zone env's)
        configs = vec_env.get_attr("config") if vec_env.has_attr("config") else [None]
        config = configs[0]
    else:
        config = getattr(env.unwrapped, "config", None)
    for key, value in spec.env_overrides.items():
        if getattr(config, key, None) != value:
            raise ValueError(f"{name} needs an env with {key}={value!r}: use make_env(..., algo={name!r})")
    try:
        return spec.cls(spec.policy, env, seed=seed, **{**spec.kwargs, **overrides})
    except TypeError as error:
        raise ValueError(f"{name}: bad hyper-parameters {overrides}: {error}") from error


def constructor_parameters(cls: type[BaseAlgorithm]) -> dict[str, Any]:
    """The keyword arguments ``cls`` takes over its class chain (``IQL`` passes ``**kwargs`` on;
    ``CTDUL`` does not), less ``policy`` and ``env``, with their defaults (the first class's;
    ``inspect.Parameter.empty`` for none)."""
    return {name: p.default for name, p in init_parameters(cls).items() if name not in ("policy", "env")}


def check_hyperparameters(name: str, hyperparams: Mapping[str, Any]) -> None:
    """A ``ValueError`` for the first of ``hyperparams`` that algorithm ``name`` does not take
    (naming the closest it does) or that is text where the default is a number (what the command
    line makes of ``batch_size=abc``): a typo fails here, before any env or model is built."""
    known = {
        key: default
        for key, default in constructor_parameters(get_algorithm(name).cls).items()
        if key not in ("seed", "_init_setup_model")
    }
    for key, value in hyperparams.items():
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1)
            hint = f" (did you mean {close[0]}?)" if close else f"; known: {', '.join(known)}"
            raise ValueError(f"{name}: unknown hyper-parameter {key!r}{hint}")
        default = known[key]
        if isinstance(default, int | float) and not isinstance(default, bool) and isinstance(value, str):
            raise ValueError(f"{name}: hyper-parameter {key} must be a number, got {value!r}")


def hyperparameters(model: BaseAlgorithm) -> dict[str, Any]:
    """Every constructor argument of ``model``'s class chain that the model keeps as an attribute
    (what a result file must record to rerun the model)."""
    skip = {"verbose", "device", "tensorboard_log", "_init_setup_model"}
    names = [name for name in constructor_parameters(type(model)) if name not in skip]
    values = {name: getattr(model, name) for name in names if hasattr(model, name)}
    values["policy"] = type(model.policy).__name__
    return values
