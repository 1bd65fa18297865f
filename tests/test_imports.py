"""The package's import structure: the maze's pure modules form a one-way chain
(``config -> core -> {mi, belief}``) that imports nothing else of the package, and no module of
the package reaches itself through imports, counting those inside functions (type-checking-only
imports aside: they never run)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "sb3_ctd"


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(path): path for path in PACKAGE.rglob("*.py")}


def _runtime_nodes(tree: ast.AST) -> list[ast.AST]:
    """Every node of ``tree`` outside ``if TYPE_CHECKING:`` blocks."""
    found: list[ast.AST] = []
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            stack.extend(node.orelse)
            continue
        found.append(node)
        stack.extend(ast.iter_child_nodes(node))
    return found


def imports(path: Path) -> set[str]:
    """The package's modules that ``path`` imports anywhere (module level or in a function)."""
    found = set()
    for node in _runtime_nodes(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("sb3_ctd"):
            found.add(node.module)
            # ``from sb3_ctd.maze import belief`` imports the module sb3_ctd.maze.belief
            names = (f"{node.module}.{a.name}" for a in node.names)
            found.update(name for name in names if name in MODULES)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("sb3_ctd"))
    own = module_name(path)
    # importing a module runs its packages' __init__ first
    parents = {".".join(m.split(".")[:k]) for m in found for k in range(1, m.count(".") + 1)}
    return ({m for m in found | parents if m in MODULES}) - {own} - _ancestors(own)


def _ancestors(module: str) -> set[str]:
    parts = module.split(".")
    return {".".join(parts[:k]) for k in range(1, len(parts))}


GRAPH = {name: imports(path) for name, path in MODULES.items()}


def test_the_maze_modules_import_one_way_and_nothing_else_of_the_package():
    maze = {name: deps for name, deps in GRAPH.items() if name.startswith("sb3_ctd.maze")}
    # generic: they import nothing of ours (the channel's maths are shared with the learners)
    channel = {"sb3_ctd.channel", "sb3_ctd.channel.sampling", "sb3_ctd.channel.information"}
    helpers = {"sb3_ctd.maze.cache"} | channel
    assert maze["sb3_ctd.maze.config"] == set()
    assert maze["sb3_ctd.maze.cache"] == set()
    assert not any(m.startswith("sb3_ctd.maze") for name in channel for m in _reachable(name))
    assert maze["sb3_ctd.maze.core"] <= {"sb3_ctd.maze.config"} | helpers
    for leaf in ("sb3_ctd.maze.mi", "sb3_ctd.maze.belief"):
        assert maze[leaf] <= {"sb3_ctd.maze.config", "sb3_ctd.maze.core"} | helpers
    assert (
        maze["sb3_ctd.maze.layouts"]
        <= {"sb3_ctd.maze.config", "sb3_ctd.maze.core", "sb3_ctd.maze.mi"} | helpers
    )
    assert all(dep.startswith("sb3_ctd.maze") or dep in helpers for deps in maze.values() for dep in deps)


def _cycle_through(start: str) -> list[str] | None:
    """A chain of imports from ``start`` back to itself, or None."""
    stack = [(start, [start])]
    seen: set[str] = set()
    while stack:
        node, path = stack.pop()
        for dep in GRAPH.get(node, ()):
            if dep == start:
                return [*path, dep]
            if dep not in seen:
                seen.add(dep)
                stack.append((dep, [*path, dep]))
    return None


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m != "sb3_ctd"))
def test_no_module_reaches_itself_through_imports(module):
    # the package's own __init__ imports the public API; a module below it that imports
    # ``sb3_ctd`` (its version, say) closes no cycle unless the __init__ imports that module
    assert _cycle_through(module) is None, " -> ".join(_cycle_through(module) or [])


def test_the_graph_sees_function_level_imports():
    # the check is only as good as its parser: an import inside a function counts
    assert "sb3_ctd.envs.render" in GRAPH["sb3_ctd.envs.pbmaze"]


LEARNER_PACKAGES = ("iql", "obl", "ctdl", "dial", "ctdul", "qmix", "maa2c", "si")


def _is_learner_module(name: str) -> bool:
    """The algorithm folders and the machinery they share in ``common/`` (evaluation and the
    callbacks, the checkpoint callback among them, compute the maze's metrics or run training:
    they are not learner code)."""
    parts = name.split(".")
    if len(parts) < 2:
        return False
    shared = parts[1] == "common" and not ({"evaluation", "callbacks", "checkpoints"} & set(parts))
    return parts[1] in LEARNER_PACKAGES or shared


def _reachable(module: str) -> set[str]:
    seen: set[str] = set()
    stack = [module]
    while stack:
        for dep in GRAPH.get(stack.pop(), ()):
            if dep not in seen:
                seen.add(dep)
                stack.append(dep)
    return seen


@pytest.mark.parametrize("module", sorted(m for m in MODULES if _is_learner_module(m)))
def test_learners_read_the_channel_protocol_not_the_maze(module):
    reached = {m for m in _reachable(module) if m.startswith(("sb3_ctd.maze", "sb3_ctd.envs"))}
    assert not reached, f"{module} reaches {sorted(reached)}"
    text = MODULES[module].read_text()
    for name in ("message_delivered", "fastest_delivery_step", "maze_state", "PBMazeConfig"):
        assert name not in text, f"{module} names the simulator's {name}"
