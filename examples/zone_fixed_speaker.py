"""Can a listener learn a fixed speaker's words? IQL on the always-on speaker-listener zone env,
with the speaker's word forced to the goal (its own action ignored).

    python examples/zone_fixed_speaker.py [--episodes 6000] [--seed 0] [--learning-rate 1e-3]

This separates the listener's learning from the pair's: the word is informative from the start,
so only the listener has to learn. Every 1 000 episodes it prints the greedy return on 200 test
episodes with the word heard and with it never heard (the relay point out of the arena). A
listener that uses the word scores better with it; one that ignores it scores the same.
Needs the ``mpe`` extra (mpe2).
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.env_util import make_vec_env

from sb3_ctd import IQL, evaluate
from sb3_ctd.envs.speaker_listener_zone import SpeakerListenerZoneEnv

ALWAYS_ON = {"radius": 10.0}
NEVER_HEARD = {"relay_landmark": None, "relay_offset": (50.0, 50.0)}
TEST_EPISODES, TEST_SEED = 200, 10_000


class FixedSpeaker(gym.Wrapper):
    """The speaker always says the goal, whatever its action."""

    def step(self, action: Any):
        action = np.array(action, copy=True)
        action[0] = self.env.unwrapped.simulator_state.goal[0]
        return self.env.step(action)


def zone_envs(env_kwargs: dict[str, Any], seed: int):
    """8 zone envs (``env_kwargs``) with the fixed speaker, seeded ``seed``."""
    return make_vec_env(
        SpeakerListenerZoneEnv, n_envs=8, seed=seed, env_kwargs=env_kwargs, wrapper_class=FixedSpeaker
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=6_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--learning-rate", type=float, default=1e-3)
    parser.add_argument("--out", help="write the curve here as JSON")
    args = parser.parse_args()
    model = IQL(
        "MlpLstmPolicy", zone_envs(ALWAYS_ON, args.seed), seed=args.seed, learning_rate=args.learning_rate
    )
    curve = []
    for episodes in range(1_000, args.episodes + 1, 1_000):
        model.learn(25 * 1_000, reset_num_timesteps=False)
        heard, never = (
            evaluate(model, zone_envs(kwargs, TEST_SEED), TEST_EPISODES, seed=TEST_SEED)["mean_return"]
            for kwargs in (ALWAYS_ON, NEVER_HEARD)
        )
        curve.append({"episodes": episodes, "heard": heard, "never_heard": never})
        print(
            f"{episodes} episodes: greedy return {heard:.1f} with the word, {never:.1f} without", flush=True
        )
    if args.out:
        with open(args.out, "w") as file:
            json.dump({"args": vars(args), "curve": curve}, file, indent=1)


if __name__ == "__main__":
    main()
