"""Class docstrings that list every constructor parameter, the inherited ones included.

SB3 documents each algorithm's parameters in its class docstring. The learners here are composed
from cooperative bases (``CTDL(MIShapingAlgorithm, OBL)``), so each class documents only the
parameters it adds or changes, and :func:`with_inherited_parameters` appends those of its bases
(the first description of a name along the MRO wins), so that ``help(CTDL)`` lists them all.
"""

from __future__ import annotations

import inspect
import re

_PARAM = re.compile(r"^:param (\w+):")


def parameter_docs(doc: str | None) -> tuple[str, dict[str, str]]:
    """A docstring split into its text without ``:param`` blocks and name -> block."""
    lines = inspect.cleandoc(doc or "").splitlines()
    text: list[str] = []
    params: dict[str, str] = {}
    current: list[str] | None = None
    for line in lines:
        match = _PARAM.match(line)
        if match:
            current = [line]
            params[match.group(1)] = line
            continue
        if current is not None and line.startswith("    "):
            params[_PARAM.match(current[0]).group(1)] += "\n" + line  # type: ignore[union-attr]
            continue
        current = None
        text.append(line)
    return "\n".join(text).strip(), params


def init_parameters(cls: type) -> dict[str, inspect.Parameter]:
    """The keyword parameters ``cls()`` takes over its class chain, in order: each ``__init__``
    down the MRO that passes ``**kwargs`` on adds its base's, up to the first that does not."""
    params: dict[str, inspect.Parameter] = {}
    for klass in cls.__mro__:
        init = vars(klass).get("__init__")
        if init is None or klass is object:
            continue
        signature = inspect.signature(init)
        for p in signature.parameters.values():
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name != "self":
                params.setdefault(p.name, p)
        if not any(p.kind is p.VAR_KEYWORD for p in signature.parameters.values()):
            break
    return params


def with_inherited_parameters(cls: type, stop: type) -> str:
    """``cls``'s docstring with the ``:param`` blocks of its bases up to ``stop`` appended, for
    the parameters its constructor takes (:func:`init_parameters`).

    Each class's own docstring is kept as ``_own_doc`` (the composed one replaces ``__doc__``),
    so that a base's composed list never shadows a description further down the MRO.
    """
    cls._own_doc = vars(cls).get("__doc__")  # type: ignore[attr-defined]
    text, _ = parameter_docs(cls._own_doc)  # type: ignore[attr-defined]
    accepted = init_parameters(cls)
    params: dict[str, str] = {}
    for base in cls.__mro__:
        if issubclass(base, stop):
            for name, block in parameter_docs(vars(base).get("_own_doc", base.__doc__))[1].items():
                if name != "kwargs" and name in accepted:
                    params.setdefault(name, block)
    return text + "\n\n" + "\n".join(params.values()) + "\n"
