"""PPO on SPBMaze with the paper's MI reward: both agents learn to meet at the phone booths.

    python examples/mi_shaping_ppo.py [--timesteps 6000] [--seed 0]

The central env (both agents, ``Dict`` observations, ``MultiDiscrete([7, 7])`` actions) is wrapped
in :class:`~sb3_ctd.MIRewardWrapper`, which adds ``beta * I(A^1; O^2)`` to the team reward: it is
non-zero only where the sender's hints can reach the receiver, so it pays for discovering the
channel. The script prints how many steps per episode the greedy policy spends on the live channel
before and after training.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import BaseAlgorithm

import sb3_ctd  # noqa: F401  (registers the environments)
from sb3_ctd import MIRewardWrapper


def live_steps(model: BaseAlgorithm, env: gym.Env, episodes: int = 10) -> float:
    """Mean steps per episode on a live channel (sender on the booth, receiver on its booth)."""
    counts = []
    for i in range(episodes):
        obs, _ = env.reset(seed=1000 + i)
        done, count = False, 0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            count += info["channel_live"]
            done = terminated or truncated
        counts.append(count)
    return float(np.mean(counts))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--timesteps", type=int, default=6_000)
    parser.add_argument("--beta", type=float, default=2.0, help="weight of the MI reward")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    env = MIRewardWrapper(gym.make("sb3_ctd/SPBMaze-v0"), beta=args.beta)
    model = PPO(
        "MultiInputPolicy", env, n_steps=1024, batch_size=256, ent_coef=0.01, seed=args.seed, verbose=0
    )
    before = live_steps(model, env)
    model.learn(total_timesteps=args.timesteps)
    after = live_steps(model, env)
    limit = env.unwrapped.config.episode_limit
    print(
        f"greedy steps on the live channel per episode (of {limit}): {before:.1f} before, {after:.1f} after"
    )


if __name__ == "__main__":
    main()
