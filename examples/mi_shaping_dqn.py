"""DQN on SPBMaze with the MI reward, through the joint-action and single-agent wrappers.

    python examples/mi_shaping_dqn.py [--timesteps 10000] [--seed 0]

1. Central control: :class:`~sb3_ctd.JointActionWrapper` turns ``MultiDiscrete([7, 7])`` into
   ``Discrete(49)`` (``a = 7 * sender + receiver``) so that SB3's DQN (``MultiInputPolicy``) can
   pick both agents' actions; :class:`~sb3_ctd.MIRewardWrapper` adds ``beta * I(A^1; O^2)``.
2. One agent: :class:`~sb3_ctd.SingleAgentView` trains the receiver alone while a scripted sender
   (a callable partner: always RIGHT, i.e. walk to the booth at the corridor's end and stay) plays
   the other role; the MI reward teaches the receiver to wait at its booth.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
from mi_shaping_ppo import live_steps  # the same evaluation as the PPO example
from stable_baselines3 import DQN

import sb3_ctd  # noqa: F401  (registers the environments)
from sb3_ctd import JointActionWrapper, MIRewardWrapper, SingleAgentView
from sb3_ctd.maze.core import RIGHT


def train(env: gym.Env, policy: str, timesteps: int, seed: int, label: str) -> None:
    model = DQN(
        policy,
        env,
        learning_rate=1e-3,
        buffer_size=20_000,
        learning_starts=1_000,
        target_update_interval=500,
        exploration_fraction=0.5,
        seed=seed,
        verbose=0,
    )
    before = live_steps(model, env)
    model.learn(total_timesteps=timesteps)
    after = live_steps(model, env)
    print(f"{label}: greedy steps on the live channel per episode: {before:.1f} before, {after:.1f} after")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--timesteps", type=int, default=10_000, help="steps of each of the two runs")
    parser.add_argument("--beta", type=float, default=2.0, help="weight of the MI reward")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    joint = MIRewardWrapper(JointActionWrapper(gym.make("sb3_ctd/SPBMaze-v0")), beta=args.beta)
    train(joint, "MultiInputPolicy", args.timesteps, args.seed, "joint DQN (49 actions)")

    def walk_to_booth(sender_obs):
        return RIGHT

    receiver = MIRewardWrapper(
        SingleAgentView(gym.make("sb3_ctd/SPBMaze-v0"), "receiver", partner=walk_to_booth), beta=args.beta
    )
    train(receiver, "MlpPolicy", args.timesteps, args.seed, "receiver DQN, scripted sender")


if __name__ == "__main__":
    main()
