"""``sb3-ctd reproduce``: every experiment of the paper in one command, and a report beside the paper.

It runs the experiments one after another in one directory (``--out``), each with its own preset
and the budget of ``presets/reproduce.toml`` (``--budget fast`` or ``paper``), on local processes
or on Ray (``--ray``, the same trial function). Every trial is an ordinary run directory, so the
command resumes: a finished trial is skipped, an interrupted one continues from its checkpoint,
and an experiment whose results are complete is not run again. It then writes ``report.md``: per
claim of the paper, the paper's number and where it is read, this package's with its spread over
seeds, a verdict, and the seeds, episodes and wall time of each experiment
(:mod:`sb3_ctd.experiments.claims`).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time
from collections.abc import Sequence
from importlib.resources import files
from pathlib import Path
from typing import Any

from sb3_ctd.common.callbacks import STOP_RETURN, format_duration
from sb3_ctd.experiments import report
from sb3_ctd.settings import FIELD, SettingsError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: ``presets/reproduce.toml``: the order, the directories and the budgets.
PRESET: dict[str, Any] = tomllib.loads(
    files("sb3_ctd.experiments.presets").joinpath("reproduce.toml").read_text()
)
ORDER: tuple[str, ...] = tuple(PRESET["order"])
BUDGETS: tuple[str, ...] = tuple(PRESET["budgets"])
#: Each experiment's module (a ``main(argv)``) and the file of results it writes in its directory.
MODULES = {
    "heatmap": ("sb3_ctd.experiments.heatmap", "mi_heatmap.json"),
    "ctd": ("sb3_ctd.experiments.ctd", "ctd.json"),
    "policy-at-booth": ("sb3_ctd.experiments.policy_at_booth", "policy_at_booth.json"),
    "booths": ("sb3_ctd.experiments.booths", "booths.json"),
    "ctu": ("sb3_ctd.experiments.ctu", "ctu.json"),
    "ctu-ablation": ("sb3_ctd.experiments.ctu_ablation", "ctu_ablation.json"),
    "ctu-additions": ("sb3_ctd.experiments.ctu_additions", "ctu_additions.json"),
}
RECORD = "reproduce.json"


def directory(out: Path, name: str) -> Path:
    """Where experiment ``name`` writes its runs and results under ``out``."""
    return out / PRESET["directories"][name]


def results_path(out: Path, name: str) -> Path:
    return directory(out, name) / MODULES[name][1]


def experiment_argv(name: str, args: argparse.Namespace) -> list[str]:
    """The ``sb3-ctd experiment NAME`` arguments that ``reproduce`` runs for ``name``."""
    argv = ["--out", str(directory(args.out, name))]
    if name == "heatmap":  # exact: no seeds, no budget
        return argv
    argv += ["--seeds", str(args.seeds)]
    argv += PRESET["quick"]["every"] if args.quick else PRESET["budgets"][args.budget][name]
    if args.workers is not None:
        argv += ["--workers", str(args.workers)]
    if args.ray is not None:
        argv += ["--ray", args.ray]
    return argv


#: Options of an experiment that choose where its trials run, not what they compute.
BACKEND_OPTIONS = ("--workers", "--ray")


def what_it_computes(argv: Sequence[str]) -> list[str]:
    """``argv`` less :data:`BACKEND_OPTIONS` and their values: an experiment run with other
    workers or on Ray has the same results."""
    out: list[str] = []
    skip = False
    for word in argv:
        if skip:
            skip = False
        elif word in BACKEND_OPTIONS:
            skip = True
        else:
            out.append(word)
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-ctd reproduce", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--only",
        type=lambda text: [name.strip() for name in text.split(",") if name.strip()],
        default=list(ORDER),
        metavar="NAMES",
        help=f"comma-separated experiments (default: all: {','.join(ORDER)})",
    )
    parser.add_argument(
        "--seeds", type=int, default=None, help="seeds per setting (default: 4, the paper's; 1 with --quick)"
    )
    parser.add_argument("--out", type=Path, default=Path("outputs/reproduce"), help="output directory")
    parser.add_argument(
        "--budget",
        choices=BUDGETS,
        default=BUDGETS[0],
        help="fast (default): the same budget for every method of a figure, CTU runs stopped once "
        f"solved (greedy return >= {STOP_RETURN} for 20 evaluations); paper: the paper's episodes",
    )
    parser.add_argument(
        "--quick", action="store_true", help="a smoke run in seconds (tiny budgets): not a result"
    )
    parser.add_argument(
        "--workers", type=int, default=None, help="parallel processes (default: one per core)"
    )
    parser.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run on Ray: 'local' (start it here), 'auto' (this machine's cluster) or ray://HOST:10001",
    )
    return parser


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    args = build_parser().parse_args(argv)
    unknown = [name for name in args.only if name not in ORDER]
    if unknown or not args.only:
        raise SettingsError(
            f"{FIELD}: no experiment {', '.join(unknown) or '(none given)'}; known: {', '.join(ORDER)}",
            "only",
        )
    args.only = [name for name in ORDER if name in args.only]  # the paper's order, each once
    if args.seeds is None:
        args.seeds = 1 if args.quick else 4
    for name in ("seeds", "workers"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise SettingsError(f"{FIELD} must be >= 1, got {value}", name)
    return args


def read_record(args: argparse.Namespace) -> dict[str, Any]:
    """``OUT/reproduce.json``: the settings of the reproduction in ``--out`` and, per experiment,
    its arguments, wall time and whether it finished; a directory of other settings is refused."""
    path = args.out / RECORD
    settings = {"budget": args.budget, "seeds": args.seeds, "quick": args.quick}
    if not path.exists():
        return {"settings": settings, "experiments": {}}
    record = json.loads(path.read_text())
    if record.get("settings") != settings:
        raise SettingsError(
            f"{args.out} holds a reproduction with other settings ({record.get('settings')}); "
            f"use another {FIELD}",
            "out",
        )
    return record


def write_record(args: argparse.Namespace, record: dict[str, Any]) -> None:
    args.out.mkdir(parents=True, exist_ok=True)
    temporary = args.out / f".{RECORD}.tmp"
    temporary.write_text(json.dumps(record, indent=1))
    os.replace(temporary, args.out / RECORD)


def say(line: str) -> None:
    print(f"reproduce: {line}", flush=True)


def run_experiment(name: str, argv: list[str], record: dict[str, Any], args: argparse.Namespace) -> None:
    """Run one experiment, adding its wall time to the record (also when it is interrupted)."""
    entry = record["experiments"].setdefault(name, {"wall_time_s": 0.0, "invocations": 0})
    entry.update(argv=argv, finished=False)
    main = importlib.import_module(MODULES[name][0]).main
    start = time.perf_counter()
    try:
        main(argv)
        entry["finished"] = True
    finally:
        entry["wall_time_s"] = round(entry["wall_time_s"] + time.perf_counter() - start, 1)
        entry["invocations"] += 1
        write_record(args, record)


def main(argv: Sequence[str] | None = None) -> Path:
    """Run ``sb3-ctd reproduce`` with the arguments ``argv``; returns the report's path."""
    args = parse_args(argv)
    record = read_record(args)
    record["machine"] = machine()
    start = time.perf_counter()
    for i, name in enumerate(args.only):
        argv_e = experiment_argv(name, args)
        entry = record["experiments"].get(name, {})
        left = ", ".join(args.only[i + 1 :]) or "none"
        same = what_it_computes(entry.get("argv", [])) == what_it_computes(argv_e)
        if entry.get("finished") and same and results_path(args.out, name).exists():
            say(f"[{i + 1}/{len(args.only)}] {name}: complete in {directory(args.out, name)}, skipped")
            continue
        say(f"[{i + 1}/{len(args.only)}] {name}: sb3-ctd experiment {name} {' '.join(argv_e)}")
        run_experiment(name, argv_e, record, args)
        wall = format_duration(record["experiments"][name]["wall_time_s"])
        elapsed = format_duration(time.perf_counter() - start)
        say(f"{name} done ({wall} in all); {elapsed} elapsed; left: {left}")
    finished = {n for n, e in record["experiments"].items() if e.get("finished")}
    done = {
        n: results_path(args.out, n) for n in ORDER if n in finished and results_path(args.out, n).exists()
    }
    path = report.write_report(args.out, record, done, missing=[n for n in ORDER if n not in done])
    say(f"wrote {path}")
    return path


def machine() -> dict[str, Any]:
    """The machine and the versions the report names."""
    import gymnasium
    import numpy
    import stable_baselines3
    import torch

    from sb3_ctd import __version__

    model = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        names = [
            line.split(":", 1)[1].strip()
            for line in cpuinfo.read_text().splitlines()
            if line.startswith("model name")
        ]
        model = names[0] if names else model
    return {
        "cpu": model,
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "versions": {
            "sb3-ctd": __version__,
            "torch": torch.__version__,
            "stable-baselines3": stable_baselines3.__version__,
            "gymnasium": gymnasium.__version__,
            "numpy": numpy.__version__,
        },
    }
