"""Clear errors for bad hyper-parameters, raised in the constructor before anything is built."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def check_probability(**values: float) -> None:
    """A clear error for a probability-like hyper-parameter outside [0, 1]."""
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")


def check_non_negative(**values: float) -> None:
    """A clear error for a coefficient that must be finite and >= 0."""
    for name, value in values.items():
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not np.isfinite(value)
            or value < 0
        ):
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


def check_positive(**values: float) -> None:
    """A clear error for a size or count that must be > 0."""
    for name, value in values.items():
        if value <= 0:
            raise ValueError(f"{name} must be > 0, got {value}")


def check_n_threads(n_threads: int | None) -> None:
    """``n_threads`` is a positive int (torch's intra-op threads) or None (torch's own setting)."""
    if n_threads is not None and (
        isinstance(n_threads, bool) or not isinstance(n_threads, int) or n_threads < 1
    ):
        raise ValueError(f"n_threads must be a positive int or None, got {n_threads!r}")


def episodes_of(train_freq: int | tuple[int, str]) -> int:
    """``train_freq`` as a number of episodes: these learners update on whole episodes only."""
    if isinstance(train_freq, tuple | list):
        if len(train_freq) != 2 or train_freq[1] != "episode":
            raise ValueError(f"train_freq must be an int or (n, 'episode'), got {train_freq!r}")
        train_freq = train_freq[0]
    if isinstance(train_freq, bool) or not isinstance(train_freq, int | np.integer) or train_freq <= 0:
        raise ValueError(f"train_freq must be a positive number of episodes, got {train_freq!r}")
    return int(train_freq)


def check_learner_arguments(
    *,
    batch_size: int,
    target_update_interval: int,
    n_steps: int,
    gradient_steps: int,
    learning_starts: int,
    temperature: float,
    gamma: float,
    exploration_initial_eps: float,
    exploration_final_eps: float,
    exploration_decay: float,
    exploration_repeat: float | None,
    max_grad_norm: float,
    learning_rate: float | Callable[[float], float],
    final_learning_rate: float | None,
    learning_rate_steps: int,
    n_threads: int | None,
) -> None:
    """The learner base's arguments (:class:`~sb3_ctd.common.base.RecurrentMultiAgentAlgorithm`),
    each refused with a clear ``ValueError`` naming it."""
    check_positive(batch_size=batch_size, target_update_interval=target_update_interval, n_steps=n_steps)
    if gradient_steps < 0 or learning_starts < 0:
        raise ValueError("gradient_steps and learning_starts must be >= 0")
    if not temperature > 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    check_probability(
        gamma=gamma,
        exploration_initial_eps=exploration_initial_eps,
        exploration_final_eps=exploration_final_eps,
    )
    check_non_negative(exploration_decay=exploration_decay, max_grad_norm=max_grad_norm)
    if final_learning_rate is not None:
        if callable(learning_rate):
            raise ValueError("final_learning_rate needs a number as learning_rate, not a schedule")
        check_positive(final_learning_rate=final_learning_rate)
        check_non_negative(learning_rate_steps=learning_rate_steps)
    if exploration_repeat is not None and not exploration_repeat > 1:
        raise ValueError(
            f"exploration_repeat must be None or a Zeta exponent > 1, got {exploration_repeat!r}"
        )
    check_n_threads(n_threads)
