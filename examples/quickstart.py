"""Quick start: cheap talk discovery and utilization on SPBMaze in a few minutes.

    python examples/quickstart.py [--out outputs] [--seed 0] [--episodes 6000]

1. Trains CTDUL from scratch (``OUT/ctdul/``: the model, its evaluations, TensorBoard logs) and
   draws its learning curve, ``OUT/ctdul_curve.png``: CTDL until the sender hints from its booth
   while the receiver waits on its own (discovery), then IQL + DIAL until they agree on what the
   hints mean (utilization). With the defaults, seed 0 solves the maze from episode 6 100;
   running the command again resumes the run, a larger ``--episodes`` continues it.
2. Evaluates the trained policy greedily (the token -> exit table over 100 episodes) and replays
   one episode per goal, printed as text and saved as ``OUT/ctdul_episode_up.png`` /
   ``..._down.png``. A run that has not solved the maze yet (too few ``--episodes``) is reported
   as such, and the CTDUL policy shipped with the package is replayed instead.
3. Saves a random episode (``OUT/episode.png``) and the paper's MI heat map (``OUT/heatmap/``).

The shipped policy is seed 0 of ``sb3-ctd experiment ctu`` with an earlier version's CTDUL
defaults, 20 000 episodes (greedy return 1.0 from episode 4 800). To train seed 0 with this
version's defaults and export its policy::

    sb3-ctd experiment ctu --algos CTDUL --seeds 1 --episodes 20000 --out runs/ctu
    python -c "from sb3_ctd import CTDUL; model = CTDUL.load('runs/ctu/ctdul/seed_0/model.zip'); \\
        model.policy.save('ctdul_spbmaze.zip')"
"""

from __future__ import annotations

import argparse
from importlib.resources import files
from pathlib import Path

import gymnasium as gym
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

import sb3_ctd  # noqa: F401  (registers the environments)
from sb3_ctd import CTDUL, PBMazeConfig, evaluate
from sb3_ctd.analysis import interventions
from sb3_ctd.common.policies import MlpLstmPolicy
from sb3_ctd.envs.render import legend_entries, render_rgb_array
from sb3_ctd.experiments import ctu, heatmap
from sb3_ctd.experiments.runner import TrainJob
from sb3_ctd.maze.core import ACTION_NAMES, Maze
from sb3_ctd.training import train_run

#: The greedy return from which the trained policy counts as solving the maze.
SOLVED = 0.95


def play_episode(
    seed: int, policy: MlpLstmPolicy | None = None, quiet: bool = False
) -> tuple[list[np.ndarray], list[str], Maze, float]:
    """One SPBMaze episode, greedy with ``policy`` (random without one); prints each state unless
    ``quiet``, returns the frames, their captions, the maze played and the return."""
    env = gym.make("sb3_ctd/SPBMaze-v0", render_mode="ansi")
    env.action_space.seed(seed)
    obs, info = env.reset(seed=seed)
    maze = env.unwrapped
    frames, captions = [render_rgb_array(maze.maze, maze.maze_state)], [f"start, goal {info['goal']}"]
    say = (lambda *_: None) if quiet else print
    say(env.render())
    total, done, state, start = 0.0, False, None, np.ones(1, dtype=bool)
    while not done:
        if policy is None:
            action = env.action_space.sample()
        else:
            action, state = policy.predict(obs, state, start, deterministic=True)
            start = np.zeros(1, dtype=bool)
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        done = terminated or truncated
        sender, receiver = (ACTION_NAMES[a] for a in action)
        caption = f"t={len(frames)}  S:{sender}  R:{receiver}  r={reward:+.1f}"
        if info["message_delivered"]:
            caption += "  (hint heard)"
        say(caption)
        say(env.render())
        frames.append(render_rgb_array(maze.maze, maze.maze_state))
        captions.append(caption)
    ending = "terminated at an exit" if terminated else "truncated at the episode limit"
    say(f"episode {ending} after {len(frames) - 1} steps, return {total:+.2f}")
    env.close()
    return frames, captions, maze.maze, total


def train_ctdul(seed: int, episodes: int, out: Path) -> tuple[CTDUL, Path]:
    """Train (or resume) CTDUL in ``out/ctdul`` as ``sb3-ctd experiment ctu`` trains its seeds,
    and draw its curve; returns the model and the figure."""
    job = TrainJob(
        algo="ctdul",
        env_id="sb3_ctd/SPBMaze-v0",
        seed=seed,
        out=out / "ctdul",
        episodes=episodes,
        eval_freq=max(1, min(100, episodes // 5)),
        progress_freq=500,
        label="CTDUL",
    )
    train_run(job)
    model = CTDUL.load(job.out / "model.zip", device="cpu")
    switches = [] if model.switch_episode is None else [model.switch_episode]
    x, data = ctu.curves([job])
    title = f"CTDUL on SPBMaze, seed {seed}: greedy evaluations every {job.eval_freq} episodes"
    return model, ctu.plot(x, data, switches, title, out / "ctdul_curve.png")


def trained_ctdul() -> MlpLstmPolicy:
    """The CTDUL policy shipped with the package (trained on SPBMaze; see this file's docstring)."""
    return MlpLstmPolicy.load(files("sb3_ctd.data").joinpath("ctdul_spbmaze.zip"), device="cpu")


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
    parser.add_argument("--episodes", type=int, default=6000, help="CTDUL's training episodes")
    args = parser.parse_args(argv)
    print(f"1. CTDUL from scratch on SPBMaze, {args.episodes} episodes (discovery, then utilization) ...")
    model, figure = train_ctdul(args.seed, args.episodes, args.out)
    switch = model.switch_episode
    print(
        f"   switched to utilization at episode {switch}" if switch is not None else "   still in discovery"
    )
    print(f"wrote {figure}")
    print("2. The trained policy, greedy:")
    metrics = evaluate(model, gym.make("sb3_ctd/SPBMaze-v0"), n_eval_episodes=100, seed=args.seed)
    report(metrics)
    policy: MlpLstmPolicy = model.policy
    if metrics["mean_return"] < SOLVED:
        print(
            f"   not solved yet (return {metrics['mean_return']:.2f} < {SOLVED}): train longer "
            "(--episodes); replaying the CTDUL policy shipped with the package instead:"
        )
        policy = trained_ctdul()
        report(evaluate(policy, gym.make("sb3_ctd/SPBMaze-v0"), n_eval_episodes=100, seed=args.seed))
    returns = interventions(policy, PBMazeConfig.spbmaze(), n_episodes=200, seed=args.seed)
    print(
        "   is the talk real? greedy return with the channel "
        + ", ".join(f"{name} {returns[name]:.2f}" for name in ("intact", "constant", "noise", "negated"))
        + " (random guessing: 0.25)"
    )
    for goal in ("up", "down"):
        seed = next(s for s in range(args.seed, args.seed + 100) if _goal(s) == goal)
        frames, captions, maze, total = play_episode(seed, policy, quiet=goal == "down")
        path = args.out / f"ctdul_episode_{goal}.png"
        heard = any("(hint heard)" in caption for caption in captions)
        what = "the receiver waits for the hint, then takes the exit it names" if heard else "no hint is sent"
        title = f"CTDUL, goal {goal}: {what} (return {total:+.1f})"
        save_frames(frames, captions, maze, path, title=title)
        print(f"wrote {path} (return {total:+.1f})")
    frames, captions, maze, _ = play_episode(args.seed, quiet=True)
    save_frames(frames, captions, maze, args.out / "episode.png")
    print(f"wrote {args.out / 'episode.png'} (a random episode)")
    heatmap.main(["--out", str(args.out / "heatmap")])


def report(metrics: dict) -> None:
    """Print a greedy evaluation's return and its token -> exit table."""
    print(
        f"   task return {metrics['mean_return']:.2f} over {metrics['n_episodes']} episodes, hint "
        f"delivered in {metrics['delivery_fraction']:.2f} of them; last token -> exit taken:"
    )
    for key, count in metrics["token_exit"].items():
        token, exit_ = key.split("/")
        print(f"   token {token}: exit {exit_:<4} {count:3d} episodes")


def _goal(seed: int) -> str:
    """The goal an SPBMaze episode reset with ``seed`` draws."""
    return gym.make("sb3_ctd/SPBMaze-v0").reset(seed=seed)[1]["goal"]


if __name__ == "__main__":
    main()
