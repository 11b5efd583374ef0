"""One real-time run, both sides: ``canarm run --realtime`` and ``canarm control``.

The drives run as a child process (``python -m canarm.cli sim``), or as a thread when the
interface is ``virtual`` (virtual buses live inside one process), or elsewhere (``canarm
control`` alone).  The drive side's JSON is merged into the report.  With ``bus.buses`` each
side opens one bus per entry (its channel, on ``bus.interface``).
"""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path
from typing import Any

import msgspec

from .buses import IN_PROCESS_INTERFACES, BusOpenError, check_interface, log_channel, open_buses
from .drives import SIM_JSON, SimProcess, SimThread
from .loop import ControlRun, RealtimeOptions, Stopper, run_control
from .report import build_realtime_report
from .scheduler import in_main_thread
from ..interrupt import StopFlag, stop_on_signals
from ..run.report import write_json
from ..run.setup import build
from ..scenario import Scenario


def resolve_watchdogs(s: Scenario, strict: bool) -> Scenario:
    """The scenario with ``drive.watchdogs`` for a real-time run: ``--strict`` enforces;
    unset, the drives record (the run finishes and the verdict says which gaps would have
    faulted them)."""
    if strict:
        policy = "enforce"
    elif s.drive.watchdogs is None:
        policy = "record"
    else:
        return s
    return msgspec.structs.replace(s, drive=msgspec.structs.replace(s.drive, watchdogs=policy))


def _write_scenario(path: Path, s: Scenario) -> None:
    path.write_text(json.dumps(s.to_dict(), indent=2) + "\n")


def run_realtime(
    s: Scenario,
    out_dir: Path,
    *,
    opts: RealtimeOptions,
    with_sim: bool = True,
    adaptive: bool | None = None,
    stop: Any = None,
) -> tuple[dict[str, Any], ControlRun]:
    """``canarm run --realtime`` (``with_sim``) or ``canarm control``: returns the report
    (already merged with the drive side) and the raw measurements.  ``stop`` is the CLI's
    `StopFlag`; without one, SIGINT/SIGTERM are caught here (from the main thread)."""
    s = resolve_watchdogs(s, opts.strict)
    setup = build(s)
    b = s.bus
    channels = setup.bus_channels
    interface = b.interface
    for ch in channels:
        check_interface(interface, ch)
    in_process = interface in IN_PROCESS_INTERFACES
    if in_process and not with_sim:
        raise BusOpenError(f"bus.interface {interface!r} lives inside one process: use canarm run --realtime, "
                           "which runs the drives as a thread")
    _ctrl_cpu, sim_cpu = opts.cpus()
    several = len(channels) > 1
    names = [log_channel(ch) for ch in channels]
    peer: SimThread | SimProcess | None = None
    sim_report: dict[str, Any] | None = None
    own_flag = stop is None
    flag = StopFlag() if own_flag else stop
    with stop_on_signals(flag) if own_flag and in_main_thread() else contextlib.nullcontext():
        stop = Stopper(flag)
        ctrl_buses, sim_buses = open_buses(b, channels, "rt" if in_process else None)
        try:
            if in_process:
                peer = SimThread(setup, sim_buses if several else sim_buses[0], names if several else names[0],
                                 rt=opts.realtime_settings, priority=opts.priority, cpu=sim_cpu,
                                 interface=interface, channel=",".join(channels))
                peer.start()
                peer.ready.wait(opts.ready_timeout_s)
                peer.check()
            elif with_sim:
                scenario_file = out_dir / "scenario.json"
                _write_scenario(scenario_file, s)
                peer = SimProcess(scenario_file, [], out_dir, rt=opts.realtime_settings, priority=opts.priority,
                                  cpu=sim_cpu)
                peer.wait_ready(opts.ready_timeout_s, stop)
            run = run_control(setup, ctrl_buses if several else ctrl_buses[0], out_dir, opts=opts, stop=stop,
                              peer=peer, channel_name=names if several else names[0], adaptive=adaptive)
        finally:
            try:
                if peer is not None:
                    time.sleep(0.05)  # the drives handle the last frames before they are stopped
                    sim_report = peer.finish()
                    if isinstance(peer, SimThread) and sim_report is not None:
                        write_json(out_dir / SIM_JSON, sim_report)
            finally:
                for bus in [*ctrl_buses, *sim_buses]:
                    bus.shutdown()
    if peer is not None and sim_report is None and run.result.status == "completed":
        run.result.status = "failed"
        run.result.error = "the drive simulator wrote no report"
    return build_realtime_report(run, s, sim_report), run
