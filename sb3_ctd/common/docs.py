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


def with_inherited_parameters(cls: type, stop: type) -> str:
    """``cls``'s docstring with the ``:param`` blocks of its bases up to ``stop`` appended.

    Each class's own docstring is kept as ``_own_doc`` (the composed one replaces ``__doc__``),
    so that a base's composed list never shadows a description further down the MRO.
    """
    cls._own_doc = vars(cls).get("__doc__")  # type: ignore[attr-defined]
    text, _ = parameter_docs(cls._own_doc)  # type: ignore[attr-defined]
    params: dict[str, str] = {}
    for base in cls.__mro__:
        if issubclass(base, stop):
            for name, block in parameter_docs(vars(base).get("_own_doc", base.__doc__))[1].items():
                if name != "kwargs":
                    params.setdefault(name, block)
    return text + "\n\n" + "\n".join(params.values()) + "\n"
