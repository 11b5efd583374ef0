"""report.json and the printed summary of an analysis.

Field names follow canarm's real-time report where they mean the same: a bus's ``frames``
(by kind), ``frames_total``, ``seconds``, ``bitrate``, ``load_percent``; timing statistics
as ``{n, p50, p99, p999, max, mean}`` in µs (`canarm.hil.floors.stats_us`), with ``min``,
``p0.1`` and ``exact`` added; ``sync_jitter_us`` (|interval - k x period| for the intervals
with k = 1, as the drive side measures it), ``rtt_us`` (SYNC -> the cycle's last TPDO1) and
``command_latency_us`` (the cycle's last TPDO1 -> its last RPDO).
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np

from .engine import LOAD_BIN_S, Analysis, BusState, NodeState
from .mapping import KINDS
from .stats import stats_dict

__all__ = ["build_report", "summary_lines", "REPORT_VERSION", "HEARTBEAT_GAP_FACTOR"]

REPORT_VERSION: Final = 1
#: A heartbeat interval above this many times the producer time is a gap (a consumer set to
#: the usual 1.5 x the producer time would have timed out).
HEARTBEAT_GAP_FACTOR: Final = 1.5


def _tpdo_missing(s: NodeState) -> dict[str, Any]:
    out = {}
    for name, gaps in sorted(s.tpdo_gaps.items()):
        if not gaps:
            out[name] = {"every_syncs": None, "missing": 0, "received": 0}
            continue
        period = max(gaps.items(), key=lambda kv: (kv[1], -kv[0]))[0]  # the most common gap
        missing = sum(k * (int(round(g / period)) - 1) for g, k in gaps.items() if g > period) if period > 0 else 0
        out[name] = {"every_syncs": period, "missing": int(missing), "received": int(sum(gaps.values()) + 1)}
    return out


def _node(a: Analysis, b: BusState, s: NodeState) -> dict[str, Any]:
    hb_known = a.mapping.known_heartbeat_ms(b.index, s.node)
    hb_stats = stats_dict(s.hb_interval, 1e6)
    expected = hb_known[0] if hb_known else (hb_stats["p50"] if hb_stats["n"] else None)
    gaps = s.hb_interval.count_above(expected * 1e6 * HEARTBEAT_GAP_FACTOR) if expected else 0
    span = s.rpdo_last_cycle - s.rpdo_first_cycle + 1 if s.rpdo_first_cycle is not None else 0
    return {
        "node": s.node,
        "heartbeat": {"count": s.hb_count, "bootups": s.bootups, "interval_ms": hb_stats,
                      "expected_ms": expected,
                      "expected_from": hb_known[1] if hb_known else ("the capture's median" if expected else None),
                      "gaps": gaps, "gap_over_ms": expected * HEARTBEAT_GAP_FACTOR if expected else None},
        "nmt_states": s.states,
        "tpdo_latency_first_us": stats_dict(s.tpdo_first),
        "tpdo_latency_last_us": stats_dict(s.tpdo_last),
        "tpdo_cycles": s.tpdo_cycles,
        "tpdo_missing": _tpdo_missing(s),
        "rpdo_slack_us": stats_dict(s.rpdo_slack),
        "rpdo_after_sync_us": stats_dict(s.rpdo_after_sync),
        "rpdo_cycles": s.rpdo_cycles,
        # a cycle inside the node's RPDO stretch without its RPDO: missed, or so late it arrived
        # after the next SYNC (then the next cycle has two: counted as late)
        "rpdo_misses": max(0, span - s.rpdo_cycles),
        "rpdo_late": s.rpdo_doubled,
        "emcy_count": s.emcy_count,
        "emcy": s.emcy,
        # statusword bit 11 "internal limit active" (the drive clamped the torque to its 0x6072)
        "statusword_bit11": {"statuswords": s.statuswords, "set": s.limit_active,
                             "first_t_s": s.limit_active_first_t},
    }


def _bus(a: Analysis, b: BusState, bitrate: float) -> dict[str, Any]:
    period_ns = b.period_ns
    span = (b.t_last - b.t_first) if b.t_first is not None else 0.0
    # from the first frame to the end of the last SYNC cycle (or the last frame, if later);
    # for canarm's lockstep bus.log that is its report's SYNCs x period
    seconds = span
    if b.last_sync is not None and period_ns and b.t_first is not None:
        seconds = max(b.t_last, b.last_sync + period_ns / 1e9) - b.t_first
    frames = {KINDS[i]: int(n) for i, n in enumerate(b.counts) if n}
    rtt = stats_dict(b.rtt)
    load = b.bits / seconds * 100.0 / bitrate if seconds > 0 else 0.0
    per_100ms = b.load_bins * 100.0 / (bitrate * LOAD_BIN_S)
    # the first and last bins are partial: left out of the spread unless that is all there is
    inner = per_100ms[1:-1] if per_100ms.size > 2 else per_100ms
    return {
        "channel": b.name,
        "nodes": sorted(b.nodes),
        "bitrate": bitrate,
        "frames": dict(sorted(frames.items())),
        "frames_total": int(b.frames),
        "seconds": seconds,
        "span_s": span,
        "load_percent": load,
        "load_100ms_percent": {"bins": int(per_100ms.size), "p50": float(np.median(inner)) if inner.size else None,
                               "p99": float(np.percentile(inner, 99)) if inner.size else None,
                               "max": float(inner.max()) if inner.size else None},
        "syncs": b.syncs,
        "sync_period_nominal_us": period_ns / 1e3 if period_ns else None,
        "sync_period_from": b.period_source,
        "sync_period_written_us": a.mapping.sync_period_us[0] if a.mapping.sync_period_us else None,
        "sync_period_us": stats_dict(b.sync_interval),
        "sync_jitter_us": stats_dict(b.sync_jitter),
        "sync_gaps": b.sync_gaps,
        "sync_gap_events": b.sync_gap_events,
        "rtt_us": rtt,
        # a frame takes tens of µs on any real bus: a round trip of exactly 0 means the capture's
        # timestamps are simulated time (canarm's lockstep bus.log), which has no latency to measure
        "simulated_time": bool(rtt["n"]) and rtt["max"] == 0.0,
        "command_latency_us": stats_dict(b.command_latency),
        "error_frames": int(b.counts[KINDS.index("ERROR")]),
        "error_frame_examples": b.error_frames,
        "unknown_ids": {f"0x{k:03X}": v for k, v in sorted(b.unknown.items())},
        "unknown_extended_ids": {f"0x{k:08X}": v for k, v in sorted(b.unknown_extended.items())},
        "unmapped_pdo_ids": {f"0x{k:03X}": v for k, v in sorted(b.unmapped.items())},
        "length_mismatches": {f"0x{k:03X}": {"frames": v[0], "expected": v[1] if v[1] >= 0 else "0 or 1"}
                              for k, v in sorted(b.length_mismatch.items())},
        "nmt_commands": b.nmt_commands,
        "per_node": {str(n): _node(a, b, s) for n, s in sorted(b.nodes.items())},
        "mapping": a.mapping.describe(b.index),
    }


def build_report(a: Analysis, bitrate: float, bitrate_from: str, scenario: str | None,
                 eds: str | None) -> dict[str, Any]:
    cap = a.capture
    buses = [_bus(a, b, bitrate) for _i, b in sorted(a.buses.items())]
    return {
        "canarm_analyze": REPORT_VERSION,
        "capture": {"path": str(cap.path), "format": cap.kind, "frames": cap.frames, "bytes": cap.size,
                    "start_s": cap.t0, **cap.problems.as_dict()},
        "mapping_sources": {"capture_sdo": True, "scenario": scenario, "eds": eds, "default": True},
        "bitrate_from": bitrate_from,
        "buses": buses,
        "sdo": {**a.sdo.summary(), "list": a.sdo.transfers},
    }


#: What the summary says of a capture on simulated time (``simulated_time`` in report.json).
SIMULATED_TIME = ("every frame of a cycle has its SYNC's timestamp: simulated time (canarm's lockstep bus.log), "
                  "where the frames take no time; a real-time run's bus.log or a capture of a real bus has latencies")


def _us(st: dict[str, Any], key: str = "p99") -> str:
    v = st.get(key)
    return "-" if v is None else f"{v:.1f}"


def summary_lines(r: dict[str, Any]) -> list[str]:
    cap = r["capture"]
    lines = [f"{cap['path']}: {cap['frames']:,} frames ({cap['format']}), {len(r['buses'])} bus(es)"]
    if cap["bad_lines"]:
        first = cap["examples"][0]
        lines.append(f"  {cap['bad_lines']} garbled line(s) skipped, the first at line {first['line']}: "
                     f"{first['text']!r}")
    if cap["stopped"]:
        lines.append(f"  reading stopped early at {cap['stopped']}; what came before is analysed")
    for b in r["buses"]:
        sp, sj = b["sync_period_us"], b["sync_jitter_us"]
        lines.append(f"bus {b['channel']}: nodes {b['nodes']}, {b['frames_total']:,} frames in {b['seconds']:.3f} s, "
                     f"load {b['load_percent']:.1f} % of {b['bitrate'] / 1e6:g} Mbit/s "
                     f"(100 ms max {_us(b['load_100ms_percent'], 'max')} %)")
        if b["syncs"]:
            lines.append(f"  SYNC: {b['syncs']:,}, period p50 {_us(sp, 'p50')} p99 {_us(sp)} p99.9 {_us(sp, 'p999')} "
                         f"max {_us(sp, 'max')} us; jitter p50 {_us(sj, 'p50')} p99 {_us(sj)} max {_us(sj, 'max')} us; "
                         f"{b['sync_gaps']} missing SYNC(s)")
        else:
            lines.append("  no SYNC on this bus")
        if b.get("simulated_time"):
            lines.append(f"  latencies: none measured — {SIMULATED_TIME}")
        elif b["rtt_us"]["n"]:
            lines.append(f"  SYNC -> last TPDO1 (rtt) p50 {_us(b['rtt_us'], 'p50')} p99 {_us(b['rtt_us'])} us; "
                         f"command latency p50 {_us(b['command_latency_us'], 'p50')} us")
        extra = []
        if b["error_frames"]:
            extra.append(f"{b['error_frames']} error frame(s)")
        if b["unknown_ids"] or b["unknown_extended_ids"]:
            extra.append(f"unknown ids {', '.join([*b['unknown_ids'], *b['unknown_extended_ids']][:8])}")
        if b["unmapped_pdo_ids"]:
            extra.append(f"PDOs no mapping describes {', '.join(list(b['unmapped_pdo_ids'])[:8])}")
        if b["length_mismatches"]:
            extra.append("length mismatches " + ", ".join(f"{k} x{v['frames']}" for k, v in b["length_mismatches"].items()))
        if extra:
            lines.append("  " + "; ".join(extra))
        for n, x in b["per_node"].items():
            hb = x["heartbeat"]
            miss = sum(v["missing"] for v in x["tpdo_missing"].values())
            parts = [f"  node {n}:"]
            if x["tpdo_cycles"] and b.get("simulated_time"):
                parts.append(f"TPDO {miss} missing;")
            elif x["tpdo_cycles"]:
                parts.append(f"TPDO first/last p50 {_us(x['tpdo_latency_first_us'], 'p50')}/"
                             f"{_us(x['tpdo_latency_last_us'], 'p50')} p99 {_us(x['tpdo_latency_first_us'])}/"
                             f"{_us(x['tpdo_latency_last_us'])} us, {miss} missing;")
            if x["rpdo_cycles"]:
                parts.append(f"RPDO slack p0.1 {_us(x['rpdo_slack_us'], 'p0.1')} p50 {_us(x['rpdo_slack_us'], 'p50')} us, "
                             f"{x['rpdo_misses']} miss(es), {x['rpdo_late']} late;")
            if hb["count"]:
                parts.append(f"heartbeat {hb['count']} every {_us(hb['interval_ms'], 'p50')} ms "
                             f"(expected {hb['expected_ms']:.1f} ms, from {hb['expected_from']}), {hb['gaps']} gap(s);")
            if x["nmt_states"]:
                parts.append(f"NMT {' -> '.join(s['state'] for s in x['nmt_states'][:6])};")
            if x["emcy_count"]:
                e = x["emcy"][0] if x["emcy"] else None
                parts.append(f"{x['emcy_count']} EMCY" + (f" (first {e['code']} {e['text']})" if e else ""))
            b11 = x["statusword_bit11"]
            if b11["set"]:
                parts.append(f"statusword bit 11 (internal limit active) in {b11['set']} of {b11['statuswords']} "
                             f"statuswords, first at {b11['first_t_s']:.3f} s;")
            lines.append(" ".join(parts))
    s = r["sdo"]
    if s["transfers"] or s["undecodable_frames"]:
        lines.append(f"SDO: {s['transfers']} transfer(s), {s['aborts']} abort(s)"
                     + (f", {s['undecodable_frames']} undecodable frame(s)" if s["undecodable_frames"] else ""))
        for x in [t for t in s["list"] if t["abort"]][:5]:
            lines.append(f"  abort node {x['node']} {x['index']}:{x['sub']:02X}: {x['abort']['code']} {x['abort']['text']}")
    return lines
