"""The algorithm registry itself: the names the command line and the experiments know.

An entry is a class, the hyper-parameters that distinguish it from the class defaults, the env
overrides that define it (the paper's IQL + IR is IQL on a maze with
``use_intermediate_reward=True``, so ``iql_ir`` changes the env, not the learner), its colour in
the figures and the experiments whose figures show it. New learners join with
:func:`register_algorithm`: an algorithm's folder and one entry here is all an algorithm needs to
be trained by ``sb3-ctd train``, drawn in its colour and run by the experiments it names.

Each entry has one name (``iql_ir``: run directories, ``config.json``) and one display label
(``IQL+IR``: figures and result files); the command line accepts either, in any case.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from sb3_ctd.common.base import RecurrentMultiAgentAlgorithm
from sb3_ctd.ctdl import CTDL
from sb3_ctd.ctdul import CTDUL
from sb3_ctd.dial import DIAL
from sb3_ctd.iql import IQL, IQLMI
from sb3_ctd.maa2c import MAA2C
from sb3_ctd.obl import OBL
from sb3_ctd.qmix import QMIX
from sb3_ctd.si import SI

#: The experiments' rosters an entry can name (``sb3_ctd/experiments/presets/*.toml`` say which
#: is which): ``channel_given`` is the staged check of ``ctu --channel-given``, ``zone`` the
#: speaker-listener zone experiment's.
ROSTERS = (
    "ctd",
    "policy_at_booth",
    "ctu",
    "ctu_ablation",
    "ctu_additions",
    "channel_given",
    "layouts",
    "zone",
)


@dataclass(frozen=True)
class AlgorithmSpec:
    """One registry entry.

    :param cls: the algorithm class.
    :param label: the name figures and result files show (``IQL+IR``).
    :param kwargs: hyper-parameters passed to ``cls`` on top of its defaults.
    :param env_overrides: PBMaze config fields the algorithm's training env must have.
    :param description: one line for ``sb3-ctd train --help``.
    :param policy: the policy name passed to ``cls``.
    :param colour: its colour in every figure (None: matplotlib's colour cycle).
    :param experiments: the rosters (:data:`ROSTERS`) whose figures show it.
    """

    cls: type[RecurrentMultiAgentAlgorithm]
    label: str
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    env_overrides: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""
    policy: str = "MlpLstmPolicy"
    colour: str | None = None
    experiments: tuple[str, ...] = ()


ALGORITHMS: dict[str, AlgorithmSpec] = {}


def register_algorithm(name: str, spec: AlgorithmSpec) -> None:
    """Add an entry; its name and label must not be taken (case-insensitively) by another one, and
    the rosters it names must exist."""
    taken = {key.lower() for known, other in ALGORITHMS.items() for key in (known, other.label)}
    for key in (name, spec.label):
        if key.lower() in taken:
            raise ValueError(f"algorithm {key!r} is already registered")
    unknown = sorted(set(spec.experiments) - set(ROSTERS))
    if unknown:
        raise ValueError(f"{name}: unknown experiments {unknown}; known: {', '.join(ROSTERS)}")
    ALGORITHMS[name] = spec


def unregister_algorithm(name: str) -> AlgorithmSpec:
    """Remove the entry of ``name`` (a registry name or a label) and return it."""
    return ALGORITHMS.pop(canonical_name(name))


def canonical_name(name: str) -> str:
    """The registry name of ``name``, itself a registry name or a label in any case (``IQL+IR``,
    ``iql_ir`` and ``Iql_Ir`` are all ``iql_ir``)."""
    for known, spec in ALGORITHMS.items():
        if name.lower() in (known.lower(), spec.label.lower()):
            return known
    raise ValueError(f"unknown algorithm {name!r}; known: {', '.join(ALGORITHMS)}")


def get_algorithm(name: str) -> AlgorithmSpec:
    """The entry of ``name`` (a registry name or a label, see :func:`canonical_name`)."""
    return ALGORITHMS[canonical_name(name)]


def label(name: str) -> str:
    """The display label of ``name`` (``iql_ir`` -> ``IQL+IR``)."""
    return get_algorithm(name).label


def algorithm_class(class_name: str) -> type[RecurrentMultiAgentAlgorithm]:
    """The registered class called ``class_name`` (what a saved model records as ``_algorithm``)."""
    for spec in ALGORITHMS.values():
        if spec.cls.__name__ == class_name:
            return spec.cls
    raise ValueError(f"no registered algorithm class {class_name!r}")


def roster(experiment: str, lead: tuple[str, ...] | list[str] = ()) -> list[str]:
    """The registry names of the entries that name ``experiment``: ``lead`` first (in its order,
    each of them must be in the roster), then the others in the order they were registered."""
    if experiment not in ROSTERS:
        raise ValueError(f"unknown experiment roster {experiment!r}; known: {', '.join(ROSTERS)}")
    members = [name for name, spec in ALGORITHMS.items() if experiment in spec.experiments]
    first = [canonical_name(name) for name in lead]
    missing = [name for name in first if name not in members]
    if missing:
        raise ValueError(f"{', '.join(missing)} not in the {experiment} roster: {', '.join(members)}")
    return [*first, *(name for name in members if name not in first)]


def colours() -> dict[str, str]:
    """Label -> colour of every entry that has one (the registry as it is now)."""
    return {spec.label: spec.colour for spec in ALGORITHMS.values() if spec.colour is not None}


# ---------------------------------------------------------------------------- the entries
_CTD = ("ctd", "policy_at_booth")  # the discovery figures (SPBMaze's CTD runs)
_BASELINE = (*_CTD, "ctu")  # the baselines of the discovery and utilization figures

register_algorithm(
    "iql",
    AlgorithmSpec(
        IQL,
        "IQL",
        description="independent recurrent Q-learning",
        colour="#1f77b4",
        experiments=(*_BASELINE, "channel_given", "layouts", "zone"),
    ),
)
register_algorithm(
    "iql_ir",
    AlgorithmSpec(
        IQL,
        "IQL+IR",
        env_overrides={"use_intermediate_reward": True},
        description="IQL + intermediate reward on every live-channel step",
        colour="#2ca02c",
        experiments=(*_BASELINE, "zone"),
    ),
)
register_algorithm(
    "iql_mi",
    AlgorithmSpec(IQLMI, "IQL+MI", description="IQL + MI reward and MI loss", colour="#ff7f0e"),
)
register_algorithm(
    "obl",
    AlgorithmSpec(
        OBL,
        "OBL",
        description="off-belief learning, exact pi_0 belief",
        colour="#9467bd",
        experiments=(*_BASELINE, "zone"),
    ),
)
register_algorithm(
    "obl_ir",
    AlgorithmSpec(
        OBL,
        "OBL+IR",
        env_overrides={"use_intermediate_reward": True},
        description="OBL + intermediate reward",
        colour="#8c564b",
        experiments=("policy_at_booth",),
    ),
)
register_algorithm(
    "ctdl",
    AlgorithmSpec(
        CTDL,
        "CTDL",
        description="cheap talk discovery learning (OBL + MI)",
        colour="#d62728",
        experiments=(*_CTD, "zone"),
    ),
)
register_algorithm(
    "qmix",
    AlgorithmSpec(
        QMIX,
        "QMIX",
        description="QMIX: monotonic mixer of recurrent Q-nets",
        colour="#e377c2",
        experiments=(*_BASELINE, "zone"),
    ),
)
register_algorithm(
    "maa2c",
    AlgorithmSpec(
        MAA2C,
        "MAA2C",
        description="multi-agent A2C, central state critic",
        colour="#bcbd22",
        experiments=(*_BASELINE, "zone"),
    ),
)
register_algorithm(
    "si",
    AlgorithmSpec(
        SI,
        "SI",
        description="IQL + social-influence reward for the sender",
        colour="#17becf",
        experiments=_BASELINE,
    ),
)
register_algorithm(
    "dial",
    AlgorithmSpec(
        DIAL,
        "IQL+DIAL",
        description="IQL + DIAL over delivered episodes",
        colour="#393b79",
        experiments=("channel_given",),
    ),
)
register_algorithm(
    "ctdul",
    AlgorithmSpec(
        CTDUL,
        "CTDUL",
        description="cheap talk discovery and utilization (CTDL, then IQL + DIAL)",
        colour="#000000",
        experiments=("ctu", "ctu_ablation", "ctu_additions", "layouts", "zone"),
    ),
)
register_algorithm(
    "ctdul_st",
    AlgorithmSpec(
        CTDUL,
        "CTDUL (ST-DRU)",
        kwargs={"utilization": "dial_st"},
        description="CTDL, then IQL + DIAL with the straight-through DRU",
        colour="#3182bd",
    ),
)
register_algorithm(
    "ctdul_pl",
    AlgorithmSpec(
        CTDUL,
        "CTDUL (listening)",
        kwargs={"utilization": "dial_pl"},
        description="CTDL, then IQL + DIAL with a positive-listening bias on the receiver",
        colour="#31a354",
    ),
)
register_algorithm(
    "ctdul_vdn",
    AlgorithmSpec(
        CTDUL,
        "CTDUL (VDN)",
        kwargs={"utilization": "vdn_dial"},
        description="CTDL, then value decomposition (VDN) under DIAL",
        colour="#e6550d",
    ),
)
register_algorithm(
    "obl_dial",
    AlgorithmSpec(
        CTDUL,
        "OBL+DIAL",
        kwargs={"beta": 0.0, "kappa": 0.0},
        description="ablation: OBL, then IQL + DIAL (no MI)",
        colour="#8c6d31",
        experiments=("ctu_ablation",),
    ),
)
register_algorithm(
    "ctdl_iql",
    AlgorithmSpec(
        CTDUL,
        "CTDL+IQL",
        kwargs={"utilization": "iql"},
        description="ablation: CTDL, then IQL (no DIAL)",
        colour="#7b4173",
        experiments=("ctu_ablation",),
    ),
)
register_algorithm(
    "iql_mi_dial",
    AlgorithmSpec(
        CTDUL,
        "IQL+MI+DIAL",
        kwargs={"discovery_targets": "iql"},
        description="ablation: IQL + MI, then IQL + DIAL (no OBL)",
        colour="#fdae6b",
        experiments=("ctu_ablation",),
    ),
)
register_algorithm(
    "ctdul_no_bonus",
    AlgorithmSpec(
        CTDUL,
        "CTDUL-bonus",
        kwargs={"delivery_bonus": 0.0},
        description="ablation: CTDUL without the delivery bonus after the switch",
        colour="#e7ba52",
        experiments=("ctu_additions",),
    ),
)
register_algorithm(
    "ctdul_one_step",
    AlgorithmSpec(
        CTDUL,
        "CTDUL-held",
        kwargs={"exploration_repeat": None},
        description="ablation: CTDUL with one-step epsilon (no held exploration)",
        colour="#ad494a",
        experiments=("ctu_additions",),
    ),
)
register_algorithm(
    "ctdul_fixed_switch",
    AlgorithmSpec(
        CTDUL,
        "CTDUL-auto",
        kwargs={"switch": "fixed"},
        description="ablation: CTDUL switching at n_discovery_episodes (no automatic switch)",
        colour="#6b6ecf",
        experiments=("ctu_additions",),
    ),
)
register_algorithm(
    "ctdul_paper",
    AlgorithmSpec(
        CTDUL,
        "CTDUL (paper)",
        kwargs={"delivery_bonus": 0.0, "exploration_repeat": None, "switch": "fixed"},
        description="ablation: the paper's Algorithm 1 as written (none of the three additions)",
        colour="#9c9ede",
        experiments=("ctu_additions",),
    ),
)
