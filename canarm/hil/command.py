"""The bodies of the real-time commands: ``canarm run --realtime``, ``canarm control`` and
``canarm sim``.  The command line parses the flags and loads the scenario; everything after
that happens here."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import msgspec

from .buses import IN_PROCESS_INTERFACES, BusOpenError, check_interface, leaves_host_warning, log_channel, open_buses
from .drives import READY_LINE, SIM_JSON, run_sim
from .loop import RealtimeOptions
from .realtime import resolve_watchdogs, run_realtime
from .report import markdown, summary_lines, write_timing_csv
from .report import write_plots as write_timing_plots
from .scheduler import RealtimeSettings, default_cpus
from ..run.report import summary_table, write_json
from ..scenario.capacity import bus_loads
from ..run.setup import build
from ..scenario import Scenario
from ..usage import EXIT_INTERRUPTED, EXIT_NOT_FIT, EXIT_OK, EXIT_RUN_FAILED, EXIT_USAGE, UsageError, out_dir


def rt_options(args: argparse.Namespace, s: Scenario, progress: object) -> RealtimeOptions:
    return RealtimeOptions(
        realtime_settings=not args.no_rt,
        priority=args.priority,
        controller_cpu=None if args.no_cpu else (-1 if args.cpu is None else args.cpu),
        sim_cpu=None if args.no_cpu else (-1 if getattr(args, "sim_cpu", None) is None else args.sim_cpu),
        floor_cycles=args.floor_cycles,
        echo_wait_s=getattr(args, "echo_wait", 5.0),
        ready_timeout_s=getattr(args, "ready_timeout", 20.0),
        progress=progress,  # type: ignore[arg-type]
        label=s.name,
        strict=getattr(args, "strict", False),
        probe=not getattr(args, "no_probe", False),
    )


def with_channels(args: argparse.Namespace, s: Scenario) -> Scenario:
    """``--channel`` with several buses (``bus.buses``): a comma-separated list, one channel per
    bus in order (e.g. ``vcan0,vcan1,vcan2``), replacing each bus's channel."""
    b = s.bus
    text = getattr(args, "channel", None)
    if not b.buses or text is None:
        return s
    channels = [c.strip() for c in text.split(",")]
    if len(channels) != len(b.buses) or not all(channels):
        raise UsageError(f"--channel {text!r}: bus.buses has {len(b.buses)} buses, so give {len(b.buses)} channels "
                         f"separated by commas, one per bus in order (e.g. {','.join(x.channel for x in b.buses)})")
    buses = tuple(msgspec.structs.replace(x, channel=c) for x, c in zip(b.buses, channels))
    return msgspec.structs.replace(s, bus=msgspec.structs.replace(b, buses=buses, channel=channels[0]))


def check_channels(s: Scenario) -> None:
    """Each bus's channel works on the interface, and no two buses share one (they would hear
    each other's SYNCs)."""
    b = s.bus
    if not b.buses:
        check_interface(b.interface, b.channel)
        return
    seen: set[str] = set()
    for i, x in enumerate(b.buses):
        try:
            check_interface(b.interface, x.channel)
        except BusOpenError as exc:
            raise BusOpenError(str(exc).replace("bus.channel:", f"bus.buses[{i}].channel:", 1)) from None
        if x.channel in seen:
            raise UsageError(f"bus.buses[{i}].channel: {x.channel!r} is another bus's channel too; in real time each "
                             "bus needs its own (e.g. --channel vcan0,vcan1,vcan2)")
        seen.add(x.channel)


def realtime_checks(s: Scenario) -> None:
    """Before anything starts: the interface and each bus's channel, the bus capacity (per
    bus), where udp frames go."""
    b = s.bus
    check_channels(s)
    for plan in bus_loads(s):
        if plan.load_percent > 80.0:  # above 100 % the scenario itself is refused (canarm.scenario)
            where = f"bus {plan.name}" if b.buses else "a"
            print(f"canarm: warning: {s.timing.rate_hz:g} Hz with {len(plan.nodes)} drives needs "
                  f"{plan.load_percent:.1f} % of {where} {plan.bitrate:g} bit/s bus (worst-case stuffing): "
                  "little headroom on a real bus", file=sys.stderr)
    warning = leaves_host_warning(b.interface)
    if warning:
        print(f"canarm: warning: {warning}", file=sys.stderr)


def realtime(args: argparse.Namespace, s: Scenario, *, with_sim: bool) -> int:
    """``canarm run --realtime`` (with_sim) and ``canarm control``."""
    if s.output.compare_baseline:
        raise UsageError("--compare-baseline runs in lockstep only")
    mcap = getattr(args, "mcap", False)
    if mcap:
        from ..analyze.mcapfile import require_mcap

        require_mcap()
    s = with_channels(args, s)
    realtime_checks(s)
    from ..run.feasibility import warn

    warn(build(s))  # the torque the trajectory needs against the master's limits (the drives' come later)
    out = out_dir(args.out, s.name)
    progress = None if args.quiet else sys.stderr
    report, run = run_realtime(s, out, opts=rt_options(args, s, progress), with_sim=with_sim,
                               stop=getattr(args, "stop", None))
    result = run.result
    write_json(out / "report.json", report)
    (out / "report.md").write_text(markdown(report))
    write_timing_csv(out, run)
    plots = s.output.plots and result.status != "interrupted"
    if plots:
        write_timing_plots(out, run)
        if result.cycles_done > 1:
            from ..run.plots import write_plots

            write_plots(out, result, None)
    if mcap and result.cycles_done > 0:
        from ..analyze.mcapfile import write_run_mcap

        write_run_mcap(out, run.records.command_ns)
    if result.status in ("bringup_failed", "protocol_error"):
        print(f"canarm: error: {result.error} (report: {out}/report.json)", file=sys.stderr)
        return EXIT_USAGE
    print(summary_table(report))
    print("\n".join(summary_lines(report)))
    files = "report.json, report.md, timing.csv, trace.csv, bus.log" + (", sim.json" if with_sim else "") \
        + (", run.mcap" if mcap else "") + (", plots" if plots else "")
    print(f"outputs: {out}/ ({files})")
    strict = getattr(args, "strict", False)
    rc = exit_status(result.status, report.get("verdict"), strict)
    if rc == EXIT_NOT_FIT:
        print(f"canarm: the verdict is NOT fit (--strict): exit {EXIT_NOT_FIT}", file=sys.stderr)
    return rc


def exit_status(status: str, verdict: dict | None, strict: bool) -> int:
    """A real-time run's exit status: 130 interrupted; with ``--strict``, 3 when the verdict is
    "NOT fit" (a CI gate: a run on an unfit host fails it, whether or not a drive faulted);
    else 0 completed, 1 stopped or failed.  (2, a user's mistake, is raised before the run.)"""
    if status == "interrupted":
        return EXIT_INTERRUPTED
    if strict and verdict is not None and verdict.get("fit") is False:
        return EXIT_NOT_FIT
    return EXIT_OK if status == "completed" else EXIT_RUN_FAILED


def control(args: argparse.Namespace, s: Scenario) -> int:
    """``canarm control``: the controller alone, against drives in another process (``s`` has
    ``timing.mode: realtime``, and ``output.plots: false`` for --no-plots)."""
    return realtime(args, s, with_sim=False)


def sim(args: argparse.Namespace, s: Scenario) -> int:
    """``canarm sim``: the simulated drives alone on a bus."""
    s = with_channels(args, resolve_watchdogs(s, getattr(args, "strict", False)))
    b = s.bus
    check_channels(s)
    if b.interface in IN_PROCESS_INTERFACES:
        raise UsageError(f"bus.interface {b.interface!r} lives inside one process: use canarm run --realtime, "
                         "which runs the drives as a thread")
    setup = build(s)
    if args.json:
        json_path = Path(args.json)
        if not json_path.parent.is_dir():
            raise UsageError(f"--json {args.json}: no such directory {str(json_path.parent)!r}")
    else:
        json_path = out_dir(args.out, f"{s.name}-sim") / SIM_JSON
    if not args.quiet:
        warning = leaves_host_warning(b.interface)
        if warning:
            print(f"canarm: warning: {warning}", file=sys.stderr)
    setup_channels = setup.bus_channels
    buses, _ = open_buses(b, setup_channels)
    several = len(buses) > 1
    _, auto_cpu = default_cpus()
    cpu = None if args.no_cpu else (auto_cpu if args.cpu is None else args.cpu)
    try:
        with RealtimeSettings(enabled=not args.no_rt, priority=args.priority, cpu=cpu) as rts:
            def ready() -> None:
                if several:
                    where = ", ".join(f"{ch} (nodes {list(ns)})" for ch, ns in zip(setup_channels, setup.bus_nodes))
                else:
                    where = f"{b.channel}, nodes {list(b.nodes)}"
                print(f"{READY_LINE} on {b.interface} {where}, {s.timing.rate_hz:g} Hz", flush=True)

            names = [log_channel(ch) for ch in setup_channels]
            out = run_sim(setup, buses if several else buses[0], channel_name=names if several else names[0],
                          stop=args.stop, idle_timeout_s=args.idle_timeout, parent_pid=args.exit_with_parent,
                          on_ready=ready, settings=rts.as_list(), interface=b.interface,
                          channel=",".join(setup_channels), progress=None if args.quiet else sys.stderr,
                          json_path=json_path)
    finally:
        for bus in buses:
            bus.shutdown()
    if not args.quiet:
        print(f"drive side report: {json_path}")
    return EXIT_OK if out["status"] == "stopped" else EXIT_RUN_FAILED


def check_host(args: argparse.Namespace, s: Scenario) -> int:
    """``canarm check-host``: the floors alone and the host verdict; exit 0 if fit, 1 if not."""
    from .checkhost import check_host as run_check
    from .checkhost import summary_lines as check_lines
    from .. import scenario as scn

    if args.rate is not None:
        s = scn.load(s, [f"timing.rate_hz={args.rate}"])
    if not args.seconds > 0:
        raise UsageError(f"--seconds: expected a number > 0, got {args.seconds:g}")
    s = with_channels(args, s)
    realtime_checks(s)
    out = out_dir(args.out, f"{s.name}-check-host")
    r = run_check(s, args.seconds, out, rt=not args.no_rt, priority=args.priority, stop=getattr(args, "stop", None),
                  progress=None if args.quiet else sys.stderr)
    write_json(out / "check-host.json", r)
    print("\n".join(check_lines(r)))
    print(f"outputs: {out}/ (check-host.json)")
    return EXIT_OK if r["verdict"]["fit"] else EXIT_RUN_FAILED


def configure_only(args: argparse.Namespace, s: Scenario) -> int:
    """``canarm control --configure-only``: commission every drive and read it back, without
    NMT start or power; print what was found and written.  A drive that cannot be commissioned
    is one line and exit status 2."""
    from controller.commissioning import CommissioningError

    from ..commission.plans import configure_only as run, table
    from .buses import open_bus

    check_interface(s.bus.interface, s.bus.channel)
    bus = open_bus(s.bus)
    try:
        done = run(s, bus)
    except CommissioningError as exc:
        raise UsageError(str(exc)) from None
    finally:
        bus.shutdown()
    print(table(done))
    print(f"{len(done)} drive(s) commissioned and read back; no NMT start, power stages untouched")
    return 0
