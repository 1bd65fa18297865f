"""Where the time of a reproduction goes: wall time, trial run time and what the stop rule saved.

    python benchmarks/reproduce_time.py [DIR] [--workers 2]

Reads a ``sb3-ctd reproduce`` directory (default ``outputs/reproduce``). Per experiment: the wall
time of its ``reproduce`` invocations (``reproduce.json``) and its trials' training run time
summed (``trial_time`` of its result file; a trial two experiments share counts in both). Over
the directory's distinct trials: their run time, the run time divided by the workers (what an
ideal pool would take), and for the trials the stop rule ended (``--stop-when-solved``) the
episodes they did not train and the run time those would have taken at each trial's own seconds
per episode: the reference of the same trials trained to their budgets.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sb3_ctd.experiments.reproduce import results_path


def trials(out: Path) -> dict[Path, dict]:
    """Every run directory under ``out``: its final state and its episode budget."""
    found = {}
    for state_path in sorted(out.rglob("state.json")):
        run = state_path.parent
        if run.name == "checkpoint" or not (run / "config.json").exists():
            continue
        state = json.loads(state_path.read_text())
        budget = json.loads((run / "config.json").read_text())["run"]["budget"].get("episodes")
        found[run] = {**state, "budget": budget}
    return found


def minutes(seconds: float) -> str:
    return f"{seconds / 60:.1f} min"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", nargs="?", type=Path, default=Path("outputs/reproduce"))
    parser.add_argument("--workers", type=int, default=2, help="parallel trials of an ideal pool")
    args = parser.parse_args()
    record = json.loads((args.out / "reproduce.json").read_text())
    print("| experiment | wall time of reproduce | trials | their run time |")
    print("|---|---:|---:|---:|")
    for name, entry in record["experiments"].items():
        path = results_path(args.out, name)
        trial = json.loads(path.read_text()).get("trial_time", {}) if path.exists() else {}
        print(
            f"| {name} | {minutes(entry['wall_time_s'])} | {trial.get('trials', 0)} | "
            f"{minutes(trial.get('wall_time_s', 0.0))} |"
        )
    runs = trials(args.out)
    run_time = sum(r["wall_time_s"] for r in runs.values())
    stopped = [r for r in runs.values() if r.get("solved") and r["budget"]]
    left = sum(r["budget"] - r["episodes"] for r in stopped)
    left_time = sum((r["budget"] - r["episodes"]) * r["wall_time_s"] / r["episodes"] for r in stopped)
    print(
        f"\n{len(runs)} distinct trials: {sum(r['episodes'] for r in runs.values()):,} episodes in "
        f"{minutes(run_time)} of run time ({minutes(run_time / args.workers)} on {args.workers} "
        "ideal workers)"
    )
    print(
        f"the stop rule ended {len(stopped)} of them: {left:,} episodes not trained, which would have "
        f"taken {minutes(left_time)} of run time ({minutes(left_time / args.workers)} on "
        f"{args.workers} workers)"
    )


if __name__ == "__main__":
    main()
