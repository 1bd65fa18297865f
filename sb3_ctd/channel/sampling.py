"""Draws from explicit distributions, with a Generator or with given uniforms (inverse CDF, so the
same uniforms give the same draws: the belief's tests and the learners share one sampler)."""

from __future__ import annotations

import numpy as np

#: A Generator, or uniforms in [0, 1) of the draw's shape.
RngLike = np.random.Generator | np.ndarray


def uniforms(rng: RngLike, shape: tuple[int, ...]) -> np.ndarray:
    """Uniforms in [0, 1) of ``shape``: drawn from a Generator, or the given ones checked."""
    if isinstance(rng, np.random.Generator):
        return rng.random(shape)
    u = np.asarray(rng, dtype=float)
    if u.shape != shape:
        raise ValueError(f"expected uniforms of shape {shape}, got {u.shape}")
    return u


def sample_categorical(probs: np.ndarray, rng: RngLike) -> np.ndarray:
    """Index drawn from each row of ``probs [..., n]`` (rows need not be normalised).

    :param rng: a Generator, or uniforms in [0, 1) of shape ``probs.shape[:-1]`` (inverse CDF, so the
        same uniforms give the same draws). Zero-probability entries are never drawn.
    """
    probs = np.asarray(probs, dtype=float)
    u = uniforms(rng, probs.shape[:-1])
    cdf = np.cumsum(probs, axis=-1)
    if np.any(cdf[..., -1] <= 0.0):
        raise ValueError("cannot sample from a row with no probability mass")
    idx = (cdf <= (u * cdf[..., -1])[..., None]).sum(axis=-1)
    return np.minimum(idx, probs.shape[-1] - 1)
