"""The layout holds: no import circle among our modules, no lower room importing a higher one,
and no module longer than ~600 lines unless its docstring says why.

Rooms, bottom up: protocol and dynamics import nothing of ours; controller and firmware_sim
import protocol and dynamics only (never each other); canarm imports all.  Every ``.py`` of
every package is a module of the graph, a package's ``__init__`` included.  Imports inside
functions count (they run), and so do imports under ``if TYPE_CHECKING:``: a type a module
names is a dependency a reader follows, and a circle through it is a circle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROOMS = ("protocol", "dynamics", "controller", "firmware_sim", "canarm", "scenarios")
ALLOWED = {
    "protocol": set(),
    "dynamics": set(),
    "controller": {"protocol", "dynamics"},
    "firmware_sim": {"protocol", "dynamics"},
    "canarm": {"protocol", "dynamics", "controller", "firmware_sim"},
    "scenarios": set(),  # the packaged scenario files: data
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(source: str, module: str, is_pkg: bool) -> set[str]:
    """Every module of ours that ``module`` imports, wherever in the file (TYPE_CHECKING too)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_pkg else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            # `from pkg import name`: the module pkg.name if there is one, else pkg (see _graph)
            out.update(f"{prefix}.{a.name}" for a in node.names)
    return {m for m in out if m.split(".")[0] in ROOMS}


def _graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for room in ROOMS for p in (ROOT / room).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for mod, path in files.items():
        deps = set()
        for imp in _imports(path.read_text(), mod, path.name == "__init__.py"):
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


def test_imports_inside_functions_and_under_type_checking_count() -> None:
    # main's circle before: canarm.plan named Scenario under TYPE_CHECKING, the package's
    # __init__ names its loader there, and the loader imported canarm.plan inside a function
    plan = "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .scenario import Scenario\n"
    init = "if TYPE_CHECKING:\n    from .loader import load\n"
    loader = "def check(s):\n    from ..plan import capacity_violation\n"
    graph = {"canarm.plan": _imports(plan, "canarm.plan", False),
             "canarm.scenario": _imports(init, "canarm.scenario", True),
             "canarm.scenario.loader": _imports(loader, "canarm.scenario.loader", False)}
    assert graph == {"canarm.plan": {"canarm.scenario.Scenario"},
                     "canarm.scenario": {"canarm.scenario.loader.load"},
                     "canarm.scenario.loader": {"canarm.plan.capacity_violation"}}
    graph = {m: {d.rsplit(".", 1)[0] for d in deps} for m, deps in graph.items()}
    assert _cycles(graph) == [["canarm.plan", "canarm.scenario", "canarm.scenario.loader"]]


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


#: A module may be longer than this if its docstring says why (a line with "lines" in it).
MAX_LINES = 600


def _long_modules() -> list[str]:
    out = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT)
        if rel.parts[0].startswith(".") or rel.parts[0] in ("build", "site") or "node_modules" in rel.parts:
            continue
        text = path.read_text()
        n = text.count("\n")
        doc = ast.get_docstring(ast.parse(text)) or ""
        if n > MAX_LINES and not _says_why(doc):
            out.append(f"{rel}: {n} lines")
    return out


def _says_why(doc: str) -> bool:
    """The docstring has a sentence about its length: 'N lines' or 'longer than'."""
    import re

    return bool(re.search(r"\b\d[\d ,]* lines\b|longer than", doc))


def test_no_module_is_long_without_saying_why() -> None:
    long = _long_modules()
    assert not long, f"over {MAX_LINES} lines with no reason in the docstring: " + "; ".join(long)


def test_the_length_check_reads_the_docstring() -> None:
    assert _says_why("The cycle table.\n\nOne module on purpose (about 880 lines): it is the wire table.")
    assert not _says_why("The cycle table.")


#: The hand codecs of the default mapping's PDOs (protocol.pdo_default) are the reference the
#: compiled ones are tested against: nothing of canarm's sends a PDO with them.
_HAND_PDO_ENCODERS = {"encode_rpdo1", "encode_tpdo1", "encode_tpdo2"}
_MAY_NAME_THEM = {"protocol.pdo_default", "protocol.dispatch", "protocol"}


def _hand_pdo_encoder_uses(source: str) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in ("protocol", "pdo_default", "dispatch"):
            out += [a.name for a in node.names if a.name in _HAND_PDO_ENCODERS
                    or (a.name == "encode" and node.module in ("protocol", "protocol.dispatch", "dispatch"))]
        elif isinstance(node, ast.Attribute) and node.attr in _HAND_PDO_ENCODERS:
            out.append(node.attr)
    return out


def test_pdos_are_encoded_only_by_the_codecs_compiled_from_the_mapping() -> None:
    files = {_module_name(p): p for room in ROOMS for p in (ROOT / room).rglob("*.py")}
    bad = sorted(f"{mod} uses {name}" for mod, path in files.items() if mod not in _MAY_NAME_THEM
                 for name in _hand_pdo_encoder_uses(path.read_text()))
    assert not bad, "; ".join(bad)


def test_the_hand_pdo_encoder_check_sees_a_use() -> None:
    assert _hand_pdo_encoder_uses("from protocol.pdo_default import Rpdo1, encode_rpdo1\n") == ["encode_rpdo1"]
    assert _hand_pdo_encoder_uses("from protocol.dispatch import encode\n") == ["encode"]
    assert _hand_pdo_encoder_uses("import protocol\nprotocol.encode_tpdo2(m)\n") == ["encode_tpdo2"]
    assert _hand_pdo_encoder_uses("from protocol.sync import encode_sync\n") == []
