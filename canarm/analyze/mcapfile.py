"""run.mcap: a run or a capture in MCAP, the log format Foxglove and PlotJuggler open.

Written with the `mcap` package (the format's own reference library, maintained by
Foxglove): chunked, zstd-compressed, indexed, with the summary section a viewer seeks to;
none of that is worth writing ourselves.  Every message is JSON with a JSON Schema, which
both viewers read without any generated code.

Channels: ``/can/<bus>/frames`` every raw frame (timestamp, id, data) of bus.log or the
capture; ``/node/<n>/<PDO>`` each mapped PDO's fields (raw values, named index:sub), and
``/node/<n>/status`` the statusword with its CiA 402 state.  A run adds ``/joint_states``
(desired, measured, error), ``/torque_command``, ``/parameter_estimates`` (trace.csv) and,
real-time, ``/timing`` (timing.csv: SYNC period and jitter, round trip, compute).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any, Final

import numpy as np

from protocol.cia402 import state_from_statusword
from protocol.errors import ProtocolError

from ..usage import UsageError
from .mapping import Mapping, field_layout
from .reader import ERROR, EXTENDED, open_capture

__all__ = ["require_mcap", "write_capture_mcap", "write_run_mcap", "SCHEMAS"]

_TIME: Final = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
                "required": ["sec", "nsec"]}
_NUMS: Final = {"type": "array", "items": {"type": "number"}}
SCHEMAS: Final[dict[str, dict[str, Any]]] = {
    "canarm.CanFrame": {
        "type": "object", "title": "canarm.CanFrame",
        "properties": {"timestamp": _TIME, "bus": {"type": "string"}, "id": {"type": "integer", "minimum": 0},
                       "extended": {"type": "boolean"}, "error": {"type": "boolean"},
                       "dlc": {"type": "integer", "minimum": 0, "maximum": 64},
                       "data": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255}}},
        "required": ["timestamp", "bus", "id", "dlc", "data"]},
    "canarm.JointStates": {
        "type": "object", "title": "canarm.JointStates",
        "properties": {"timestamp": _TIME, "name": {"type": "array", "items": {"type": "string"}},
                       "position_desired_rad": _NUMS, "position_measured_rad": _NUMS, "error_rad": _NUMS},
        "required": ["timestamp", "name", "position_desired_rad", "position_measured_rad", "error_rad"]},
    "canarm.TorqueCommand": {
        "type": "object", "title": "canarm.TorqueCommand",
        "properties": {"timestamp": _TIME, "name": {"type": "array", "items": {"type": "string"}},
                       "torque_Nm": _NUMS,
                       # per joint: 0, or the limit that clamped it (1 the master's own, 2 the drive's 0x6072)
                       "clamped": {"type": "array", "items": {"type": "integer"}}},
        "required": ["timestamp", "name", "torque_Nm"]},
    "canarm.ParameterEstimates": {
        "type": "object", "title": "canarm.ParameterEstimates",
        "properties": {"timestamp": _TIME, "estimate": {"type": "object", "additionalProperties": {"type": "number"}},
                       "true": {"type": "object", "additionalProperties": {"type": "number"}}},
        "required": ["timestamp", "estimate"]},
    "canarm.DriveStatus": {
        "type": "object", "title": "canarm.DriveStatus",
        "properties": {"timestamp": _TIME, "node": {"type": "integer"},
                       "statusword": {"type": "integer", "minimum": 0, "maximum": 65535},
                       "state": {"type": "string"}},
        "required": ["timestamp", "node", "statusword", "state"]},
    "canarm.Pdo": {
        "type": "object", "title": "canarm.Pdo",
        "properties": {"timestamp": _TIME, "node": {"type": "integer"}, "pdo": {"type": "string"},
                       "fields": {"type": "object", "additionalProperties": {"type": "integer"}}},
        "required": ["timestamp", "node", "pdo", "fields"]},
    "canarm.Timing": {
        "type": "object", "title": "canarm.Timing",
        "properties": {"timestamp": _TIME, "cycle": {"type": "integer"},
                       "sync_period_us": {"type": ["number", "null"]}, "sync_jitter_us": {"type": ["number", "null"]},
                       "rtt_us": {"type": ["number", "null"]}, "compute_us": {"type": ["number", "null"]},
                       "command_latency_us": {"type": ["number", "null"]},
                       "missed_before": {"type": "integer"}},
        "required": ["timestamp", "cycle"]},
}


def require_mcap() -> None:
    try:
        import mcap.writer  # noqa: F401
    except ImportError:
        raise UsageError("--mcap needs the mcap package: pip install 'canarm[mcap]'") from None


def _stamp(ns: int) -> str:
    return f'{{"sec":{ns // 1_000_000_000},"nsec":{ns % 1_000_000_000}}}'


class _Out:
    def __init__(self, path: Path) -> None:
        from mcap.writer import Writer

        self.fh = open(path, "wb")
        self.w = Writer(self.fh)
        self.w.start(profile="", library="canarm")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}

    def channel(self, topic: str, schema: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            sid = self._schemas.get(schema)
            if sid is None:
                sid = self._schemas[schema] = self.w.register_schema(
                    name=schema, encoding="jsonschema", data=json.dumps(SCHEMAS[schema]).encode())
            ch = self._channels[topic] = self.w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        return ch

    def add(self, ch: int, ns: int, body: str) -> None:
        self.w.add_message(channel_id=ch, log_time=ns, publish_time=ns, data=body.encode())

    def close(self) -> None:
        self.w.finish()
        self.fh.close()


def _topic_name(bus: str) -> str:
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in bus)


def _frames(out: _Out, capture_path: Path, mapping: Mapping | None, t0_ns: int = 0) -> int:
    """Every frame onto its bus channel, and each mapped PDO decoded; returns the count."""
    cap = open_capture(capture_path)
    n = 0
    layouts: dict[tuple[int, int], tuple[Any, list[tuple[str, int, str]]]] = {}
    for c in cap.chunks():
        base = int(round((cap.t0 or 0.0) * 1e9)) + t0_ns
        ns = base + np.rint(c.t * 1e9).astype(np.int64)
        chans = [out.channel(f"/can/{_topic_name(name)}/frames", "canarm.CanFrame") for name in cap.buses]
        names = [json.dumps(name) for name in cap.buses]
        dlc = np.minimum(c.dlc, 8)
        for i in range(c.t.size):
            bus, flags = int(c.bus[i]), int(c.flags[i])
            data = ",".join(map(str, c.data[i, : dlc[i]].tolist()))
            out.add(chans[bus], int(ns[i]), f'{{"timestamp":{_stamp(int(ns[i]))},"bus":{names[bus]},'
                    f'"id":{int(c.cob[i])},"extended":{"true" if flags & EXTENDED else "false"},'
                    f'"error":{"true" if flags & ERROR else "false"},"dlc":{int(c.dlc[i])},"data":[{data}]}}')
        n += c.t.size
        if mapping is None:
            continue
        std = (c.flags & (ERROR | EXTENDED)) == 0
        for (bus, cob), p in list(mapping.by_cob.items()):
            sel = np.nonzero(std & (c.bus == bus) & (c.cob == cob) & (c.dlc == p.length))[0]
            if not sel.size or not p.entries:
                continue
            key = (bus, cob)
            if key not in layouts or layouts[key][0] is not p:
                layouts[key] = (p, field_layout(p.entries))
            layout = layouts[key][1]
            raw = c.data[sel]
            cols = {name: raw[:, off:off + np.dtype(dt).itemsize].copy().view(dt).ravel().tolist()
                    for name, off, dt in layout}
            ch = out.channel(f"/node/{p.node}/{p.name}" if len(cap.buses) == 1
                             else f"/{_topic_name(cap.buses[bus])}/node/{p.node}/{p.name}", "canarm.Pdo")
            status = "0x6041:00" in cols
            sch = out.channel(f"/node/{p.node}/status" if len(cap.buses) == 1
                              else f"/{_topic_name(cap.buses[bus])}/node/{p.node}/status", "canarm.DriveStatus") \
                if status else 0
            for k, j in enumerate(sel.tolist()):
                t = int(ns[j])
                fields = ",".join(f'"{name}":{vals[k]}' for name, vals in cols.items())
                out.add(ch, t, f'{{"timestamp":{_stamp(t)},"node":{p.node},"pdo":"{p.name}","fields":{{{fields}}}}}')
                if status:
                    sw = cols["0x6041:00"][k]
                    try:
                        state = state_from_statusword(sw).value
                    except ProtocolError:
                        state = "unknown"
                    out.add(sch, t, f'{{"timestamp":{_stamp(t)},"node":{p.node},"statusword":{sw},'
                            f'"state":{json.dumps(str(state))}}}')
    return n


def write_capture_mcap(path: Path, capture: str | Path, mapping: Mapping, report: dict[str, Any]) -> Path:
    """``canarm analyze --mcap``: the capture's frames and its decoded PDOs."""
    out = _Out(path)
    try:
        _frames(out, Path(capture), mapping)
    finally:
        out.close()
    return path


def _num(x: str) -> float | None:
    return float(x) if x != "" else None


def write_run_mcap(run_dir: Path, command_latency_ns: Any = None) -> Path:
    """``canarm run --mcap``: run.mcap from the run's own outputs (bus.log, trace.csv,
    report.json, timing.csv when real-time), after the run, so the loop is untouched.
    ``command_latency_ns``: a real-time run's per-cycle command latency (last TPDO1 in ->
    last RPDO1 sent, -1 where none), indexed as timing.csv's cycles."""
    require_mcap()
    from .engine import Analysis

    report = json.loads((run_dir / "report.json").read_text())
    # the mapping the commissioning in bus.log wrote
    mapping = Mapping()
    a = Analysis(open_capture(run_dir / "bus.log"), mapping)
    a.run()
    path = run_dir / "run.mcap"
    out = _Out(path)
    try:
        _frames(out, run_dir / "bus.log", mapping)
        names = report["parameters"]["names"]
        truth = report["parameters"].get("true")
        with open(run_dir / "trace.csv", newline="") as fh:
            rows = csv.reader(fh)
            header = next(rows)
            col = {h: i for i, h in enumerate(header)}
            joints = sorted(int(h[1:]) for h in header if h.startswith("q") and h[1:].isdigit())
            jn = json.dumps([f"joint{j}" for j in joints])
            qi = [col[f"q{j}"] for j in joints]
            ei = [col[f"e{j}"] for j in joints]
            ti = [col[f"tau{j}"] for j in joints]
            si = [col[f"sat{j}"] for j in joints if f"sat{j}" in col]  # trace.csv's clamp codes (not in old runs)
            pi = [col[n] for n in names]
            js = out.channel("/joint_states", "canarm.JointStates")
            tq = out.channel("/torque_command", "canarm.TorqueCommand")
            pe = out.channel("/parameter_estimates", "canarm.ParameterEstimates")
            true_text = (',"true":{' + ",".join(f'"{n}":{json.dumps(float(v))}' for n, v in zip(names, truth)) + "}"
                         if truth else "")
            for r in rows:
                ns = int(round(float(r[0]) * 1e9))
                st = _stamp(ns)
                q = [float(r[i]) for i in qi]
                e = [float(r[i]) for i in ei]
                qd = [x + y for x, y in zip(q, e)]  # e = desired - measured (controller.adaptive.servo_errors)
                out.add(js, ns, f'{{"timestamp":{st},"name":{jn},"position_desired_rad":{json.dumps(qd)},'
                        f'"position_measured_rad":{json.dumps(q)},"error_rad":{json.dumps(e)}}}')
                clamped = f',"clamped":[{",".join(str(int(float(r[i]))) for i in si)}]' if si else ""
                out.add(tq, ns, f'{{"timestamp":{st},"name":{jn},"torque_Nm":[{",".join(r[i] for i in ti)}]{clamped}}}')
                out.add(pe, ns, f'{{"timestamp":{st},"estimate":{{'
                        + ",".join(f'"{n}":{r[i]}' for n, i in zip(names, pi)) + "}" + true_text + "}")
        timing = run_dir / "timing.csv"
        if timing.exists():
            period_us = 1e6 / report["timing"]["rate_hz"]
            tm = out.channel("/timing", "canarm.Timing")
            with open(timing, newline="") as fh:
                rows = csv.DictReader(fh)
                for r in rows:
                    ns = int(round(float(r["t_bus_s"]) * 1e9))
                    p = _num(r["period_us"])
                    c = int(r["cycle"])
                    cmd = command_latency_ns[c] if command_latency_ns is not None and c < len(command_latency_ns) else -1
                    out.add(tm, ns, json.dumps({"timestamp": {"sec": ns // 10**9, "nsec": ns % 10**9},
                                                "cycle": int(r["cycle"]), "sync_period_us": p,
                                                "sync_jitter_us": abs(p - period_us) if p is not None else None,
                                                "rtt_us": _num(r["rtt_us"]), "compute_us": _num(r["compute_us"]),
                                                "command_latency_us": cmd / 1e3 if cmd >= 0 else None,
                                                "missed_before": int(r["missed_before"])}))
    finally:
        out.close()
    return path
