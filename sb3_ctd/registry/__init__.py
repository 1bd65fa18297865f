"""The algorithm registry and what is built from it, one job a module:

- :mod:`~sb3_ctd.registry.algorithms`: the registry itself (:class:`AlgorithmSpec`,
  :func:`register_algorithm`, names, labels, colours, the experiments' rosters);
- :mod:`~sb3_ctd.registry.envs`: the env factory (:func:`make_env`, :func:`resolve_env_id`,
  :func:`env_kwargs_for`);
- :mod:`~sb3_ctd.registry.models`: the model factory and the hyper-parameter introspection
  (:func:`make_model`, :func:`check_hyperparameters`, :func:`hyperparameters`, ...);
- :mod:`~sb3_ctd.registry.loader`: :func:`load_model`.

Every name stays importable from ``sb3_ctd.registry``, where 0.1.0 had them all.
"""

from sb3_ctd.registry.algorithms import (
    ALGORITHMS,
    ROSTERS,
    AlgorithmSpec,
    algorithm_class,
    canonical_name,
    colours,
    get_algorithm,
    label,
    register_algorithm,
    roster,
    unregister_algorithm,
)
from sb3_ctd.registry.envs import env_kwargs_for, make_env, resolve_env_id
from sb3_ctd.registry.loader import load_model
from sb3_ctd.registry.models import check_hyperparameters, constructor_parameters, hyperparameters, make_model

__all__ = [
    "ALGORITHMS",
    "ROSTERS",
    "AlgorithmSpec",
    "algorithm_class",
    "canonical_name",
    "check_hyperparameters",
    "colours",
    "constructor_parameters",
    "env_kwargs_for",
    "get_algorithm",
    "hyperparameters",
    "label",
    "load_model",
    "make_env",
    "make_model",
    "register_algorithm",
    "resolve_env_id",
    "roster",
    "unregister_algorithm",
]
