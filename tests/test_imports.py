"""The import structure of the envs, the MI and the belief: the config is a leaf and module-level
imports form no cycle (the core reaches the MI and the belief lazily, for its table cache)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "sb3_ctd"


def imports(path: Path, module_level_only: bool) -> set[str]:
    """The ``sb3_ctd`` modules a source file imports (at module level only, or anywhere)."""
    tree = ast.parse(path.read_text())
    nodes = tree.body if module_level_only else list(ast.walk(tree))
    found = set()
    for node in nodes:
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("sb3_ctd"):
            found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("sb3_ctd"))
    return found


def test_the_config_imports_no_other_module_of_the_package():
    # the config is plain validated data: the core is compiled from it, never the other way round
    assert imports(PACKAGE / "envs" / "config.py", module_level_only=False) == set()


def test_the_envs_the_mi_and_the_belief_import_each_other_without_a_cycle():
    files = {f"sb3_ctd.envs.{p.stem}": p for p in (PACKAGE / "envs").glob("*.py") if p.stem != "__init__"}
    files |= {"sb3_ctd.mi": PACKAGE / "mi.py", "sb3_ctd.belief": PACKAGE / "belief.py"}
    graph = {name: imports(path, module_level_only=True) & set(files) for name, path in files.items()}

    def reaches(start: str, target: str, seen: set[str]) -> bool:
        return any(n == target or (n not in seen and reaches(n, target, seen | {n})) for n in graph[start])

    assert not [name for name in graph if reaches(name, name, set())]
