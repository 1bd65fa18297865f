"""The algorithm registry: the names the command line and the experiments know.

An entry is a class, the hyper-parameters that distinguish it from the class defaults, and the
env overrides that define it: the paper's IQL + IR is IQL on a maze with
``use_intermediate_reward=True``, so ``iql_ir`` changes the env, not the learner. New learners
(QMIX, MAA2C, SI, DIAL, CTDUL) join with :func:`register_algorithm`.

Each entry has one name (``iql_ir``: run directories, ``config.json``) and one display label
(``IQL+IR``: figures and result files); the command line accepts either, in any case.
"""

from __future__ import annotations

import difflib
import inspect
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv

import sb3_ctd  # noqa: F401  (registers the environments)
from sb3_ctd.common.base import RecurrentMultiAgentAlgorithm
from sb3_ctd.common.evaluation import maze_config
from sb3_ctd.common.save_util import read_saved_data, saved_algorithm
from sb3_ctd.ctdl import CTDL
from sb3_ctd.ctdul import CTDUL
from sb3_ctd.dial import DIAL
from sb3_ctd.iql import IQL, IQLMI
from sb3_ctd.maa2c import MAA2C
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.obl import OBL
from sb3_ctd.qmix import QMIX
from sb3_ctd.si import SI

_ENV_NAMESPACE = "sb3_ctd/"


@dataclass(frozen=True)
class AlgorithmSpec:
    """One registry entry.

    :param cls: the algorithm class.
    :param label: the name figures and result files show (``IQL+IR``).
    :param kwargs: hyper-parameters passed to ``cls`` on top of its defaults.
    :param env_overrides: PBMaze config fields the algorithm's training env must have.
    :param description: one line for ``sb3-ctd train --help``.
    :param policy: the policy name passed to ``cls``.
    """

    cls: type[RecurrentMultiAgentAlgorithm]
    label: str
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    env_overrides: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""
    policy: str = "MlpLstmPolicy"


ALGORITHMS: dict[str, AlgorithmSpec] = {}


def register_algorithm(name: str, spec: AlgorithmSpec) -> None:
    """Add an entry; its name and label must not be taken (case-insensitively) by another one."""
    taken = {key.lower() for known, other in ALGORITHMS.items() for key in (known, other.label)}
    for key in (name, spec.label):
        if key.lower() in taken:
            raise ValueError(f"algorithm {key!r} is already registered")
    ALGORITHMS[name] = spec


register_algorithm("iql", AlgorithmSpec(IQL, "IQL", description="independent recurrent Q-learning"))
register_algorithm(
    "iql_ir",
    AlgorithmSpec(
        IQL,
        "IQL+IR",
        env_overrides={"use_intermediate_reward": True},
        description="IQL + intermediate reward on every live-channel step",
    ),
)
register_algorithm(
    "iql_mi",
    AlgorithmSpec(IQLMI, "IQL+MI", description="IQL + MI reward and MI loss"),
)
register_algorithm("obl", AlgorithmSpec(OBL, "OBL", description="off-belief learning, exact pi_0 belief"))
register_algorithm(
    "obl_ir",
    AlgorithmSpec(
        OBL,
        "OBL+IR",
        env_overrides={"use_intermediate_reward": True},
        description="OBL + intermediate reward",
    ),
)
register_algorithm(
    "ctdl", AlgorithmSpec(CTDL, "CTDL", description="cheap talk discovery learning (OBL + MI)")
)
register_algorithm(
    "qmix", AlgorithmSpec(QMIX, "QMIX", description="QMIX: monotonic mixer of recurrent Q-nets")
)
register_algorithm(
    "maa2c", AlgorithmSpec(MAA2C, "MAA2C", description="multi-agent A2C, central state critic")
)
register_algorithm("si", AlgorithmSpec(SI, "SI", description="IQL + social-influence reward for the sender"))
register_algorithm("dial", AlgorithmSpec(DIAL, "IQL+DIAL", description="IQL + DIAL over delivered episodes"))
register_algorithm(
    "ctdul",
    AlgorithmSpec(CTDUL, "CTDUL", description="cheap talk discovery and utilization (CTDL, then IQL + DIAL)"),
)
register_algorithm(
    "obl_dial",
    AlgorithmSpec(
        CTDUL,
        "OBL+DIAL",
        kwargs={"beta": 0.0, "kappa": 0.0},
        description="ablation: OBL, then IQL + DIAL (no MI)",
    ),
)
register_algorithm(
    "ctdl_iql",
    AlgorithmSpec(
        CTDUL, "CTDL+IQL", kwargs={"dial": False}, description="ablation: CTDL, then IQL (no DIAL)"
    ),
)
register_algorithm(
    "iql_mi_dial",
    AlgorithmSpec(
        CTDUL,
        "IQL+MI+DIAL",
        kwargs={"discovery_targets": "iql"},
        description="ablation: IQL + MI, then IQL + DIAL (no OBL)",
    ),
)


def canonical_name(name: str) -> str:
    """The registry name of ``name``, itself a registry name or a label in any case (``IQL+IR``,
    ``iql_ir`` and ``Iql_Ir`` are all ``iql_ir``)."""
    for known, spec in ALGORITHMS.items():
        if name.lower() in (known.lower(), spec.label.lower()):
            return known
    raise ValueError(f"unknown algorithm {name!r}; known: {', '.join(ALGORITHMS)}")


def get_algorithm(name: str) -> AlgorithmSpec:
    """The entry of ``name`` (a registry name or a label, see :func:`canonical_name`)."""
    return ALGORITHMS[canonical_name(name)]


def label(name: str) -> str:
    """The display label of ``name`` (``iql_ir`` -> ``IQL+IR``)."""
    return get_algorithm(name).label


def algorithm_class(class_name: str) -> type[RecurrentMultiAgentAlgorithm]:
    """The registered class called ``class_name`` (what a saved model records as ``_algorithm``)."""
    for spec in ALGORITHMS.values():
        if spec.cls.__name__ == class_name:
            return spec.cls
    raise ValueError(f"no registered algorithm class {class_name!r}")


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
    config = maze_config(vec_env) if vec_env is not None else getattr(env.unwrapped, "config", None)
    for key, value in spec.env_overrides.items():
        if getattr(config, key, None) != value:
            raise ValueError(f"{name} needs an env with {key}={value!r}: use make_env(..., algo={name!r})")
    try:
        return spec.cls(spec.policy, env, seed=seed, **{**spec.kwargs, **overrides})
    except TypeError as error:
        raise ValueError(f"{name}: bad hyper-parameters {overrides}: {error}") from error


def constructor_parameters(cls: type[BaseAlgorithm]) -> dict[str, Any]:
    """The keyword arguments ``cls`` takes over its class chain (``IQL`` passes ``**kwargs`` on),
    less ``policy`` and ``env``, with their defaults (the first class's; ``inspect.Parameter.empty``
    for none)."""
    params: dict[str, Any] = {}
    for klass in cls.__mro__:
        if "__init__" in vars(klass) and issubclass(klass, BaseAlgorithm) and klass is not BaseAlgorithm:
            for p in inspect.signature(vars(klass)["__init__"]).parameters.values():
                if p.kind is p.POSITIONAL_OR_KEYWORD and p.name not in ("self", "policy", "env"):
                    params.setdefault(p.name, p.default)
    return params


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
