"""The paper's claims, each beside what this package measures, with a verdict.

Each ``*_claims`` function reads one experiment's result file (the JSON that ``sb3-ctd experiment
NAME`` writes) and returns :class:`Claim` rows: the paper's number or reading and where in the
paper it is read, the package's figure with its spread over seeds, and a verdict by a rule stated
in the row. ``sb3-ctd reproduce`` puts them in its report.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_ctd.common.callbacks import STOP_RETURN
from sb3_ctd.experiments.ctu import RANDOM_GUESS

REPRODUCED, DIFFERS = "reproduced", "differs"
#: At or below random guessing: the mean test return over seeds at most this (0.25 plus twice
#: the standard error of 200 test episodes of a guessing receiver, 0.75 / sqrt(200)), no seed solved.
GUESS_AT_MOST = RANDOM_GUESS + 0.1
#: CTD: the sender discovered the booth at an evaluation where it reached it in the optimal number
#: of steps with the channel live at least this share of the episode.
LIVE_AT_LEAST = 0.8


@dataclass(frozen=True)
class Claim:
    """One row of the report.

    :param figure: the paper's figure (or section) the claim is read from.
    :param claim: what the paper says, in a few words.
    :param paper: the paper's number or reading, and where it is read.
    :param ours: what this package measured, with its spread over seeds.
    :param verdict: :data:`REPRODUCED` or :data:`DIFFERS`, and the rule or the reason.
    """

    figure: str
    claim: str
    paper: str
    ours: str
    verdict: str

    @property
    def outcome(self) -> str:
        """The verdict's first word: :data:`REPRODUCED`, :data:`DIFFERS` or ``reported``."""
        return self.verdict.split(":")[0].split(" ")[0]


def _seeds(values: Sequence[float], fmt: str = "{:.2f}") -> str:
    """``values`` per seed and their mean +- standard deviation."""
    each = " / ".join(fmt.format(v) for v in values)
    return f"{np.mean(values):.2f} +- {np.std(values):.2f} ({each})" if len(values) > 1 else each


def _verdict(ok: bool, rule: str, why: str = "") -> str:
    return f"{REPRODUCED} ({rule})" if ok else f"{DIFFERS}: {why or 'fails ' + rule}"


# ---------------------------------------------------------------------------- heat map
def heatmap_claims(data: Mapping[str, Any]) -> list[Claim]:
    """The MI heat map (``mi_heatmap.json``): the MI of a functional booth and of the noisy one."""
    figure = "Figure 2 (left): MI heat map"
    rows = []
    for name, maze in data["mazes"].items():
        grid = maze["mi"]
        for booth in maze["config"]["booths"]:
            x, y = booth["position"]
            value = grid[y][x]
            if booth["noise"] == 0:
                paper, digits, why = 1.1, 1, ""
                claim = f"{name}: a functional booth ({booth['name']}) carries the most MI"
            else:
                paper, digits = 0.59, 2
                claim = f"{name}: the noisy booth (noise {booth['noise']:g}) carries less"
                why = f"{value:.4f} bits, the exact MI of a token dropped with probability {booth['noise']:g}"
            ok = round(value, digits) == paper
            rows.append(
                Claim(
                    figure,
                    claim,
                    f"{paper} bits (the figure's cell)",
                    f"{value:.4f} bits (exact; no seeds)",
                    _verdict(ok, "equal to the paper's printed digits", why),
                )
            )
    return rows


# ---------------------------------------------------------------------------- CTD
def first_discovery(curves: Mapping[str, Any], label: str, optimal: int) -> list[float | None]:
    """Per seed, the first evaluation's episode at which ``label``'s greedy sender reached the
    booth in ``optimal`` steps with the channel live at least :data:`LIVE_AT_LEAST` (None: never)."""
    episodes = curves["episodes"]
    steps, live = curves[label]["steps_to_booth"], curves[label]["channel_live_fraction"]
    out: list[float | None] = []
    for seed_steps, seed_live in zip(steps, live):
        hits = [
            episodes[i]
            for i, (s, f) in enumerate(zip(seed_steps, seed_live))
            if s is not None and f is not None and s <= optimal and f >= LIVE_AT_LEAST
        ]
        out.append(hits[0] if hits else None)
    return out


def ctd_claims(data: Mapping[str, Any], lead: str = "CTDL", within: int | None = None) -> list[Claim]:
    """The CTD figure (``ctd.json``): CTDL discovers the booth in the optimal steps; the baselines
    do not, but for the intermediate-reward ones (``+IR``), which discover it without maximising
    MI (section 6.1).

    :param within: CTDL must discover by this episode (default: the runs' budget).
    """
    figure, optimal = "Figure 2 (right): cheap talk discovery", data["optimal_steps_to_booth"]
    curves, summary = data["curves"], data["summary"]
    within = within or int(data.get("episodes") or curves["episodes"][-1])
    found = first_discovery(curves, lead, optimal)
    hit = [f for f in found if f is not None]
    rows = [
        Claim(
            figure,
            f"{lead} discovers the functional booth, in the optimal {optimal} steps",
            "the optimal steps; the mean curve there at about 6 400 of 12 000 episodes (the figure)",
            "first discovered (episode per seed): "
            + " / ".join("never" if f is None else f"{f:.0f}" for f in found)
            + f" ({len(hit)}/{len(found)} seeds)",
            _verdict(
                len(hit) == len(found) and max(hit, default=np.inf) <= within,
                f"every seed within the {within} episodes",
            ),
        )
    ]
    for label, entry in summary.items():
        if label == lead:
            continue
        n, found_at_end = len(entry["seeds"]), entry["discovered"]["final"]
        live = [s["final"]["channel_live_fraction"] for s in entry["seeds"].values()]
        ours = f"discovered at the end in {found_at_end}/{n} seeds; live fraction {_seeds(live)}"
        if label.endswith("+IR"):
            claim, paper = f"{label} discovers the booth (its reward pays for it)", "discovered (section 6.1)"
            verdict = _verdict(found_at_end == n, "every seed discovered at its last evaluation")
        else:
            claim = f"{label} does not discover the booth"
            paper = "no baseline discovers it within the episode limit (section 6.1)"
            verdict = _verdict(found_at_end == 0, "no seed discovered at its last evaluation")
        rows.append(Claim(figure, claim, paper, ours, verdict))
    return rows


# ---------------------------------------------------------------------------- policy at the booth
def policy_claims(data: Mapping[str, Any], lead: str = "CTDL") -> list[Claim]:
    """The sender's policy on the live channel (``policy_at_booth.json``): CTDL prefers the hints,
    equally for both goals (no protocol yet); the others do not."""
    figure, uniform = "Figure 3: the sender's policy at the booth", 2 / 7
    rows = []
    for label, entry in data["summary"].items():
        mass, gap = entry["hint_mass"], entry["hint_gap_per_goal_max"]
        ours = f"hint mass {mass:.2f} (uniform: {uniform:.2f}); largest HINT-UP - HINT-DOWN gap {gap:.2f}"
        if label == lead:
            rows.append(
                Claim(
                    figure,
                    f"{label}'s sender prefers the two hints, equally (no protocol)",
                    "the hints' bars highest and equal (the figure)",
                    ours,
                    _verdict(mass >= 0.5 and gap <= 0.1, "hint mass >= 0.5, gap <= 0.1"),
                )
            )
        else:
            rows.append(
                Claim(
                    figure,
                    f"{label}'s sender does not prefer the hints",
                    "no baseline prefers the hints (the figure)",
                    ours,
                    _verdict(mass < 0.5, "hint mass < 0.5"),
                )
            )
    return rows


# ---------------------------------------------------------------------------- booths
#: The paper's bars (Figure 5), read off the figure: the most visited booth per reward and noise.
PAPER_BOOTHS = {
    ("IR", 0.1): "noisy (about 15 of 20 steps; 5 on the perfect one)",
    ("MI", 0.1): "perfect and noisy about equally (about 9.5 / 9.5 steps)",
    ("IR", 0.3): "noisy (about 20 steps)",
    ("MI", 0.3): "perfect (about 19 steps)",
    ("IR", 0.5): "noisy (about 20 steps)",
    ("MI", 0.5): "perfect (about 19 steps)",
}
_EXPECTED_BOOTH = {"IR": "noisy", "MI": "perfect"}


def booths_claims(data: Mapping[str, Any]) -> list[Claim]:
    """MPBMaze (``booths.json``): MI's sender chooses the perfect booth at noise 0.3 and 0.5, IR's
    the nearer noisy one, and nobody the costly one; at noise 0.1 the paper's MI splits."""
    figure = "Figure 5: which booth the sender uses (MPBMaze)"
    rows = []
    for key, entry in data["summary"].items():
        reward, noise_text = key.split("@")
        noise = float(noise_text)
        favourite = entry["most_visited_per_seed"]
        visits = entry["mean_visits"]
        ours = f"most visited per seed: {', '.join(str(f) for f in favourite)}; mean steps " + ", ".join(
            f"{b} {v:.1f}" for b, v in visits.items()
        )
        expected = _EXPECTED_BOOTH.get(reward)
        if (reward, noise) in PAPER_BOOTHS and noise >= 0.3 and expected is not None:
            ok = all(f == expected for f in favourite)
            verdict = _verdict(ok, f"{expected} most visited in every seed")
        elif (reward, noise) in PAPER_BOOTHS:
            verdict = "reported (the paper's mean of a per-seed choice; no rule)"
        else:
            verdict = _verdict(visits.get("costly", 0.0) < 1.0, "under 1 step on the costly booth")
        paper = PAPER_BOOTHS.get((reward, noise), "avoids the costly booth (section 6.3)")
        rows.append(
            Claim(figure, f"{reward} reward, noise {noise:g}", f"{paper} (the figure)", ours, verdict)
        )
    costly = {k: e["mean_visits"].get("costly", 0.0) for k, e in data["summary"].items()}
    rows.append(
        Claim(
            figure,
            "no reward's sender uses the costly booth",
            "all algorithms avoid the costly booth (section 6.3)",
            "mean steps on it: " + ", ".join(f"{k} {v:.1f}" for k, v in costly.items()),
            _verdict(all(v < 1.0 for v in costly.values()), "under 1 step of 20 for every reward and noise"),
        )
    )
    return rows


# ---------------------------------------------------------------------------- CTU
def _tests(entry: Mapping[str, Any]) -> list[float]:
    return [s["test_greedy_return"] for s in entry["seeds"].values()]


def _solved(entry: Mapping[str, Any]) -> str:
    froms = [s["solved_from_episode"] for s in entry["seeds"].values()]
    return " / ".join("never" if f is None else f"{f:.0f}" for f in froms)


def _guessing(label: str, entry: Mapping[str, Any], figure: str, paper: str) -> Claim:
    tests = _tests(entry)
    solved = sum(1 for t in tests if t >= STOP_RETURN)
    sampled = [s["test_sampled_return"] for s in entry["seeds"].values() if "test_sampled_return" in s]
    ours = f"test return {_seeds(tests)}; solved {solved}/{len(tests)}"
    if sampled:  # its own behaviour: for a stochastic actor, greedy play is not what it does
        ours += f"; with sampled actions {_seeds(sampled)}"
    ok = float(np.mean(tests)) <= GUESS_AT_MOST and solved == 0
    why = f"{solved}/{len(tests)} seeds solve; solved from {_solved(entry)} episodes" if solved else ""
    return Claim(
        figure,
        f"{label} stays at random guessing",
        paper,
        ours,
        _verdict(ok, f"mean <= {GUESS_AT_MOST:.2f}, none solved", why),
    )


def ctu_claims(data: Mapping[str, Any], lead: str = "CTDUL") -> list[Claim]:
    """The CTU figure (``ctu.json``): CTDUL solves SPBMaze, every baseline stays at random guessing."""
    figure, summary = "Figure 4 (left): cheap talk utilization", data["summary"]
    tests = _tests(summary[lead])
    solved = sum(1 for t in tests if t >= STOP_RETURN)
    rows = [
        Claim(
            figure,
            f"{lead} solves SPBMaze (uses the channel it discovered)",
            "a running return of about 0.69 at 80 000 episodes, above every baseline (the figure)",
            f"test return {_seeds(tests)}; solved from {_solved(summary[lead])} episodes",
            _verdict(
                solved == len(tests),
                f"test return >= {STOP_RETURN} in every seed",
                f"{solved}/{len(tests)} seeds solve",
            ),
        )
    ]
    paper = f"random guessing, {RANDOM_GUESS} (section 6.2)"
    rows += [_guessing(label, entry, figure, paper) for label, entry in summary.items() if label != lead]
    return rows


#: The paper's reading of each ablation (Figure 4, right), by the ablation's label.
PAPER_ABLATIONS: dict[str, tuple[str, str]] = {
    "CTDL+IQL": ("without DIAL: random guessing", "guessing"),
    "OBL+DIAL": ("without MI: random guessing", "guessing"),
    "IQL+MI+DIAL": ("IQL in place of OBL: a significant dip (about 0.59)", "dip"),
}


def ablation_claims(data: Mapping[str, Any], lead: str = "CTDUL") -> list[Claim]:
    """The ablation figure (``ctu_ablation.json``): each part of CTDUL removed in turn."""
    figure, summary = "Figure 4 (right): CTDUL's ablations", data["summary"]
    full = float(np.mean(_tests(summary[lead])))
    rows = []
    checks: dict[str, Callable[[str, Mapping[str, Any], str], Claim]] = {
        "guessing": lambda label, entry, paper: _guessing(label, entry, figure, paper),
        "dip": lambda label, entry, paper: _dip(label, entry, figure, paper, full),
    }
    for label, entry in summary.items():
        if label in PAPER_ABLATIONS:
            paper, kind = PAPER_ABLATIONS[label]
            rows.append(checks[kind](label, entry, f"{paper} (the figure)"))
    return rows


def _dip(label: str, entry: Mapping[str, Any], figure: str, paper: str, full: float) -> Claim:
    tests = _tests(entry)
    ours = f"test return {_seeds(tests)} (CTDUL {full:.2f}); solved from {_solved(entry)} episodes"
    ok = float(np.mean(tests)) <= full - 0.2
    return Claim(
        figure, f"{label}: worse than CTDUL", paper, ours, _verdict(ok, "mean at least 0.2 below CTDUL's")
    )


#: What each of the package's additions to the paper's CTDUL is, by the label of CTDUL without it.
ADDITIONS = {
    "CTDUL-bonus": "the delivery bonus after the switch",
    "CTDUL-held": "held exploration (each exploratory action kept for Zeta(2) steps)",
    "CTDUL-auto": "the automatic switch (the paper's: a fixed episode)",
    "CTDUL (paper)": "all three: the paper's Algorithm 1 as written",
}


def additions_claims(data: Mapping[str, Any], lead: str = "CTDUL") -> list[Claim]:
    """CTDUL without each of the package's additions (``ctu_additions.json``): not in the paper,
    reported with the seeds each removal loses."""
    figure, summary = "Not in the paper: what CTDUL's additions carry", data["summary"]
    full = sum(1 for t in _tests(summary[lead]) if t >= STOP_RETURN)
    rows = []
    for label, entry in summary.items():
        if label not in ADDITIONS:
            continue
        tests = _tests(entry)
        solved = sum(1 for t in tests if t >= STOP_RETURN)
        rows.append(
            Claim(
                figure,
                f"{label}: CTDUL without {ADDITIONS[label]}",
                "not measured (the paper's CTDUL has none of the additions)",
                f"test return {_seeds(tests)}; solved {solved}/{len(tests)} (CTDUL {full}); "
                f"solved from {_solved(entry)} episodes",
                f"reported ({full - solved} seed(s) lost without it)",
            )
        )
    return rows


#: The claims of each experiment, by the experiment's name.
CLAIMS: dict[str, Callable[[Mapping[str, Any]], list[Claim]]] = {
    "heatmap": heatmap_claims,
    "ctd": ctd_claims,
    "policy-at-booth": policy_claims,
    "booths": booths_claims,
    "ctu": ctu_claims,
    "ctu-ablation": ablation_claims,
    "ctu-additions": additions_claims,
}
