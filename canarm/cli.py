"""The ``canarm`` command line.

A user's mistake (bad scenario, bad ``--set``, unwritable output) is one line on stderr and
exit status 2, never a traceback.  A run that is interrupted (Ctrl-C, SIGTERM) still writes
its report and closes its logs, then exits 130.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path
from typing import Sequence

from controller.adaptive import ConfigurationError

from . import scenario as scn

EXIT_OK = 0
EXIT_RUN_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """A mistake in what the user asked for; reported as one line, exit status 2."""


class _ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line and exit 2, like every other usage error
        self.exit(EXIT_USAGE, f"canarm: error: {message} (see {self.prog} --help)\n")


def _raise_interrupt(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def _out_dir(requested: str | None, name: str) -> Path:
    if requested:
        out = Path(requested)
    else:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        out = Path("runs") / f"{stamp}-{name.replace('/', '-')}"
        i = 1
        while out.exists():
            i += 1
            out = Path("runs") / f"{stamp}-{name.replace('/', '-')}-{i}"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot create the output directory ({exc.strerror})") from None
    return out


def _load(args: argparse.Namespace) -> dict:
    overrides = list(args.set or [])
    if getattr(args, "duration", None) is not None:
        overrides.append(f"timing.duration_s={args.duration}")
    return scn.load(args.scenario, overrides)


def cmd_run(args: argparse.Namespace) -> int:
    from .lockstep import run_lockstep
    from .report import build_report, summary_table, write_json

    s = _load(args)
    if args.compare_baseline:
        s["output"]["compare_baseline"] = True
    if args.no_plots:
        s["output"]["plots"] = False
    if s["timing"]["mode"] != "lockstep":
        raise UsageError(f"timing.mode: {s['timing']['mode']!r} is not available in this version (only 'lockstep')")
    out = _out_dir(args.out, s["name"])
    progress = None if args.quiet else sys.stderr
    result = run_lockstep(s, out, progress=progress, label=s["name"])
    baseline = None
    if s["output"]["compare_baseline"] and result.adaptive and result.status == "completed":
        base_dir = out / "baseline"
        base_dir.mkdir(exist_ok=True)
        baseline = run_lockstep(s, base_dir, adaptive=False, progress=progress, label=f"{s['name']} (non-adaptive)")
    report = build_report(result, baseline)
    write_json(out / "report.json", report)
    if s["output"]["plots"] and result.cycles_done > 1 and result.status != "interrupted":
        from .plots import write_plots

        write_plots(out, result, baseline)
    if result.status == "bringup_failed":  # a drive that does not answer: the set-up, not the run
        print(f"canarm: error: {result.error} (report: {out}/report.json)", file=sys.stderr)
        return EXIT_USAGE
    print(summary_table(report))
    print(f"outputs: {out}/ (report.json, trace.csv, bus.log{', plots' if s['output']['plots'] else ''})")
    if result.status == "interrupted" or (baseline is not None and baseline.status == "interrupted"):
        return EXIT_INTERRUPTED
    return EXIT_OK if result.status == "completed" else EXIT_RUN_FAILED


def cmd_validate(args: argparse.Namespace) -> int:
    from .setup import build

    s = _load(args)
    build(s).controller()  # the controller's own checks (SPR, bounds) run here too
    print(f"{s['name']}: valid")
    return EXIT_OK


def cmd_scenarios(_args: argparse.Namespace) -> int:
    names: set[str] = set()
    for d in scn._scenario_dirs():
        names |= {str(p.relative_to(d).with_suffix("")) for p in d.rglob("*.yaml")}
    print("\n".join(sorted(names)))
    return EXIT_OK


def cmd_dbc(args: argparse.Namespace) -> int:
    from protocol.dbc import dbc_text
    from protocol.scaling import DriveScaling

    s = _load(args)
    text = dbc_text(
        nodes=tuple(s["bus"]["nodes"]),
        scaling=DriveScaling(rated_torque_Nm=s["drive"]["rated_torque_Nm"],
                             counts_per_rev=s["drive"]["encoder_counts_per_rev"]),
    )
    if args.out in (None, "-"):
        sys.stdout.write(text)
    else:
        try:
            Path(args.out).write_bytes(text.encode())
        except OSError as exc:
            raise UsageError(f"--out {args.out}: cannot write ({exc.strerror})") from None
        print(f"wrote {args.out}")
    return EXIT_OK


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import run

    return run(args)


def _scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default="paper",
                   help="scenario file, or the name of a packaged one (default: paper; see 'canarm scenarios')")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario key, e.g. --set controller.kp=[50,50] (repeatable; YAML-typed)")


def make_parser() -> argparse.ArgumentParser:
    parser = _ArgumentParser(prog="canarm", description=__doc__.splitlines()[0] if __doc__ else None)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_ArgumentParser)

    p = sub.add_parser("run", help="run a scenario (lockstep by default) and write its report, trace, bus log, plots")
    _scenario_args(p)
    p.add_argument("--out", metavar="DIR", help="output directory (default: runs/<time>-<scenario>/)")
    p.add_argument("--duration", type=float, metavar="S", help="shorthand for --set timing.duration_s=S")
    p.add_argument("--compare-baseline", action="store_true",
                   help="also run the non-adaptive computed-torque baseline and compare tracking")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress line")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("validate", help="check a scenario (and --set overrides) without running it")
    _scenario_args(p)
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("scenarios", help="list the packaged scenarios")
    p.set_defaults(func=cmd_scenarios)

    p = sub.add_parser("dbc", help="write the DBC for a scenario's nodes and scaling (default: stdout)")
    _scenario_args(p)
    p.add_argument("--out", metavar="FILE", help="file to write (default: stdout)")
    p.set_defaults(func=cmd_dbc)

    p = sub.add_parser("bench", help="speed figures as ratios measured in one run (lockstep speed, floors)")
    _scenario_args(p)
    p.add_argument("--repeats", type=int, default=3, help="runs per figure; the median is reported (default 3)")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    p.set_defaults(func=cmd_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        return args.func(args)
    except (scn.ScenarioError, ConfigurationError, UsageError) as exc:
        print(f"canarm: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("canarm: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
