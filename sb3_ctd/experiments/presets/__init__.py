"""The experiments' presets: one TOML file per experiment in this folder, each value commented with
where it comes from (the paper, or the package's own choice), in the manner of rl-baselines3-zoo's
hyper-parameter files.

A preset names its roster (the registry entries whose ``experiments`` name it:
:func:`sb3_ctd.registry.roster`), which of them lead the figure and which train for the full
budget, the experiment's defaults of the shared options (:class:`sb3_ctd.settings.ExperimentSettings`:
``[defaults]``), the ``--quick`` budget (``[quick]``), every run's hyper-parameters
(``[hyperparams]``) and the experiment's own values (everything else: :attr:`Preset.options`).
``runs = "other"`` takes the other preset's values first (an experiment on another's runs).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field, fields
from importlib.resources import files
from pathlib import Path
from typing import Any

from sb3_ctd.registry.algorithms import canonical_name, roster
from sb3_ctd.settings import ExperimentSettings

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: The presets of this folder, by experiment (``sb3-ctd experiment NAME``, dashes as underscores).
NAMES = ("ctd", "policy_at_booth", "booths", "ctu", "ctu_ablation", "ctu_additions", "layouts", "zone")


@dataclass(frozen=True)
class Quick:
    """The ``--quick`` smoke run: at most ``episodes`` episodes and ``seeds`` seeds, about
    ``evaluations`` evaluations of at most ``eval_episodes`` episodes each, at the package's
    default hyper-parameters (a preset's ``[quick]`` gives ``episodes``; the others are the
    package's defaults, the same for every experiment)."""

    episodes: int
    seeds: int = 2
    eval_episodes: int = 10
    evaluations: int = 5


@dataclass(frozen=True)
class Preset:
    """One experiment's preset (see the module's docstring for the keys of its file)."""

    name: str
    env_id: str
    quick: Quick | None = None
    defaults: dict[str, Any] = field(default_factory=dict)
    roster: str | None = None
    lead: tuple[str, ...] = ()
    full_budget: frozenset[str] = frozenset()
    baseline_episodes: int | None = None
    hyperparams: dict[str, Any] = field(default_factory=dict)
    options: dict[str, Any] = field(default_factory=dict)

    def algorithms(self) -> list[str]:
        """The registry names of the roster: the lead first, then the others as registered."""
        if self.roster is None:
            raise ValueError(f"the {self.name} preset names no roster")
        return roster(self.roster, self.lead)

    def episodes_of(self, name: str, episodes: int, baseline_episodes: int | None) -> int:
        """The budget of algorithm ``name``: ``episodes`` if it trains for the full budget, else
        ``baseline_episodes`` (None: ``episodes`` too)."""
        return episodes if canonical_name(name) in self.full_budget else baseline_episodes or episodes


def read(name: str) -> dict[str, Any]:
    """The TOML of preset ``name`` as it is written (``runs = "other"`` not applied)."""
    if name not in NAMES:
        raise ValueError(f"no preset {name!r}; known: {', '.join(NAMES)}")
    return tomllib.loads(files(__name__).joinpath(f"{name}.toml").read_text())


def load(name: str) -> Preset:
    """The preset of experiment ``name`` (``ctd``, ``policy_at_booth``, ...), checked: a key the
    shared options do not have, or an algorithm the registry does not know, is a ``ValueError``."""
    data = read(name)
    if "runs" in data:
        data = {**read(data.pop("runs")), **data}
    return from_dict(name, data)


def from_dict(name: str, data: dict[str, Any]) -> Preset:
    """A :class:`Preset` of the TOML's tables ``data``."""
    data = dict(data)
    shared = {f.name for f in fields(ExperimentSettings)}
    defaults = dict(data.pop("defaults", {}))
    unknown = sorted(set(defaults) - shared)
    if unknown:
        raise ValueError(
            f"{name} preset: [defaults] has no option {', '.join(unknown)}; known: {sorted(shared)}"
        )
    if "out" in defaults:
        defaults["out"] = Path(defaults["out"])
    preset = Preset(
        name=name,
        env_id=data.pop("env_id"),
        quick=Quick(**data.pop("quick")) if "quick" in data else None,
        defaults=defaults,
        roster=data.pop("roster", None),
        lead=tuple(canonical_name(n) for n in data.pop("lead", ())),
        full_budget=frozenset(canonical_name(n) for n in data.pop("full_budget", ())),
        baseline_episodes=data.pop("baseline_episodes", None),
        hyperparams=dict(data.pop("hyperparams", {})),
        options=data,  # what is left: the experiment's own values
    )
    if preset.roster is not None:
        preset.algorithms()  # the lead is in the roster
    return preset
