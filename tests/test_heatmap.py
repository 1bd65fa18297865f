"""The MI heat-map figure: PNG + JSON from plot_heatmaps and from the command line."""

from __future__ import annotations

import json
import runpy
import subprocess
import sys
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from sb3_ctd.experiments.heatmap import main, paper_configs, plot_heatmaps
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.mi import mi_heatmap


def test_plot_heatmaps_writes_the_png_and_the_raw_arrays(tmp_path):
    configs = paper_configs(noise=0.5)
    png = plot_heatmaps(configs, tmp_path / "sub" / "figure.png", command="test")
    assert png == tmp_path / "sub" / "figure.png"
    image = matplotlib.image.imread(png)
    assert image.ndim == 3 and image.shape[1] > 2 * image.shape[0]  # panels side by side
    assert image[..., :3].std() > 0.1  # not a blank canvas
    data = json.loads(png.with_suffix(".json").read_text())
    assert list(data["mazes"]) == list(configs)
    assert data["run"]["command"] == "test" and data["run"]["seed"] is None and data["run"]["version"]
    for name, cfg in configs.items():
        saved = np.array(data["mazes"][name]["mi"], dtype=float)  # null -> nan
        np.testing.assert_array_equal(saved, mi_heatmap(cfg))
        assert data["mazes"][name]["sender_start"] == list(cfg.sender_start)
        assert PBMazeConfig.from_dict(data["mazes"][name]["config"]) == cfg
    spb, mpb = (data["mazes"][name] for name in configs)
    assert spb["costly_booths"] == [] and mpb["costly_booths"] == [[4, 1]]
    assert spb["mi"][0][1] is None and spb["mi"][0][0] == 0.0  # a wall, a decoy


def test_plot_heatmaps_needs_a_maze(tmp_path):
    with pytest.raises(ValueError, match="configs"):
        plot_heatmaps({}, tmp_path / "x.png")


def test_main_writes_both_files_with_the_requested_noise(tmp_path, capsys):
    main(["--out", str(tmp_path), "--noise", "0.3"])
    assert (tmp_path / "mi_heatmap.png").stat().st_size > 10_000
    data = json.loads((tmp_path / "mi_heatmap.json").read_text())
    mpb = data["mazes"]["MPBMaze (noise 0.3)"]["mi"]
    assert mpb[0][3] == pytest.approx(0.6701, abs=1e-4)
    assert "--noise 0.3" in data["run"]["command"] and "mi_heatmap.png" in capsys.readouterr().out


def test_main_rejects_a_bad_noise(tmp_path):
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path), "--noise", "1.5"])


def test_runs_as_a_module(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "sb3_ctd.experiments.heatmap", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        check=True,
    )
    assert (tmp_path / "mi_heatmap.png").exists() and "wrote" in out.stdout


def test_quickstart_example_trains_ctdul_replays_a_solved_policy_and_draws_the_heat_map(tmp_path, capsys):
    """16 episodes do not solve the maze: the example says so and replays the shipped policy, which
    solves it (return 1.00 on 100 greedy episodes, the hint heard in the replayed episodes)."""
    example = runpy.run_path(str(Path(__file__).parents[1] / "examples" / "quickstart.py"))
    example["main"](["--out", str(tmp_path), "--seed", "1", "--episodes", "16"])
    printed = capsys.readouterr().out
    assert "still in discovery" in printed and "not solved yet" in printed
    assert "task return 1.00 over 100 episodes" in printed
    assert "(hint heard)" in printed and "return +1.0" in printed
    # the shipped policy listens: random guessing once the channel is constant, -0.5 once negated
    assert "intact 1.00, constant 0.25" in printed and "negated -0.50" in printed
    assert (tmp_path / "ctdul" / "model.zip").exists()
    assert matplotlib.image.imread(tmp_path / "ctdul_curve.png").shape[0] > 200
    for goal in ("up", "down"):
        assert matplotlib.image.imread(tmp_path / f"ctdul_episode_{goal}.png").shape[0] > 200
    frames = matplotlib.image.imread(tmp_path / "episode.png")
    assert frames.shape[0] > 200 and frames.shape[1] > 200
    assert (tmp_path / "heatmap" / "mi_heatmap.png").exists() and (
        tmp_path / "heatmap" / "mi_heatmap.json"
    ).exists()
