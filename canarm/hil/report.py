"""The real-time report: report.json's timing and bus sections, ``report.md``, the timing
plots, ``timing.csv`` and the terminal lines.

Every figure is set against the machine's floor measured in the same run (a ratio), because
timing on a shared machine varies more between runs than between a loop and its floor.
Plots use ``matplotlib.figure.Figure`` on an Agg canvas (no pyplot).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..scenario import Scenario
from ..scenario.capacity import BusPlan, bus_loads
from ..scenario.schema import Timing
from .floors import period_errors_ns, ratio, stats_us
from .buses import BALANCED_KINDS, FROM_CONTROLLER
from .loop import ControlRun
from .probe import attribute, probe_summary
from .scheduler import settings_line
from .remedies import context, with_remedies
from .verdict import run_verdict

PLOT_FILES = ("timing_period_error.png", "timing_rtt.png")


def _bus_rtt_us(run: ControlRun, joints: list[int]) -> dict[str, Any]:
    """Round trip SYNC → the last TPDO1 of these joints (one bus's), per answered cycle."""
    n = run.matcher.n
    cycles = len(run.records.sync_ns)
    if not n or not cycles or not joints:
        return stats_us([])
    rtt = np.frombuffer(run.matcher.rtt_ns, dtype=np.int64)[: cycles * n].reshape(-1, n)[:, joints]
    expect = np.frombuffer(run.records.expect, dtype=np.int8).astype(bool)[: rtt.shape[0]]
    answered = expect & np.all(rtt >= 0, axis=1)
    return stats_us(rtt[answered].max(axis=1) if answered.any() else np.empty(0, dtype=np.int64))


def per_bus(run: ControlRun, loads: list[BusPlan], section: list[dict[str, Any]], sim: Mapping[str, Any] | None) -> None:
    """Several buses: each bus's own real-time figures into its section of the report's bus
    section: nominal load (``loads``, one per bus as the scenario lists them), round trip, and
    what the drives on it measured of its SYNCs."""
    first = 0
    sim_buses = {x["channel"]: x for x in (sim or {}).get("buses", [])}
    for x, spec in zip(section, loads):
        joints = list(range(first, first + len(spec.nodes)))
        first += len(spec.nodes)
        nominal = spec.load_percent
        if x["channel"] != spec.name:  # bus.log's name for it (candump-safe), e.g. 239-74-163-2
            x["bus_log_name"], x["channel"] = x["channel"], spec.name
        x["nominal_load_percent"] = nominal
        x["fits_bitrate"] = nominal <= 100.0
        x["rtt_us"] = _bus_rtt_us(run, joints)
        d = sim_buses.get(spec.name)
        if d is not None:
            x["drive_side"] = {k: d[k] for k in ("syncs", "sync_jitter_us", "sync_gaps", "sync_counter_gaps",
                                                 "frames_rx", "frames_tx_total")}


def timing_section(run: ControlRun, t: Timing, sim: Mapping[str, Any] | None,
                   watchdogs: str | None = None) -> dict[str, Any]:
    rec = run.records
    n = run.matcher.n
    wake = np.frombuffer(rec.sync_ns, dtype=np.int64)
    expect = np.frombuffer(rec.expect, dtype=np.int8).astype(bool)
    # the SYNC's period: the wake-ups that sent one (none before every drive is commissioned)
    per_err = period_errors_ns(wake[run.result.syncless_cycles:], run.period_ns)
    rtt = np.frombuffer(run.matcher.rtt_ns, dtype=np.int64)[: wake.size * n].reshape(-1, n) if n else np.empty((0, 0))
    answered = expect & np.all(rtt >= 0, axis=1) if rtt.size else np.zeros(0, dtype=bool)
    rtt_cycle = rtt[answered].max(axis=1) if answered.any() else np.empty(0, dtype=np.int64)
    comp = np.frombuffer(rec.compute_ns, dtype=np.int64)
    comp = comp[comp >= 0]
    cmd_all = np.frombuffer(rec.command_ns, dtype=np.int64)
    cmd = cmd_all[cmd_all >= 0]
    send = np.frombuffer(rec.send_ns, dtype=np.int64)
    cmd_send = np.frombuffer(rec.command_send_ns, dtype=np.int64)
    if cmd_send.size == cmd_all.size:  # canarm's own part of each command latency: less its sends
        own = cmd_all - cmd_send
        own, cmd_send = own[cmd_all >= 0], cmd_send[cmd_all >= 0]
    else:
        own = cmd_send = np.empty(0, dtype=np.int64)
    upd = np.frombuffer(rec.update_ns, dtype=np.int64)
    fresh = np.frombuffer(rec.fresh, dtype=np.int8).astype(bool)
    bus_cycles = int(wake.size)
    wf = run.wakeup_floor.summary() if run.wakeup_floor is not None else None
    ef = run.echo_floor.summary() if run.echo_floor is not None else None
    floor: dict[str, Any] = {
        "cycles": wf["cycles"] if wf else 0,
        "wakeup_error_us": wf["wakeup_error_us"] if wf else stats_us([]),
        "wakeup_latency_us": wf["wakeup_latency_us"] if wf else stats_us([]),
        "wakeup_missed_cycles": wf["missed_cycles"] if wf else None,
        "echo_rtt_us": ef["echo_rtt_us"] if ef else stats_us([]),
        "echo_cycles": ef["cycles"] if ef else 0,
        "echo_lost": ef["lost"] if ef else None,
        "echo_unavailable": run.echo_unavailable,
    }
    pe = stats_us(per_err)
    rt = stats_us(rtt_cycle)
    cl = stats_us(cmd)
    up = stats_us(upd)
    sync_jitter = sim["sync_jitter_us"] if sim else stats_us([])
    result = run.result
    # trajectory time covered (the SYNC grid: skipped deadlines count, the arm moved on)
    simulated_s = float(result.t_s[-1]) + run.period_ns / 1e9 if len(result.t_s) else 0.0
    possible = bus_cycles + run.missed
    missed = attribute(run.probe, wake, np.frombuffer(rec.missed_before, dtype=np.int64), rec.phases_ns,
                       run.period_ns, run.t0_ns, rec.runq_ns if len(rec.runq_ns) else None)
    for k in ("host", "own", "unattributed"):
        missed[f"{k}_percent"] = 100.0 * missed[k] / possible if possible and missed[k] is not None else None
    window = (run.t0_ns - run.period_ns, int(wake[-1]) + run.period_ns) if wake.size else None
    return {
        "mode": "realtime",
        "rate_hz": t.rate_hz,
        "period_ns": run.period_ns,
        "spin_us": run.spin_ns / 1e3,
        "feedback_wait_us": run.wait_ns / 1e3,
        "cycles": result.cycles_done,
        "bus_cycles": bus_cycles,
        "syncs": bus_cycles - result.syncless_cycles,  # no SYNC before every drive is commissioned
        "bringup_cycles": result.bringup_cycles,
        "trajectory_start_bus_s": result.trajectory_start_bus_s,
        "missed_cycles": run.missed,
        "missed_percent": 100.0 * run.missed / possible if possible else 0.0,
        "overruns": run.overruns,
        "missed": missed,
        "probe": probe_summary(run.probe, run.probe_unavailable, window),
        "feedback_timeouts": int(np.count_nonzero(expect[: fresh.size] & ~fresh)),
        "period_error_us": pe,
        "compute_us": stats_us(comp),
        "command_latency_us": cl,
        # the time inside the interface's send calls, per cycle (SYNC, RPDOs, anything else), and
        # the command latency split into the interface's part (its RPDOs' sends) and canarm's own
        "send_us": stats_us(send),
        "command_send_us": stats_us(cmd_send),
        "command_own_us": stats_us(own),
        "update_us": up,
        "rtt_us": rt,
        "rtt_cycles": int(rtt_cycle.size),
        "late_frames": run.matcher.late,
        "lost_tpdo1": run.matcher.lost,
        "arrival_times_from": run.bus_timestamps,
        "sync_jitter_us": sync_jitter,
        "floor": floor,
        "ratios": {
            "period_error_p99_over_wakeup_floor_p99": ratio(pe["p99"], floor["wakeup_error_us"]["p99"]),
            "rtt_p99_over_echo_floor_p99": ratio(rt["p99"], floor["echo_rtt_us"]["p99"]),
            "sync_jitter_p99_over_wakeup_floor_p99": ratio(sync_jitter["p99"], floor["wakeup_error_us"]["p99"]),
            "command_latency_p50_over_update_p50": ratio(cl["p50"], up["p50"]),
            # per cycle, so that a floor shorter than the run compares
            "missed_rate_over_wakeup_floor_missed_rate": ratio(
                run.missed / possible if possible else None,
                floor["wakeup_missed_cycles"] / floor["cycles"] if floor["cycles"] and floor["wakeup_missed_cycles"] is not None
                else None),
        },
        "watchdogs": watchdogs,
        "watchdog_findings": sum(1 for e in run.events if e.get("kind") == "watchdog_would_fault")
        + sum(1 for e in (sim or {}).get("events", []) if e.get("kind") == "watchdog_would_fault"),
        "realtime_settings": {"controller": run.settings, "drive": sim.get("realtime_settings", []) if sim else None},
        "hil_wall_s": run.hil_s,
        "simulated_s": simulated_s,
        "wall_s": result.wall_s,
        "speed_factor": simulated_s / result.wall_s if result.wall_s > 0 else None,
    }


def bus_extra(run: ControlRun, loads: list[BusPlan], sim: Mapping[str, Any] | None) -> dict[str, Any]:
    """Lost frames from both sides' counts, the nominal load (of the one bus, or of the busiest
    of ``bus.buses``) and whether it fits the bitrate."""
    nominal = max(x.load_percent for x in loads)
    out: dict[str, Any] = {
        "nominal_load_percent": nominal,
        "fits_bitrate": nominal <= 100.0,
        "late_frames": run.matcher.late,
        "lost_tpdo1": run.matcher.lost,
        "foreign_master_frames": dict(run.foreign_frames),
    }
    if sim is None:
        out["lost_frames"] = run.matcher.lost
        out["lost_by_kind"] = {"TPDO1": run.matcher.lost}
        out["lost_frames_basis"] = "controller side only: SYNCs whose TPDO1 never came"
        return out
    lost: dict[str, int] = {}
    for kind in BALANCED_KINDS:
        if kind in FROM_CONTROLLER:
            sent, got = run.ctrl_tx.get(kind, 0), sim["frames_rx"].get(kind, 0)
        else:
            sent, got = sim["frames_tx"].get(kind, 0), run.frames_rx_by_kind.get(kind, 0)
        lost[kind] = max(0, int(sent) - int(got))
    out["lost_frames"] = int(sum(lost.values()))
    out["lost_by_kind"] = lost
    out["lost_frames_basis"] = "frames one side sent and the other never received (heartbeats excluded)"
    return out


def build_realtime_report(run: ControlRun, s: Scenario, sim: Mapping[str, Any] | None) -> dict[str, Any]:
    """report.json: the lockstep report's sections for the run itself, the real-time
    ``timing`` section, the bus figures of both sides and the drive side's own report."""
    from ..run.report import build_report

    r = run.result
    r.bus_time_s = run.hil_s  # the load is the traffic actually sent over the time it took
    events = [dict(e) for e in run.events]
    if sim is not None:
        r.rx_errors["drives"] = sim.get("rx_errors", 0)
        r.drive_states = list(sim.get("drive_states", []))
        r.plant_events = list(sim.get("plant_events", []))
        # The drive's events on the controller's clock (one CLOCK_MONOTONIC on this machine).
        shift = (sim.get("clock_origin_monotonic_ns", run.t0_ns) - run.t0_ns) / 1e9
        events += [{**e, "t_s": e["t_s"] + shift} for e in sim.get("events", [])]
    r.events = sorted(events, key=lambda e: e["t_s"])
    report = build_report(r)
    report["timing"] = timing_section(run, s.timing, sim, s.drive.watchdogs)
    loads = bus_loads(s)  # the nominal load of each bus, once; both sections read it
    report["bus"].update(bus_extra(run, loads, sim))
    if s.bus.buses and report["bus"].get("buses"):
        per_bus(run, loads, report["bus"]["buses"], sim)
    report["drive_side"] = dict(sim) if sim is not None else None
    d = s.drive
    shift = (sim.get("clock_origin_monotonic_ns", run.t0_ns) - run.t0_ns) / 1e9 if sim is not None else 0.0
    report["verdict"] = run_verdict(s.timing.rate_hz, sim.get("gaps") if sim else None, d.sync_timeout_periods,
                                    d.rpdo_timeout_ms / 1e3, t_offset_s=shift,  # times on the run's bus time
                                    missed=report["timing"]["missed"])
    report["verdict"] = with_remedies(report["verdict"],
                                      context(s.bus.interface, report["timing"]["realtime_settings"]["controller"]))
    return report


def _f(x: float | None, fmt: str = ".1f") -> str:
    return "n/a" if x is None else format(x, fmt)


def _ratio(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.2f}x"


def summary_lines(report: dict[str, Any]) -> list[str]:
    """The key real-time figures, for the terminal after the run summary."""
    t = report["timing"]
    fl = t["floor"]
    r = t["ratios"]
    pe, rtt, comp, sj = t["period_error_us"], t["rtt_us"], t["compute_us"], t["sync_jitter_us"]
    cl, up = t["command_latency_us"], t["update_us"]
    b = report["bus"]
    lines = [
        f"real time: {t['bus_cycles']} cycles ({t['syncs']} SYNCs) at {t['rate_hz']:g} Hz, missed cycles {t['missed_cycles']} "
        f"({t['missed_percent']:.3f} %), overruns {t['overruns']}, feedback timeouts {t['feedback_timeouts']}",
        _missed_line(t),
        f"|period error| (us): p50 {_f(pe['p50'], '.2f')}  p99 {_f(pe['p99'], '.2f')}  p99.9 {_f(pe['p999'], '.2f')}  "
        f"max {_f(pe['max'])}   wake-up floor p99 {_f(fl['wakeup_error_us']['p99'], '.2f')} "
        f"-> {_ratio(r['period_error_p99_over_wakeup_floor_p99'])}",
        f"round trip SYNC -> last TPDO1 (us): p50 {_f(rtt['p50'])}  p99 {_f(rtt['p99'])}  max {_f(rtt['max'])}   "
        f"echo floor p99 {_f(fl['echo_rtt_us']['p99'])} -> {_ratio(r['rtt_p99_over_echo_floor_p99'])}",
        f"command latency, last TPDO1 in -> last RPDO1 out (us): median {_f(cl['p50'])}  p99 {_f(cl['p99'])}  "
        f"max {_f(cl['max'])}   update() alone median {_f(up['p50'])} -> {_ratio(r.get('command_latency_p50_over_update_p50'))}",
        f"  of which in the interface's send (us): median {_f(t['command_send_us']['p50'])}; canarm's own part: "
        f"median {_f(t['command_own_us']['p50'])}  p99 {_f(t['command_own_us']['p99'])}; all sends of a cycle: "
        f"median {_f(t['send_us']['p50'])}",
        f"controller cycle, last TPDO1 in -> cycle done (us): median {_f(comp['p50'])}  p99 {_f(comp['p99'])}  "
        f"max {_f(comp['max'])}",
        f"SYNC jitter seen by the drive (us): p50 {_f(sj['p50'], '.2f')}  p99 {_f(sj['p99'], '.2f')}  "
        f"max {_f(sj['max'])}",
        f"frames: late {b.get('late_frames', 0)}, lost {b.get('lost_frames', 0)}; nominal load "
        + (f"{b.get('nominal_load_percent', 0):.1f} % of {b['bitrate'] / 1e6:g} Mbit/s " if "bitrate" in b else
           f"{b.get('nominal_load_percent', 0):.1f} % on the busiest of {len(b.get('buses', []))} buses ")
        + f"({'fits' if b.get('fits_bitrate') else 'does NOT fit'} a real bus)",
        f"real-time settings: controller: {settings_line(t['realtime_settings']['controller'] or [])}; "
        f"drive: {settings_line(t['realtime_settings']['drive'] or [])}",
    ]
    for x in b.get("buses") or []:
        xr = x.get("rtt_us") or {}
        lines.append(f"bus {x['channel']} (nodes {x['nodes']}): {x.get('drive_side', {}).get('syncs', 'n/a')} SYNCs at "
                     f"the drives, round trip p50 {_f(xr.get('p50'))}  p99 {_f(xr.get('p99'))}  max {_f(xr.get('max'))} us, "
                     f"nominal load {x.get('nominal_load_percent', 0):.1f} %")
    if fl.get("echo_unavailable"):
        lines.append(f"echo floor: {fl['echo_unavailable']}")
    lines.append(_policy_line(report))
    if report.get("verdict"):
        lines.append(report["verdict"]["line"])
    return lines


def _missed_line(t: dict[str, Any]) -> str:
    """Missed cycles by cause, and the probe that told them apart."""
    m, p = t["missed"], t["probe"]
    if not p["available"]:
        return f"missed cycles by cause: unknown, no host probe ({p['unavailable']})"
    lp = p["late_us"]
    worst = m["longest_own"][0] if m["longest_own"] else None
    tail = (f"; longest own: cycle {worst['cycle']} ({worst['missed']} missed, {worst['doing']})" if worst else "")
    return (f"missed cycles by cause: own {m['own']} ({_f(m['own_percent'], '.3f')} %), host {m['host']} "
            f"({_f(m['host_percent'], '.3f')} %), unattributed {m['unattributed']}; host probe on CPU "
            f"{p['cpu'] if p['cpu'] is not None else 'any'}: late p50 {_f(lp['p50'])}  p99 {_f(lp['p99'])}  "
            f"max {_f(lp['max'])} us, {p['late_over_threshold']} wake-ups > {p['threshold_us']:g} us{tail}")


def _policy_line(report: dict[str, Any]) -> str:
    t = report["timing"]
    c = report["scenario"]["controller"]
    policy = t.get("watchdogs")
    what = ("enforce: an expiry faults the drive, as on real drives" if policy == "enforce" else
            "record: an expiry is a watchdog_would_fault event and the run goes on (--strict enforces)")
    return (f"watchdog policy: {what}; {t.get('watchdog_findings', 0)} finding(s); foreign master frames: "
            f"{c['on_foreign_frames']}; EMCY warnings: {c['on_emcy_warning']}")


def _stat_row(name: str, st: dict[str, Any], floor: dict[str, Any] | None = None, fmt: str = ".2f") -> str:
    cells = [_f(st.get(k), fmt) for k in ("p50", "p99", "p999", "max")]
    if floor is not None:
        cells.append(_f(floor.get("p99"), fmt))
        cells.append(_ratio(ratio(st.get("p99"), floor.get("p99"))))
    else:
        cells += ["", ""]
    return f"| {name} | " + " | ".join(cells) + " |"


def markdown(report: dict[str, Any]) -> str:
    t = report["timing"]
    fl = t["floor"]
    b = report["bus"]
    s = report["scenario"]
    tr = report["tracking"]
    lines = [
        f"# canarm real-time run: {s['name']}",
        "",
        f"Status: **{report['status']}**" + (f" ({report['error']})" if report.get("error") else ""),
        "",
        f"{s['bus']['interface']} "
        + (", ".join(f"`{x['channel']}`" for x in s['bus']['buses']) if s['bus'].get('buses') else f"`{s['bus']['channel']}`")
        + f", {t['rate_hz']:g} Hz, spin {t['spin_us']:g} us, "
        f"{t['cycles']} control cycles ({t['bus_cycles']} bus cycles, {t['syncs']} SYNCs, {t['bringup_cycles']} for "
        "bring-up), "
        f"{t['hil_wall_s']:.2f} s of loop.",
        "",
        "## Timing (microseconds; the floor is measured in the same run)",
        "",
        "| figure | p50 | p99 | p99.9 | max | floor p99 | ratio |",
        "|---|---|---|---|---|---|---|",
        _stat_row("\\|period − nominal\\| (controller)", t["period_error_us"], fl["wakeup_error_us"]),
        _stat_row("wake-up floor: \\|period − nominal\\|, no work", fl["wakeup_error_us"]),
        _stat_row("SYNC jitter at the drive", t["sync_jitter_us"], fl["wakeup_error_us"]),
        _stat_row("round trip SYNC → last TPDO1", t["rtt_us"], fl["echo_rtt_us"], ".1f"),
        _stat_row("echo floor: one frame out and back", fl["echo_rtt_us"], None, ".1f"),
        _stat_row("command latency: last TPDO1 in → last RPDO1 out", t["command_latency_us"], None, ".1f"),
        _stat_row("… of it inside the interface's send (the RPDOs)", t["command_send_us"], None, ".1f"),
        _stat_row("… canarm's own part (command latency − its sends)", t["command_own_us"], None, ".1f"),
        _stat_row("send calls of a cycle (SYNC, RPDOs, all)", t["send_us"], None, ".1f"),
        _stat_row("update() alone (the control law)", t["update_us"], None, ".1f"),
        _stat_row("cycle: last TPDO1 in → cycle done (records included)", t["compute_us"], None, ".1f"),
        "",
        f"- missed cycles: {t['missed_cycles']} ({t['missed_percent']:.3f} %), in {t['overruns']} overrun(s); "
        "policy: skip ahead to the next future deadline, never burst",
        f"- {_missed_line(t)}",
        f"- feedback timeouts (not every TPDO1 within {t['feedback_wait_us']:g} us): {t['feedback_timeouts']}",
        f"- late frames (TPDO1 after the next deadline): {b.get('late_frames', 0)}; "
        f"lost frames: {b.get('lost_frames', 0)} ({b.get('lost_frames_basis', '')})",
        f"- arrival times from: {t.get('arrival_times_from', 'bus')} timestamps",
    ]
    if fl.get("echo_unavailable"):
        lines.append(f"- echo floor: {fl['echo_unavailable']}")
    v = report.get("verdict")
    if v:
        lines += ["", "## Host verdict", "", v["line"], "",
                  f"- from {v['source']} ({v.get('basis') or 'n/a'}), against the drive's thresholds: SYNC "
                  f"{v['thresholds']['sync_periods']:g} periods ({v['thresholds']['sync_ms']:g} ms), RPDO1 "
                  f"{v['thresholds']['rpdo_ms']:g} ms; \"fit at\": the highest of 1000, 500, 250, 100 Hz at which no "
                  "measured stall would trip the thresholds kept in periods"]
    lines += ["", f"- {_policy_line(report)}"]
    if b.get("foreign_master_frames"):
        lines.append(f"- frames with this master's ids that it did not send: {b['foreign_master_frames']}")
    lines += [
        "",
        "## Bus",
        "",
        *_bus_lines(b),
        "",
        "## Real-time settings",
        "",
        "| side | setting | applied | detail |",
        "|---|---|---|---|",
    ]
    for side in ("controller", "drive"):
        for st in t["realtime_settings"].get(side) or []:
            detail = st["detail"].replace("|", "\\|")
            lines.append(f"| {side} | {st['setting']} | {'yes' if st['applied'] else 'no'} | {detail} |")
    rms = ", ".join(f"e{j + 1} {x * 1e3:.4f}" for j, x in enumerate(tr["rms_error_rad"]))
    p = report["parameters"]
    est = ", ".join(f"{nm} {f:.4g} ({e:+.2f} %)" if e is not None else f"{nm} {f:.4g}"
                    for nm, f, e in zip(p["names"], p["final"], p["error_percent"]))
    lines += [
        "",
        "## Control",
        "",
        f"- RMS servo error over the last {tr['tail_s']:g} s (mrad): {rms}",
        f"- final estimates: {est}",
        "",
        "Plots: " + ", ".join(f"`{x}`" for x in PLOT_FILES),
        "",
    ]
    return "\n".join(lines)


def _bus_lines(b: dict[str, Any]) -> list[str]:
    """report.md's bus section: the one bus, or a table with a row per bus."""
    if not b.get("buses"):
        return [f"- traffic actually sent: {b['frames_total']} frames, {b['load_percent']:.1f} % of "
                f"{b['bitrate'] / 1e6:g} Mbit/s (worst-case stuffing, kernel frame lengths)",
                f"- nominal cycle load: {b.get('nominal_load_percent', 0):.1f} %: "
                f"{'fits' if b.get('fits_bitrate') else 'does NOT fit'} a real bus at this bitrate"]
    lines = ["| bus | nodes | frames | load % (sent) | nominal load % | round trip p50 / p99 / max (us) | "
             "SYNCs at the drives | SYNC jitter p99 at the drives (us) |",
             "|---|---|---|---|---|---|---|---|"]
    for x in b["buses"]:
        r = x.get("rtt_us") or {}
        d = x.get("drive_side") or {}
        j = (d.get("sync_jitter_us") or {}).get("p99")
        lines.append(f"| {x['channel']} | {x['nodes']} | {x['frames_total']} | {x['load_percent']:.1f} | "
                     f"{x.get('nominal_load_percent', 0):.1f} | {_f(r.get('p50'))} / {_f(r.get('p99'))} / "
                     f"{_f(r.get('max'))} | {d.get('syncs', 'n/a')} | {_f(j, '.2f')} |")
    lines += ["", f"- {b['frames_total']} frames on all buses (worst-case stuffing, kernel frame lengths); every "
              f"bus {'fits' if b.get('fits_bitrate') else 'does NOT fit'} a real bus at its bitrate"]
    return lines


def _hist(ax: Any, samples: list[tuple[str, np.ndarray]], xlabel: str) -> None:
    data = [(lbl, np.asarray(v, dtype=float) / 1e3) for lbl, v in samples if np.asarray(v).size]
    if not data:
        ax.text(0.5, 0.5, "no samples", ha="center", va="center", transform=ax.transAxes)
        return
    hi = max(float(np.max(v)) for _, v in data)
    lo = min(float(np.min(v)) for _, v in data)
    lo = max(lo, 1e-3)
    hi = max(hi, lo * 10)
    bins = np.logspace(np.log10(lo), np.log10(hi), 80)
    for i, (lbl, v) in enumerate(data):
        ax.hist(np.clip(v, lo, hi), bins=bins, histtype="step", lw=1.3, color=f"C{i}",
                label=f"{lbl} (p99 {np.percentile(v, 99):.2f} us)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("cycles")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)


def write_plots(out_dir: Path, run: ControlRun, sim: dict[str, Any] | None = None) -> list[Path]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rec = run.records
    wake = np.frombuffer(rec.sync_ns, dtype=np.int64)
    per = period_errors_ns(wake, run.period_ns)
    floor = period_errors_ns(run.wakeup_floor.wake_ns, run.period_ns) if run.wakeup_floor is not None else np.empty(0)
    n = run.matcher.n
    rtt = np.frombuffer(run.matcher.rtt_ns, dtype=np.int64)[: wake.size * n].reshape(-1, n)
    ok = np.all(rtt >= 0, axis=1)
    rtt_c = rtt[ok].max(axis=1) if ok.any() else np.empty(0)
    echo = run.echo_floor.rtt_ns if run.echo_floor is not None else np.empty(0)
    out = []
    fig = Figure(figsize=(7.0, 4.2), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    _hist(ax, [("control loop", per), ("wake-up floor", floor)], "|period − nominal| (us)")
    ax.set_title(f"Period error at {1e9 / run.period_ns:g} Hz (spin {run.spin_ns / 1e3:g} us)")
    fig.tight_layout()
    path = out_dir / PLOT_FILES[0]
    fig.savefig(path)
    out.append(path)
    fig = Figure(figsize=(7.0, 4.2), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    _hist(ax, [("SYNC → last TPDO1", rtt_c), ("echo floor", echo)], "round trip (us)")
    ax.set_title("Round trip, controller side")
    fig.tight_layout()
    path = out_dir / PLOT_FILES[1]
    fig.savefig(path)
    out.append(path)
    return out


def write_timing_csv(out_dir: Path, run: ControlRun) -> Path:
    """``timing.csv``, one row per SYNC: bus time, the measured period, the deadlines skipped
    before it, the round trip to its last TPDO1 and the compute time (empty when none)."""
    rec = run.records
    wake = np.frombuffer(rec.sync_ns, dtype=np.int64)
    n = run.matcher.n
    rtt = np.frombuffer(run.matcher.rtt_ns, dtype=np.int64)[: wake.size * n].reshape(-1, n)
    comp = np.frombuffer(rec.compute_ns, dtype=np.int64)
    missed = np.frombuffer(rec.missed_before, dtype=np.int64)
    path = out_dir / "timing.csv"
    with open(path, "w") as f:
        f.write("cycle,t_bus_s,period_us,missed_before,rtt_us,compute_us\n")
        for c in range(wake.size):
            period = f"{(wake[c] - wake[c - 1]) / 1e3:.3f}" if c else ""
            r = rtt[c] if c < len(rtt) else np.array([-1])
            rt = f"{r.max() / 1e3:.3f}" if r.size and (r >= 0).all() else ""
            cp = f"{comp[c] / 1e3:.3f}" if c < comp.size and comp[c] >= 0 else ""
            f.write(f"{c},{(wake[c] - run.t0_ns) / 1e9:.6f},{period},{int(missed[c]) if c < missed.size else 0},{rt},{cp}\n")
    return path
