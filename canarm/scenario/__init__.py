"""Scenarios: YAML files of dotted keys, read into a typed, frozen `Scenario`.

A scenario is read over the built-in defaults (the paper's section 8 set-up, see
``scenarios/paper.yaml``), ``--set key=value`` overrides are applied (values YAML-typed), and
the result is checked against the schema (`canarm.scenario.schema`): unknown keys, wrong types,
non-finite numbers and out-of-range values each raise `ScenarioError` naming the dotted key, the
expected form and the value given.  `Scenario.to_dict` gives the plain data back (report.json,
sweeps, the scenario file of a child process); `get` reads a dotted key of either.

The loader and the schema are imported on first use (PEP 562), so that ``canarm --help`` and
the parsers that only need `ScenarioError` do not pay for msgspec.
"""

from importlib import import_module
from typing import TYPE_CHECKING, Any

from .errors import ScenarioError

if TYPE_CHECKING:
    from .loader import _scenario_dirs, get, key_tree, load, packaged, parse_override, resolve_path
    from .schema import PARAMETERS, SECTIONS, Scenario

    #: Every key, as nested dicts (a section maps to its keys); sweeps check their axes with it.
    SCHEMA: dict[str, Any]

_FROM = {
    "get": "loader", "key_tree": "loader", "load": "loader", "parse_override": "loader", "resolve_path": "loader",
    "packaged": "loader",
    "_scenario_dirs": "loader", "PARAMETERS": "schema", "SECTIONS": "schema", "Scenario": "schema",
}


def __getattr__(name: str) -> Any:
    if name == "SCHEMA":
        value: Any = import_module(".loader", __name__).key_tree()
    elif name in _FROM:
        value = getattr(import_module(f".{_FROM[name]}", __name__), name)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


__all__ = ["PARAMETERS", "SCHEMA", "SECTIONS", "Scenario", "ScenarioError", "get", "key_tree", "load",
           "packaged", "parse_override", "resolve_path", "_scenario_dirs"]
