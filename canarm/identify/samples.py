"""A capture as joint samples per SYNC cycle: position, velocity and the torque that acted.

The capture is read by `canarm analyze`'s reader (`canarm.analyze.reader`), its PDOs are
found by the same `Mapping` (the capture's own SDO writes first, then the scenario's
``drives:``, the EDS, canarm's default), followed by the same `SdoFollower`, and their fields
cut out by the same layout (`field_layout`): this module only keeps the joint quantities
and puts them on one grid of SYNC cycles.

Per cycle k (SYNC k to SYNC k+1) and joint:

- position 0x6064 and velocity 0x606C of the TPDO that answered SYNC k, in joint units
  through the drive's scaling: what the capture's SDO transfers show the drive holds
  (0x6076, 0x608F, 0x6091, 0x607E, 0x607C, 0x60A9 as the master read them), else the
  scenario's power-on values (`canarm.scenario.drives.power_on_scaling`);
- the torque that acted over the cycle: 0x6077 (torque actual value) where a synchronous
  TPDO carries it at every SYNC; otherwise the target torque 0x6071 of the RPDO, aligned
  by the RPDO's transmission type: a synchronous RPDO (0..240) acts at the next SYNC (CiA
  301, canarm's drives latch it there), so the RPDO sent in cycle k-1 is the torque of cycle
  k; an event-driven one (254/255) acts on receipt and is taken as the torque of the cycle it
  came in.  A target beyond the drive's torque limit (0x6072 read in the capture, else the
  scenario's) is clipped, as the drive does;
- whether the drive was in Operation enabled (the statusword, held between the TPDOs that
  carry it; else the controlword): before and after, a brake or nothing holds the joint.

The cycles are placed on one integer grid by their SYNC time and the nominal period (so a
lost SYNC is a hole, and several buses' SYNCs of one cycle meet); differences use the
nominal period, so two captures of the same frames (canarm's bus.log and a python-can log
with other timestamps) give the same samples.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from protocol.scaling import DriveScaling

from ..analyze.mapping import K, Mapping, field_layout, kind_table
from ..analyze.reader import ERROR, EXTENDED, FD, REMOTE, Chunk, open_capture
from ..analyze.sdo import SdoFollower
from ..usage import UsageError

__all__ = ["JointSource", "Samples", "read_samples", "IdentifyError"]

POSITION: Final = "0x6064:00"
VELOCITY: Final = "0x606C:00"
TORQUE_ACTUAL: Final = "0x6077:00"
STATUSWORD: Final = "0x6041:00"
TARGET_TORQUE: Final = "0x6071:00"
CONTROLWORD: Final = "0x6040:00"
_TX_OBJECTS: Final = (POSITION, VELOCITY, TORQUE_ACTUAL, STATUSWORD)
_RX_OBJECTS: Final = (TARGET_TORQUE, CONTROLWORD)
#: the objects of the factor group the master reads, kept as the capture shows them
_SCALING: Final = {(0x6076, 0), (0x6072, 0), (0x608F, 1), (0x608F, 2), (0x6091, 1), (0x6091, 2), (0x607E, 0),
                   (0x607C, 0), (0x60A9, 0)}
_SIGNED32: Final = {(0x607C, 0)}
_STD_MASK: Final = ERROR | EXTENDED | REMOTE | FD
#: 0x6077 counts as mapped "at the rate" when it came in this share of the cycles TPDO position did
_AT_RATE: Final = 0.95


class IdentifyError(UsageError):
    """A capture or request that cannot be identified from: one line, exit status 2."""


@dataclass
class JointSource:
    """Where one joint's samples came from, for identify.json."""

    joint: int
    bus: str
    node: int
    torque: str  # "0x6077 torque actual (TPDO2, every SYNC)" ...
    torque_object: str  # "actual" | "target"
    alignment: str
    scaling: dict[str, Any]
    clipped_cycles: int = 0
    check: dict[str, Any] | None = None


@dataclass
class Samples:
    """Joint samples on the cycle grid: ``t_s[g]`` the SYNC time of cycle g (capture clock,
    s from its first frame); ``q``, ``qd`` at that SYNC, ``tau`` the torque over the cycle,
    all (cycles, joints); ``enabled[g]`` every drive in Operation enabled."""

    t_s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    enabled: np.ndarray
    period_s: float
    sources: list[JointSource]
    frames: int
    capture_kind: str
    buses: list[str]
    notes: list[str] = field(default_factory=list)

    @property
    def usable(self) -> np.ndarray:
        """Cycles whose state, next state and torque are all known with the drives enabled."""
        ok = self.enabled & np.isfinite(self.q).all(1) & np.isfinite(self.qd).all(1) & np.isfinite(self.tau).all(1)
        nxt = np.isfinite(self.q).all(1) & np.isfinite(self.qd).all(1)
        ok[:-1] &= nxt[1:]
        if ok.size:
            ok[-1] = False
        return ok

    @property
    def trajectory_start_s(self) -> float | None:
        """The SYNC time of the first cycle with every drive enabled: the trajectory's t = 0."""
        idx = np.nonzero(self.enabled)[0]
        return float(self.t_s[idx[0]]) if idx.size else None


class _Series:
    """Values of one object of one node as they came: times and raw integers, by chunk."""

    def __init__(self) -> None:
        self.t: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        self.pdos: set[tuple[str, int | None]] = set()

    def add(self, t: np.ndarray, v: np.ndarray, pdo: str, transmission: int | None) -> None:
        self.t.append(t)
        self.v.append(v.astype(np.int64))
        self.pdos.add((pdo, transmission))

    @property
    def every_sync(self) -> bool:
        """Sent by TPDOs of transmission type 1 only: one answer to every SYNC."""
        return bool(self.pdos) and all(tr == 1 for _p, tr in self.pdos)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.t:
            return np.zeros(0), np.zeros(0, dtype=np.int64)
        return np.concatenate(self.t), np.concatenate(self.v)


class _Collector:
    """One pass over the capture: SYNC times per bus and the joint objects per node."""

    def __init__(self, mapping: Mapping, nodes: set[int]) -> None:
        self.mapping = mapping
        self.nodes = nodes
        self.sdo = SdoFollower(self._value)
        self.syncs: dict[int, list[np.ndarray]] = {}
        self.counters: dict[int, list[np.ndarray]] = {}
        self.series: dict[tuple[int, int, str], _Series] = {}
        self.values: dict[tuple[int, int], dict[tuple[int, int], int]] = {}
        self._layouts: dict[tuple[int, int], tuple[Any, list[tuple[str, int, str]]]] = {}
        self._ensured: set[int] = set()

    def _value(self, bus: int, node: int, index: int, sub: int, value: int) -> None:
        self.mapping.sdo_written(bus, node, index, sub, value)
        if (index, sub) in _SCALING:
            if (index, sub) in _SIGNED32 and value >= 1 << 31:
                value -= 1 << 32
            self.values.setdefault((bus, node), {})[(index, sub)] = value

    def feed(self, c: Chunk) -> None:
        for i in np.unique(c.bus).tolist():
            part = c if c.bus.size and (c.bus == i).all() else Chunk(*(a[c.bus == i] for a in c))
            if i not in self._ensured:
                for n in self.nodes:
                    self.mapping.ensure(i, n)
                self._ensured.add(i)
            while part is not None:
                part = self._part(i, part)

    def _part(self, bus: int, c: Chunk) -> Chunk | None:
        """Decode ``c`` up to the first SDO frame that changes the mapping; the rest is returned
        (as `canarm.analyze.engine` cuts it: a PDO is read by the mapping in force when it came)."""
        std = ((c.flags & _STD_MASK) == 0) & (c.cob <= 0x7FF)
        cob11 = np.where(std, c.cob, 0)
        kind = np.where(std, kind_table()[cob11], K["UNKNOWN"])
        version = self.mapping.version
        from protocol.sdo import SDO_RX_BASE, SDO_TX_BASE

        for j in np.nonzero(kind == K["SDO"])[0].tolist():
            cob, t = int(cob11[j]), float(c.t[j])
            payload = bytes(c.data[j, :min(int(c.dlc[j]), 8)])
            if cob >= SDO_RX_BASE:
                self.sdo.request(t, bus, cob - SDO_RX_BASE, payload)
            else:
                self.sdo.response(t, bus, cob - SDO_TX_BASE, payload)
            if self.mapping.version != version and j + 1 < c.t.size:
                self._decode(bus, Chunk(*(a[:j + 1] for a in c)), std[:j + 1], cob11[:j + 1], kind[:j + 1])
                return Chunk(*(a[j + 1:] for a in c))
        self._decode(bus, c, std, cob11, kind)
        return None

    def _decode(self, bus: int, c: Chunk, std: np.ndarray, cob11: np.ndarray, kind: np.ndarray) -> None:
        sync = (kind == K["SYNC"]) & (c.dlc <= 1)
        if sync.any():
            self.syncs.setdefault(bus, []).append(c.t[sync])
            # the SYNC counter (0x1019 > 0: one byte, 1..240); -1 where a SYNC carries none
            self.counters.setdefault(bus, []).append(np.where(c.dlc[sync] == 1, c.data[sync, 0], -1).astype(np.int64))
        for (b, cob), p in list(self.mapping.by_cob.items()):
            if b != bus or p.node not in self.nodes or not p.entries:
                continue
            sel = np.nonzero(std & (cob11 == cob) & (c.dlc == p.length))[0]
            if not sel.size:
                continue
            key = (bus, cob)
            if key not in self._layouts or self._layouts[key][0] is not p:
                self._layouts[key] = (p, field_layout(p.entries))
            wanted = _RX_OBJECTS if p.receive else _TX_OBJECTS
            raw = c.data[sel]
            for name, off, dt in self._layouts[key][1]:
                if name in wanted:
                    size = np.dtype(dt).itemsize
                    vals = raw[:, off:off + size].copy().view(dt).ravel()
                    self.series.setdefault((bus, p.node, name), _Series()).add(c.t[sel], vals, p.name, p.transmission)


def _last_per_cycle(st: np.ndarray, t: np.ndarray, v: np.ndarray, slot: np.ndarray, size: int,
                    answers: bool = False) -> np.ndarray:
    """Per grid slot, the last value that came in the cycle (NaN where none): ``st`` the bus's
    SYNC times, ``slot`` each SYNC's grid slot.  ``answers``: the values are a TPDO's sent at
    every SYNC, each the drive's answer to one; one that came late, after the next SYNC, still answers its own:
    where a cycle holds two of them and the cycle before none, the first is the earlier
    cycle's.  (Two captures of one run can order a late frame either side of that SYNC: the
    master stamps its SYNC when it sends it, a logger when it receives it.)"""
    out = np.full(size, np.nan)
    if not t.size or not st.size:
        return out
    order = np.argsort(t, kind="stable")
    t, v = t[order], v[order]
    ci = np.searchsorted(st, t, side="right") - 1
    keep = ci >= 0
    ci, v = ci[keep], v[keep]
    if not ci.size:
        return out
    if answers and ci.size > 1:
        prev = np.concatenate([[-2], ci[:-1]])
        late_pair = np.concatenate([ci[:-1] == ci[1:], [False]]) & (prev < ci - 1) & (ci > 0)
        ci = np.where(late_pair, ci - 1, ci)
    rev = ci[::-1]
    u, idx = np.unique(rev, return_index=True)
    out[slot[u]] = v[::-1][idx]
    return out


def _slots(st: np.ndarray, counter: np.ndarray, t0: float, period: float) -> np.ndarray:
    """Each SYNC's slot on the grid of the nominal period from ``t0``.  The steps between
    SYNCs come from the SYNC counter where every SYNC carries one (1..240, CiA 301: a lost
    SYNC skips a count), else from the time between them; the whole bus is then placed on
    the grid by the median of its SYNCs' own time slots.  So two captures of one bus with
    different timestamps (canarm's bus.log and a logger's) give the same slots, however
    late a SYNC was."""
    if not st.size:
        return np.zeros(0, dtype=np.int64)
    if (counter > 0).all() and counter.size > 1:
        step = (np.diff(counter) - 1) % 240 + 1  # 240 -> 1 is one step
        # more than 240 periods apart: the counter wrapped unseen; the time says how often
        dt = np.diff(st) / period
        step = step + 240 * np.maximum(0, np.rint((dt - step) / 240.0)).astype(np.int64)
    else:
        step = np.maximum(1, np.rint(np.diff(st) / period)).astype(np.int64)
    rel = np.concatenate([[0], np.cumsum(step)])
    offset = int(np.median(np.rint((st - t0) / period).astype(np.int64) - rel))
    return rel + offset


def _ffill(x: np.ndarray) -> np.ndarray:
    """NaNs replaced by the last value before them (leading NaNs stay)."""
    ok = np.isfinite(x)
    idx = np.where(ok, np.arange(x.size), 0)
    np.maximum.accumulate(idx, out=idx)
    out = x[idx]
    out[~ok & (np.cumsum(ok) == 0)] = np.nan
    return out


def _unwrap32(raw: np.ndarray) -> np.ndarray:
    """A multi-turn counter's i32 wrap undone (a jump of more than half the range)."""
    if raw.size < 2:
        return raw.astype(np.float64)
    d = np.diff(raw)
    d = np.where(d > 1 << 31, d - (1 << 32), np.where(d < -(1 << 31), d + (1 << 32), d))
    return np.concatenate([[raw[0]], raw[0] + np.cumsum(d)]).astype(np.float64)


def _scaling(base: DriveScaling, seen: dict[tuple[int, int], int], zero_override: int | None) -> tuple[DriveScaling, str]:
    """The node's scaling: what the capture shows the master read, over the power-on values."""
    if not seen:
        return base, "the scenario's drive and drives: (no factor group in the capture)"
    changes: dict[str, Any] = {}
    if (0x6076, 0) in seen and seen[(0x6076, 0)] > 0:
        changes["rated_torque_Nm"] = seen[(0x6076, 0)] / 1000.0
    inc, rev = seen.get((0x608F, 1)), seen.get((0x608F, 2), 1) or 1
    if inc:
        changes["counts_per_rev"] = max(1, inc // rev)
    motor, shaft = seen.get((0x6091, 1)), seen.get((0x6091, 2), 1) or 1
    if motor:
        changes["gear_ratio"] = motor / shaft
    if (0x607E, 0) in seen:
        changes["polarity"] = seen[(0x607E, 0)] & 0xC0
    if (0x607C, 0) in seen and zero_override is None:
        changes["zero_counts"] = seen[(0x607C, 0)]
    if (0x60A9, 0) in seen:
        changes["velocity_unit"] = seen[(0x60A9, 0)]
    try:
        return dataclasses.replace(base, **changes), "the capture's SDO transfers (" + ", ".join(
            f"0x{i:04X}" + (f":{s}" if s else "") for i, s in sorted(seen)) + "), else the scenario's"
    except ValueError as exc:
        raise IdentifyError(f"the drive's units in the capture cannot be converted: {exc}") from None


def read_samples(capture_path: str, scenario: Any, eds: Any, joints: list[tuple[str, int]],
                 base_scaling: list[DriveScaling], max_torque_Nm: list[float], zero_override: list[int | None],
                 progress: bool = False) -> Samples:
    """The joint samples of a capture; ``joints`` names each joint's (bus channel, node) in
    joint order, ``base_scaling`` the scaling each drive powers up with."""
    capture = open_capture(capture_path, progress=progress, label="canarm identify")
    mapping = Mapping(scenario, eds)
    col = _Collector(mapping, {n for _b, n in joints})
    for chunk in capture.chunks():
        col.feed(chunk)
    if capture.frames == 0:
        raise IdentifyError(f"{capture.path}: the capture has no CAN frames")
    period = 1.0 / float(scenario.timing.rate_hz)
    # which bus of the capture is which channel of the scenario
    names = capture.buses
    bus_of: dict[str, int] = {}
    wanted = list(dict.fromkeys(b for b, _n in joints))
    for ch in wanted:
        if ch in names:
            bus_of[ch] = names.index(ch)
    missing = [ch for ch in wanted if ch not in bus_of]
    if missing:
        if len(wanted) == 1 and len(names) == 1:  # one bus either way: its name is the logger's
            bus_of[wanted[0]] = 0
        else:
            raise IdentifyError(f"{capture.path}: no bus {', '.join(missing)} in the capture (it has "
                                f"{', '.join(names) or 'none'}); the scenario's bus channels name them")
    # the grid: every bus's SYNCs on integer slots of the nominal period
    starts = [float(np.concatenate(col.syncs[b])[0]) for b in set(bus_of.values()) if col.syncs.get(b)]
    if not starts:
        raise IdentifyError(f"{capture.path}: no SYNC in the capture: no cycle to put the samples on")
    t0 = min(starts)
    sync_t: dict[int, np.ndarray] = {}
    sync_slot: dict[int, np.ndarray] = {}
    size = 0
    for b in set(bus_of.values()):
        st = np.concatenate(col.syncs[b]) if col.syncs.get(b) else np.zeros(0)
        counter = np.concatenate(col.counters[b]) if col.counters.get(b) else np.zeros(0, dtype=np.int64)
        slot = _slots(st, counter, t0, period)
        first = np.concatenate([[True], np.diff(slot) > 0]) if slot.size else np.zeros(0, dtype=bool)
        sync_t[b], sync_slot[b] = st[first], slot[first]  # a second SYNC in one slot: the first counts
        size = max(size, int(slot.max()) + 1 if slot.size else 0)
    n = len(joints)
    q = np.full((size, n), np.nan)
    qd = np.full((size, n), np.nan)
    tau = np.full((size, n), np.nan)
    enabled = np.ones(size, dtype=bool)
    sources: list[JointSource] = []
    notes: list[str] = []
    for j, ((ch, node), base, limit, zero) in enumerate(zip(joints, base_scaling, max_torque_Nm, zero_override)):
        b = bus_of[ch]
        st, slot = sync_t[b], sync_slot[b]

        def series(name: str) -> _Series:
            return col.series.get((b, node, name), _Series())

        pos, vel = series(POSITION), series(VELOCITY)
        if not pos.t or not vel.t:
            what = " and ".join(x for x, s in (("0x6064 position", pos), ("0x606C velocity", vel)) if not s.t)
            any_tpdo = any(k[0] == b and k[1] == node and k[2] in _TX_OBJECTS for k in col.series)
            raise IdentifyError(
                f"{capture.path}: no TPDO of node {node} on {ch} " + (f"carries its {what}" if any_tpdo else
                                                                     "in the capture") +
                f" (joint {j + 1}; mapping: {_describe(mapping, b, node)})")
        scaling, scaling_from = _scaling(base, col.values.get((b, node), {}), zero)
        if (0x6072, 0) in col.values.get((b, node), {}):
            limit = col.values[(b, node)][(0x6072, 0)] * scaling.rated_torque_Nm / 1000.0
        pt, pv = pos.arrays()
        order = np.argsort(pt, kind="stable")
        counts = _unwrap32(pv[order])
        q[:, j] = _last_per_cycle(st, pt[order], counts * scaling.rad_per_count - scaling.zero_rad, slot, size,
                                  pos.every_sync)
        vt, vv = vel.arrays()
        qd[:, j] = _last_per_cycle(st, vt, vv * scaling.radps_per_raw, slot, size, vel.every_sync)
        step = scaling.torque_step_Nm
        actual = series(TORQUE_ACTUAL)
        at, av = actual.arrays()
        tau_actual = _last_per_cycle(st, at, av * step, slot, size, actual.every_sync)
        n_pos = int(np.isfinite(q[:, j]).sum())
        # "at the rate": a TPDO with transmission type 1 (every SYNC), and it came that often
        at_rate = bool(actual.t) and any(tr == 1 for _p, tr in actual.pdos) \
            and np.isfinite(tau_actual).sum() >= _AT_RATE * n_pos
        target = series(TARGET_TORQUE)
        src = JointSource(j + 1, ch, node, "", "", "", {
            "rated_torque_Nm": scaling.rated_torque_Nm, "counts_per_rev": scaling.counts_per_rev,
            "gear_ratio": scaling.gear_ratio, "polarity": scaling.polarity, "zero_counts": scaling.zero_counts,
            "velocity_unit": scaling.velocity_unit_name, "torque_limit_Nm": limit, "from": scaling_from})
        if at_rate:
            pdo = sorted(actual.pdos, key=str)[0][0]
            tau[:, j] = tau_actual
            src.torque, src.torque_object = f"0x6077 torque actual value ({pdo}, every SYNC)", "actual"
            src.alignment = "sampled at the SYNC that starts the cycle: the torque over that cycle"
        elif target.t:
            tt, tv = target.arrays()
            rx = _last_per_cycle(st, tt, tv * step, slot, size)
            trans = sorted({tr for _p, tr in target.pdos if tr is not None}) or [None]
            event = trans[0] is not None and trans[0] >= 254
            held = _ffill(rx)
            applied = held if event else np.concatenate([[np.nan], held[:-1]])
            pdo = sorted(target.pdos, key=str)[0][0]
            src.torque, src.torque_object = f"0x6071 target torque ({pdo}, transmission {trans[0]})", "target"
            src.alignment = ("event-driven (254/255): acts on receipt, taken as the torque of the cycle it came in"
                             if event else "synchronous: acts at the next SYNC, so the RPDO of cycle k-1 is the "
                                           "torque of cycle k")
            if limit and np.isfinite(limit):
                over = np.abs(applied) > limit + 1e-12
                src.clipped_cycles = int(over.sum())
                applied = np.clip(applied, -limit, limit)
            tau[:, j] = applied
            both = np.isfinite(tau_actual) & np.isfinite(applied)
            if both.any():
                d = np.abs(tau_actual[both] - applied[both])
                src.check = {"cycles": int(both.sum()), "max_abs_diff_Nm": float(d.max()),
                             "what": "0x6077 where it came (not at every SYNC) against the aligned 0x6071"}
                if d.max() > 1.5 * step:
                    notes.append(f"joint {j + 1}: the drive's 0x6077 differs from the aligned 0x6071 by up to "
                                 f"{d.max():.3g} Nm at {int((d > 1.5 * step).sum())} of {int(both.sum())} cycles")
        else:
            has_actual = " (0x6077 is mapped, but not at every SYNC)" if actual.t else ""
            raise IdentifyError(f"{capture.path}: no torque in the capture for node {node} on {ch}: no TPDO carries "
                                f"0x6077 at every SYNC{has_actual} and no RPDO carries 0x6071 (joint {j + 1})")
        sw = series(STATUSWORD)
        if sw.t:
            s_t, s_v = sw.arrays()
            held = _ffill(_last_per_cycle(st, s_t, s_v.astype(np.float64), slot, size, sw.every_sync))
            ok = np.isfinite(held)
            en = np.zeros(size, dtype=bool)
            en[ok] = (held[ok].astype(np.int64) & 0x6F) == 0x27
        else:
            cw = series(CONTROLWORD)
            if cw.t:
                c_t, c_v = cw.arrays()
                held = _ffill(_last_per_cycle(st, c_t, c_v.astype(np.float64), slot, size))
                ok = np.isfinite(held)
                en = np.zeros(size, dtype=bool)
                # commanded in cycle k-1, in force from SYNC k: enable operation (xxxx 1111)
                en[1:][ok[:-1]] = (held[:-1][ok[:-1]].astype(np.int64) & 0x8F) == 0x0F
                notes.append(f"joint {j + 1}: no statusword in the capture; Operation enabled taken from the "
                             f"controlword")
            else:
                en = np.ones(size, dtype=bool)
                notes.append(f"joint {j + 1}: neither statusword nor controlword in the capture; every cycle "
                             f"taken as enabled")
        enabled &= en
        sources.append(src)
    t = t0 + np.arange(size) * period
    return Samples(t, q, qd, tau, enabled, period, sources, capture.frames, capture.kind, list(names), notes)


def _describe(mapping: Mapping, bus: int, node: int) -> str:
    pdos = mapping.nodes.get((bus, node), [])
    if not pdos:
        return "none"
    return "; ".join(f"{p.name} 0x{p.cob:03X} [{', '.join(f'0x{i:04X}' for i, _s, _b in p.entries)}] ({p.source})"
                     for p in sorted(pdos, key=lambda p: (p.receive, p.number)) if not p.receive)
