"""The speaker-listener zone env's cost: env steps per second of the zone env (central, and its
PettingZoo parallel env) against mpe2's own parallel env (the reference), the batched simulator's
steps per second, and the pseudo-environment MI's microseconds per state, in one run.

    python benchmarks/zone_env.py [--steps 5000]

Random actions; the envs reset when an episode ends. One process, one torch thread.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from mpe2 import simple_speaker_listener_v4

from sb3_ctd.envs.speaker_listener_zone import SpeakerListenerZoneEnv, parallel_env
from sb3_ctd.envs.zone_channel import ZoneSimulator, stack_zone_states


def parallel_rate(env, steps: int, seed: int = 0) -> float:
    """Steps per second of a PettingZoo parallel env under random actions."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, _, truncations, _ = env.step(
            {"speaker_0": int(rng.integers(3)), "listener_0": int(rng.integers(5))}
        )
        if any(truncations.values()):
            env.reset()
    return steps / (time.perf_counter() - start)


def central_rate(steps: int, seed: int = 0) -> float:
    """Steps per second of the central Gymnasium env under random joint actions."""
    env = SpeakerListenerZoneEnv()
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, _, truncated, _ = env.step(np.array([rng.integers(3), rng.integers(5)]))
        if truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def batch(n: int) -> tuple[SpeakerListenerZoneEnv, object]:
    """``n`` states of fresh episodes."""
    env = SpeakerListenerZoneEnv()
    states = []
    for seed in range(n):
        env.reset(seed=seed)
        states.append(env.simulator_state)
    return env, stack_zone_states(states)


def simulator_rate(n: int = 1024, repeats: int = 20) -> float:
    """Simulated steps per second of the batched simulator on ``n`` states."""
    env, states = batch(n)
    simulator = ZoneSimulator(env.config)
    actions = np.zeros(n, dtype=np.int64)
    start = time.perf_counter()
    for _ in range(repeats):
        simulator.step(states, actions, actions, np.zeros(n))
    return n * repeats / (time.perf_counter() - start)


def pseudo_env_us_per_state(n: int = 256, repeats: int = 10) -> float:
    """Microseconds of the pseudo-environment MI per state (3 words x 5 moves stepped for each)."""
    env, states = batch(n)
    start = time.perf_counter()
    for _ in range(repeats):
        env.channel.mi.mi(states)
    return (time.perf_counter() - start) / (n * repeats) * 1e6


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=5000, help="env steps per env timed")
    args = parser.parse_args(argv)
    result = {
        "mpe2 parallel env (reference), steps/s": parallel_rate(
            simple_speaker_listener_v4.parallel_env(), args.steps
        ),
        "zone parallel env, steps/s": parallel_rate(parallel_env(), args.steps),
        "zone central env, steps/s": central_rate(args.steps),
        "batched simulator, states stepped/s": simulator_rate(),
        "pseudo-environment MI, us/state": pseudo_env_us_per_state(),
    }
    reference = result["mpe2 parallel env (reference), steps/s"]
    for name, value in result.items():
        ratio = (
            f" ({value / reference:.2f}x the reference)" if name.endswith("steps/s") and "env" in name else ""
        )
        print(f"{name}: {value:,.1f}{ratio}")
    return result


if __name__ == "__main__":
    main()
