"""``canarm eds``: the drive's EDS, written from its one dictionary (protocol/od.py)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..usage import UsageError


def cmd_eds(args: argparse.Namespace) -> int:
    """Write the EDS (the scenario's ``drive.*`` values as defaults) to --out or stdout."""
    from protocol.eds import eds_text
    from protocol.od import DriveDefaults

    defaults = DriveDefaults()
    if getattr(args, "scenario", None) is not None:
        from .. import scenario as scn

        s = scn.load(args.scenario, list(args.set or []))
        try:
            defaults = DriveDefaults.from_scenario(s.drive, s.timing.rate_hz, s.bus.tpdo2_every)
        except ValueError as exc:
            raise scn.ScenarioError(str(exc)) from None
    text = eds_text(defaults)
    if args.out in (None, "-"):
        sys.stdout.write(text)
        return 0
    try:
        with Path(args.out).open("w", encoding="utf-8", newline="") as fh:
            fh.write(text)
    except OSError as exc:
        raise UsageError(f"--out {args.out}: cannot write ({exc.strerror})") from None
    print(f"wrote {args.out}")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eds", help="write the simulated drive's EDS (default: canarm's defaults, to stdout)")
    p.add_argument("scenario", nargs="?", default=None,
                   help="take the power-on defaults from this scenario's drive section (default: canarm's own)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key (repeatable)")
    p.add_argument("--out", metavar="FILE", help="file to write (default: stdout)")
    p.set_defaults(func=cmd_eds)

