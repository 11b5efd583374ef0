"""``canarm sweep``'s arguments. Apart from `command` so that building the command line (every
``canarm`` invocation, ``--help`` included) imports none of the sweep machinery or numpy."""

from __future__ import annotations

import argparse
from typing import Any


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "sweep", help="run a study: many lockstep runs over a grid and/or Monte-Carlo samples, one row each",
        description="Run a study (YAML: base, seed, set, grid, random, samples, convergence, engine); "
                    "re-running into the same --out runs only the points without a result.")
    p.add_argument("study", help="study file (see studies/)")
    p.add_argument("--out", metavar="DIR", help="output directory (default: sweeps/<study name>/; re-use it to resume)")
    p.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: every core)")
    p.add_argument("--cluster", metavar="ADDRESS",
                   help="run on a Dask distributed scheduler, e.g. tcp://10.0.0.5:8786 (pip install 'canarm[cluster]')")
    p.add_argument("--limit", type=int, metavar="N", help="run at most N of the missing points, then stop")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress line")
    p.set_defaults(func=_cmd_sweep)
    return p


def _cmd_sweep(args: argparse.Namespace) -> int:
    from .command import cmd_sweep

    return cmd_sweep(args)
