"""Quick start: play one random SPBMaze episode, picture it, and draw the paper's MI heat map.

    python examples/quickstart.py [--out outputs] [--seed 0]

Prints the episode as text, saves its frames as ``OUT/episode.png`` and writes the heat map to
``OUT/heatmap/mi_heatmap.png`` (+ ``.json``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

import sb3_ctd  # noqa: F401  (registers the environments)
from sb3_ctd.envs.core import ACTION_NAMES, Maze
from sb3_ctd.envs.render import legend_entries, render_rgb_array
from sb3_ctd.experiments import heatmap


def play_random_episode(seed: int) -> tuple[list[np.ndarray], list[str], Maze]:
    """Random joint actions until the episode ends; prints each state, returns frames, captions
    and the maze played (for the legend)."""
    env = gym.make("sb3_ctd/SPBMaze-v0", render_mode="ansi")
    env.action_space.seed(seed)
    _, info = env.reset(seed=seed)
    maze = env.unwrapped
    frames, captions = [render_rgb_array(maze.maze, maze.maze_state)], [f"start, goal {info['goal']}"]
    print(env.render())
    total, done = 0.0, False
    while not done:
        action = env.action_space.sample()
        _, reward, terminated, truncated, info = env.step(action)
        total += reward
        done = terminated or truncated
        sender, receiver = (ACTION_NAMES[a] for a in action)
        caption = f"t={len(frames)}  S:{sender}  R:{receiver}  r={reward:+.1f}"
        if info["message_delivered"]:
            caption += "  (hint heard)"
        print(caption, f"mi={info['mi']:.2f}")
        print(env.render())
        frames.append(render_rgb_array(maze.maze, maze.maze_state))
        captions.append(caption)
    ending = "terminated at an exit" if terminated else "truncated at the episode limit"
    print(f"episode {ending} after {len(frames) - 1} steps, return {total:+.2f}")
    env.close()
    return frames, captions, maze.maze


def legend_handles(maze: Maze) -> list:
    """Matplotlib handles for what the colours of the frames mean (:func:`legend_entries`)."""
    handles = []
    for label, kind, rgb in legend_entries(maze):
        colour = np.array(rgb) / 255
        if kind == "disc":
            handles.append(Line2D([], [], ls="", marker="o", ms=9, color=colour, label=label))
        elif kind == "outline":
            handles.append(Patch(fill=False, ec=colour, lw=2.5, label=label))
        else:
            handles.append(Patch(fc=colour, ec="grey", label=label))
    return handles


def save_frames(
    frames: list[np.ndarray],
    captions: list[str],
    maze: Maze,
    path: Path,
    columns: int = 4,
    title: str | None = None,
) -> Figure:
    """All frames of the episode in one PNG, in reading order, each with its step's caption, and
    a legend of the colours under them.

    :param title: the figure's title (default: what it shows).
    """
    rows = -(-len(frames) // columns)
    height, width = frames[0].shape[:2]
    scale = 3.2 / width
    size = (columns * width * scale, rows * (height * scale + 0.35) + 1.2)
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    for i, ax in enumerate(fig.subplots(rows, columns, squeeze=False).ravel()):
        ax.set_axis_off()
        if i < len(frames):
            ax.imshow(frames[i], interpolation="nearest")
            ax.set_title(captions[i], fontsize=8)
    fig.suptitle(title or "A random SPBMaze episode: sender's room (left) and receiver's room (right)")
    fig.legend(handles=legend_handles(maze), loc="outside lower center", ncols=4, fontsize=8, frameon=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return fig


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", type=Path, default=Path("outputs"), help="output directory")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    frames, captions, maze = play_random_episode(args.seed)
    save_frames(frames, captions, maze, args.out / "episode.png")
    print(f"wrote {args.out / 'episode.png'}")
    heatmap.main(["--out", str(args.out / "heatmap")])


if __name__ == "__main__":
    main()
