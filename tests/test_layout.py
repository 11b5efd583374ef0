"""The layout holds: no import circle among our modules, and no lower room importing a higher one.

Rooms, bottom up: protocol and dynamics import nothing of ours; controller and firmware_sim
import protocol and dynamics only (never each other); canarm imports all.  Imports inside
functions count (they run); imports under ``if TYPE_CHECKING:`` do not (they never run).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROOMS = ("protocol", "dynamics", "controller", "firmware_sim", "canarm")
ALLOWED = {
    "protocol": set(),
    "dynamics": set(),
    "controller": {"protocol", "dynamics"},
    "firmware_sim": {"protocol", "dynamics"},
    "canarm": {"protocol", "dynamics", "controller", "firmware_sim"},
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(path: Path, module: str) -> set[str]:
    """Every module of ours that ``module`` imports, wherever in the file (not TYPE_CHECKING)."""
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_pkg else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            out.add(prefix)
            out.update(f"{prefix}.{a.name}" for a in node.names)  # `from pkg import module`
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(path.read_text(), str(path)))
    return {m for m in out if m.split(".")[0] in ROOMS}


def _graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for room in ROOMS for p in (ROOT / room).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for mod, path in files.items():
        deps = set()
        for imp in _imports(path, mod):
            # the longest prefix that is one of our modules (`from pkg import name` names a module or not)
            parts = imp.split(".")
            while parts and ".".join(parts) not in files:
                parts.pop()
            if parts and ".".join(parts) != mod:
                deps.add(".".join(parts))
        graph[mod] = deps
    return graph


GRAPH = _graph()


def test_the_graph_sees_the_rooms() -> None:
    assert {"protocol.frames", "dynamics.models", "controller.adaptive", "firmware_sim.drive", "canarm.cli"} <= set(GRAPH)
    assert "dynamics.models" in GRAPH["controller.adaptive"]


@pytest.mark.parametrize("room", ROOMS)
def test_no_lower_room_imports_a_higher_one(room: str) -> None:
    bad = sorted(f"{mod} imports {dep}" for mod, deps in GRAPH.items() if mod.split(".")[0] == room
                 for dep in deps if dep.split(".")[0] not in ALLOWED[room] | {room})
    assert not bad, "; ".join(bad)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def test_no_import_circles() -> None:
    # A package's __init__ that re-exports its modules is not a circle with them unless a module
    # imports the package back; the graph keeps such edges, so this is strict.
    assert _cycles(GRAPH) == []


def test_the_cycle_finder_finds_a_cycle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def _sub_rooms(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """The graph between canarm's sub-packages (canarm.scenario, canarm.commission, ...) and
    the other rooms: a module importing another package's module makes its package depend on
    that package, as importing ``canarm.scenario.schema`` runs ``canarm/scenario/__init__``."""
    def room(mod: str) -> str:
        parts = mod.split(".")
        return ".".join(parts[:2]) if parts[0] == "canarm" and len(parts) > 2 else mod if parts[0] == "canarm" \
            else parts[0]

    out: dict[str, set[str]] = {}
    for mod, deps in graph.items():
        for dep in deps:
            if room(dep) != room(mod):
                out.setdefault(room(mod), set()).add(room(dep))
    return out


def test_no_circle_between_canarm_sub_packages() -> None:
    # e.g. canarm.scenario.loader -> canarm.commission.plans -> canarm.scenario.schema (inside a
    # function) is a circle between the two rooms even though no module imports itself back
    circles = _cycles(_sub_rooms(GRAPH))
    # canarm.analyze sits below run and hil (they write MCAP with it); --configure-only's body
    # is hil's (it opens a bus), not commission's, whose plans run's loop uses
    assert circles == [], circles


def test_the_sub_package_graph_sees_a_circle_through_a_function() -> None:
    graph = {"canarm.scenario.loader": {"canarm.commission.plans"}, "canarm.commission.plans": {"canarm.scenario.schema"},
             "canarm.scenario.schema": set()}
    assert _cycles(_sub_rooms(graph)) == [["canarm.commission", "canarm.scenario"]]
    assert _cycles(graph) == []  # what the module graph alone missed
