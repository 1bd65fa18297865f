"""The cost of the learned components: CTDL's env steps per second while learning on SPBMaze with
the exact MI and belief (the reference), a learned MI source, a learned belief, and both.

    python benchmarks/learned_components.py [--seconds 25] [--repeats 3]

Each variant runs with CTDL's defaults (8 envs) through its warm-up, then is timed for
``--seconds`` of learning (rollout, updates of the agents and of the learned models, logging: all
of it counts; :func:`learner_throughput.measure`). The variants run ``--repeats`` times in rounds,
every variant once a round, and each is reported as the median of its rates and of its per-round
ratio to the exact reference: the machine is shared, and a round sees one load. Then one round of
updates with and without the learned MI model's. One torch thread.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import torch as th

from sb3_ctd import CTDL
from sb3_ctd.registry import make_env

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from learner_throughput import measure  # noqa: E402

VARIANTS = {
    "exact MI, exact belief": {},
    "learned MI": {"mi": "learned"},
    "learned belief": {"belief": "learned"},
    "both learned": {"mi": "learned", "belief": "learned"},
}


def build(kwargs: dict[str, str]) -> CTDL:
    return CTDL("MlpLstmPolicy", make_env("sb3_ctd/SPBMaze-v0", n_envs=8, seed=0), seed=0, **kwargs)


def update_round_ms(repeats: int = 20) -> dict[str, float]:
    """Milliseconds of one round of updates (``train``) of a CTDL with a learned MI source, trained
    for 2 000 env steps, with and without its MI model's updates."""
    model = build({"mi": "learned"}).learn(2_000)
    timings: dict[str, float] = {}
    for name, mi_model in (("agents and MI model", model.mi_model), ("agents alone", None)):
        model.mi_model = mi_model
        start = time.perf_counter()
        for _ in range(repeats):
            model.train(model.gradient_steps, model.batch_size)
        timings[name] = 1000 * (time.perf_counter() - start) / repeats
    return timings


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=25.0, help="timed learning per run")
    parser.add_argument("--repeats", type=int, default=3, help="rounds of every variant (medians)")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    load_before = os.getloadavg()
    warmup = 1000 + 200  # past learning_starts and the first updates
    print(
        f"timing {len(VARIANTS)} variants of CTDL for {args.seconds:g} s each, {args.repeats} rounds",
        flush=True,
    )
    rounds = [
        {
            name: measure(name, lambda k=kwargs: build(k), warmup, args.seconds).steps_per_s
            for name, kwargs in VARIANTS.items()
        }
        for _ in range(args.repeats)
    ]
    reference = next(iter(VARIANTS))
    print(
        f"\nCTDL on SPBMaze, 8 envs (median of {args.repeats} rounds; load {load_before[0]:.1f} before):"
    )
    for name in VARIANTS:
        rate = statistics.median(r[name] for r in rounds)
        ratio = statistics.median(r[name] / r[reference] for r in rounds)
        print(f"  {name:<24} {rate:8,.0f} steps/s  {ratio:5.2f}x the exact one's")
    print("\none round of updates of a CTDL with a learned MI source (every 2 finished episodes):")
    for name, ms in update_round_ms().items():
        print(f"  {name:<24} {ms:7.1f} ms")


if __name__ == "__main__":
    main()
