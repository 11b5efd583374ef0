"""Which COB-ID is which PDO of which node, and what it carries.

The mapping used is, PDO by PDO, the first of: what the capture's own SDO transfers wrote to
(or read from) 0x14xx/0x16xx/0x18xx/0x1Axx (a commissioning captured is decoded by what it
wrote); the
scenario's ``drives:`` (the plan canarm's master would write); an EDS (``--eds``, its default
values); canarm's default dictionary (`protocol.od.build_dictionary`).  COB-ID bases of the
predefined connection set come from protocol too: `Function`, the SDO bases and the default
COB-IDs of the dictionary's PDO communication objects.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any, Final, NamedTuple

import numpy as np
from canopen.objectdictionary import ObjectDictionary

from protocol.echo import ECHO_REPLY_ID, ECHO_REQUEST_ID
from protocol.errors import ProtocolError
from protocol.frames import Function
from protocol.od import (
    PDO_COUNT,
    PDO_MAX_ENTRIES,
    PDO_NOT_VALID,
    RPDO_COMM,
    RPDO_MAP,
    TPDO_COMM,
    TPDO_MAP,
    build_dictionary,
    split_map_entry,
)
from protocol.pdo import dictionary_variable, struct_code
from protocol.sdo import SDO_RX_BASE, SDO_TX_BASE

from ..usage import UsageError

__all__ = ["KINDS", "Pdo", "Mapping", "field_layout", "kind_table", "pdo_bases", "TIME_COB"]

#: CiA 301 TIME stamp object.  canarm never sends it, so protocol does not define it; a real
#: bus may carry it, and it is not an unknown id.
TIME_COB: Final = 0x100

KINDS: Final = ("NMT", "SYNC", "EMCY", "TIME", "TPDO1", "RPDO1", "TPDO2", "RPDO2", "TPDO3", "RPDO3", "TPDO4",
                "RPDO4", "SDO", "HEARTBEAT", "ECHO", "UNKNOWN", "ERROR")
K: Final = {name: i for i, name in enumerate(KINDS)}


class Pdo(NamedTuple):
    """One PDO of one node: ``entries`` are (index, sub, bits)."""

    name: str  # "TPDO1"
    node: int
    receive: bool  # an RPDO: the master sends it
    number: int
    cob: int
    entries: tuple[tuple[int, int, int], ...]
    transmission: int | None
    source: str  # "capture", "scenario", "eds", "default"

    @property
    def length(self) -> int:
        return sum(bits for _i, _s, bits in self.entries) // 8


@lru_cache(maxsize=1)
def pdo_bases() -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(RPDO bases, TPDO bases) of the predefined connection set, from the dictionary's
    default COB-IDs (node 1)."""
    od = build_dictionary(1)
    rx = tuple((int(od[RPDO_COMM + k][1].default) & 0x7FF) - 1 for k in range(PDO_COUNT))
    tx = tuple((int(od[TPDO_COMM + k][1].default) & 0x7FF) - 1 for k in range(PDO_COUNT))
    return rx, tx


@lru_cache(maxsize=1)
def kind_table() -> np.ndarray:
    """Kind index (into `KINDS`) of every 11-bit id under the predefined connection set."""
    t = np.full(0x800, K["UNKNOWN"], dtype=np.int8)
    rx, tx = pdo_bases()
    t[Function.NMT] = K["NMT"]
    t[Function.SYNC] = K["SYNC"]
    t[Function.EMCY + 1:Function.EMCY + 128] = K["EMCY"]
    t[TIME_COB] = K["TIME"]
    for k in range(PDO_COUNT):
        t[tx[k] + 1:tx[k] + 128] = K[f"TPDO{k + 1}"]
        t[rx[k] + 1:rx[k] + 128] = K[f"RPDO{k + 1}"]
    t[SDO_TX_BASE + 1:SDO_TX_BASE + 128] = K["SDO"]
    t[SDO_RX_BASE + 1:SDO_RX_BASE + 128] = K["SDO"]
    t[Function.HEARTBEAT + 1:Function.HEARTBEAT + 128] = K["HEARTBEAT"]
    t[ECHO_REQUEST_ID] = K["ECHO"]
    t[ECHO_REPLY_ID] = K["ECHO"]
    return t


def _od_pdos(od: ObjectDictionary, node: int, source: str) -> list[Pdo]:
    """The PDOs an object dictionary's default values describe (valid ones with a mapping)."""
    out = []
    for receive, comm, mapping in ((True, RPDO_COMM, RPDO_MAP), (False, TPDO_COMM, TPDO_MAP)):
        for k in range(PDO_COUNT):
            c, m = od.get(comm + k), od.get(mapping + k)
            if c is None or m is None or 1 not in getattr(c, "subindices", {}):
                continue
            cob_value = c[1].default
            if cob_value is None or int(cob_value) & PDO_NOT_VALID:
                continue
            count = int(m[0].default or 0) if 0 in m.subindices else 0
            entries = tuple(split_map_entry(int(m[i].default or 0)) for i in range(1, min(count, PDO_MAX_ENTRIES) + 1)
                            if i in m.subindices)
            trans = c[2].default if 2 in c.subindices else None
            out.append(Pdo(f"{'RPDO' if receive else 'TPDO'}{k + 1}", node, receive, k + 1, int(cob_value) & 0x7FF,
                           entries, int(trans) if trans is not None else None, source))
    return out


@lru_cache(maxsize=1)
def _reference_dictionary() -> ObjectDictionary:
    return build_dictionary(1)


@lru_cache(maxsize=256)
def _default_pdos(node: int) -> tuple[Pdo, ...]:
    return tuple(_od_pdos(build_dictionary(node), node, "default"))


class Mapping:
    """The PDOs of the nodes of one capture, and what else a source knows of a node
    (its heartbeat period 0x1017, the SYNC period 0x1006)."""

    def __init__(self, scenario: Any = None, eds: Path | None = None) -> None:
        self.scenario = scenario
        self.eds = eds
        self._plans: dict[int, Any] | None = None
        self._eds_cache: dict[int, ObjectDictionary] = {}
        self.by_cob: dict[tuple[int, int], Pdo] = {}  # (bus, cob) -> PDO
        self.nodes: dict[tuple[int, int], list[Pdo]] = {}
        self.heartbeat_ms: dict[tuple[int, int], tuple[float, str]] = {}
        self.sync_period_us: tuple[float, str] | None = None
        # written by the capture's SDO downloads, per (bus, node): index -> sub -> value
        self._written: dict[tuple[int, int], dict[int, dict[int, int]]] = {}
        self.version = 0  # bumps when a PDO changes

    # ---------------------------------------------------------------- sources
    def _plan(self, node: int) -> Any:
        if self.scenario is None:
            return None
        if self._plans is None:
            from ..scenario.drives import plans

            self._plans = {p.node: p for p in plans(self.scenario)}
        return self._plans.get(node)

    def _eds_od(self, node: int) -> ObjectDictionary | None:
        if self.eds is None:
            return None
        od = self._eds_cache.get(node)
        if od is None:
            from canopen.objectdictionary import import_od

            try:
                od = import_od(str(self.eds), node)
            except (OSError, ValueError, KeyError) as exc:
                raise UsageError(f"--eds {self.eds}: cannot be read: {exc}") from None
            self._eds_cache[node] = od
        return od

    def _base(self, node: int) -> list[Pdo]:
        plan = self._plan(node)
        rx, tx = pdo_bases()
        if plan is not None:
            out = []
            for receive, configs in ((True, plan.rpdo), (False, plan.tpdo)):
                for c in configs:
                    cob = c.cob_id if c.cob_id is not None else (rx if receive else tx)[c.number - 1] + node
                    out.append(Pdo(f"{'RPDO' if receive else 'TPDO'}{c.number}", node, receive, c.number, cob & 0x7FF,
                                   tuple(tuple(e) for e in c.mapping), c.transmission, "scenario"))
            return out
        od = self._eds_od(node)
        if od is not None:
            found = _od_pdos(od, node, "eds")
            if found:
                return found
        return list(_default_pdos(node))

    def known_heartbeat_ms(self, bus: int, node: int) -> tuple[float, str] | None:
        hb = self.heartbeat_ms.get((bus, node))
        if hb is not None:
            return hb
        plan = self._plan(node)
        if plan is not None and plan.heartbeat_producer_ms is not None:
            return float(plan.heartbeat_producer_ms), "scenario"
        od = self._eds_od(node)
        if od is not None and od.get(0x1017) is not None and od[0x1017].default is not None:
            return float(od[0x1017].default), "eds"
        return None

    # ---------------------------------------------------------------- state
    def ensure(self, bus: int, node: int) -> list[Pdo]:
        key = (bus, node)
        pdos = self.nodes.get(key)
        if pdos is None:
            pdos = self.nodes[key] = self._base(node)
            for p in pdos:
                self.by_cob[(bus, p.cob)] = p
            self.version += 1
        return pdos

    def sdo_written(self, bus: int, node: int, index: int, sub: int, value: int) -> None:
        """A value the capture shows a node holds (an SDO download or upload completed): PDO
        objects change the mapping (once the PDO is valid), 0x1017 and 0x1006 are remembered."""
        if index == 0x1017 and sub == 0:
            self.heartbeat_ms[(bus, node)] = (float(value), "capture")
            return
        if index == 0x1006 and sub == 0:
            self.sync_period_us = (float(value), "capture")
            return
        comm = RPDO_COMM <= index < RPDO_COMM + PDO_COUNT or TPDO_COMM <= index < TPDO_COMM + PDO_COUNT
        mapping = RPDO_MAP <= index < RPDO_MAP + PDO_COUNT or TPDO_MAP <= index < TPDO_MAP + PDO_COUNT
        if not (comm or mapping):
            return
        w = self._written.setdefault((bus, node), {})
        w.setdefault(index, {})[sub] = value
        receive = index < TPDO_COMM
        k = (index - (RPDO_COMM if comm and receive else TPDO_COMM if comm else RPDO_MAP if receive else TPDO_MAP))
        self._rebuild(bus, node, receive, k)

    def _rebuild(self, bus: int, node: int, receive: bool, k: int) -> None:
        pdos = self.ensure(bus, node)
        name = f"{'RPDO' if receive else 'TPDO'}{k + 1}"
        old = next((p for p in pdos if p.name == name), None)
        w = self._written[(bus, node)]
        comm = w.get((RPDO_COMM if receive else TPDO_COMM) + k, {})
        mp = w.get((RPDO_MAP if receive else TPDO_MAP) + k, {})
        rx, tx = pdo_bases()
        cob_value = comm.get(1, old.cob if old else (rx if receive else tx)[k] + node)
        if cob_value & PDO_NOT_VALID:  # being reconfigured (or off): keep the old until valid again
            return
        if mp:
            count = mp.get(0, len([s for s in mp if s]))
            entries = tuple(split_map_entry(mp[i]) for i in range(1, count + 1) if i in mp)
        else:
            entries = old.entries if old else ()
        trans = comm.get(2, old.transmission if old else None)
        new = Pdo(name, node, receive, k + 1, cob_value & 0x7FF, entries, trans, "capture")
        if old is not None:
            pdos.remove(old)
            if self.by_cob.get((bus, old.cob)) is old:
                del self.by_cob[(bus, old.cob)]
        pdos.append(new)
        self.by_cob[(bus, new.cob)] = new
        self.version += 1

    def describe(self, bus: int) -> dict[str, Any]:
        out = {}
        for (b, node), pdos in sorted(self.nodes.items()):
            if b != bus:
                continue
            out[str(node)] = {p.name: {"cob_id": f"0x{p.cob:03X}", "length": p.length, "source": p.source,
                                       "transmission": p.transmission,
                                       "entries": [f"0x{i:04X}:{s:02X}/{bits}" for i, s, bits in p.entries]}
                              for p in sorted(pdos, key=lambda p: (not p.receive, p.number))}
        return out


def field_layout(entries: tuple[tuple[int, int, int], ...]) -> list[tuple[str, int, str]]:
    """(name, byte offset, numpy dtype) of each mapped field; signedness from the default
    dictionary where it has the object, unsigned otherwise (`canarm analyze --mcap` and
    `canarm identify` read PDO fields through it)."""
    od = _reference_dictionary()
    out, off = [], 0
    for index, sub, bits in entries:
        code = None
        try:
            code = struct_code(dictionary_variable(od, index, sub).data_type)
        except ProtocolError:
            code = None
        nbytes = bits // 8
        signed = code is not None and code.islower()
        if nbytes in (1, 2, 4, 8):
            out.append((f"0x{index:04X}:{sub:02X}", off, f"<{'i' if signed else 'u'}{nbytes}"))
        off += nbytes
    return out
