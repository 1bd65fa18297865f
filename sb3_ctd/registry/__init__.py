"""The algorithm registry (see :mod:`sb3_ctd.registry.algorithms`): being split into the registry,
the env factory, the model factory and the loader; every name stays importable from here."""

from sb3_ctd.registry.algorithms import (
    ALGORITHMS,
    AlgorithmSpec,
    algorithm_class,
    canonical_name,
    check_hyperparameters,
    constructor_parameters,
    env_kwargs_for,
    get_algorithm,
    hyperparameters,
    label,
    load_model,
    make_env,
    make_model,
    register_algorithm,
    resolve_env_id,
)

__all__ = [
    "ALGORITHMS",
    "AlgorithmSpec",
    "algorithm_class",
    "canonical_name",
    "check_hyperparameters",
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
]
