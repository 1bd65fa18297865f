"""Run settings as data: one dataclass field per setting, with its default and its help.

:class:`TrainSettings` is everything ``sb3-ctd train`` is told, :class:`ExperimentSettings` the
options every experiment shares (those it shares with a run are the run's own fields). The
command lines are generated from the fields (:func:`add_arguments`), so each default and each
help text is written once, here: a field's ``metadata`` holds its ``help`` (``%(default)s`` in
it is the default; a default not named is appended), and optionally its ``flag`` (else
``--name-with-dashes``), ``metavar``, ``positional``, ``group`` (mutually exclusive options),
``minimum`` (checked by :meth:`TrainSettings.check`) and ``zero`` (what 0 means, when allowed).

Every setting is checked with its type before anything is built or written: an integer setting
(a field, or a hyper-parameter the algorithm's constructor types ``int``) takes an integral
float as that integer (``16.0`` is 16, ``1e4`` 10000) and refuses any other float.

The training layer (:mod:`sb3_ctd.training`) takes a :class:`TrainSettings` and knows no command
line: its errors (:class:`SettingsError`) name the field, which the command line shows as its flag
(:func:`flag`).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from dataclasses import MISSING, Field, dataclass, field, fields
from pathlib import Path
from types import UnionType
from typing import Any, Union, get_args, get_origin, get_type_hints

from sb3_ctd.common.docs import init_parameters
from sb3_ctd.registry.algorithms import canonical_name, get_algorithm
from sb3_ctd.registry.envs import resolve_env_id
from sb3_ctd.registry.models import check_hyperparameters

PROG = "sb3-ctd"
#: Where a :class:`SettingsError`'s message names its field.
FIELD = "{field}"


class SettingsError(ValueError):
    """A bad setting of a run (an unknown algorithm, a negative budget, a run directory that holds
    another run): the command line reports it as one line with exit status 2.

    :param message: what is wrong; ``{field}`` in it stands for the setting (``n_envs`` here,
        ``--n-envs`` on the command line).
    :param field: the setting's field name, if the error is about one.
    """

    def __init__(self, message: str, field: str | None = None):
        super().__init__(message, field)  # both again: it pickles (from a worker)
        self.message, self.field = message, field

    def render(self, name: Callable[[str], str] = str) -> str:
        """The message with the field shown as ``name(field)`` (the command line: :func:`flag`)."""
        if self.field is None:
            return self.message
        shown = name(self.field)
        return self.message.replace(FIELD, shown) if FIELD in self.message else f"{shown}: {self.message}"

    def __str__(self) -> str:
        return self.render()


def parse_kwargs(items: Sequence[str] | None, option: str) -> dict[str, Any]:
    """``k=v`` pairs (``option``: the setting they are for, for the error); values are JSON when
    they parse (``0.3``, ``true``, ``[1, 2]``), else strings."""
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise SettingsError(f"{FIELD} expects key=value pairs, got {item!r}", option)
        try:
            out[key] = json.loads(text)
        except json.JSONDecodeError:
            out[key] = text
    return out


def _integral(value: Any) -> Any:
    """``value`` as an ``int`` when it is an integral float (``16.0``), else as it is."""
    return int(value) if isinstance(value, float) and value.is_integer() else value


def _is_integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def integer_hyperparameters(algo: str) -> frozenset[str]:
    """The hyper-parameters of algorithm ``algo`` that take a whole number where they take a
    number: the constructor types them ``int`` and not ``float`` (``batch_size: int``,
    ``train_freq: int | tuple[int, str]``); empty for an unknown algorithm (its check names it)."""
    try:
        cls = get_algorithm(algo).cls
    except ValueError:
        return frozenset()
    names = set()
    for name, parameter in init_parameters(cls).items():
        hint = parameter.annotation
        text = hint if isinstance(hint, str) else getattr(hint, "__name__", str(hint))
        alternatives = {part.strip() for part in text.split("|")}
        if "int" in alternatives and "float" not in alternatives:
            names.add(name)
    return frozenset(names)


def _setting(default: Any = MISSING, help: str = "", **metadata: Any) -> Any:
    """A settings field: ``default`` (a dict default is a fresh ``{}`` each time) and its metadata."""
    if isinstance(default, dict):
        return field(default_factory=dict, metadata={"help": help, **metadata})
    return field(default=default, metadata={"help": help, **metadata})


@dataclass(frozen=True)
class TrainSettings:
    """Everything ``sb3-ctd train`` is told; the fields of :meth:`run` define the run (a directory
    only resumes a run with the same ones), the others only how it is logged."""

    algo: str = _setting(
        help="algorithm name or label, any case (see below)", positional=True, metavar="ALGO"
    )
    env_id: str = _setting(help="e.g. sb3_ctd/SPBMaze-v0 (or SPBMaze-v0)", flag="--env", metavar="ENV_ID")
    seed: int = _setting(help="the run's seed (model, training envs and, derived from it, evaluations)")
    out: Path = _setting(help="run directory", metavar="DIR")
    episodes: int = _setting(
        12_000,
        "total training episodes, summed over the envs: training stops at the step on which the "
        "N-th ends, and other envs' episodes that end on that same step count too (at most "
        "N_ENVS - 1 more)",
        group="budget",
        minimum=1,
    )
    timesteps: int | None = _setting(None, "total env steps instead of episodes", group="budget", minimum=1)
    n_envs: int = _setting(
        8,
        "envs stepped in lockstep, at most the budget (default: %(default)s; the updates per "
        "finished episode stay the same)",
        minimum=1,
    )
    eval_freq: int = _setting(20, "evaluate every E episodes", minimum=0, zero="never")
    eval_episodes: int = _setting(20, "episodes per evaluation", minimum=1)
    stop_when_solved: int = _setting(
        0,
        "stop once the greedy task return has held >= 0.95 for N evaluations in a row (the run is "
        "then finished)",
        minimum=0,
        zero="train to the budget",
    )
    checkpoint_freq: int = _setting(500, "checkpoint every N episodes", minimum=0, zero="never")
    log_interval: int = _setting(100, "log training stats every N episodes")
    progress_freq: int = _setting(
        200, "a progress line (stdout, DIR/progress.log) every N episodes", minimum=0, zero="at the end"
    )
    env_kwargs: dict[str, Any] = _setting({}, "env arguments, e.g. noise=0.3 use_intermediate_reward=true")
    hyperparams: dict[str, Any] = _setting({}, "hyper-parameters, e.g. learning_starts=500 batch_size=16")

    def __post_init__(self) -> None:
        """Integral floats of integer settings become ints (``batch_size=16.0`` is 16, ``1e4``
        10000), so that a run is recorded, compared and resumed with the same values; any other
        bad value is left for :meth:`check` to refuse."""
        for name in _integer_fields(type(self)):
            object.__setattr__(self, name, _integral(getattr(self, name)))
        integers = integer_hyperparameters(self.algo)
        typed = {k: _integral(v) if k in integers else v for k, v in self.hyperparams.items()}
        object.__setattr__(self, "hyperparams", typed)

    @property
    def budget(self) -> tuple[str, int]:
        return ("episodes", self.episodes) if self.timesteps is None else ("timesteps", self.timesteps)

    def run(self) -> dict[str, Any]:
        """The settings that define the run (``config.json``'s ``run``), the algorithm by its
        registry name."""
        unit, amount = self.budget
        return {
            "algo": canonical_name(self.algo),
            "env_id": self.env_id,
            "env_kwargs": self.env_kwargs,
            "hyperparams": self.hyperparams,
            "seed": self.seed,
            "n_envs": self.n_envs,
            "budget": {unit: amount},
            "eval_freq": self.eval_freq,
            "eval_episodes": self.eval_episodes,
            # only when set: a run directory of 0.1.0 (no stop rule) resumes as it is
            **({"stop_when_solved": self.stop_when_solved} if self.stop_when_solved else {}),
        }

    def argv(self) -> list[str]:
        """The ``sb3-ctd train`` arguments that give these settings: the algorithm, the env and the
        budget, then every other setting (K=V settings only when not empty)."""
        unit, amount = self.budget
        args = ["train", canonical_name(self.algo), flag("env_id"), self.env_id, flag(unit), str(amount)]
        for name in setting_names(type(self)):
            value = getattr(self, name)
            if name in ("algo", "env_id", "episodes", "timesteps"):
                continue
            if isinstance(value, dict):
                args += [flag(name), *(f"{k}={json.dumps(v)}" for k, v in value.items())] if value else []
            else:
                args += [flag(name), str(value)]
        return args

    def command(self) -> str:
        """The ``sb3-ctd train`` command of these settings (what ``config.json`` records)."""
        return " ".join([PROG, *self.argv()])

    def check(self) -> None:
        """A :class:`SettingsError` for a bad value, before anything is built (the env kwargs and
        the hyper-parameters' values are checked by building them:
        :func:`sb3_ctd.training.check_buildable`)."""
        try:
            canonical_name(self.algo)
            resolve_env_id(self.env_id)
            check_hyperparameters(self.algo, self.hyperparams)
        except ValueError as error:
            raise SettingsError(str(error)) from error
        integers = integer_hyperparameters(self.algo)
        for key, value in self.hyperparams.items():
            if key in integers and isinstance(value, float | bool):  # train_freq's tuple is the model's
                name = canonical_name(self.algo)
                raise SettingsError(f"{name}: hyper-parameter {key} must be an integer, got {value!r}")
        for name in _integer_fields(type(self)):
            value = getattr(self, name)
            if value is not None and not _is_integer(value):
                raise SettingsError(f"{FIELD} must be an integer, got {value!r}", name)
        unit, amount = self.budget
        for f in fields(self):
            if "minimum" not in f.metadata or (f.metadata.get("group") == "budget" and f.name != unit):
                continue
            value, minimum = getattr(self, f.name), f.metadata["minimum"]
            if value is not None and value < minimum:
                raise SettingsError(f"{FIELD} must be >= {minimum}, got {value}", f.name)
        if self.n_envs > amount:  # every env runs at least one episode (or step)
            raise SettingsError(
                f"{FIELD} must be <= the budget of {amount} {unit}, got {self.n_envs}", "n_envs"
            )


def _like(name: str, **metadata: Any) -> Any:
    """A field with the default and the metadata of :class:`TrainSettings`' ``name`` (``metadata``
    on top): a setting a run and an experiment share is written once."""
    train = {f.name: f for f in fields(TrainSettings)}[name]
    meta = {**train.metadata, **metadata}
    if train.default_factory is not MISSING:
        return field(default_factory=train.default_factory, metadata=meta)
    return field(default=train.default, metadata=meta)


@dataclass(frozen=True)
class ExperimentSettings:
    """The options every ``sb3-ctd experiment`` takes; an experiment's preset
    (``sb3_ctd/experiments/presets``) gives its own defaults for ``episodes``, ``out`` and
    ``eval_freq``."""

    episodes: int = _like("episodes")
    seeds: int = _setting(4, "seeds per setting (default: %(default)s, the paper's)", minimum=1)
    out: Path = _setting(Path("outputs"), "output directory")
    quick: bool = _setting(
        False, "a few-minute smoke run: the preset's short budget, few seeds, the package's hyper-parameters"
    )
    workers: int | None = _setting(None, "parallel processes (default: one per core)", minimum=1)
    ray: str | None = _setting(
        None,
        "run on Ray: 'local' (start it here), 'auto' (this machine's cluster) or ray://HOST:10001",
        metavar="ADDRESS",
    )
    eval_freq: int = _like("eval_freq", minimum=1)  # the figures are drawn from the evaluations
    eval_episodes: int = _like("eval_episodes")
    n_envs: int = _like("n_envs")
    stop_when_solved: int = _like("stop_when_solved")
    hyperparams: dict[str, Any] = _like("hyperparams")


# ---------------------------------------------------------------------------- command lines
def setting_names(cls: type) -> list[str]:
    """The fields of ``cls`` that are settings (a subclass's extra fields, e.g. a job's label, are not)."""
    return [f.name for f in fields(cls) if "help" in f.metadata]


def _all_fields() -> Iterable[Field]:
    yield from fields(TrainSettings)
    yield from fields(ExperimentSettings)


def flag(name: str) -> str:
    """The command line's name of the setting ``name`` (``n_envs`` -> ``--n-envs``, ``env_id`` ->
    ``--env``, ``algo`` -> ``ALGO``); a name that is already a flag stays as it is."""
    if name.startswith("-"):
        return name
    for f in _all_fields():
        if f.name == name and "flag" in f.metadata:
            return f.metadata["flag"]
        if f.name == name and f.metadata.get("positional"):
            return f.metadata.get("metavar", name.upper())
    return "--" + name.replace("_", "-")


def _integer_fields(cls: type) -> list[str]:
    """The settings of ``cls`` typed ``int`` (or ``int | None``)."""
    hints = get_type_hints(cls)
    return [name for name in setting_names(cls) if _base_type(hints[name]) is int]


def _base_type(hint: Any) -> Any:
    """``int`` of ``int | None``; ``dict`` of ``dict[str, Any]``."""
    if get_origin(hint) in (Union, UnionType):
        hint = next(arg for arg in get_args(hint) if arg is not type(None))
    return get_origin(hint) or hint


def _default(f: Field) -> Any:
    return f.default_factory() if f.default_factory is not MISSING else f.default


def _help(text: str, default: Any, metadata: Mapping[str, Any]) -> str:
    """``text`` with the default (unless it names it) and what 0 means, if 0 is allowed."""
    notes = []
    if "%(default)" not in text and not (default is MISSING or default is None or default is False):
        notes += [] if isinstance(default, dict) else ["default: %(default)s"]
    if metadata.get("minimum") == 0 and "zero" in metadata:
        notes.append(f"0: {metadata['zero']}")
    return f"{text} ({'; '.join(notes)})" if notes else text


def add_arguments(
    parser: argparse.ArgumentParser,
    cls: type,
    *,
    only: Collection[str] | None = None,
    defaults: Mapping[str, Any] | None = None,
    notes: Mapping[str, str] | None = None,
) -> None:
    """Add an option (or a positional) to ``parser`` for each setting of ``cls``, in field order.

    A field without a default is required; a bool is a switch; a dict is ``K=V`` pairs (the parsed
    value is the list of them: :func:`from_args` reads it). Fields of one ``group`` are mutually
    exclusive.

    :param only: the settings to add (default: all).
    :param defaults: other defaults than the fields' (an experiment's preset).
    :param notes: text appended to a setting's help.
    """
    hints = get_type_hints(cls)
    chosen = [f for f in fields(cls) if "help" in f.metadata and (only is None or f.name in only)]
    groups: dict[str, argparse._MutuallyExclusiveGroup] = {}
    for f in chosen:
        meta, kind = f.metadata, _base_type(hints[f.name])
        default = (defaults or {}).get(f.name, _default(f))
        options: dict[str, Any] = {"help": _help(meta["help"] + (notes or {}).get(f.name, ""), default, meta)}
        if "metavar" in meta:
            options["metavar"] = meta["metavar"]
        if kind is bool:
            options["action"] = "store_true"
        elif kind is dict:
            options.update(nargs="*", metavar=meta.get("metavar", "K=V"))
        elif kind is not str:
            options["type"] = kind
        if meta.get("positional"):
            parser.add_argument(f.name, **options)
            continue
        if default is MISSING:
            options["required"] = True
        elif kind is not dict:
            options["default"] = default
        target: Any = parser
        group = meta.get("group")
        if group is not None and sum(other.metadata.get("group") == group for other in chosen) > 1:
            if group not in groups:
                groups[group] = parser.add_mutually_exclusive_group()
            target = groups[group]
        target.add_argument(flag(f.name), dest=f.name, **options)


def from_args(cls: type, args: argparse.Namespace, **values: Any) -> Any:
    """An instance of ``cls`` from parsed ``args`` (the settings it has; ``K=V`` lists parsed) and
    ``values`` (the others, or instead)."""
    hints = get_type_hints(cls)
    for f in fields(cls):
        if f.name in values or not hasattr(args, f.name):
            continue
        value = getattr(args, f.name)
        values[f.name] = parse_kwargs(value, f.name) if _base_type(hints[f.name]) is dict else value
    return cls(**values)
