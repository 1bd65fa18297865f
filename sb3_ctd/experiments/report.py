"""``report.md`` of ``sb3-ctd reproduce``: the paper's claims beside the package's measurements.

:func:`write_report` reads each experiment's result file and its entry in ``reproduce.json`` (its
arguments and wall time) and writes one section per experiment: its figures, its claims
(:mod:`sb3_ctd.experiments.claims`), its seeds, episodes and wall time.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from sb3_ctd.experiments import claims
from sb3_ctd.experiments.runner import QUICK_NOTE

#: Each experiment's title and figures (relative to its directory).
SECTIONS: dict[str, tuple[str, tuple[str, ...]]] = {
    "heatmap": ("MI heat map", ("mi_heatmap.png",)),
    "ctd": ("Cheap talk discovery on SPBMaze", ("ctd.png",)),
    "policy-at-booth": ("The sender's policy at the booth", ("policy_at_booth.png",)),
    "booths": ("Booths on MPBMaze: MI as a measure of channel capacity", ("booths.png", "booth_curves.png")),
    "ctu": ("Cheap talk utilization on SPBMaze", ("ctu.png",)),
    "ctu-ablation": ("CTDUL's ablations", ("ctu_ablation.png",)),
    "ctu-additions": ("CTDUL without each of the package's additions", ("ctu_additions.png",)),
}
STOP_RULE = (
    "`--budget fast`: every method of a figure trains for the same number of episodes; the CTU runs "
    "(all three figures) stop once their greedy task return has held >= 0.95 for 20 evaluations in a row "
    "(one evaluation of 20 episodes every 100), the same rule for every method. `--budget paper`: "
    "the paper's episodes, every run to its budget."
)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _duration(seconds: float) -> str:
    minutes, rest = divmod(int(round(seconds)), 60)
    return f"{minutes} min {rest:02d} s" if minutes else f"{rest} s"


def budget_of(result: dict[str, Any]) -> str:
    """The episodes of an experiment's runs, as its result file records them."""
    if "episodes" not in result:
        return "no training (exact)"
    text = f"{result['episodes']:,}".replace(",", " ")
    baseline = result.get("baseline_episodes")
    if baseline and baseline != result["episodes"]:
        text += f" (baselines {baseline:,})".replace(",", " ")
    return f"{text} episodes per run"


def _trials(result: dict[str, Any]) -> str:
    """Its trials' training time, whichever command trained them (shared trials included)."""
    trials = result.get("trial_time")
    if not trials:
        return ""
    return (
        f"; its {trials['trials']} trials trained {trials['episodes']:,} episodes in "
        f"{_duration(trials['wall_time_s'])} of run time".replace(",", " ")
    )


def section(
    out: Path, name: str, entry: dict[str, Any], path: Path, result: dict[str, Any]
) -> tuple[list[str], list[claims.Claim]]:
    """The report's section of experiment ``name`` (its ``result``, read from ``path``), and its
    claims."""
    title, figures = SECTIONS[name]
    rows = claims.CLAIMS[name](result)
    folder = path.parent.relative_to(out)
    seeds = result.get("seeds")
    lines = [
        f"## {title}",
        "",
        f"`sb3-ctd experiment {name} {' '.join(entry.get('argv', []))}`",
        "",
        f"- seeds: {', '.join(map(str, seeds)) if seeds else 'none (exact)'}; {budget_of(result)}",
        f"- wall time: {_duration(entry.get('wall_time_s', 0.0))} "
        f"over {entry.get('invocations', 0)} invocation(s) of `reproduce`{_trials(result)}",
        "",
        *(f"![{title}]({folder / figure})" for figure in figures if (path.parent / figure).exists()),
        "",
        "| claim | the paper | this package | verdict |",
        "|---|---|---|---|",
        *(f"| {_cell(r.claim)} | {_cell(r.paper)} | {_cell(r.ours)} | {_cell(r.verdict)} |" for r in rows),
        "",
    ]
    return lines, rows


def write_report(
    out: Path, record: dict[str, Any], results: Mapping[str, Path], missing: Sequence[str] = ()
) -> Path:
    """Write ``out/report.md`` for the experiments of ``results`` (name -> its result file, in
    the report's order), naming the ``missing`` ones (not run to the end in ``out``)."""
    settings, machine = record["settings"], record.get("machine", {})
    entries = record["experiments"]
    sections: list[str] = []
    verdicts: list[str] = []
    names = list(results)
    loaded = {name: json.loads(path.read_text()) for name, path in results.items()}
    for name, path in results.items():
        lines, rows = section(out, name, entries.get(name, {}), path, loaded[name])
        sections += lines
        verdicts += [row.outcome for row in rows]
    walls = [(n, entries.get(n, {}).get("wall_time_s", 0.0)) for n in names]
    trials = {n: loaded[n].get("trial_time", {}) for n in names}
    reproduced, differ = verdicts.count(claims.REPRODUCED), verdicts.count(claims.DIFFERS)
    versions = ", ".join(f"{k} {v}" for k, v in machine.get("versions", {}).items())
    budget = "quick (tiny budgets, one seed)" if settings.get("quick") else settings["budget"]
    lines = [
        "# The paper, reproduced by sb3-ctd",
        "",
        *([f"**{QUICK_NOTE}.**", ""] if settings.get("quick") else []),
        "Lo, Schroeder de Witt, Sokota, Foerster and Whiteson, *Cheap Talk Discovery and "
        "Utilization in Multi-Agent Reinforcement Learning*, ICLR 2023, against this package's "
        "measurements.",
        "",
        f"- command: `sb3-ctd reproduce --budget {settings['budget']} --seeds {settings['seeds']}"
        f"{' --quick' if settings.get('quick') else ''}`; budget: {budget}",
        f"- {STOP_RULE}",
        f"- machine: {machine.get('cpu', '?')}, {machine.get('cores', '?')} cores; "
        f"{machine.get('platform', '')}; Python {machine.get('python', '?')}",
        f"- versions: {versions}",
        f"- verdicts: {reproduced} reproduced, {differ} differ, "
        f"{len(verdicts) - reproduced - differ} reported",
        *(
            [f"- not in this report (not run to the end in this directory): {', '.join(missing)}"]
            if missing
            else []
        ),
        "",
        "Wall time: of this reproduction's invocations of each experiment. Run time: its trials'"
        " training time summed (shared trials included), whichever command trained them.",
        "",
        "| experiment | wall time | trials | run time of its trials |",
        "|---|---:|---:|---:|",
        *(
            f"| {n} | {_duration(w)} | {trials[n].get('trials', 0)} | "
            f"{_duration(trials[n].get('wall_time_s', 0.0))} |"
            for n, w in walls
        ),
        f"| **all** | **{_duration(sum(w for _, w in walls))}** | | |",
        "",
        *sections,
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
