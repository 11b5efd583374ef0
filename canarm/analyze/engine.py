"""The analysis over the stream: per bus and per node, chunk by chunk, in bounded memory.

Per chunk and bus, with numpy: frame kinds by a lookup table of the 2048 11-bit ids, bits on
the wire by the kernel formula (`protocol.busload.frame_bits`, one table per length), bus
load per 100 ms by ``bincount``, the cycle of every PDO by ``searchsorted`` against the
SYNC times, first and last TPDO per cycle and node by ``unique``.  The sporadic services
(SDO, EMCY, NMT, heartbeat changes) are few and go frame by frame.

A SYNC cycle is [SYNC k, SYNC k+1); the frames from a chunk's last SYNC on are carried
into the next chunk, so a cycle split across chunks is measured whole.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from protocol.busload import frame_bits
from protocol.emcy import decode_emcy
from protocol.errors import ProtocolError
from protocol.frames import Function
from protocol.sdo import SDO_RX_BASE, SDO_TX_BASE

from .mapping import KINDS, K, Mapping, kind_table
from .reader import ERROR, EXTENDED, FD, REMOTE, Capture, Chunk
from .sdo import SdoFollower
from .stats import Sample
from .texts import emcy_text, error_register_text, nmt_command_text, nmt_state_text

__all__ = ["Analysis", "BusState", "NodeState", "LOAD_BIN_S", "KEEP_EVENTS"]

LOAD_BIN_S: Final = 0.1
KEEP_EVENTS: Final = 5000
_CARRY_MAX: Final = 1_000_000
_TPDO_KINDS: Final = np.array([K[f"TPDO{i}"] for i in range(1, 5)])
_RPDO_KINDS: Final = np.array([K[f"RPDO{i}"] for i in range(1, 5)])
_BITS_STD: Final = np.array([frame_bits(n) for n in range(9)], dtype=np.int64)
_BITS_EXT: Final = np.array([frame_bits(n, extended=True) for n in range(9)], dtype=np.int64)
_FD_LEN: Final = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
_BITS_FD: Final = np.array([frame_bits(min(x for x in _FD_LEN if x >= n), fd=True) for n in range(65)], dtype=np.int64)
_BITS_FD_EXT: Final = np.array([frame_bits(min(x for x in _FD_LEN if x >= n), fd=True, extended=True) for n in range(65)],
                        dtype=np.int64)


def _groups(key: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The distinct keys (sorted), the index of each one's first and last occurrence, its count."""
    uk, first_idx, cnt = np.unique(key, return_index=True, return_counts=True)
    _, last_rev = np.unique(key[::-1], return_index=True)
    return uk, first_idx, key.size - 1 - last_rev, cnt


def _ns(seconds: np.ndarray) -> np.ndarray:
    return np.rint(seconds * 1e9).astype(np.int64)


@dataclass
class NodeState:
    node: int
    tpdo_first: Sample = field(default_factory=Sample)
    tpdo_last: Sample = field(default_factory=Sample)
    rpdo_slack: Sample = field(default_factory=Sample)
    rpdo_after_sync: Sample = field(default_factory=Sample)
    rpdo_first_cycle: int | None = None
    rpdo_last_cycle: int = -1
    rpdo_cycles: int = 0
    rpdo_doubled: int = 0
    tpdo_first_cycle: int | None = None
    tpdo_last_cycle: int = -1
    tpdo_cycles: int = 0
    # per TPDO name: last cycle seen, {gap in cycles: count}
    tpdo_last_seen: dict[str, int] = field(default_factory=dict)
    tpdo_gaps: dict[str, dict[int, int]] = field(default_factory=dict)
    hb_last_t: float | None = None
    hb_interval: Sample = field(default_factory=Sample)
    hb_state: int | None = None
    hb_count: int = 0
    bootups: int = 0
    states: list[dict[str, Any]] = field(default_factory=list)
    emcy: list[dict[str, Any]] = field(default_factory=list)
    emcy_count: int = 0
    frames_from: int = 0
    statuswords: int = 0  # statuswords (0x6041) a TPDO carried
    limit_active: int = 0  # of which with bit 11 "internal limit active" (the drive clamped its torque)
    limit_active_first_t: float | None = None


@dataclass
class BusState:
    index: int
    name: str
    counts: np.ndarray = field(default_factory=lambda: np.zeros(len(KINDS), dtype=np.int64))
    bits: int = 0
    load_bins: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    t_first: float | None = None
    t_last: float | None = None
    frames: int = 0
    error_frames: list[dict[str, Any]] = field(default_factory=list)
    unknown: dict[int, int] = field(default_factory=dict)
    unknown_extended: dict[int, int] = field(default_factory=dict)
    unmapped: dict[int, int] = field(default_factory=dict)
    length_mismatch: dict[int, list[int]] = field(default_factory=dict)  # cob -> [count, expected]
    nodes: dict[int, NodeState] = field(default_factory=dict)
    table_version: int = -1
    kinds: np.ndarray = field(default_factory=lambda: kind_table().copy())
    explen: np.ndarray = field(default_factory=lambda: np.full(0x800, -1, dtype=np.int16))
    pdo_node: np.ndarray = field(default_factory=lambda: np.zeros(0x800, dtype=np.int16))
    tpdo1: np.ndarray = field(default_factory=lambda: np.zeros(0x800, dtype=bool))
    sw_offset: np.ndarray = field(default_factory=lambda: np.full(0x800, -1, dtype=np.int16))  # 0x6041's byte in a TPDO
    # SYNC cycles
    syncs: int = 0
    sync_interval: Sample = field(default_factory=Sample)
    sync_jitter: Sample = field(default_factory=Sample)
    sync_gaps: int = 0
    sync_gap_events: list[dict[str, Any]] = field(default_factory=list)
    period_ns: int | None = None
    period_source: str | None = None
    last_sync: float | None = None
    carry_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    carry_cob: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    rtt: Sample = field(default_factory=Sample)
    command_latency: Sample = field(default_factory=Sample)
    nmt_commands: list[dict[str, Any]] = field(default_factory=list)


#: t_sync_s on the capture's own clock; the latencies in µs, empty where there was none.
CYCLES_HEADER: Final = "bus,cycle,t_sync_s,node,first_tpdo_us,last_tpdo_us,last_tpdo1_us,rpdo_slack_us\n"


class Analysis:
    """Everything measured of one capture; `feed` it chunks, then read its buses."""

    def __init__(self, capture: Capture, mapping: Mapping, period_ns: int | None = None,
                 period_source: str | None = None, cycles: Any = None) -> None:
        """``cycles``: a text file for cycles.csv (one row per cycle and node: `CYCLES_HEADER`), or None."""
        self.cycles = cycles
        if cycles is not None:
            cycles.write(CYCLES_HEADER)
        self.capture = capture
        self.mapping = mapping
        self.period_ns = period_ns
        self.period_source = period_source
        self.buses: dict[int, BusState] = {}
        self.sdo = SdoFollower(mapping.sdo_written)

    def bus(self, i: int) -> BusState:
        b = self.buses.get(i)
        if b is None:
            b = self.buses[i] = BusState(i, self.capture.buses[i])
        return b

    def node(self, b: BusState, n: int) -> NodeState:
        s = b.nodes.get(n)
        if s is None:
            s = b.nodes[n] = NodeState(n)
            self.mapping.ensure(b.index, n)
        return s

    def run(self) -> None:
        for chunk in self.capture.chunks():
            self.feed(chunk)
        for b in self.buses.values():
            self._cycles(b, np.zeros(0), np.zeros(0, dtype=np.int64), final=True)

    # ------------------------------------------------------------------ per chunk
    def feed(self, c: Chunk) -> None:
        buses = np.unique(c.bus)
        for i in buses:
            if buses.size == 1:
                part = c
            else:
                m = c.bus == i
                part = Chunk(c.t[m], c.bus[m], c.cob[m], c.dlc[m], c.flags[m], c.data[m])
            self._feed_bus(self.bus(int(i)), part)

    def _tables(self, b: BusState) -> None:
        """The bus's id tables after the mapping changed: kind, expected length, node."""
        if b.table_version == self.mapping.version:
            return
        b.table_version = self.mapping.version
        base = kind_table()
        b.kinds = base.copy()
        b.explen[:] = -1
        b.explen[Function.NMT] = 2
        b.explen[base == K["HEARTBEAT"]] = 1
        b.explen[base == K["EMCY"]] = 8
        b.explen[base == K["SDO"]] = 8
        b.explen[Function.SYNC] = -2  # 0 or 1 (with the counter): checked apart
        b.pdo_node[:] = 0
        b.tpdo1[:] = False
        b.sw_offset[:] = -1
        for (bus, cob), p in self.mapping.by_cob.items():
            if bus != b.index:
                continue
            b.kinds[cob] = K[p.name]
            b.explen[cob] = p.length
            b.pdo_node[cob] = p.node
            b.tpdo1[cob] = p.name == "TPDO1"
            if not p.receive:
                bits = 0
                for index, sub, width in p.entries:
                    if (index, sub, width) == (0x6041, 0, 16) and bits % 8 == 0:
                        b.sw_offset[cob] = bits // 8
                    bits += width

    def _feed_bus(self, b: BusState, c: Chunk | None) -> None:
        while c is not None:
            c = self._feed_part(b, c)

    def _feed_part(self, b: BusState, c: Chunk) -> Chunk | None:
        """Measure ``c`` up to the first SDO frame that changes the mapping (a commissioning, or
        a drive commissioned again mid-capture) and return the frames after it, which are read
        by the new mapping; None when the whole of ``c`` was measured."""
        err = (c.flags & ERROR) != 0
        ext = (c.flags & EXTENDED) != 0
        std = ~err & ~ext & (c.cob <= 0x7FF)
        cob11 = np.where(std, c.cob, 0)
        base_kind = np.where(std, kind_table()[cob11], K["UNKNOWN"])
        # nodes: from heartbeats (boot-ups too), PDOs, EMCY, SDO responses
        node_of = cob11 & 0x7F
        is_node = np.isin(base_kind, [K["HEARTBEAT"], K["EMCY"], *_TPDO_KINDS, *_RPDO_KINDS]) \
            | ((base_kind == K["SDO"]) & (cob11 < SDO_RX_BASE))
        for nd in np.unique(node_of[is_node]):
            self.node(b, int(nd))
        self._tables(b)  # the mapping in force before this part's SDO transfers
        version = self.mapping.version
        n = c.t.size
        for j in np.nonzero(base_kind == K["SDO"])[0]:
            cob, t = int(cob11[j]), float(c.t[j])
            payload = bytes(c.data[j, :min(int(c.dlc[j]), 8)])
            if cob >= SDO_RX_BASE:
                self.sdo.request(t, b.index, cob - SDO_RX_BASE, payload)
            else:
                self.sdo.response(t, b.index, cob - SDO_TX_BASE, payload)
            if self.mapping.version != version and j + 1 < n:
                cut = int(j) + 1
                head = Chunk(*(a[:cut] for a in c))
                self._measure(b, head, err[:cut], ext[:cut], std[:cut], cob11[:cut])
                return Chunk(*(a[cut:] for a in c))
        self._measure(b, c, err, ext, std, cob11)
        return None

    def _measure(self, b: BusState, c: Chunk, err: np.ndarray, ext: np.ndarray, std: np.ndarray,
                 cob11: np.ndarray) -> None:
        """Every figure of ``c``'s frames, by the bus's id tables as they stand."""
        n = c.t.size
        b.frames += n
        if b.t_first is None:
            b.t_first = float(c.t[0])
        b.t_last = float(c.t[-1])
        kind = np.where(err, K["ERROR"], np.where(std, b.kinds[cob11], K["UNKNOWN"]))
        b.counts += np.bincount(kind, minlength=len(KINDS))
        # bits on the wire (error frames are the controller's report, not a frame: left out)
        dl = np.where((c.flags & REMOTE) != 0, 0, c.dlc).astype(np.int64)
        fd = (c.flags & FD) != 0
        bits = np.where(fd, np.where(ext, _BITS_FD_EXT[np.minimum(dl, 64)], _BITS_FD[np.minimum(dl, 64)]),
                        np.where(ext, _BITS_EXT[np.minimum(dl, 8)], _BITS_STD[np.minimum(dl, 8)]))
        bits = np.where(err, 0, bits)
        b.bits += int(bits.sum())
        bins = np.floor(c.t / LOAD_BIN_S).astype(np.int64)
        bins = np.maximum(bins, 0)
        top = int(bins.max()) + 1
        if top > b.load_bins.size:
            b.load_bins = np.concatenate([b.load_bins, np.zeros(top - b.load_bins.size, dtype=np.int64)])
        b.load_bins[:top] += np.bincount(bins, weights=bits, minlength=top).astype(np.int64)
        # unknown ids, PDOs no source maps, length mismatches
        unk = kind == K["UNKNOWN"]
        if unk.any():
            for target, sel in ((b.unknown, unk & std), (b.unknown_extended, unk & ~std)):
                ids, cnt = np.unique(c.cob[sel], return_counts=True)
                for x, k in zip(ids.tolist(), cnt.tolist()):
                    target[x] = target.get(x, 0) + k
        pdo_kind = np.isin(kind, _TPDO_KINDS) | np.isin(kind, _RPDO_KINDS)
        unmapped = pdo_kind & (b.explen[cob11] < 0) & std
        if unmapped.any():
            ids, cnt = np.unique(c.cob[unmapped], return_counts=True)
            for x, k in zip(ids.tolist(), cnt.tolist()):
                b.unmapped[x] = b.unmapped.get(x, 0) + k
        exp = b.explen[cob11]
        plain = std & ((c.flags & (REMOTE | FD)) == 0)
        bad_len = plain & (((exp >= 0) & (c.dlc != exp)) | ((exp == -2) & (c.dlc > 1)))
        if bad_len.any():
            ids, cnt = np.unique(c.cob[bad_len], return_counts=True)
            for x, k in zip(ids.tolist(), cnt.tolist()):
                rec = b.length_mismatch.setdefault(x, [0, int(b.explen[x])])
                rec[0] += k
        # error frames
        if err.any():
            for j in np.nonzero(err)[0][: max(0, 20 - len(b.error_frames))]:
                b.error_frames.append({"t_s": float(c.t[j]), "id": f"0x{int(c.cob[j]):08X}",
                                       "data": bytes(c.data[j, :min(int(c.dlc[j]), 8)]).hex()})
        self._sporadic(b, c, kind, cob11, plain)
        # SYNC cycles
        sync = (kind == K["SYNC"]) & plain
        pdo = pdo_kind & plain & (b.explen[cob11] >= 0)
        keep = sync | pdo
        self._cycles(b, c.t[keep], np.where(sync[keep], -1, cob11[keep]))

    def _sporadic(self, b: BusState, c: Chunk, kind: np.ndarray, cob11: np.ndarray, plain: np.ndarray) -> None:
        # heartbeats and boot-ups
        hb = np.nonzero((kind == K["HEARTBEAT"]) & plain & (c.dlc >= 1))[0]
        if hb.size:
            nodes = cob11[hb] & 0x7F
            for nd in np.unique(nodes):
                s = self.node(b, int(nd))
                idx = hb[nodes == nd]
                t = c.t[idx]
                st = c.data[idx, 0] & 0x7F
                s.hb_count += int(idx.size)
                boot = st == 0
                s.bootups += int(boot.sum())
                # intervals between heartbeats (a boot-up restarts the producer: not an interval)
                prev = np.concatenate([[s.hb_last_t if s.hb_last_t is not None else np.nan], t[:-1]])
                d = t - prev
                ok = ~np.isnan(d) & ~boot
                s.hb_interval.add(_ns(d[ok]))
                s.hb_last_t = float(t[-1])
                prev_state = np.concatenate([[-1 if s.hb_state is None else s.hb_state], st[:-1]])
                for j in np.nonzero((st != prev_state) | boot)[0]:
                    if len(s.states) < KEEP_EVENTS:
                        s.states.append({"t_s": float(t[j]), "state": nmt_state_text(int(st[j])),
                                         "code": int(st[j]), "from": "boot-up" if st[j] == 0 else "heartbeat"})
                s.hb_state = int(st[-1])
        # EMCY
        for j in np.nonzero(kind == K["EMCY"])[0]:
            nd = int(cob11[j]) & 0x7F
            s = self.node(b, nd)
            s.emcy_count += 1
            try:
                e = decode_emcy(nd, bytes(c.data[j, :min(int(c.dlc[j]), 8)]))
            except ProtocolError:
                continue  # counted among the length mismatches
            if len(s.emcy) < KEEP_EVENTS:
                s.emcy.append({"t_s": float(c.t[j]), "code": f"0x{e.error_code:04X}", "text": emcy_text(e.error_code),
                               "error_register": f"0x{e.error_register:02X}",
                               "register_text": error_register_text(e.error_register),
                               "vendor": bytes(e.manufacturer).hex()})
        # statusword bit 11 "internal limit active", in the TPDOs that carry 0x6041 (little-endian)
        off = b.sw_offset[cob11]
        sw = np.nonzero((off >= 0) & plain & (c.dlc == b.explen[cob11]))[0]
        if sw.size:
            words = c.data[sw, off[sw]].astype(np.int64) | (c.data[sw, off[sw] + 1].astype(np.int64) << 8)
            nodes = b.pdo_node[cob11[sw]]
            for nd in np.unique(nodes):
                s = self.node(b, int(nd))
                mine = nodes == nd
                s.statuswords += int(mine.sum())
                hit = np.nonzero(mine & ((words & 0x800) != 0))[0]
                s.limit_active += int(hit.size)
                if hit.size and s.limit_active_first_t is None:
                    s.limit_active_first_t = float(c.t[sw[hit[0]]])
        # NMT commands from the master
        for j in np.nonzero((kind == K["NMT"]) & (c.dlc >= 2))[0]:
            cmd, target = int(c.data[j, 0]), int(c.data[j, 1])
            if len(b.nmt_commands) < KEEP_EVENTS:
                b.nmt_commands.append({"t_s": float(c.t[j]), "command": nmt_command_text(cmd),
                                       "node": target if target else "all"})

    # ------------------------------------------------------------------ SYNC cycles
    def _cycles(self, b: BusState, t: np.ndarray, cob: np.ndarray, final: bool = False) -> None:
        """``t``/``cob``: this chunk's SYNCs (cob -1) and mapped PDOs, in order."""
        t = np.concatenate([b.carry_t, t])
        cob = np.concatenate([b.carry_cob, cob])
        is_sync = cob < 0
        st = t[is_sync]
        if st.size == 0:  # no SYNC yet or in a while: keep the frames only if a SYNC came before
            # (a long stretch without SYNC belongs to no cycle: not carried without end)
            keep = b.last_sync is not None and not final and t.size < _CARRY_MAX
            b.carry_t, b.carry_cob = (t, cob) if keep else (np.zeros(0), cob[:0])
            return
        carry_had_sync = b.carry_t.size > 0 and b.carry_cob[0] < 0
        new_syncs = st[1:] if carry_had_sync else st
        # SYNC intervals and jitter
        if new_syncs.size:
            prev = np.concatenate([[b.last_sync] if b.last_sync is not None else [], new_syncs])
            d = _ns(np.diff(prev))
            b.syncs += int(new_syncs.size)
            if d.size:
                b.sync_interval.add(d)
                if b.period_ns is None:
                    # (not 0x1006 written in the capture: a master may SYNC before it writes it,
                    # and the figures must not depend on where a chunk ends)
                    if self.period_ns is not None:
                        b.period_ns, b.period_source = self.period_ns, self.period_source
                    else:  # the median of the first SYNCs, to the microsecond
                        b.period_ns = int(round(float(np.median(d)) / 1e3) * 1000)
                        b.period_source = "the capture's median SYNC interval"
                p = b.period_ns
                k = np.maximum(1, np.rint(d / p)).astype(np.int64) if p else np.ones(d.size, dtype=np.int64)
                b.sync_jitter.add(np.abs(d - k * p)[k == 1])
                gaps = np.nonzero(k > 1)[0]
                b.sync_gaps += int((k[gaps] - 1).sum())
                for g in gaps[: max(0, 100 - len(b.sync_gap_events))]:
                    b.sync_gap_events.append({"t_s": float(prev[g]), "missing_syncs": int(k[g] - 1)})
            b.last_sync = float(new_syncs[-1])
        # cycles [st[i], st[i+1]) are complete for i < last; on the final call the last one too
        # the global number of st[0]: every SYNC in st is counted in b.syncs by now
        first_cycle = b.syncs - st.size
        sync_pos = np.nonzero(is_sync)[0]
        last = sync_pos[-1]
        if final:
            end_t = np.append(st[1:], np.inf)
            upto = t.size
        else:
            end_t = st[1:]
            upto = last
        body = slice(sync_pos[0], upto)
        bt, bcob = t[body], cob[body]
        pdo = bcob >= 0
        pt, pc = bt[pdo], bcob[pdo]
        ci = np.searchsorted(st, pt, side="right") - 1
        inside = (ci >= 0) & (ci < end_t.size)
        pt, pc, ci = pt[inside], pc[inside], ci[inside]
        if pt.size:
            self._cycle_stats(b, st, end_t, pt, pc, ci, first_cycle)
        # carry the last SYNC and what followed it
        if final:
            b.carry_t, b.carry_cob = np.zeros(0), cob[:0]
        else:
            b.carry_t, b.carry_cob = t[last:], cob[last:]

    def _cycle_stats(self, b: BusState, st: np.ndarray, end_t: np.ndarray, pt: np.ndarray, pc: np.ndarray,
                     ci: np.ndarray, first_cycle: int) -> None:
        node = b.pdo_node[pc].astype(np.int64)
        tx = np.isin(b.kinds[pc], _TPDO_KINDS)
        lat = pt - st[ci]
        if self.cycles is not None:
            self._cycle_rows(b, st, end_t, pt, pc, ci, node, tx, lat, first_cycle)
        # TPDOs: first and last per (cycle, node)
        if tx.any():
            tci, tn, tl = ci[tx], node[tx], lat[tx]
            uk, first_idx, last_idx, _ = _groups(tci * 128 + tn)
            un = uk % 128
            for nd in np.unique(un):
                s = self.node(b, int(nd))
                m = un == nd
                s.tpdo_first.add(_ns(tl[first_idx[m]]))
                s.tpdo_last.add(_ns(tl[last_idx[m]]))
                cycles = uk[m] // 128 + first_cycle
                s.tpdo_cycles += int(cycles.size)
                if s.tpdo_first_cycle is None:
                    s.tpdo_first_cycle = int(cycles[0])
                s.tpdo_last_cycle = int(cycles[-1])
            # per TPDO: the cycles it came in, for the ones missing
            for cob in np.unique(pc[tx]).tolist():
                p = self.mapping.by_cob.get((b.index, cob))
                if p is None:
                    continue
                s = self.node(b, p.node)
                cyc = np.unique(ci[tx][pc[tx] == cob]) + first_cycle
                last = s.tpdo_last_seen.get(p.name)
                gaps = np.diff(np.concatenate([[last], cyc])) if last is not None else np.diff(cyc)
                gm = s.tpdo_gaps.setdefault(p.name, {})
                for g, k in zip(*np.unique(gaps, return_counts=True)):
                    gm[int(g)] = gm.get(int(g), 0) + int(k)
                s.tpdo_last_seen[p.name] = int(cyc[-1])
            # the bus's round trip: SYNC -> the last TPDO1 of the cycle (cycles where every node with a
            # TPDO1 answered), as the real-time report's rtt_us
            t1 = tx & b.tpdo1[pc]
            if t1.any():
                c1, n1, l1 = ci[t1], node[t1], lat[t1]
                want = np.unique(n1).size
                order = np.lexsort((n1, c1))
                c1, n1, l1 = c1[order], n1[order], l1[order]
                uc, start = np.unique(c1, return_index=True)
                per_cycle_nodes = np.add.reduceat(np.r_[1, (np.diff(c1) != 0) | (np.diff(n1) != 0)].astype(np.int64),
                                                  start) if c1.size else np.zeros(0)
                mx = np.maximum.reduceat(l1, start)
                full = per_cycle_nodes >= want
                b.rtt.add(_ns(mx[full]))
        # RPDOs: the last per (cycle, node): its slack to the next SYNC
        rx = ~tx
        if rx.any():
            rci, rn, rt = ci[rx], node[rx], pt[rx]
            uk, _, last_idx, cnt = _groups(rci * 128 + rn)
            un = uk % 128
            uc = uk // 128
            slack = end_t[uc] - rt[last_idx]
            after = rt[last_idx] - st[uc]
            finite = np.isfinite(slack)
            for nd in np.unique(un):
                s = self.node(b, int(nd))
                m = un == nd
                s.rpdo_slack.add(_ns(slack[m & finite]))
                s.rpdo_after_sync.add(_ns(after[m]))
                cycles = uc[m] + first_cycle
                s.rpdo_cycles += int(cycles.size)
                s.rpdo_doubled += int((cnt[m] > 1).sum())
                if s.rpdo_first_cycle is None:
                    s.rpdo_first_cycle = int(cycles[0])
                s.rpdo_last_cycle = int(cycles[-1])
            # command latency: the cycle's last TPDO1 in -> its last RPDO out, as the real-time report's
            t1 = tx & b.tpdo1[pc]
            if t1.any():
                c1, tt1 = ci[t1], pt[t1]
                u1, r1 = np.unique(c1[::-1], return_index=True)
                last_t1 = tt1[::-1][r1]
                ur, rr = np.unique(rci[::-1], return_index=True)
                last_r = rt[::-1][rr]
                both, i1, ir = np.intersect1d(u1, ur, return_indices=True)
                d = last_r[ir] - last_t1[i1]
                b.command_latency.add(_ns(d[d > 0]))

    def _cycle_rows(self, b: BusState, st: np.ndarray, end_t: np.ndarray, pt: np.ndarray, pc: np.ndarray,
                    ci: np.ndarray, node: np.ndarray, tx: np.ndarray, lat: np.ndarray, first_cycle: int) -> None:
        """cycles.csv rows of this chunk: per (cycle, node) the first and last TPDO and the
        last TPDO1 after the SYNC, and the last RPDO's slack to the next SYNC, in µs."""
        key = ci * 128 + node
        keys = np.unique(key)
        cols = np.full((keys.size, 4), np.nan)
        t1 = tx & b.tpdo1[pc]
        for col, sel, last, values in ((0, tx, False, lat), (1, tx, True, lat), (2, t1, True, lat),
                                       (3, ~tx, True, None)):
            if not sel.any():
                continue
            k = key[sel]
            v = lat[sel] if values is not None else end_t[ci[sel]] - pt[sel]
            if last:
                u, idx = np.unique(k[::-1], return_index=True)
                picked = v[::-1][idx]
            else:
                u, idx = np.unique(k, return_index=True)
                picked = v[idx]
            cols[np.searchsorted(keys, u), col] = picked * 1e6
        cyc = keys // 128
        t0 = self.capture.t0 or 0.0  # the capture's own clock, as its timestamps
        rows = [f"{b.index},{c + first_cycle},{st[c] + t0:.6f},{n},{a:.3f},{z:.3f},{y:.3f},{x:.3f}\n"
                for c, n, (a, z, y, x) in zip(cyc.tolist(), (keys % 128).tolist(), cols.tolist())]
        self.cycles.write("".join(rows).replace("nan", ""))
