"""CTDUL's constructor arguments checked, each refused in one line."""

from __future__ import annotations

from sb3_ctd.common.validation import check_non_negative, check_probability
from sb3_ctd.ctdul.utilization import UTILIZATIONS


def check_ctdul_arguments(
    *,
    switch: str,
    utilization: str,
    discovery_targets: str,
    n_discovery_episodes: int,
    switch_patience: int,
    switch_threshold: float,
    iql_lambda: float,
    delivery_bonus: float,
    listener_bonus: float,
    discovery_exploration: tuple[float, float, float] | None,
) -> tuple[float, float, float] | None:
    """A ``ValueError`` for the first bad argument; ``discovery_exploration`` as floats (or None)."""
    if switch not in ("auto", "fixed"):
        raise ValueError(f"switch must be 'auto' or 'fixed', got {switch!r}")
    if utilization not in UTILIZATIONS:
        raise ValueError(f"utilization must be one of {sorted(UTILIZATIONS)}, got {utilization!r}")
    if discovery_targets not in ("obl", "iql"):
        raise ValueError(f"discovery_targets must be 'obl' or 'iql', got {discovery_targets!r}")
    for name, value, minimum in (
        ("n_discovery_episodes", n_discovery_episodes, 0),
        ("switch_patience", switch_patience, 1),
    ):
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    check_probability(switch_threshold=switch_threshold, iql_lambda=iql_lambda)
    check_non_negative(delivery_bonus=delivery_bonus, listener_bonus=listener_bonus)
    return _discovery_exploration(discovery_exploration)


def _discovery_exploration(value: tuple[float, float, float] | None) -> tuple[float, float, float] | None:
    """``discovery_exploration`` checked: None, or (initial, final) epsilons in [0, 1] and a decay >= 0."""
    if value is None:
        return None
    if not isinstance(value, (tuple, list)) or len(value) != 3:
        raise ValueError(
            f"discovery_exploration must be None or (initial_eps, final_eps, decay), got {value!r}"
        )
    initial, final, decay = (float(v) for v in value)
    check_probability(
        **{"discovery_exploration's initial_eps": initial, "discovery_exploration's final_eps": final}
    )
    check_non_negative(**{"discovery_exploration's decay": decay})
    return initial, final, decay
