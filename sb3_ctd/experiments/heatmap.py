"""The paper's MI heat map (its figure of SPBMaze and MPBMaze): MI reward per sender cell.

For each sender cell the value is the largest MI reward (bits, uniform ``p(a)``) over the
receiver's cells, from :func:`sb3_ctd.maze.mi.mi_heatmap`. Walls are drawn in the wall colour, the
sender's start is outlined green, functional booths cyan (costly ones purple, as in the paper) and
decoys dotted blue; the legend names each. The noise-0.5 booth
shows the exact 0.45 bits; the paper prints 0.59 there, which no exact drop model gives.

``sb3-ctd experiment heatmap --out outputs/heatmap`` (or ``python -m sb3_ctd.experiments.heatmap``)
writes ``mi_heatmap.png`` and the raw arrays in ``mi_heatmap.json`` (``null`` for walls).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from sb3_ctd import __version__
from sb3_ctd.maze.config import Cell, PBMazeConfig
from sb3_ctd.maze.mi import mi_heatmap

_WALL_COLOUR = "#3c3c3c"
_START_COLOUR = "#2ca02c"
_COSTLY_COLOUR = "#9b30d0"
_BOOTH_COLOUR = "#00a6c8"
_DECOY_COLOUR = "#4a6fa5"
_CMAP = "YlOrRd"
_CELL_INCHES = 0.75


def paper_configs(noise: float = 0.5) -> dict[str, PBMazeConfig]:
    """The two mazes of the paper's figure; ``noise`` is MPBMaze's noisy booth."""
    return {
        "SPBMaze": PBMazeConfig.spbmaze(),
        f"MPBMaze (noise {noise:g})": PBMazeConfig.mpbmaze(noise=noise),
    }


def _outline(ax: Axes, cell: tuple[int, int], colour: str, linestyle: str = "-") -> None:
    x, y = cell
    inset = 0.07
    ax.add_patch(
        Rectangle(
            (x - 0.5 + inset, y - 0.5 + inset),
            1 - 2 * inset,
            1 - 2 * inset,
            fill=False,
            ec=colour,
            lw=3,
            ls=linestyle,
        )
    )


def _legend_handles(configs) -> list[Rectangle]:
    """One legend entry per kind of cell the panels mark (costly booths and decoys only if drawn)."""
    booths = [b for cfg in configs for b in cfg.booths]
    decoys = any(cfg.decoys and not cfg.reinit_decoys for cfg in configs)
    entries: list[tuple[str, dict[str, Any]] | None] = [
        ("sender start", {"ec": _START_COLOUR}),
        ("functional booth", {"ec": _BOOTH_COLOUR}) if any(b.cost == 0 for b in booths) else None,
        ("costly booth", {"ec": _COSTLY_COLOUR}) if any(b.cost > 0 for b in booths) else None,
        ("decoy booth", {"ec": _DECOY_COLOUR, "ls": ":"}) if decoys else None,
    ]
    handles = [
        Rectangle((0, 0), 1, 1, fill=False, lw=2.5, label=label, **kw) for label, kw in filter(None, entries)
    ]
    return [*handles, Rectangle((0, 0), 1, 1, fc=_WALL_COLOUR, label="wall")]


def plot_heatmaps(
    configs: dict[str, PBMazeConfig],
    path: str | Path,
    *,
    command: str | None = None,
    title: str | None = None,
    maps: dict[str, np.ndarray] | None = None,
) -> Path:
    """Draw one heat-map panel per maze into ``path`` (PNG) and the arrays next to it (``.json``).

    All panels share one colour scale, so booths of different capacity compare at a glance. The
    figure is drawn on matplotlib's Agg canvas directly (no pyplot), so no backend is changed.

    :param command: the command line to record in the JSON (the result files say how they were made).
    :param title: the figure's title (default: what it shows).
    :param maps: the values to draw per panel (default: each maze's exact MI heat map,
        :func:`~sb3_ctd.maze.mi.mi_heatmap`), e.g. a learned estimate beside the exact one.
    :return: the path of the PNG.
    """
    start = time.perf_counter()
    if not configs:
        raise ValueError("configs must name at least one maze")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    maps = {name: mi_heatmap(cfg) for name, cfg in configs.items()} if maps is None else maps
    vmax = max(float(np.nanmax(m)) for m in maps.values()) or 1.0

    widths = [cfg.sender_length for cfg in configs.values()]
    size = (_CELL_INCHES * sum(widths) + 0.8 * len(configs) + 1.2, _CELL_INCHES * 3 + 1.5)
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(configs), gridspec_kw={"width_ratios": widths}, squeeze=False)
    cmap = matplotlib.colormaps[_CMAP].with_extremes(bad=_WALL_COLOUR)
    image = None
    for ax, (name, cfg) in zip(axes[0], configs.items()):
        values = maps[name]
        image = ax.imshow(np.ma.masked_invalid(values), cmap=cmap, vmin=0.0, vmax=vmax)
        for (y, x), v in np.ndenumerate(values):
            if np.isfinite(v):
                dark_cell = v > 0.6 * vmax
                ax.text(
                    x, y, f"{v:.2f}", ha="center", va="center", fontsize=11, color="w" if dark_cell else "k"
                )
        _outline(ax, cfg.sender_start, _START_COLOUR)
        for booth in cfg.booths:
            _outline(ax, booth.position, _COSTLY_COLOUR if booth.cost > 0 else _BOOTH_COLOUR)
        # without reinit_decoys the decoys are cells (PBMazeConfig checks it)
        for decoy in () if cfg.reinit_decoys else cast(tuple[Cell, ...], cfg.decoys):
            _outline(ax, decoy, _DECOY_COLOUR, linestyle=":")
        ax.set_title(name)
        ax.set_xticks(range(cfg.sender_length))
        ax.set_yticks(range(values.shape[0]))
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.tick_params(length=0)
        # cell borders, so that neighbouring walls and equal values stay readable
        ax.set_xticks(np.arange(-0.5, cfg.sender_length), minor=True)
        ax.set_yticks(np.arange(-0.5, values.shape[0]), minor=True)
        ax.grid(which="minor", color="w", lw=1)
        ax.tick_params(which="minor", length=0)
    fig.suptitle(title or "MI reward per sender cell (the largest over the receiver's cells)")
    assert image is not None  # configs is not empty
    fig.colorbar(image, ax=axes[0].tolist(), label="MI reward (bits)", shrink=0.9, pad=0.02)
    handles = _legend_handles(configs.values())
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), frameon=False)
    fig.savefig(path, dpi=150)

    mazes = {
        name: {
            "mi": [[None if np.isnan(v) else float(v) for v in row] for row in maps[name]],
            "sender_start": list(cfg.sender_start),
            "costly_booths": [list(b.position) for b in cfg.booths if b.cost > 0],
            "config": cfg.to_dict(),
        }
        for name, cfg in configs.items()
    }
    run = {
        "command": command,
        "seed": None,  # exact computation: nothing is sampled
        "version": __version__,
        "wall_time_s": round(time.perf_counter() - start, 3),
    }
    path.with_suffix(".json").write_text(json.dumps({"mazes": mazes, "run": run}, indent=1))
    return path


def main(argv: Sequence[str] | None = None) -> None:
    """Command line: ``--out DIR`` (``DIR/mi_heatmap.png`` and ``.json``), ``--noise`` of MPBMaze."""
    parser = argparse.ArgumentParser(
        prog="sb3-ctd experiment heatmap",
        description="The paper's MI heat map of SPBMaze and MPBMaze.",
    )
    parser.add_argument("--out", type=Path, default=Path("outputs/heatmap"), help="output directory")
    parser.add_argument("--noise", type=float, default=0.5, help="noise of MPBMaze's noisy booth")
    args = parser.parse_args(argv)
    if not 0.0 <= args.noise <= 1.0:
        parser.error(f"--noise must be in [0, 1], got {args.noise}")
    command = " ".join([parser.prog, *(sys.argv[1:] if argv is None else argv)])
    png = plot_heatmaps(paper_configs(args.noise), args.out / "mi_heatmap.png", command=command)
    print(f"wrote {png} and {png.with_suffix('.json')}")


if __name__ == "__main__":
    main()
