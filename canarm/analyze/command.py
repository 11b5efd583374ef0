"""``canarm analyze CAPTURE [SCENARIO]``: read, analyse, write report.json, the PNGs and
(``--mcap``) run.mcap, print the summary."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from ..usage import EXIT_OK, EXIT_USAGE, UsageError, out_dir

DEFAULT_BITRATE = 1_000_000


def add_parser(sub: Any) -> None:
    p = sub.add_parser("analyze", help="the CANopen timing and latency report of a CAN capture (candump -L, "
                       ".asc, .blf, .trc, .csv, gzip, canarm's bus.log)")
    p.add_argument("capture", help="the capture file")
    p.add_argument("scenario", nargs="?", help="a scenario (file or packaged name) whose drives: mapping, "
                   "rate and bitrate to decode with")
    p.add_argument("--out", metavar="DIR", help="output directory (default: runs/<time>-analyze-<capture>/)")
    p.add_argument("--eds", metavar="FILE", help="the drives' EDS, for their mapping when the capture and the "
                   "scenario do not say")
    p.add_argument("--bitrate", type=int, metavar="B", help="bit/s for the load (default: the scenario's, else 1 Mbit/s)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a key of SCENARIO (repeatable)")
    p.add_argument("--mcap", action="store_true", help="also write run.mcap (raw frames and decoded channels)")
    p.add_argument("--cycles", action="store_true", help="also write cycles.csv: per SYNC cycle and node, the "
                   "TPDO latencies and the RPDO slack")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress lines and no summary")
    p.set_defaults(func=_cmd)


def _cmd(args: argparse.Namespace) -> int:
    return analyze(args)


def analyze(args: argparse.Namespace) -> int:
    # numpy, python-can and canopen load here, not with the parser (canarm --help stays light)
    from .engine import Analysis
    from .mapping import Mapping
    from .reader import open_capture
    from .report import build_report, summary_lines

    if args.mcap:
        from .mcapfile import require_mcap

        require_mcap()
    scenario = None
    if args.scenario:
        from .. import scenario as scn

        scenario = scn.load(args.scenario, list(args.set or []))
    elif args.set:
        raise UsageError("--set needs a SCENARIO")
    eds = Path(args.eds) if args.eds else None
    if eds is not None and not eds.is_file():
        raise UsageError(f"--eds {eds}: no such file")
    capture = open_capture(args.capture, progress=not args.quiet)
    mapping = Mapping(scenario, eds)
    period_ns = round(1e9 / scenario.timing.rate_hz) if scenario is not None else None
    out = out_dir(args.out, f"analyze-{Path(args.capture).name}") if args.cycles else None
    cycles = open(out / "cycles.csv", "w") if out is not None else None
    try:
        a = Analysis(capture, mapping, period_ns, "the scenario's timing.rate_hz" if period_ns else None, cycles)
        a.run()
    finally:
        if cycles is not None:
            cycles.close()
    if capture.frames == 0:
        why = f"; {capture.problems.bad_lines} line(s) could not be read" if capture.problems.bad_lines else ""
        print(f"canarm: error: {capture.path}: the capture has no CAN frames{why}", file=sys.stderr)
        return EXIT_USAGE
    if args.bitrate:
        bitrate, bitrate_from = float(args.bitrate), "--bitrate"
    elif scenario is not None:
        bitrate, bitrate_from = float(scenario.bus.bitrate), "the scenario's bus.bitrate"
    else:
        bitrate, bitrate_from = float(DEFAULT_BITRATE), "the default (1 Mbit/s; give --bitrate)"
    report = build_report(a, bitrate, bitrate_from, args.scenario, args.eds)
    if out is None:
        out = out_dir(args.out, f"analyze-{Path(args.capture).name}")
    (out / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    files = [out / "report.json", *([out / "cycles.csv"] if args.cycles else [])]
    if not args.no_plots:
        from .plots import write_plots

        files += write_plots(out, a, report)
    if args.mcap:
        from .mcapfile import write_capture_mcap

        files.append(write_capture_mcap(out / "run.mcap", args.capture, mapping, report))
    if not args.quiet:
        for line in summary_lines(report):
            print(line)
        print(f"wrote {', '.join(str(f) for f in files)}")
    return EXIT_OK
