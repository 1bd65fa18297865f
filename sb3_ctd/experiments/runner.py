"""Run training jobs over seeds: local processes by default, a Ray cluster when asked.

Every job is one :func:`~sb3_ctd.training.train_run` (what ``sb3-ctd train`` does), so an
experiment's runs are ordinary run directories (``model.zip``, ``eval.csv``, ``config.json``,
checkpoints): an interrupted experiment resumes where each run stopped, and a finished run is
never trained twice. Every job is checked before the first one starts.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import sys
import time
from collections.abc import Callable, Collection, Hashable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor
from concurrent.futures import wait as wait_futures
from dataclasses import dataclass
from itertools import islice
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from sb3_ctd.common.callbacks import format_duration
from sb3_ctd.experiments.presets import Preset
from sb3_ctd.registry.algorithms import (
    ALGORITHMS,
    AlgorithmSpec,
    canonical_name,
    get_algorithm,
    register_algorithm,
)
from sb3_ctd.registry.algorithms import label as label_of
from sb3_ctd.run_directory import TrainResult, resume_point
from sb3_ctd.settings import (
    FIELD,
    ExperimentSettings,
    SettingsError,
    TrainSettings,
    add_arguments,
    parse_kwargs,
    setting_names,
)
from sb3_ctd.training import check_buildable, interrupt_on_signals, train_run
from sb3_ctd.version import __version__

#: Seconds between two status lines of a running experiment.
STATUS_EVERY = 60.0
QUICK_NOTE = "smoke run (--quick): not a result"


@dataclass(frozen=True)
class TrainJob(TrainSettings):
    """One training run of an experiment (one algorithm, one env setting, one seed).

    :param label: the curve or bar it belongs to.
    """

    label: str = ""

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

    def episodes_done(self) -> int:
        """Training episodes done at the run's last evaluation (0 before the first)."""
        rows = self.eval_rows()
        return int(rows[-1]["episodes"]) if rows else 0


def eval_curves(
    jobs: Sequence[TrainJob],
    metrics: Iterable[str],
    value: Callable[[dict[str, float], str], float] = lambda row, name: row.get(name, np.nan),
) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]]]:
    """Evaluation episodes and, per label and metric, a ``(seeds, evaluations)`` array of
    ``value(row, metric)`` over the runs' ``eval.csv`` (each label as long as its shortest seed;
    labels may have different budgets)."""
    rows = [job.eval_rows() for job in jobs]
    if min((len(r) for r in rows), default=0) == 0:
        raise RuntimeError("no evaluations were written: is --eval-freq larger than --episodes?")
    x = np.array([row["episodes"] for row in max(rows, key=len)])
    out: dict[str, dict[str, np.ndarray]] = {}
    for label in dict.fromkeys(job.label for job in jobs):
        runs = [r for job, r in zip(jobs, rows) if job.label == label]
        n = min(len(r) for r in runs)
        out[label] = {m: np.array([[value(row, m) for row in run[:n]] for run in runs]) for m in metrics}
    return x, out


def check_jobs(jobs: Sequence[TrainJob], workers: int | None = None) -> None:
    """A :class:`~sb3_ctd.training.SettingsError` for the first bad job, before any runs: every
    job's settings and run directory (:func:`~sb3_ctd.run_directory.resume_point`: not a file,
    no foreign files, no other run's settings), and one env and model per distinct (algorithm,
    env, hyper-parameters)."""
    if not jobs:
        raise SettingsError(f"no runs to train: {FIELD} must be >= 1", "seeds")
    if workers is not None and workers < 1:
        raise SettingsError(f"{FIELD} must be >= 1, got {workers}", "workers")
    built: set[Hashable] = set()
    for job in jobs:
        job.check()
        resume_point(job, job.run())
        if not 1 <= job.eval_freq <= job.episodes:  # the figures are drawn from the evaluations
            raise SettingsError(
                f"{FIELD} must be in [1, {job.episodes}] (the run's episodes), got {job.eval_freq}",
                "eval_freq",
            )
        key = (job.algo, job.env_id, json.dumps(job.env_kwargs, sort_keys=True), json.dumps(job.hyperparams))
        if key not in built:
            check_buildable(job)
            built.add(key)


def _run_job(job: TrainJob, entry: tuple[str, AlgorithmSpec]) -> TrainResult:
    th.set_num_threads(1)  # one process per run on a small machine: threads only contend
    if entry[0] not in ALGORITHMS:  # registered by the caller, not by the package
        register_algorithm(*entry)
    with interrupt_on_signals():  # the pool's SIGTERM: checkpoint, then end
        return train_run(job, echo=False)  # the run's own progress.log has its lines


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """SIGTERM to every worker still alive, so that each running run checkpoints and ends (after
    Ctrl-C they have their own SIGINT; after a SIGTERM to this process alone they would not)."""
    for process in list(getattr(pool, "_processes", {}).values()):  # no public API before 3.14
        if process.is_alive():
            os.kill(process.pid, signal.SIGTERM)


def _entry(job: TrainJob) -> tuple[str, AlgorithmSpec]:
    """The registry entry of a job's algorithm, for a worker that has not imported its registration."""
    return canonical_name(job.algo), get_algorithm(job.algo)


def run_jobs(
    jobs: Sequence[TrainJob], workers: int | None = None, ray_address: str | None = None
) -> list[TrainResult]:
    """Run every job (checked first, :func:`check_jobs`); ``workers`` processes at once (default:
    one per core; with one, the jobs run one after another in this process), or on Ray. Each
    worker is sent its job's registry entry, so that an algorithm registered by the calling script
    (not by the package) trains there too. Prints a line as each
    job finishes and a status line every :data:`STATUS_EVERY` seconds.

    :param ray_address: run on a Ray cluster, one CPU per job: ``"auto"`` (the cluster this
        machine belongs to), ``ray://host:10001``, or ``"local"`` (a new one on this machine);
        needs the ``ray`` extra (``pip install sb3-ctd[ray]``).
    :return: the jobs' results, in the order of ``jobs``.
    """
    check_jobs(jobs, workers)
    status = _Status(jobs)
    if ray_address is not None:
        try:
            import ray
        except ImportError as error:
            raise SettingsError("--ray needs Ray: pip install 'sb3-ctd[ray]'") from error
        ray.init(address=None if ray_address == "local" else ray_address, ignore_reinit_error=True)
        remote = ray.remote(num_cpus=1)(_run_job)
        refs = {remote.remote(job, _entry(job)): i for i, job in enumerate(jobs)}
        return status.collect(
            refs, lambda pending: ray.wait(list(pending), num_returns=1, timeout=STATUS_EVERY)[0], ray.get
        )
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    if workers == 1:  # one run at a time: here, without a worker process's start-up (imports)
        announced: set[int] = set()

        def next_job(pending: Collection[int]) -> list[int]:
            """The next job, after a status line (an empty wait) before each one starts."""
            index = min(pending)
            if index in announced:
                return [index]
            announced.add(index)
            return []

        return status.collect(
            {i: i for i in range(len(jobs))}, next_job, lambda index: train_run(jobs[index], echo=False)
        )
    queue = iter(enumerate(jobs))
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:

        def submit(n: int) -> dict[Any, int]:
            """Up to ``n`` more jobs: one per free worker, so that after Ctrl-C (which reaches
            the workers too: each running run checkpoints and ends) no queued run starts."""
            return {pool.submit(_run_job, job, _entry(job)): i for i, job in islice(queue, n)}

        try:
            return status.collect(
                submit(workers),
                lambda pending: wait_futures(pending, timeout=STATUS_EVERY, return_when=FIRST_COMPLETED)[0],
                lambda future: future.result(),
                refill=submit,
            )
        except KeyboardInterrupt:
            _stop_workers(pool)  # leaving the block waits for their checkpoints
            raise


class _Status:
    """The lines an experiment prints as its jobs run: one per finished job, and a status line
    (jobs done, share of the episode budget done, ETA) whenever a wait times out."""

    def __init__(self, jobs: Sequence[TrainJob]):
        self.jobs = jobs
        self.start = time.perf_counter()
        self.at_start = self.fraction()  # resumed runs: what was done before this call

    def fraction(self) -> float:
        budget = sum(job.episodes for job in self.jobs)
        return sum(min(job.episodes_done(), job.episodes) for job in self.jobs) / budget

    def eta(self) -> str:
        done, elapsed = self.fraction(), time.perf_counter() - self.start
        if done >= 1:
            return "0s"
        return format_duration(elapsed * (1 - done) / (done - self.at_start)) if done > self.at_start else "-"

    def collect(
        self,
        handles: dict[Any, int],
        wait_any: Callable[[Collection[Any]], Collection[Any]],
        result: Callable[[Any], TrainResult],
        refill: Callable[[int], dict[Any, int]] | None = None,
    ) -> list[TrainResult]:
        """Wait on ``handles`` (a job's future or Ray reference -> its index) until all are done;
        ``refill(n)`` gives the handles of up to ``n`` more jobs as ``n`` finish."""
        results: dict[int, TrainResult] = {}
        pending = dict(handles)
        while pending:
            finished = wait_any(pending.keys())
            if refill is not None and finished:
                pending.update(refill(len(finished)))
            for handle in finished:
                index = pending.pop(handle)
                results[index] = result(handle)
                job, elapsed = self.jobs[index], format_duration(time.perf_counter() - self.start)
                left = len(self.jobs) - len(results)
                ahead = f"; {left} left, ETA {self.eta()}" if left else ""
                count = f"[{len(results)}/{len(self.jobs)}]"
                self.say(f"{count} {job.label} seed {job.seed} done ({elapsed}){ahead}")
            if not finished:
                self.say(
                    f"[{len(results)}/{len(self.jobs)} done] {100 * self.fraction():.0f}% of the episodes, "
                    f"{format_duration(time.perf_counter() - self.start)} elapsed, ETA {self.eta()}"
                )
        return [results[i] for i in range(len(self.jobs))]

    @staticmethod
    def say(line: str) -> None:
        print(line, file=sys.stdout, flush=True)


def add_common_arguments(parser: argparse.ArgumentParser, preset: Preset) -> None:
    """The options every experiment takes (:class:`~sb3_ctd.settings.ExperimentSettings`), with the
    preset's defaults; its hyper-parameters are every run's (``--hyperparams`` adds to and
    overrides them)."""
    shown = " ".join(f"{k}={json.dumps(v)}" for k, v in preset.hyperparams.items()) or "none"
    notes = {"hyperparams": f"; every run's, on top of this experiment's defaults: {shown}"}
    add_arguments(parser, ExperimentSettings, defaults=preset.defaults, notes=notes)
    parser.set_defaults(default_hyperparams=dict(preset.hyperparams))


def job_hyperparams(args: argparse.Namespace) -> dict[str, Any]:
    """The hyper-parameters of every run: the experiment's defaults, then ``--hyperparams``."""
    return {**args.default_hyperparams, **parse_kwargs(args.hyperparams, "hyperparams")}


def apply_quick(args: argparse.Namespace, preset: Preset) -> None:
    """The ``--quick`` preset (the preset's ``[quick]``): a short budget for smoke runs, at the
    package's default replay ratio rather than an experiment's own (explicit options still win)."""
    if args.quick:
        if preset.quick is None:
            raise ValueError(f"the {preset.name} preset has no [quick] budget")
        quick = preset.quick
        args.default_hyperparams = {}
        args.episodes = min(args.episodes, quick.episodes)
        args.seeds = min(args.seeds, quick.seeds)
        args.eval_freq = max(1, min(args.eval_freq, args.episodes // quick.evaluations))
        args.eval_episodes = min(args.eval_episodes, quick.eval_episodes)
        if getattr(args, "baseline_episodes", None) is not None:  # no run is longer than the budget
            args.baseline_episodes = min(args.baseline_episodes, args.episodes)


def shared_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The run settings every job of an experiment takes from its options as they are: those
    :class:`~sb3_ctd.settings.ExperimentSettings` shares with a run (``n_envs``, the evaluation
    cadence, ...), less the budget, the hyper-parameters and the directory (the experiment's, not a
    run's), which each experiment sets per job."""
    shared = set(setting_names(ExperimentSettings)) & set(setting_names(TrainSettings))
    return {name: getattr(args, name) for name in sorted(shared - {"episodes", "hyperparams", "out"})}


def roster_jobs(
    args: argparse.Namespace,
    preset: Preset,
    names: Sequence[str],
    env_id: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> list[TrainJob]:
    """The runs of algorithms ``names`` (registry names) over ``--seeds`` in ``OUT/NAME/seed_S``,
    labelled as the registry labels them: the preset's full-budget ones for ``--episodes``, the
    others for ``--baseline-episodes`` (if the experiment has it), on ``env_id`` (default: the
    preset's)."""
    baseline_episodes = getattr(args, "baseline_episodes", None)
    return [
        TrainJob(
            label=label_of(name),
            algo=name,
            env_id=env_id or preset.env_id,
            seed=seed,
            episodes=preset.episodes_of(name, args.episodes, baseline_episodes),
            out=args.out / name / f"seed_{seed}",
            env_kwargs=dict(env_kwargs or {}),
            hyperparams=job_hyperparams(args),
            **shared_settings(args),
        )
        for name in names
        for seed in range(args.seeds)
    ]


def figure_title(args: argparse.Namespace, title: str) -> str:
    """``title``, marked as a smoke run under ``--quick``: a few hundred episodes show none of the
    paper's effects (CTDL has not discovered the booth yet), so the figure must not pass for one."""
    return f"{title}\n{QUICK_NOTE}" if args.quick else title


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
    args: argparse.Namespace, argv: Sequence[str] | None, wall_time: float, command: str
) -> dict[str, Any]:
    """What every result file records: the command (``command``: the subcommand), whether it was
    a ``--quick`` smoke run, the seeds, the package version and the wall time."""
    words = argv if argv is not None else sys.argv[1:]
    return {
        "command": " ".join(["sb3-ctd", "experiment", command.replace("_", "-"), *words]),
        "quick": args.quick,
        "seeds": list(range(args.seeds)),
        "episodes": args.episodes,
        "version": __version__,
        "wall_time_s": round(wall_time, 1),
    }


def trial_time(jobs: Sequence[TrainJob]) -> dict[str, float]:
    """The experiment's trials: how many, their training episodes and their training wall time
    summed (each run's own ``state.json``, whichever command trained it)."""
    states = [json.loads(p.read_text()) for p in (job.out / "state.json" for job in jobs) if p.exists()]
    return {
        "trials": len(jobs),
        "episodes": sum(state["episodes"] for state in states),
        "wall_time_s": round(sum(state["wall_time_s"] for state in states), 1),
    }


def write_results(
    args: argparse.Namespace,
    argv: Sequence[str] | None,
    start: float,
    name: str,
    figure: Path,
    data: dict[str, Any],
    jobs: Sequence[TrainJob] = (),
    command: str | None = None,
) -> dict[str, Any]:
    """Write ``OUT/<name>.json`` (the record of the command, its ``jobs``' :func:`trial_time`,
    then ``data``) beside the figure; ``command`` is the subcommand where it is not ``name``."""
    record = experiment_record(args, argv, time.perf_counter() - start, command or name)
    result = {**record, **({"trial_time": trial_time(jobs)} if jobs else {}), **data}
    path = args.out / f"{name}.json"
    write_json(path, result)
    print(f"wrote {figure} and {path}")
    return result
