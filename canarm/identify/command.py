"""``canarm identify CAPTURE SCENARIO``: the arm's parameters from a capture; identify.json,
the torque plot, the summary, and (``--write-scenario``) the scenario with them.  Also the
parser of ``canarm excite`` (`canarm.identify.excite`).  Only argparse at import: numpy,
Pinocchio and the readers load when a command runs (``canarm --help`` stays light)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from ..usage import EXIT_OK, EXIT_USAGE, UsageError, out_dir

__all__ = ["add_parser", "add_excite_parser", "identify"]


def add_parser(sub: Any) -> None:
    p = sub.add_parser("identify", help="the arm's parameters from a capture (canarm's bus.log, candump, "
                       ".asc, .blf, .trc, .csv), by weighted least squares on the adaptive law's regressor")
    p.add_argument("capture", help="the capture file (any format canarm analyze reads)")
    p.add_argument("scenario", help="the scenario (file or packaged name): the arm, its nodes and drives, the rate")
    p.add_argument("--out", metavar="DIR", help="output directory (default: runs/<time>-identify-<capture>/)")
    p.add_argument("--eds", metavar="FILE", help="the drives' EDS, for their mapping when the capture and the "
                   "scenario do not say")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a key of SCENARIO (repeatable)")
    p.add_argument("--window", metavar="A:B", help="only the seconds A to B of the capture (from its first frame; "
                   "either may be left out)")
    p.add_argument("--all", action="store_true", help="the base parameters of the whole arm (QR with column "
                   "pivoting) instead of the parameters the scenario's law adapts")
    p.add_argument("--validate", metavar="CAPTURE2", help="predict the torque of this capture (whole) instead of "
                   "the last 20 %% of the window; then the fit uses all of the window")
    p.add_argument("--cutoff-hz", type=float, metavar="F", help="the low-pass cutoff (default: 10 x the "
                   "trajectory's highest frequency, at most a tenth of the rate)")
    p.add_argument("--write-scenario", metavar="FILE", help="write SCENARIO with the plant and the initial "
                   "estimates set to the identified values, ready for canarm run")
    p.add_argument("--strict", action="store_true", help="a parameter the data did not excite (relative standard "
                   "deviation over 10 %%) or an inconsistent body is an error (exit 2), not a warning")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plot")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress lines and no summary")
    p.set_defaults(func=identify)


def _window(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    a, sep, b = text.partition(":")
    try:
        lo = float(a) if a.strip() else 0.0
        hi = float(b) if b.strip() else math.inf
    except ValueError:
        lo = hi = math.nan
    if not sep or not (math.isfinite(lo) and lo >= 0 and hi > lo):
        raise UsageError(f"--window {text}: expected A:B, seconds of the capture with 0 <= A < B")
    return lo, hi


def identify(args: argparse.Namespace) -> int:
    # numpy, Pinocchio and the capture reader load here, not with the parser
    from .. import scenario as scn
    from .engine import run_identification
    from .report import print_summary, write_outputs

    s = scn.load(args.scenario, list(args.set or []))
    window = _window(args.window)
    eds = Path(args.eds) if args.eds else None
    if eds is not None and not eds.is_file():
        raise UsageError(f"--eds {eds}: no such file")
    if args.cutoff_hz is not None and not args.cutoff_hz > 0:
        raise UsageError(f"--cutoff-hz {args.cutoff_hz:g}: must be > 0")
    if args.write_scenario and args.all:
        raise UsageError("--write-scenario sets the scenario's own parameters; with --all the base parameters "
                         "combine them: identify without --all to write a scenario")
    result = run_identification(args.capture, s, eds, window=window, all_parameters=args.all,
                                validate=args.validate, cutoff_hz=args.cutoff_hz, progress=not args.quiet)
    out = out_dir(args.out, f"identify-{Path(args.capture).name}")
    files = write_outputs(out, result, plots=not args.no_plots)
    if args.write_scenario:
        from .scenario_out import write_scenario

        files.append(write_scenario(Path(args.write_scenario), s, args.scenario, result))
    if not args.quiet:
        print_summary(result, files)
    for w in result.warnings:
        print(f"canarm: warning: {w}", file=sys.stderr)
    if args.strict and result.warnings:
        print(f"canarm: error: --strict: {len(result.warnings)} warning(s), the first: {result.warnings[0]}",
              file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK


def add_excite_parser(sub: Any) -> None:
    p = sub.add_parser("excite", help="write SCENARIO with a Fourier excitation (Swevers 1997) optimised for "
                       "the identification's condition number within the joints' limits")
    p.add_argument("scenario", help="scenario file, or the name of a packaged one")
    p.add_argument("--out", metavar="FILE", required=True, help="the scenario file to write")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a key of SCENARIO (repeatable)")
    p.add_argument("--harmonics", type=int, default=5, metavar="N", help="harmonics per joint (default 5)")
    p.add_argument("--base-hz", type=float, default=0.1, metavar="F",
                   help="the fundamental frequency; the period is 1/F (default 0.1 Hz: 10 s)")
    p.add_argument("--periods", type=float, default=3.0, metavar="P", help="timing.duration_s in periods (default 3)")
    p.add_argument("--amplitude-rad", type=float, default=1.0, metavar="A",
                   help="largest excursion from the offset where no position limit is known (default 1 rad)")
    p.add_argument("--max-velocity-radps", type=float, default=3.0, metavar="V",
                   help="joint speed limit where none is known (default 3 rad/s)")
    p.add_argument("--all", action="store_true", help="optimise for the whole arm's base parameters")
    p.add_argument("--iterations", type=int, default=400, metavar="K", help="search steps (default 400)")
    p.add_argument("--seed", type=int, default=0, help="the search's seed (default 0)")
    p.add_argument("--quiet", "-q", action="store_true", help="no summary")
    p.set_defaults(func=_excite)


def _excite(args: argparse.Namespace) -> int:
    from .excite import excite  # numpy and the arm models load here, not with the parser

    return excite(args)
