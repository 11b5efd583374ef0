"""The ``canarm`` command line.

A user's mistake (bad scenario, bad ``--set``, unwritable output) is one line on stderr and
exit status 2, never a traceback.  A run that is interrupted (Ctrl-C, SIGTERM) still writes
its report and closes its logs, then exits 130.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from . import scenario as scn
from .interrupt import StopFlag, stop_on_signals
from .usage import EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, UsageError
from .usage import out_dir as _out_dir


class _ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line and exit 2, like every other usage error
        self.exit(EXIT_USAGE, f"canarm: error: {message} (see {self.prog} --help)\n")


def _load(args: argparse.Namespace, extra: Sequence[str] = ()) -> scn.Scenario:
    """The scenario with --set, the flags that stand for keys, and ``extra`` (last) applied."""
    overrides = list(args.set or [])
    if getattr(args, "duration", None) is not None:
        overrides.append(f"timing.duration_s={args.duration}")
    # --interface/--channel/--bitrate override bus.*; quoted, so that a channel stays a string
    for flag, key in (("interface", "bus.interface"), ("channel", "bus.channel")):
        value = getattr(args, flag, None)
        if value is not None:
            overrides.append(f"{key}={json.dumps(value)}")
    if getattr(args, "bitrate", None) is not None:
        overrides.append(f"bus.bitrate={args.bitrate}")
    options = {}
    for text in getattr(args, "bus_option", None) or []:
        key, sep, raw = text.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--bus-option {text!r}: expected KEY=VALUE")
        options[key.strip()] = scn.parse_override(f"bus.options.{key.strip()}={raw}")[1]
    if options:
        base = scn.load(args.scenario, overrides).bus.options
        overrides.append("bus.options=" + json.dumps({**base, **options}))
    return scn.load(args.scenario, [*overrides, *extra])


def cmd_run(args: argparse.Namespace) -> int:
    extra = ["output.compare_baseline=true"] if args.compare_baseline else []
    extra += ["output.plots=false"] if args.no_plots else []
    extra += ["timing.mode=realtime"] if args.realtime else []
    s = _load(args, extra)
    if s.timing.mode == "realtime":
        return _realtime(args, s, with_sim=True)
    from .run.command import lockstep

    return lockstep(args, s)


def _realtime(args: argparse.Namespace, s: scn.Scenario, *, with_sim: bool) -> int:
    """``canarm run --realtime`` (with_sim) and ``canarm control``."""
    from .hil.command import realtime

    return realtime(args, s, with_sim=with_sim)


def cmd_control(args: argparse.Namespace) -> int:
    if args.configure_only:
        from .hil.command import configure_only

        return configure_only(args, _load(args))
    from .hil.command import control

    return control(args, _load(args, ["timing.mode=realtime", *(["output.plots=false"] if args.no_plots else [])]))


def cmd_sim(args: argparse.Namespace) -> int:
    from .hil.command import sim

    return sim(args, _load(args))


def cmd_check_host(args: argparse.Namespace) -> int:
    from .hil.command import check_host

    return check_host(args, _load(args))


def cmd_validate(args: argparse.Namespace) -> int:
    from .run.command import validate

    return validate(args, _load(args))


def cmd_scenarios(_args: argparse.Namespace) -> int:
    from .run.command import scenarios

    return scenarios()


def cmd_dbc(args: argparse.Namespace) -> int:
    from .run.command import dbc

    return dbc(args, _load(args))


def cmd_schema(args: argparse.Namespace) -> int:
    from .scenario.export import command

    return command(args.out, markdown=args.markdown)
def cmd_plan(args: argparse.Namespace) -> int:
    from .plan import format_plan
    from .run.command import feasibility

    s = _load(args)
    print(format_plan(s))
    feasibility(s, args.strict)  # the torque the trajectory needs against each joint's limit
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import run

    return run(args)


def _scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default="paper",
                   help="scenario file, or the name of a packaged one (default: paper; see 'canarm scenarios')")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario key, e.g. --set controller.kp=[50,50] (repeatable; YAML-typed)")


def _bus_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--interface", metavar="I", help="python-can interface: virtual, udp_multicast, socketcan, ... "
                   "(overrides bus.interface)")
    p.add_argument("--channel", metavar="C", help="its channel, e.g. vcan0 or 239.74.163.2 (overrides bus.channel)")
    p.add_argument("--bitrate", type=int, metavar="B", help="bit/s, for the load figure and hardware interfaces "
                   "(overrides bus.bitrate)")
    p.add_argument("--bus-option", action="append", metavar="KEY=VALUE",
                   help="an option passed to python-can's Bus (repeatable; YAML-typed; merged into bus.options)")


def _rt_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority when permitted (default 80)")
    p.add_argument("--cpu", type=int, metavar="N", help="pin the controller to CPU N (default: the last CPU)")
    p.add_argument("--no-cpu", action="store_true", help="do not pin to CPUs")
    p.add_argument("--no-rt", action="store_true", help="do not try SCHED_FIFO, CPU affinity, mlockall, timer slack")
    p.add_argument("--floor-cycles", type=int, metavar="N",
                   help="cycles of each floor probe (wake-up, echo); default: as many as the run, at most 10000; "
                        "0: none")
    p.add_argument("--no-probe", action="store_true",
                   help="no host probe beside the loop (then missed cycles are not told apart into host and own, "
                        "and the verdict counts them all as canarm's)")
    p.add_argument("--strict", action="store_true",
                   help="the drives' watchdogs fault, as real drives' do (drive.watchdogs: enforce), and a "
                        "'NOT fit' verdict is exit status 3 (a CI gate); by default a real-time run records each "
                        "expiry and ends with a host verdict")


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
    p.add_argument("--realtime", action="store_true",
                   help="real time on wall-clock deadlines (also: timing.mode: realtime); the drives run as a "
                        "child process (a thread on the virtual interface)")
    _bus_args(p)
    _rt_args(p)
    p.add_argument("--sim-cpu", type=int, metavar="N", help="CPU for the drive simulator (default: the first)")
    p.add_argument("--ready-timeout", type=float, default=20.0, metavar="S",
                   help="seconds the drive process may take to start (default 20; a slow VM needs more)")
    p.add_argument("--mcap", action="store_true", help="also write run.mcap for Foxglove / PlotJuggler (needs the "
                   "mcap extra)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("sim", help="run the simulated drives alone on a bus, for a controller in another process")
    _scenario_args(p)
    _bus_args(p)
    p.add_argument("--out", metavar="DIR", help="output directory for sim.json (default: runs/<time>-<scenario>-sim/)")
    p.add_argument("--json", metavar="FILE", help="write the drive side's report here instead")
    p.add_argument("--idle-timeout", type=float, default=2.0, metavar="S",
                   help="exit after S seconds without SYNC, once SYNCs have started (default 2; 0: never)")
    p.add_argument("--exit-with-parent", type=int, metavar="PID", help=argparse.SUPPRESS)
    p.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority when permitted (default 80)")
    p.add_argument("--cpu", type=int, metavar="N", help="pin to CPU N (default: the first CPU)")
    p.add_argument("--no-cpu", action="store_true", help="do not pin to a CPU")
    p.add_argument("--no-rt", action="store_true", help="do not try SCHED_FIFO, CPU affinity, mlockall")
    p.add_argument("--strict", action="store_true", help="the watchdogs fault (drive.watchdogs: enforce); by default "
                   "each expiry is recorded")
    p.add_argument("--quiet", "-q", action="store_true", help="no messages but errors")
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("control", help="run the real-time controller alone, against drives in another process")
    _scenario_args(p)
    p.add_argument("--out", metavar="DIR", help="output directory (default: runs/<time>-<scenario>/)")
    p.add_argument("--duration", type=float, metavar="S", help="shorthand for --set timing.duration_s=S")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress line")
    p.add_argument("--echo-wait", type=float, default=5.0, metavar="S",
                   help="how long to look for the echo peer (canarm sim) before the echo floor is skipped (default 5)")
    p.add_argument("--configure-only", action="store_true",
                   help="commission the drives over SDO and read everything back; no NMT start, no power")
    _bus_args(p)
    _rt_args(p)
    p.set_defaults(func=cmd_control, compare_baseline=False)

    p = sub.add_parser("check-host", help="could this host drive real drives at this rate? the floors alone and a "
                       "verdict against the scenario's drive watchdogs; it takes as long as --seconds (default 10 s)")
    _scenario_args(p)
    _bus_args(p)
    p.add_argument("--rate", type=float, metavar="HZ", help="control rate to judge (default: the scenario's, 1000)")
    p.add_argument("--seconds", type=float, default=10.0, metavar="S",
                   help="measuring time: half wake-up probe, half echo probe (default 10)")
    p.add_argument("--out", metavar="DIR", help="output directory (default: runs/<time>-<scenario>-check-host/)")
    p.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority when permitted (default 80)")
    p.add_argument("--no-rt", action="store_true", help="do not try SCHED_FIFO, CPU affinity, mlockall, timer slack")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress lines")
    p.set_defaults(func=cmd_check_host)

    from .sweep.parser import add_parser as add_sweep_parser

    add_sweep_parser(sub)

    p = sub.add_parser("validate", help="check a scenario (and --set overrides) without running it")
    _scenario_args(p)
    p.add_argument("--strict", action="store_true",
                   help="a trajectory that needs more torque than a joint's limit is an error (exit 2), not a warning")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("scenarios", help="list the packaged scenarios")
    p.set_defaults(func=cmd_scenarios)

    p = sub.add_parser("dbc", help="write the DBC for a scenario's nodes and scaling (default: stdout)")
    _scenario_args(p)
    p.add_argument("--out", metavar="FILE", help="file to write (default: stdout)")
    p.set_defaults(func=cmd_dbc)

    p = sub.add_parser("schema", help="print the JSON Schema of a scenario file (for an editor's YAML language server)")
    p.add_argument("--out", metavar="FILE", help="file to write (default: stdout)")
    p.add_argument("--markdown", action="store_true", help="the table of every key (Markdown, as on the Scenarios page) instead")
    p.set_defaults(func=cmd_schema)
    p = sub.add_parser("plan", help="each bus's load at the scenario's rate and the highest rate of 1, 2, 3 buses; "
                       "the torque the trajectory needs against each joint's limit")
    _scenario_args(p)
    p.add_argument("--strict", action="store_true",
                   help="a trajectory that needs more torque than a joint's limit is an error (exit 2), not a warning")
    p.set_defaults(func=cmd_plan)

    from .commission.command import add_parser as add_eds_parser

    add_eds_parser(sub)

    from .analyze.command import add_parser as add_analyze_parser

    add_analyze_parser(sub)

    from .identify.command import add_excite_parser
    from .identify.command import add_parser as add_identify_parser

    add_identify_parser(sub)
    add_excite_parser(sub)

    p = sub.add_parser("bench", help="speed figures as ratios measured in one run (lockstep speed, floors)")
    _scenario_args(p)
    p.add_argument("--repeats", type=int, default=3, help="runs per figure; the median is reported (default 3)")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    p.add_argument("--no-realtime", dest="realtime", action="store_false",
                   help="skip the real-time figures (loop jitter, round trip, highest rate)")
    p.add_argument("--realtime-seconds", type=float, default=10.0, metavar="S",
                   help="length of each real-time run and of each rate tried (default 10)")
    p.add_argument("--load", action="store_true", help="the real-time figures again under a CPU hog on the other core")
    p.add_argument("--arms-seconds", type=float, default=10.0, metavar="S",
                   help="length of each run of the joints scaling row (paper: 2 joints, ur5-payload: 6); 0 skips it "
                        "(default 10)")
    p.set_defaults(func=cmd_bench)
    return parser


def _usage_errors() -> tuple[type[Exception], ...]:
    """The errors that are a user's mistake. The controller's `ConfigurationError` counts only
    once its module is loaded (before that, nothing can have raised one): importing it up front
    would load numpy into every ``canarm`` call, ``--help`` included.  So does `protocol.errors`'
    root: a value the wire cannot carry is the set-up's, one line and exit 2."""
    adaptive = sys.modules.get("controller.adaptive")
    protocol = sys.modules.get("protocol.errors")  # a value the wire cannot carry: one line, never a traceback
    return (scn.ScenarioError, UsageError, *((adaptive.ConfigurationError,) if adaptive is not None else ()),
            *((protocol.ProtocolError,) if protocol is not None else ()))


def main(argv: Sequence[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    # Ctrl-C / SIGTERM only set this flag; the running loop sees it and shuts the drives down.
    args.stop = StopFlag()
    try:
        with stop_on_signals(args.stop):
            return args.func(args)
    except _usage_errors() as exc:
        print(f"canarm: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("canarm: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
