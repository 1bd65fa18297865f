"""PettingZoo -> SuperSuit -> SB3: both PBMaze agents trained by one shared PPO policy.

    python examples/pettingzoo_supersuit_ppo.py [--timesteps 20000] [--copies 4] [--seed 0]

:class:`~sb3_ctd.PBMazeParallelEnv` is a PettingZoo ``ParallelEnv``. SuperSuit turns it into an
SB3 ``VecEnv`` in which each agent is one env, so one policy (parameter sharing) acts for the
sender and for the receiver. SuperSuit needs every agent to have the same observation space, and
the agents' rooms differ in size, so the env is built with ``pad_observations=True`` (the shorter
observation is zero-padded). The script trains for ``--timesteps`` agent-steps and prints the
greedy team return and the steps per episode on the live channel. Without the MI reward the
agents have no reason to find the phone booths: this shows the plumbing, not cheap talk discovery
(see ``mi_shaping_ppo.py`` for that).
"""

from __future__ import annotations

import argparse

import numpy as np
import supersuit as ss
from stable_baselines3 import PPO
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import VecEnv

from sb3_ctd import PBMazeParallelEnv


def make_vec_env(copies: int, seed: int) -> VecEnv:
    """``copies`` copies of the padded parallel env as one SB3 VecEnv of ``2 * copies`` envs."""
    venv = ss.pettingzoo_env_to_vec_env_v1(PBMazeParallelEnv(pad_observations=True))
    venv = ss.concat_vec_envs_v1(venv, copies, num_cpus=0, base_class="stable_baselines3")
    # SuperSuit's SB3 wrapper cannot seed (its seed() calls a method its vector env lacks), so the
    # vector env underneath is seeded; later resets carry on from these generators
    venv.venv.reset(seed=seed)
    return venv


def greedy_play(model: PPO, episodes: int = 10, seed: int = 1000) -> tuple[float, float]:
    """Mean team return and live-channel steps per episode, both agents acting greedily."""
    env = PBMazeParallelEnv(pad_observations=True)
    returns, live = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        total, steps = 0.0, 0
        while env.agents:
            actions = {agent: int(model.predict(o, deterministic=True)[0]) for agent, o in obs.items()}
            obs, rewards, _, _, infos = env.step(actions)
            total += rewards["sender"]  # the team reward, the same for both
            steps += infos["sender"]["channel_live"]
        returns.append(total)
        live.append(steps)
    return float(np.mean(returns)), float(np.mean(live))


def main(argv: list[str] | None = None) -> PPO:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--timesteps", type=int, default=20_000, help="agent-steps to train for")
    parser.add_argument("--copies", type=int, default=4, help="copies of the env (2 agents each)")
    parser.add_argument("--n-steps", type=int, default=256, help="PPO rollout length per env")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    venv = make_vec_env(args.copies, args.seed)
    print(f"VecEnv: {venv.num_envs} envs (agents), observations {venv.observation_space}")
    set_random_seed(args.seed)  # not PPO(seed=...): it would call the VecEnv's seed()
    model = PPO("MlpPolicy", venv, n_steps=args.n_steps, batch_size=64, verbose=0)
    ret, live = greedy_play(model)
    print(f"before training: return {ret:.2f}, live-channel steps {live:.1f}")
    model.learn(args.timesteps)
    ret, live = greedy_play(model)
    print(f"after training:  return {ret:.2f}, live-channel steps {live:.1f}")
    venv.close()
    return model


if __name__ == "__main__":
    main()
