"""``sb3-ctd analyze``: the protocol measures of saved models, as ``analysis.json`` and a figure."""

from __future__ import annotations

import json
import zipfile
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sb3_ctd.analysis.adaptation import adaptation
from sb3_ctd.analysis.belief_error import belief_error
from sb3_ctd.analysis.exit_values import exit_values_of
from sb3_ctd.analysis.mi_error import mi_error
from sb3_ctd.analysis.protocol import (
    CODE_CARRIERS,
    RecurrentPolicy,
    causal_influence_of,
    code_carrier,
    cross_play,
    interventions_of,
    play_interventions,
    signalling_of,
)
from sb3_ctd.common.policies import MlpLstmPolicy
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.registry import load_model

#: The interventions in the order the figure shows them.
BARS = ("intact", "constant_-1", "constant_+1", "noise", "negated", "delayed")


def load_policy(path: str | Path) -> tuple[RecurrentPolicy, PBMazeConfig | None]:
    """The policy saved at ``path`` (a model zip of ``model.save``, or a policy zip of
    ``model.policy.save``) and the maze it was trained on (None for a policy zip, which does not
    record one). Raises ``ValueError`` with a one-line reason for a missing or unreadable file."""
    model, policy = _load(path)
    return policy, None if model is None else model.env_identity


def _load(path: str | Path) -> tuple[Any, RecurrentPolicy]:
    """The model saved at ``path`` (None for a policy zip) and its policy."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    try:
        with zipfile.ZipFile(path) as archive:
            is_model = "data" in archive.namelist()
    except zipfile.BadZipFile as error:
        raise ValueError(f"{path}: not a model or policy zip ({error})") from error
    if is_model:
        model = load_model(path)
        return model, model.policy
    try:
        return None, MlpLstmPolicy.load(str(path), device="cpu")
    except Exception as error:  # torch.load fails in many ways on a foreign zip
        raise ValueError(f"{path}: not an sb3-ctd policy file ({error})") from error


def analyze(
    paths: Sequence[str | Path],
    config: PBMazeConfig | None = None,
    n_episodes: int = 200,
    seed: int = 0,
    adapt: bool = False,
    adapt_max_episodes: int = 20_000,
    adapt_log_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Every measure of :mod:`sb3_ctd.analysis.protocol` for the policies saved at ``paths`` on
    ``config`` (default: the first model's maze, else SPBMaze): ``interventions``,
    ``signalling`` and ``causal_influence`` as the mean over the policies with each policy's
    under ``per_model`` (there also its :func:`~sb3_ctd.analysis.protocol.code_carrier` and,
    for a Q-learner, its :func:`~sb3_ctd.analysis.exit_values.exit_values`),
    ``code_carriers`` (the fraction of the policies with each carrier), ``cross_play`` with two
    or more, and, with ``adapt`` (model zips only: it trains), each model's
    :func:`~sb3_ctd.analysis.adaptation.adaptation` (its evaluations as CSV files in
    ``adapt_log_dir/model_K`` where given)."""
    if not paths:
        raise ValueError("give at least one model or policy file")
    loaded = [_load(p) for p in paths]
    configs = (model.env_identity for model, _ in loaded if model is not None)
    config = config or next(configs, None) or PBMazeConfig.spbmaze()
    policies = [policy for _, policy in loaded]
    per_model: list[dict[str, Any]] = []
    for path, (model, policy) in zip(paths, loaded):
        plays = play_interventions(policy, config, n_episodes, seed)  # each intervention played once
        returns = interventions_of(plays)
        per_model.append(
            {
                "path": str(path),
                "interventions": returns,
                "code_carrier": code_carrier(returns),
                "signalling": signalling_of(plays["intact"]),
                "causal_influence": causal_influence_of(plays["intact"], plays["negated"]),
                "exit_values": exit_values_of(policy, config, n_episodes, seed),
                **({} if model is None else learned_components(model, seed=seed)),
            }
        )
    result: dict[str, Any] = {
        "config": config.to_dict(),
        "n_episodes": n_episodes,
        "seed": seed,
        "interventions": _mean(m["interventions"] for m in per_model),
        "signalling": _mean({k: m["signalling"][k] for k in ("mi_bits", "consistency")} for m in per_model),
        "causal_influence": _mean(m["causal_influence"] for m in per_model),
        "code_carriers": {
            c: sum(m["code_carrier"] == c for m in per_model) / len(per_model) for c in CODE_CARRIERS
        },
        "per_model": per_model,
    }
    if len(policies) > 1:
        result["cross_play"] = cross_play(policies, config, n_episodes, seed)
    if adapt:
        logs = [
            None if adapt_log_dir is None else Path(adapt_log_dir) / f"model_{k}" for k in range(len(paths))
        ]
        result["adaptation"] = [
            asdict(adaptation(path, config, seed=seed, max_episodes=adapt_max_episodes, log_dir=log))
            for path, log in zip(paths, logs)
        ]
    return result


def learned_components(model: Any, seed: int = 0) -> dict[str, Any]:
    """How far a model's learned components are from PBMaze's exact ones: ``learned_mi``
    (:func:`~sb3_ctd.analysis.mi_error.mi_error` without its maps) where it learns its MI source,
    ``learned_belief`` (:func:`~sb3_ctd.analysis.belief_error.belief_error`) where it learns its
    belief; nothing for a model with neither, or of another env."""
    if not isinstance(model.env_identity, PBMazeConfig):
        return {}
    out: dict[str, Any] = {}
    if getattr(model, "mi_model", None) is not None:
        errors = mi_error(model)
        out["learned_mi"] = {k: v for k, v in errors.items() if k not in ("learned", "exact")}
    if getattr(model, "belief_model", None) is not None:
        out["learned_belief"] = belief_error(model, seed=seed)
    return out


def _mean(rows: Any) -> dict[str, float | None]:
    rows = list(rows)
    out: dict[str, float | None] = {}
    for key in rows[0]:
        values = [row[key] for row in rows if row[key] is not None]
        out[key] = float(np.mean(values)) if values else None
    return out


def write_report(result: dict[str, Any], out: str | Path) -> tuple[Path, Path]:
    """``out/analysis.json`` and ``out/analysis.png`` (the intervention bars, one dot per model,
    and the cross-play matrix where there is one)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    json_path, png_path = out / "analysis.json", out / "analysis.png"
    json_path.write_text(json.dumps(result, indent=1) + "\n")
    plot(result).savefig(png_path, dpi=120)
    return json_path, png_path


def plot(result: dict[str, Any]) -> Figure:
    """The intervention bars and, with several models, the cross-play matrix."""
    cross = result.get("cross_play")
    fig = Figure(figsize=(10.5 if cross else 5.5, 4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2 if cross else 1, squeeze=False)[0]
    ax = axes[0]
    values = np.array([[m["interventions"][b] for b in BARS] for m in result["per_model"]])
    ax.bar(range(len(BARS)), values.mean(0), color="#8fb3d9", label="mean over models")
    for row in values:
        ax.plot(range(len(BARS)), row, "o", color="#1f4e79", ms=4)
    guess = PBMazeConfig.from_dict(result["config"]).random_guess_return
    ax.axhline(guess, ls="--", color="grey", lw=1, label=f"random guessing ({guess:.2f})")
    ax.set_xticks(range(len(BARS)), [b.replace("constant_", "constant\n") for b in BARS])
    ax.set_ylim(-0.6, 1.05)
    ax.set_ylabel("greedy task return")
    ax.set_title(f"The channel intervened on ({len(values)} model(s), {result['n_episodes']} episodes)")
    ax.legend(fontsize=8, loc="lower left")
    if cross:
        ax = axes[1]
        matrix = np.array(cross["returns"])
        image = ax.imshow(matrix, vmin=-0.5, vmax=1.0, cmap="RdYlGn")
        for (i, j), value in np.ndenumerate(matrix):
            ax.text(j, i, f"{value:.2f}", ha="center", va="center", fontsize=9)
        ticks = range(len(matrix))
        ax.set_xticks(ticks, [str(i) for i in ticks])
        ax.set_yticks(ticks, [str(i) for i in ticks])
        ax.set_xlabel("receiver of model")
        ax.set_ylabel("sender of model")
        ax.set_title(f"Cross-play (same code in {cross['shared_convention']:.0%} of pairs)")
        fig.colorbar(image, ax=ax, shrink=0.8, label="greedy task return")
    return fig
