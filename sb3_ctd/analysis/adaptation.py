"""How fast a trained pair adapts when the meaning of its channel changes, against learning anew.

The maze's exits are swapped as the agents see it (:class:`~sb3_ctd.envs.interventions.SwappedExits`):
a solved pair then scores about -0.5. Training goes on from the solved model, and, as the
reference, a new model of the same algorithm learns the swapped maze from scratch; each stops at
the first greedy evaluation at or above the threshold.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from stable_baselines3.common.callbacks import (
    CallbackList,
    StopTrainingOnMaxEpisodes,
    StopTrainingOnRewardThreshold,
)
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecMonitor

from sb3_ctd.common.base import RecurrentMultiAgentAlgorithm
from sb3_ctd.common.callbacks import CTDEvalCallback
from sb3_ctd.common.evaluation import evaluate
from sb3_ctd.envs.interventions import SwappedExits
from sb3_ctd.envs.pbmaze import PBMazeEnv
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.registry import load_model, make_model


def swapped_env(config: PBMazeConfig, n_envs: int, seed: int) -> VecEnv:
    """A monitored VecEnv of ``n_envs`` mazes with swapped exits, seeded with ``seed``."""
    env = VecMonitor(DummyVecEnv([lambda: SwappedExits(PBMazeEnv(config)) for _ in range(n_envs)]))
    env.seed(seed)
    return env


def episodes_to_threshold(
    model: RecurrentMultiAgentAlgorithm,
    eval_env: VecEnv,
    threshold: float = 0.9,
    max_episodes: int = 20_000,
    eval_freq: int = 100,
    n_eval_episodes: int = 100,
    seed: int = 0,
    log_path: str | Path | None = None,
) -> int | None:
    """Train ``model`` on its env until a greedy evaluation (every ``eval_freq`` episodes, on
    ``eval_env`` re-seeded with ``seed``) reaches ``threshold``: the episodes it took, or None
    within ``max_episodes``. ``log_path``: a CSV of the evaluations (:class:`CTDEvalCallback`'s)."""
    assert model.env is not None
    evaluator = CTDEvalCallback(
        eval_env,
        eval_freq,
        n_eval_episodes,
        log_path=log_path,
        seed=seed,
        callback_after_eval=StopTrainingOnRewardThreshold(threshold),
    )
    # SB3 counts max_episodes per env
    stop = StopTrainingOnMaxEpisodes(max(1, max_episodes // model.env.num_envs))
    model.learn(10**12, callback=CallbackList([evaluator, stop]), reset_num_timesteps=False)
    return evaluator.n_episodes if evaluator.best_mean_reward >= threshold else None


@dataclass(frozen=True)
class Adaptation:
    """Episodes to the threshold on the swapped maze: from the trained model and from scratch
    (None: not within the budget), and the trained model's greedy return there before training."""

    from_trained: int | None
    from_scratch: int | None
    return_before: float


def adaptation(
    model_path: str | Path,
    config: PBMazeConfig,
    algo: str = "ctdul",
    seed: int = 0,
    n_envs: int = 8,
    threshold: float = 0.9,
    max_episodes: int = 20_000,
    eval_freq: int = 100,
    n_eval_episodes: int = 100,
    log_dir: str | Path | None = None,
) -> Adaptation:
    """Continue training the model saved at ``model_path`` on ``config`` with swapped exits, and
    train a new ``algo`` model (registry name, its defaults) there from scratch, seed ``seed``.
    ``log_dir``: the evaluations of both as ``adaptation_trained.csv`` and ``adaptation_scratch.csv``."""
    eval_env = swapped_env(config, min(n_eval_episodes, 10), seed + 1)
    trained = load_model(model_path, env=swapped_env(config, n_envs, seed))
    before = evaluate(trained, eval_env, n_eval_episodes, seed=seed)["mean_return"]
    scratch = make_model(algo, swapped_env(config, n_envs, seed), seed=seed)
    logs: tuple[Path | None, Path | None] = (None, None)
    if log_dir is not None:
        Path(log_dir).mkdir(parents=True, exist_ok=True)
        logs = (Path(log_dir) / "adaptation_trained.csv", Path(log_dir) / "adaptation_scratch.csv")
    from_trained, from_scratch = (
        episodes_to_threshold(model, eval_env, threshold, max_episodes, eval_freq, n_eval_episodes, seed, log)
        for model, log in zip((trained, scratch), logs)
    )
    return Adaptation(from_trained, from_scratch, float(before))
