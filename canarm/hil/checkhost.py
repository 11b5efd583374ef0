"""``canarm check-host``: could this host drive real drives at this rate, judged from the
floors alone, in about ``--seconds``?

Half the time the wake-up probe (the deadline scheduler, no work), half the echo probe: one
request per deadline to an echo responder on the bus (the simulated drives' process or
thread, idle: no SYNC ever starts them), which records when each request reached it.  The
verdict is `verdict.host_verdict` on both: the wake-up intervals stand for the SYNCs this host
would send, the responder's request gaps for what a drive would receive (SYNC and RPDO1
alike: one per cycle), against the scenario's drive watchdogs.  With several buses the echo
probe runs on the first.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from . import floors as fl
from .buses import IN_PROCESS_INTERFACES, check_interface, log_channel, open_bus, open_private_pair
from .drives import SimProcess, SimThread
from .loop import Stopper, feedback_wait_ns, spin_ns
from .scheduler import RealtimeSettings, default_cpus
from .remedies import context, with_remedies
from .verdict import STALL_EDGES_MS, gap_summary, host_verdict, long_cut_s
from ..run.setup import build
from ..scenario import Scenario


def check_host(s: Scenario, seconds: float, out_dir: Path, *, rt: bool = True, priority: int = 80,
               stop: Any = None, progress: TextIO | None = None, ready_timeout_s: float = 20.0) -> dict[str, Any]:
    """The floors and the verdict as one dict (``line``: the verdict's one line)."""
    stop = Stopper(stop)
    setup = build(s)
    b = s.bus
    interface = b.interface
    channel = setup.bus_channels[0]  # several buses: the echo probe runs on the first
    check_interface(interface, channel)
    rate = float(s.timing.rate_hz)
    period_ns = round(1e9 / rate)
    spin = spin_ns(s.timing)
    wait = feedback_wait_ns(period_ns, spin)
    cycles = max(1, int(round(seconds / 2 * rate)))
    ctrl_cpu, sim_cpu = default_cpus()
    in_process = interface in IN_PROCESS_INTERFACES
    sim_bus = None
    if in_process:
        bus, sim_bus = open_private_pair(b, "check", channel)
    else:
        bus = open_bus(b, channel)
    peer: SimThread | SimProcess | None = None
    sim: dict[str, Any] | None = None
    try:
        if in_process:
            peer = SimThread(setup, sim_bus, log_channel(channel), rt=rt, priority=priority, cpu=sim_cpu,
                             interface=interface, channel=channel)
            peer.start()
            peer.ready.wait(ready_timeout_s)
            peer.check()
        else:
            scenario_file = out_dir / "scenario.json"
            scenario_file.write_text(json.dumps(s.to_dict(), indent=2) + "\n")
            peer = SimProcess(scenario_file, [], out_dir, rt=rt, priority=priority, cpu=sim_cpu)
            peer.wait_ready(ready_timeout_s, stop)
        with RealtimeSettings(enabled=rt, priority=priority, cpu=ctrl_cpu) as rts:
            settings = rts.as_list()
            _say(progress, f"check-host: wake-up probe, {cycles} cycles at {rate:g} Hz")
            wake = fl.wakeup_probe(cycles, period_ns, spin, stop=stop)
            _say(progress, f"check-host: echo probe, {cycles} cycles")
            echo = fl.echo_probe(bus, cycles, period_ns, spin, wait, stop=stop) if fl.echo_ping(bus, 5.0, stop=stop) else None
    finally:
        if peer is not None:
            time.sleep(0.05)
            sim = peer.finish()
        bus.shutdown()
        if sim_bus is not None:
            sim_bus.shutdown()
    k, t_wd = s.drive.sync_timeout_periods, s.drive.rpdo_timeout_ms / 1e3
    # on the responder's clock (CLOCK_MONOTONIC since it started), as its own gaps are
    origin = (sim or {}).get("clock_origin_monotonic_ns", int(wake.wake_ns[0]) if wake.wake_ns.size else 0)
    wake_gaps = gap_summary((wake.wake_ns - origin) / 1e9, period_ns / 1e9, long_cut_s(period_ns / 1e9, k, t_wd))
    echo_gaps = (sim or {}).get("gaps", {}).get("echo")
    streams = [wake_gaps] + ([echo_gaps] if echo_gaps else [])
    verdict = host_verdict(rate, streams, [echo_gaps] if echo_gaps else [], k, t_wd,
                           source="the floors: wake-up intervals and the echo responder's request gaps",
                           basis=(sim or {}).get("gaps", {}).get("basis"))
    verdict = with_remedies(verdict, context(interface, settings))
    hist = np.sum([g["stall_histogram"]["counts"] for g in streams], axis=0).tolist()
    return {
        "rate_hz": rate,
        "interface": interface,
        "channel": b.channel,
        "seconds": seconds,
        "wakeup_floor": wake.summary(),
        "echo_floor": echo.summary() if echo is not None else None,
        "echo_unavailable": None if echo is not None else "no echo responder answered",
        "wakeup_gaps": wake_gaps,
        "responder_gaps": echo_gaps,
        "stall_histogram": {"edges_ms": list(STALL_EDGES_MS), "counts": hist},
        "realtime_settings": {"controller": settings, "responder": (sim or {}).get("realtime_settings")},
        "verdict": verdict,
        "line": verdict["line"],
    }


def _say(progress: TextIO | None, text: str) -> None:
    if progress is not None:
        progress.write(text + "\n")
        progress.flush()


def summary_lines(r: dict[str, Any]) -> list[str]:
    w = r["wakeup_floor"]
    e = r["echo_floor"]
    we = w["wakeup_error_us"]
    lines = [
        f"wake-up floor at {r['rate_hz']:g} Hz: {w['cycles']} cycles, missed {w['missed_cycles']} "
        f"({100.0 * w['missed_cycles'] / max(1, w['cycles'] + w['missed_cycles']):.3f} %), |period error| p99 "
        f"{_f(we['p99'])} us, max {_f(we['max'])} us",
        (f"echo floor: round trip p50 {_f(e['echo_rtt_us']['p50'])} us, p99 {_f(e['echo_rtt_us']['p99'])} us, "
         f"lost {e['lost']} of {e['cycles']}" if e else f"echo floor: {r['echo_unavailable']}"),
        "stalls (gap − one period, ms): " + "  ".join(
            f"[{lo:g},{hi:g}) {n}" if hi is not None else f">={lo:g} {n}"
            for lo, hi, n in zip(r["stall_histogram"]["edges_ms"], [*r["stall_histogram"]["edges_ms"][1:], None],
                                 r["stall_histogram"]["counts"]) if n),
        r["line"],
    ]
    return lines


def _f(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.1f}"
