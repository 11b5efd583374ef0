"""Sweeps: grid and Monte-Carlo studies over any scenario key, run point by point, one row
per run in ``results.csv``.

The modules, each importing only those above it: `hashing` (canonical form, ids, seeds) ·
`axes` (grid values, distributions, dotted keys) · `study` (the study file) · `expansion`
(points) · `point` (one point's run → one row) · `store` (results.csv) · `progress` ·
`engines` (serial, worker processes, Dask) · `plots` (summary and PNGs) · `command`
(`run_sweep`, ``canarm sweep``; the only one that uses both the engines and the plots, the
plots only when the command draws them, so importing this package loads no matplotlib) ·
`parser` (the command's arguments, importing none of the others).

The names below are imported on first use (PEP 562), as in `canarm.scenario`: the command
line imports `parser` through this package on every ``canarm`` call, ``--help`` included,
and must not pay for numpy and the engines.
"""

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .axes import Distribution, distribution, grid_values
    from .command import SweepOutcome, cmd_sweep, run_sweep
    from .expansion import Point, expand, point_scenario
    from .parser import add_parser
    from .point import TIMING_COLUMNS, Task, columns, convergence_times, run_point
    from .store import ResultStore
    from .study import Convergence, Study, load_study

_FROM = {
    "Distribution": "axes", "distribution": "axes", "grid_values": "axes",
    "SweepOutcome": "command", "cmd_sweep": "command", "run_sweep": "command",
    "Point": "expansion", "expand": "expansion", "point_scenario": "expansion",
    "add_parser": "parser",
    "TIMING_COLUMNS": "point", "Task": "point", "columns": "point", "convergence_times": "point", "run_point": "point",
    "ResultStore": "store",
    "Convergence": "study", "Study": "study", "load_study": "study",
}


def __getattr__(name: str) -> Any:
    if name not in _FROM:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(f".{_FROM[name]}", __name__), name)
    globals()[name] = value
    return value


__all__ = [
    "TIMING_COLUMNS", "Convergence", "Distribution", "Point", "ResultStore", "Study", "SweepOutcome", "Task",
    "add_parser", "cmd_sweep", "columns", "convergence_times", "distribution", "expand", "grid_values",
    "load_study", "point_scenario", "run_point", "run_sweep",
]
