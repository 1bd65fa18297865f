"""Figures in the paper's style: mean over seeds with standard-error bands or error bars."""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sb3_ctd.registry import algorithms as registry  # noqa: E402

if TYPE_CHECKING:
    from matplotlib.artist import Artist


class _RegistryColours(Mapping[str, str]):
    """Label -> colour of every registered algorithm, read from the registry when asked (an
    algorithm registered later has its colour too)."""

    def __getitem__(self, label: str) -> str:
        return registry.colours()[label]

    def __iter__(self) -> Iterator[str]:
        return iter(registry.colours())

    def __len__(self) -> int:
        return len(registry.colours())


#: One colour per algorithm label, stable across figures: each registry entry's ``colour``.
COLOURS: Mapping[str, str] = _RegistryColours()


def mean_se(values: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard error over ``axis``, ignoring NaN (a seed with no value at a point)."""
    values = np.asarray(values, dtype=float)
    count = np.sum(~np.isnan(values), axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: a metric nobody reached
        mean = np.nanmean(values, axis=axis) if values.size else values
        std = np.nanstd(values, axis=axis, ddof=1) if values.shape[axis] > 1 else np.zeros_like(mean)
        se = np.where(count > 1, std / np.sqrt(np.maximum(count, 1)), 0.0)
    return mean, se


def plot_curves(
    ax: plt.Axes,
    x: np.ndarray,
    curves: Mapping[str, np.ndarray],
    ylabel: str,
    hline: float | None = None,
    hline_label: str = "",
    colours: Mapping[str, str] = COLOURS,
) -> None:
    """One mean curve per label with its standard-error band; ``curves[label]`` is ``(seeds, len(x))``,
    drawn in ``colours[label]`` (default: the algorithm's, from the registry).

    The reference line ``hline`` is drawn dashed and beneath the curves, and earlier labels above
    later ones, so that the first curve (CTDL) stays visible where it meets the optimal line or a
    baseline.
    """
    if hline is not None:
        ax.axhline(hline, color="k", lw=1.2, ls="--", alpha=0.8, zorder=1, label=hline_label or None)
    for i, (label, values) in enumerate(curves.items()):
        mean, se = mean_se(values)
        colour = colours.get(label)
        above = 3 + len(curves) - i
        ax.plot(x[: len(mean)], mean, label=label, color=colour, lw=1.8, zorder=above)
        ax.fill_between(x[: len(mean)], mean - se, mean + se, color=colour, alpha=0.2, lw=0, zorder=2)
    ax.set_xlabel("training episodes")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)


def plot_bars(
    ax: plt.Axes,
    groups: Sequence[str],
    series: Mapping[str, np.ndarray],
    ylabel: str,
    colours: Mapping[str, str] = COLOURS,
) -> float:
    """Grouped bars: ``series[label]`` is ``(seeds, len(groups))``; bar = mean, error bar = s.e.,
    in ``colours[label]`` (default: the algorithm's, from the registry).

    :return: the top of the highest error bar, so that a caller setting the y limit cuts none.
    """
    width = 0.8 / max(len(series), 1)
    positions = np.arange(len(groups))
    top = 0.0
    for i, (label, values) in enumerate(series.items()):
        mean, se = mean_se(values)
        offset = (i - (len(series) - 1) / 2) * width
        ax.bar(positions + offset, mean, width, yerr=se, capsize=2, label=label, color=colours.get(label))
        top = max(top, float(np.nanmax(mean + se, initial=0.0)))
    ax.set_xticks(positions)
    ax.set_xticklabels(groups, rotation=0)
    ax.set_ylabel(ylabel)
    ax.grid(axis="y", alpha=0.3)
    return top


def legend_below(fig: plt.Figure, axes: Iterable[plt.Axes]) -> None:
    """One legend for the whole figure, under the panels, where it covers no data.

    Entries are gathered from every panel (each label once, in order of appearance). The figure
    must use the constrained layout, which makes room for it.
    """
    entries: dict[str, Artist] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            entries.setdefault(label, handle)
    fig.legend(entries.values(), entries.keys(), loc="outside lower center", ncols=min(len(entries), 7))


def figure(
    n_rows: int, n_columns: int, panel_size: tuple[float, float], **kwargs
) -> tuple[plt.Figure, np.ndarray]:
    """A figure of ``n_rows x n_columns`` panels (a 2-d array of axes) with the constrained layout,
    so that titles, labels and a :func:`legend_below` never overlap."""
    width, height = panel_size
    return plt.subplots(
        n_rows,
        n_columns,
        figsize=(width * n_columns, height * n_rows),
        squeeze=False,
        layout="constrained",
        **kwargs,
    )


def save(fig: plt.Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return path
