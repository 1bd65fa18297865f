"""The figures on synthetic data: each is written, says what it shows, and nothing in it overlaps.

The experiment figures are drawn from small made-up arrays (no training); the figure is caught on
its way to ``plotting.save`` so that its legend, titles and limits can be read.
"""

from __future__ import annotations

import runpy
from pathlib import Path

import matplotlib.colors
import matplotlib.container
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg

from sb3_ctd.envs.render import legend_entries, render_rgb_array
from sb3_ctd.experiments import booths, ctd, heatmap, plotting, policy_at_booth
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import GOAL_DOWN, GOAL_UP, Maze

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
BOOTHS = ["perfect", "costly", "noisy"]


@pytest.fixture
def caught(monkeypatch) -> list:
    """The figures passed to ``plotting.save``."""
    figures = []
    save = plotting.save

    def catch(fig, path):
        figures.append(fig)
        return save(fig, path)

    monkeypatch.setattr(plotting, "save", catch)
    return figures


def is_png(path: Path) -> bool:
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def legend_labels(fig) -> list[str]:
    return [t.get_text() for legend in fig.legends for t in legend.get_texts()]


def drawn(fig):
    """A renderer of ``fig`` drawn again on an Agg canvas (saving closed its own)."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return canvas.get_renderer()


def extents(renderer, artists) -> list:
    return [a.get_window_extent(renderer) for a in artists if a.get_text()]


def assert_no_overlap(boxes) -> None:
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            assert not a.overlaps(b), (a, b)


def assert_legend_covers_no_panel(fig, renderer) -> None:
    legend = fig.legends[0].get_window_extent(renderer)
    for ax in fig.axes:
        assert not legend.overlaps(ax.get_window_extent(renderer))


def ctd_data(n_seeds: int = 3, n: int = 12) -> tuple[np.ndarray, dict]:
    rng = np.random.default_rng(0)
    x = np.linspace(100, 1200, n)
    found = np.minimum(np.arange(n), 3) / 3  # CTDL reaches the optimal 3 steps after 3 evaluations
    data = {
        "CTDL": {
            "steps_to_booth": np.tile(20 - 17 * found, (n_seeds, 1)),
            "channel_live_fraction": np.tile(0.9 * found, (n_seeds, 1)),
            "hint_probability": np.tile(0.66 * found, (n_seeds, 1)),
        },
        "IQL": {
            "steps_to_booth": rng.uniform(10, 20, (n_seeds, n)),
            "channel_live_fraction": np.zeros((n_seeds, n)),
            "hint_probability": np.full((n_seeds, n), np.nan),
        },
    }
    return x, data


def test_ctd_figure_shows_mean_and_se_with_ctdl_above_the_optimal_line(tmp_path, caught):
    x, data = ctd_data()
    path = ctd.plot(x, data, 3, tmp_path / "ctd.png")
    assert is_png(path)
    (fig,) = caught
    assert legend_labels(fig) == ["optimal", "CTDL", "IQL"]
    assert_legend_covers_no_panel(fig, drawn(fig))
    ax = fig.axes[0]
    lines = {line.get_label(): line for line in ax.get_lines()}
    assert lines["CTDL"].get_zorder() > lines["optimal"].get_zorder()  # not hidden under it
    assert lines["CTDL"].get_zorder() > lines["IQL"].get_zorder()
    assert lines["optimal"].get_linestyle() == "--"
    # one mean line per algorithm (not one per seed) and its standard-error band
    assert len(lines) == 3 and len(ax.collections) == 2
    np.testing.assert_allclose(lines["IQL"].get_ydata(), data["IQL"]["steps_to_booth"].mean(axis=0))
    assert "3 seeds" in fig._suptitle.get_text()
    ctd.plot(x, data, 3, tmp_path / "smoke.png", title="smoke run")
    assert caught[-1]._suptitle.get_text() == "smoke run"


def booth_series(top: float = 19.5, se: float = 1.0) -> dict:
    """Final visits per noise and reward; IR's noisy-booth bar reaches past the episode limit."""
    ir = np.array([[0, 0, top - se], [0, 0, top + se]], dtype=float)
    mi = np.array([[12, 3, 5], [8, 1, 3]], dtype=float)
    task = np.array([[0, 0, 2], [0, 0, 1]], dtype=float)
    return {noise: {"task": task, "IR": ir, "MI": mi} for noise in (0.1, 0.3, 0.5)}


def test_booth_bars_cut_no_error_bar_and_their_texts_do_not_overlap(tmp_path, caught):
    path = booths.plot_booth_bars(booth_series(), BOOTHS, tmp_path / "booths.png")
    assert is_png(path)
    (fig,) = caught
    assert legend_labels(fig) == ["task", "IR", "MI"]
    renderer = drawn(fig)
    assert_legend_covers_no_panel(fig, renderer)
    top = 19.5 + 1.0 / np.sqrt(2)  # mean + standard error of the IR bar
    assert all(ax.get_ylim()[1] >= top for ax in fig.axes)
    assert [ax.get_ylabel() for ax in fig.axes] == ["steps per episode on the booth", "", ""]
    texts = [fig._suptitle, *(ax.title for ax in fig.axes)]
    assert_no_overlap(extents(renderer, texts))
    booths.plot_booth_bars(booth_series(), BOOTHS, tmp_path / "smoke.png", title="smoke run")
    assert caught[-1]._suptitle.get_text() == "smoke run"


def test_booth_curves_share_one_legend_under_the_panels(tmp_path, caught):
    x = np.arange(1, 6) * 100.0
    visits = np.random.default_rng(0).uniform(0, 20, (2, len(x), len(BOOTHS)))
    curves = {noise: {r: (x, visits) for r in ("task", "IR", "MI")} for noise in (0.1, 0.5)}
    path = booths.plot_visit_curves(curves, BOOTHS, tmp_path / "curves.png", title="smoke run")
    assert is_png(path)
    (fig,) = caught
    assert legend_labels(fig) == ["task", "IR", "MI"] and fig._suptitle.get_text() == "smoke run"
    renderer = drawn(fig)
    assert_legend_covers_no_panel(fig, renderer)
    assert len(fig.axes) == 6
    assert_no_overlap(extents(renderer, [fig._suptitle, *(ax.title for ax in fig.axes)]))


def test_policy_figure_keeps_its_legend_off_the_bars(tmp_path, caught):
    rng = np.random.default_rng(0)
    series = {label: rng.dirichlet(np.ones(7), size=3) for label in ("CTDL", "IQL", "OBL+IR")}
    path = policy_at_booth.plot_policy(series, tmp_path / "policy.png", title="smoke run")
    assert is_png(path)
    (fig,) = caught
    assert legend_labels(fig) == ["uniform", "1/3 (MI maximum)", "CTDL", "IQL", "OBL+IR"]
    assert_legend_covers_no_panel(fig, drawn(fig))
    means, ses = zip(*(plotting.mean_se(v) for v in series.values()))
    assert fig.axes[0].get_ylim()[1] >= max(float(np.max(m + s)) for m, s in zip(means, ses))


def test_heat_map_legend_names_every_kind_of_marked_cell(tmp_path):
    configs = heatmap.paper_configs(0.5)
    labels = [h.get_label() for h in heatmap._legend_handles(configs.values())]
    assert labels == ["sender start", "functional booth", "costly booth", "decoy booth", "wall"]
    spb_only = [h.get_label() for h in heatmap._legend_handles([PBMazeConfig.spbmaze(decoys=())])]
    assert spb_only == ["sender start", "functional booth", "wall"]  # only what is drawn
    path = heatmap.plot_heatmaps(configs, tmp_path / "mi.png", title="smoke run")
    assert is_png(path)


def test_episode_frames_colour_the_goal_exit_and_the_strip_has_a_legend(tmp_path):
    maze = Maze.from_config(PBMazeConfig.spbmaze())
    colours = {label: rgb for label, _, rgb in legend_entries(maze)}
    cell = 24
    exit_x = (maze.config.sender_length + 1 + maze.config.receiver_length) * cell + cell // 2
    for goal, (correct_y, wrong_y) in ((GOAL_UP, (0, 2)), (GOAL_DOWN, (2, 0))):
        image = render_rgb_array(maze, maze.reset_state(np.array(goal)), cell_px=cell)
        assert tuple(image[correct_y * cell + cell // 2, exit_x]) == colours["exit of the goal (correct)"]
        assert tuple(image[wrong_y * cell + cell // 2, exit_x]) == colours["other exit (wrong)"]
    example = runpy.run_path(str(EXAMPLES / "quickstart.py"))
    frames, captions, played, _ = example["play_episode"](0)
    fig = example["save_frames"](frames, captions, played, tmp_path / "episode.png", title="smoke run")
    assert is_png(tmp_path / "episode.png") and fig._suptitle.get_text() == "smoke run"
    labels = legend_labels(fig)
    assert {"sender", "receiver", "exit of the goal (correct)", "other exit (wrong)", "wall"} <= set(labels)
    assert "decoy booth (does nothing)" in labels and "costly booth" not in labels  # SPBMaze has none
    mpb = [label for label, *_ in legend_entries(Maze.from_config(PBMazeConfig.mpbmaze()))]
    assert "costly booth" in mpb and "decoy booth (does nothing)" not in mpb


def test_every_algorithm_has_its_own_colour():
    """Curves of different algorithms never share a colour (a missing label would fall back on
    matplotlib's cycle, whose first colour is IQL's)."""
    from sb3_ctd import registry
    from sb3_ctd.experiments.plotting import COLOURS

    labels = [registry.label(name) for name in registry.ALGORITHMS]
    assert set(labels) == set(COLOURS)  # the registry's entries, each in its entry's colour
    assert all(COLOURS[spec.label] == spec.colour for spec in registry.ALGORITHMS.values())
    assert len({COLOURS[label] for label in labels}) == len(labels)
    assert booths.REWARD_COLOURS == {"task": "#7f7f7f", "IR": "#2ca02c", "MI": "#d62728"}  # booths.toml


def test_the_booth_figures_draw_each_reward_in_its_presets_colour(tmp_path, caught):
    booths.plot_booth_bars(booth_series(), BOOTHS, tmp_path / "booths.png")
    (fig,) = caught
    bars = [c for ax in fig.axes for c in ax.containers if isinstance(c, matplotlib.container.BarContainer)]
    assert len(bars) == 3 * 3  # three rewards on each of three panels
    for container in bars:
        colour = matplotlib.colors.to_hex(container.patches[0].get_facecolor())
        assert colour == booths.REWARD_COLOURS[container.get_label()]
