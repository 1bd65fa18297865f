"""Loading CTDUL models saved by version 0.1 (before the channel protocol; see CHANGELOG.md)."""

from __future__ import annotations

import warnings
from typing import Any

#: Options of version 0.1 that this version no longer has, with the value that behaves as this
#: version does: a saved model with another value was trained differently and is refused.
REMOVED_OPTIONS: dict[str, Any] = {
    "bonus_at_exit": False,
    "early_delivery": True,
    "utilization_beta": 0.0,
    "utilization_mi_agents": "both",
    "final_learning_rate": None,
    "alpha": 0.0,
    "temperature": 0.1,
    "iql_n_steps": 20,
    "mirror_exits": False,
    "utilization_gradient_steps": None,
}

#: The options of version 0.1 that ``discovery_exploration`` holds, in its order.
_DISCOVERY_EPS = ("discovery_initial_eps", "discovery_final_eps", "discovery_eps_decay")




def upgrade_saved_ctdul(saved: dict[str, Any]) -> None:
    """Read the attributes of a CTDUL saved by version 0.1 (``saved``: the model's ``__dict__``
    as SB3's ``load`` restored it) into this version's, in place. A model trained as this version
    trains keeps loading; one trained with an option this version no longer has is refused by name.
    """
    if "iql_n_steps" in saved or "bonus_from_fastest" in saved:  # saved before the listener bonus
        saved["listener_bonus"] = 0.0
    for name, value in REMOVED_OPTIONS.items():
        if name in saved and saved[name] != value:
            raise ValueError(
                f"this model was trained with {name}={saved[name]!r}, an option this "
                f"version of CTDUL no longer has (it behaves as {name}={value!r}): load it with "
                "the sb3-ctd version that saved it"
            )
    if "iql_n_steps" in saved and saved.get("iql_lambda") is None:  # 20-step targets: lambda 1
        saved["iql_lambda"] = 1.0
    for name in ("iql_n_steps", "utilization_gradient_steps"):
        saved.pop(name, None)
    if saved.pop("bonus_from_fastest", True) is False:
        warnings.warn(
            "this model was trained with bonus_from_fastest=False (the delivery bonus counted from "
            "the episode's start); this version pays a one-shot bonus on the first step of high MI: "
            "the model plays as it was saved, and further training pays this version's bonus",
            UserWarning,
            stacklevel=2,
        )
    if all(name in saved for name in _DISCOVERY_EPS):
        initial, final, decay = (saved.pop(name) for name in _DISCOVERY_EPS)
        saved["discovery_exploration"] = (initial, final, decay) if max(initial, final) > 0 else None
    if "dial" in saved:  # 0.1's dial=False was the CTDL + IQL ablation
        saved["utilization"] = "dial" if saved.pop("dial") else "iql"
    for name in ("dial_buffer_size", "dial_batch_size"):
        saved.pop(name, None)
