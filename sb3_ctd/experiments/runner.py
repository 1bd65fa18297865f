"""Run training jobs over seeds: local processes by default, a Ray cluster when asked.

Every job is one ``sb3-ctd train`` command line, so an experiment's runs are ordinary run
directories (``model.zip``, ``eval.csv``, ``config.json``, checkpoints): an interrupted experiment
resumes where each run stopped, and a finished run is never trained twice.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class TrainJob:
    """One training run of an experiment (one algorithm, one env setting, one seed)."""

    label: str  # the curve or bar it belongs to
    algo: str
    env_id: str
    seed: int
    episodes: int
    out: Path
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    hyperparams: dict[str, Any] = field(default_factory=dict)
    n_envs: int = 8
    eval_freq: int = 20
    eval_episodes: int = 20

    def argv(self) -> list[str]:
        args = ["train", self.algo, "--env", self.env_id, "--episodes", str(self.episodes)]
        args += ["--seed", str(self.seed), "--out", str(self.out), "--n-envs", str(self.n_envs)]
        args += ["--eval-freq", str(self.eval_freq), "--eval-episodes", str(self.eval_episodes)]
        if self.env_kwargs:
            args += ["--env-kwargs", *(f"{k}={json.dumps(v)}" for k, v in self.env_kwargs.items())]
        if self.hyperparams:
            args += ["--hyperparams", *(f"{k}={json.dumps(v)}" for k, v in self.hyperparams.items())]
        return args

    def eval_rows(self) -> list[dict[str, float]]:
        """The run's evaluations (``eval.csv``), numbers parsed; empty cells are NaN."""
        path = self.out / "eval.csv"
        if not path.exists():
            return []
        with path.open() as file:
            return [
                {k: float(v) if v not in ("", "None") else np.nan for k, v in row.items()}
                for row in csv.DictReader(file)
            ]


def _run_job(argv: list[str]) -> str:
    from sb3_ctd.cli import main  # imported in the worker: a spawned process starts clean

    with open(Path(argv[argv.index("--out") + 1]) / "stdout.log", "a") as log:
        stdout, sys.stdout = sys.stdout, log
        try:
            status = main(argv)
        finally:
            sys.stdout = stdout
    if status != 0:
        raise RuntimeError(f"sb3-ctd {' '.join(argv)} exited with {status}")
    return " ".join(argv)


def run_jobs(jobs: Sequence[TrainJob], workers: int | None = None, ray_address: str | None = None) -> None:
    """Run every job; ``workers`` processes at once (default: one per core), or on Ray.

    :param ray_address: run on a Ray cluster (``"auto"`` for the local one, or ``ray://host:port``),
        one CPU per job; needs the ``ray`` extra (``pip install sb3-ctd[ray]``).
    """
    for job in jobs:
        job.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    argvs = [job.argv() for job in jobs]
    if ray_address is not None:
        try:
            import ray
        except ImportError as error:
            raise RuntimeError("--ray needs Ray: pip install 'sb3-ctd[ray]'") from error
        ray.init(address=ray_address, ignore_reinit_error=True)
        remote = ray.remote(num_cpus=1)(_run_job)
        pending = {remote.remote(argv): job for argv, job in zip(argvs, jobs)}
        for done, (ref, job) in enumerate(pending.items(), 1):
            ray.get(ref)
            _report(done, len(jobs), job, start)
        return
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(_run_job, argv): job for argv, job in zip(argvs, jobs)}
        for done, future in enumerate(as_completed(futures), 1):
            future.result()
            _report(done, len(jobs), futures[future], start)


def _report(done: int, total: int, job: TrainJob, start: float) -> None:
    print(
        f"[{done}/{total}] {job.label} seed {job.seed} done ({time.perf_counter() - start:.0f} s)", flush=True
    )


def add_common_arguments(
    parser: argparse.ArgumentParser, episodes: int, out: str, hyperparams: dict[str, Any] | None = None
) -> None:
    """The options every experiment takes; ``hyperparams`` are the experiment's own defaults for
    every run (``--hyperparams`` adds to and overrides them)."""
    parser.add_argument(
        "--episodes", type=int, default=episodes, help=f"training episodes per run (default {episodes})"
    )
    parser.add_argument("--seeds", type=int, default=4, help="seeds per setting (default 4, the paper's)")
    parser.add_argument("--out", type=Path, default=Path(out), help=f"output directory (default {out})")
    parser.add_argument(
        "--quick",
        action="store_true",
        help="a few-minute smoke preset: few episodes, 2 seeds, the default replay ratio",
    )
    parser.add_argument(
        "--workers", type=int, default=None, help="parallel processes (default: one per core)"
    )
    parser.add_argument(
        "--ray", metavar="ADDRESS", default=None, help="run on a Ray cluster ('auto' or ray://...)"
    )
    parser.add_argument("--eval-freq", type=int, default=20, help="evaluate every E episodes (default 20)")
    parser.add_argument("--eval-episodes", type=int, default=20, help="episodes per evaluation (default 20)")
    parser.add_argument("--n-envs", type=int, default=8, help="envs per run, stepped in lockstep (default 8)")
    shown = " ".join(f"{k}={json.dumps(v)}" for k, v in (hyperparams or {}).items()) or "none"
    parser.add_argument(
        "--hyperparams",
        nargs="*",
        metavar="K=V",
        help=f"hyper-parameters of every run, e.g. gradient_steps=4 (this experiment's defaults: {shown})",
    )
    parser.set_defaults(default_hyperparams=dict(hyperparams or {}))


def job_hyperparams(args: argparse.Namespace) -> dict[str, Any]:
    """The hyper-parameters of every run: the experiment's defaults, then ``--hyperparams``."""
    from sb3_ctd.cli import parse_kwargs  # the CLI imports the experiments: import it late

    return {**args.default_hyperparams, **parse_kwargs(args.hyperparams, "--hyperparams")}


def apply_quick(args: argparse.Namespace, episodes: int, seeds: int = 2) -> None:
    """The ``--quick`` preset: a short budget for smoke runs, at the package's default replay ratio
    rather than an experiment's own (explicit options still win)."""
    if args.quick:
        args.default_hyperparams = {}
        args.episodes = min(args.episodes, episodes)
        args.seeds = min(args.seeds, seeds)
        args.eval_freq = max(1, min(args.eval_freq, args.episodes // 5))
        args.eval_episodes = min(args.eval_episodes, 10)


def _finite(value: Any) -> Any:
    """JSON has no NaN: missing values (a goal never live, a seed without data) become null."""
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, float | np.floating):
        return float(value) if np.isfinite(value) else None
    return value


def write_json(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_finite(data), indent=1, default=float))


def experiment_record(
    args: argparse.Namespace, argv: Sequence[str] | None, wall_time: float, name: str
) -> dict[str, Any]:
    """What every result file records: the command (``name`` is the experiment's), the seeds, the
    package version and the wall time."""
    from sb3_ctd import __version__

    words = argv if argv is not None else sys.argv[1:]
    return {
        "command": " ".join(["sb3-ctd", "experiment", name.replace("_", "-"), *words]),
        "seeds": list(range(args.seeds)),
        "episodes": args.episodes,
        "version": __version__,
        "wall_time_s": round(wall_time, 1),
    }


def write_results(
    args: argparse.Namespace,
    argv: Sequence[str] | None,
    start: float,
    name: str,
    figure: Path,
    data: dict[str, Any],
) -> dict[str, Any]:
    """Write ``OUT/<name>.json`` (the record of the command, then ``data``) beside the figure."""
    result = {**experiment_record(args, argv, time.perf_counter() - start, name), **data}
    path = args.out / f"{name}.json"
    write_json(path, result)
    print(f"wrote {figure} and {path}")
    return result
