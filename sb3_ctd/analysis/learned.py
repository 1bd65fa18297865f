"""How far a model's learned components are from PBMaze's exact ones, as scalars a training run
records with each evaluation (``eval.csv``: the curves of the learned components over training)."""

from __future__ import annotations

from typing import Any

from sb3_ctd.analysis.belief_error import belief_error
from sb3_ctd.analysis.mi_error import mi_error
from sb3_ctd.maze.config import PBMazeConfig

#: Greedy episodes over which an evaluation measures a learned belief.
BELIEF_ERROR_EPISODES = 20


def learned_component_errors(model: Any, seed: int = 0) -> dict[str, float]:
    """For a PBMaze model that learns its MI source or its belief, how far each is from the exact
    one: ``learned_mi_max_abs_bits`` (:func:`~sb3_ctd.analysis.mi_error.mi_error`'s largest error
    on the heat map) and ``learned_belief_mean_tv`` (:func:`~sb3_ctd.analysis.belief_error.belief_error`
    over :data:`BELIEF_ERROR_EPISODES` greedy episodes); nothing for other models."""
    if not isinstance(getattr(model, "env_identity", None), PBMazeConfig):
        return {}
    errors: dict[str, float] = {}
    if getattr(model, "mi_model", None) is not None:
        errors["learned_mi_max_abs_bits"] = mi_error(model)["max_abs_bits"]
    if getattr(model, "belief_model", None) is not None:
        errors["learned_belief_mean_tv"] = belief_error(model, BELIEF_ERROR_EPISODES, seed=seed)["mean_tv"]
    return errors
