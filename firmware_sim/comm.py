"""One drive's CANopen communication as its dictionary configures it.

:class:`DriveComm` owns the drive's object values (:class:`~firmware_sim.objects.DriveObjects`)
and its SDO server, and compiles from the values in force everything the cyclic path needs,
again after every accepted SDO write:

- the valid RPDOs by COB-ID, each with a ``struct.Struct`` from its mapping
  (:func:`protocol.pdo.compile_pdo`), its transmission type (0..240 synchronous: latched
  until the next SYNC; 254/255: applied at once) and its deadline 0x14xx:05;
- the valid TPDOs, each with its codec, an ``itemgetter`` over the mapped objects, its
  transmission type (1..240 every n-th SYNC; 0 acyclic synchronous; 254/255 event-driven on
  a change of its data, with inhibit time 0x18xx:03 and event timer 0x18xx:05);
- the heartbeat producer time 0x1017, the consumer heartbeat 0x1016:1 (node, time), the
  SYNC COB-ID 0x1005 and period 0x1006, the EMCY COB-ID 0x1014;
- the wire scaling from 0x6076 (mNm), 0x608F (increments per revolution), 0x6091 (gear),
  0x607E (polarity), 0x607C (home offset) and 0x60A9 (velocity unit), and the saturation
  from 0x6072 (per mille).

Timing rules follow CANopenNode ``301/CO_PDO.c`` (``CO_TPDO_process``, ``CO_RPDO_process``).
One canarm choice on top: a synchronous TPDO that carries the statusword is also sent at
the SYNC after the statusword changed, so that a master sees a state change within one
cycle whatever the TPDO's period (CANopenNode's ``OD_requestTPDO`` does the same for
acyclic and event-driven TPDOs).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from operator import itemgetter
from typing import Callable, Final

from canopen.objectdictionary import ObjectDictionary

from protocol.od import PDO_COUNT, PDO_NOT_VALID, RPDO_COMM, TPDO_COMM
from protocol.pdo import PdoCodec, PdoMappingError, compile_pdo
from protocol.scaling import VELOCITY_UNIT_URAD_PER_S, DriveScaling

from .objects import DriveObjects
from .sdo_server import SdoServer

__all__ = ["RpdoSlot", "TpdoSlot", "DriveComm", "STATUSWORD"]

# the dictionary keys (index, sub) the cycle reads and writes
STATUSWORD: Final = (0x6041, 0)
CONTROLWORD: Final = (0x6040, 0)
TARGET_TORQUE: Final = (0x6071, 0)
MODE: Final = (0x6060, 0)
MODE_DISPLAY: Final = (0x6061, 0)
POSITION: Final = (0x6064, 0)
VELOCITY: Final = (0x606C, 0)
TORQUE_ACTUAL: Final = (0x6077, 0)
ERROR_CODE: Final = (0x603F, 0)
#: the device-profile objects :meth:`DriveComm.compile` reads (with the whole 0x1000 area)
_COMPILED_FROM: Final = frozenset({0x6072, 0x6076, 0x608F})


@dataclass
class RpdoSlot:
    number: int  # 1..4
    cob_id: int
    codec: PdoCodec
    synchronous: bool
    deadline_s: float  # 0: not monitored
    # its own deadline timer (CANopenNode CO_RPDO_process: one timeoutTimer per RPDO): the
    # time of its last valid frame; None: not armed (before its first frame, and from every
    # entry to operational on, as CO_RPDO_process clears the timer outside operational)
    last_s: float | None = None

    def __post_init__(self) -> None:
        self.unpack = self.codec.codec.unpack
        self.length = self.codec.length
        self.objects = self.codec.objects
        self.controlword_at = self.objects.index(CONTROLWORD) if CONTROLWORD in self.objects else None
        self.carries_mode = (0x6060, 0) in self.objects


@dataclass
class TpdoSlot:
    number: int
    cob_id: int
    codec: PdoCodec
    get: Callable[[dict], tuple]
    transmission: int
    inhibit_s: float
    event_s: float
    carries_statusword: bool
    start: int = 0  # SYNC start value 0x18xx:06 in use (0: none, or 0x1019 = 0)
    started: int | None = None  # with a start value: the SYNC count it started at
    last_data: bytes | None = None
    last_sent_s: float = float("-inf")
    next_event_s: float = float("inf")
    pending: bool = False  # an event waits for its inhibit time to pass

    def __post_init__(self) -> None:
        self.pack = self.codec.codec.pack

    def frame(self, values: dict) -> bytes:
        return self.pack(*self.get(values))

    def config(self) -> tuple:
        """What an SDO write can change about this TPDO; an unrelated write keeps its timers."""
        return (self.cob_id, self.codec.entries, self.transmission, self.inhibit_s, self.event_s, self.start)


def _getter(codec: PdoCodec) -> Callable[[dict], tuple]:
    keys = codec.objects
    if not keys:
        return lambda _values: ()
    if len(keys) == 1:
        one = itemgetter(keys[0])
        return lambda values: (one(values),)
    return itemgetter(*keys)


@dataclass
class DriveComm:
    """The communication side of one drive (node ``node``)."""

    node: int
    od: ObjectDictionary
    powered: Callable[[], bool] = lambda: False
    operational: Callable[[], bool] = lambda: False
    on_change: Callable[[int, int], None] | None = None  # after every accepted SDO write
    sdo_timeout_s: float = 1.0
    objects: DriveObjects = field(init=False)
    sdo: SdoServer = field(init=False)
    rpdos: dict[int, RpdoSlot] = field(init=False, default_factory=dict)
    tpdos: list[TpdoSlot] = field(init=False, default_factory=list)
    scaling: DriveScaling = field(init=False)
    max_torque_permille: int = field(init=False)
    heartbeat_s: float = field(init=False)
    consumer: tuple[int, float] | None = field(init=False)
    sync_cob_id: int = field(init=False)
    sync_period_s: float = field(init=False)
    emcy_cob_id: int | None = field(init=False)
    _last_statusword: object = field(init=False, default=None)

    def __post_init__(self) -> None:
        self.objects = DriveObjects(self.od, powered=lambda: self.powered(), operational=lambda: self.operational(),
                                    on_write=self._written)
        self.sdo = SdoServer(self.objects, self.sdo_timeout_s)
        self.compile()

    @property
    def values(self) -> dict:
        return self.objects.values

    def _written(self, index: int, sub: int) -> None:
        if index < 0x2000 or index in _COMPILED_FROM:  # a process value changes no table
            self.compile()
        if self.on_change is not None:
            self.on_change(index, sub)

    def compile(self) -> None:
        """Derive the cyclic path's tables from the values in force."""
        v = self.objects.values
        overflow = int(v.get((0x1019, 0), 0))
        old_rpdos = {r.number: r for r in self.rpdos.values()}
        self.rpdos = {}
        for k in range(PDO_COUNT):
            cob = int(v[(RPDO_COMM + k, 1)])
            if cob & PDO_NOT_VALID:
                continue
            codec = self._codec(self.objects.rpdo_maps()[k], receive=True)
            if codec is None:
                continue
            ttype = int(v[(RPDO_COMM + k, 2)])
            deadline_ms = int(v.get((RPDO_COMM + k, 5), 0))
            slot = RpdoSlot(k + 1, cob & 0x7FF, codec, ttype <= 240, deadline_ms / 1e3)
            prev = old_rpdos.get(k + 1)
            if prev is not None and (prev.cob_id, prev.codec.entries, prev.synchronous, prev.deadline_s) == \
                    (slot.cob_id, codec.entries, slot.synchronous, slot.deadline_s):
                slot.last_s = prev.last_s  # an unrelated write keeps its timer (CANopenNode resets it on :05)
            self.rpdos[cob & 0x7FF] = slot
        old = {t.number: t for t in self.tpdos}
        self.tpdos = []
        for k in range(PDO_COUNT):
            cob = int(v[(TPDO_COMM + k, 1)])
            if cob & PDO_NOT_VALID:
                continue
            codec = self._codec(self.objects.tpdo_maps()[k], receive=False)
            if codec is None:
                continue
            ttype = int(v[(TPDO_COMM + k, 2)])
            # 0x18xx:06 counts only for a cyclic TPDO on a SYNC with a counter (CO_TPDO_process)
            start = int(v.get((TPDO_COMM + k, 6), 0)) if 1 <= ttype <= 240 and overflow else 0
            slot = TpdoSlot(k + 1, cob & 0x7FF, codec, _getter(codec), ttype,
                            int(v.get((TPDO_COMM + k, 3), 0)) * 100e-6, int(v.get((TPDO_COMM + k, 5), 0)) / 1e3,
                            STATUSWORD in codec.objects, start)
            prev = old.get(k + 1)
            if prev is not None and prev.config() == slot.config():
                # an unrelated write: the TPDO runs on as it was (CANopenNode resets a TPDO's
                # timers only on a write of its own 0x18xx:02 / :03 / :05)
                slot = prev
            elif prev is not None and prev.codec.entries == codec.entries:
                slot.last_data, slot.last_sent_s = prev.last_data, prev.last_sent_s
            self.tpdos.append(slot)
        # the SYNC path's plan as plain tuples: (n, COB-ID, pack, get, carries statusword, slot)
        self._sync_plan = [(t.transmission, t.cob_id, t.pack, t.get, t.carries_statusword, t)
                           for t in self.tpdos if t.transmission <= 240 and not t.start]
        self._start_slots = [t for t in self.tpdos if t.start]
        self._event_slots = [t for t in self.tpdos if t.transmission > 240]
        rated_mNm = int(v[(0x6076, 0)])
        increments, revolutions = int(v[(0x608F, 1)]), int(v[(0x608F, 2)])
        gear = int(v.get((0x6091, 1), 1)) / max(1, int(v.get((0x6091, 2), 1)))
        self.scaling = DriveScaling(rated_torque_Nm=rated_mNm / 1000.0,
                                    counts_per_rev=max(1, increments // max(1, revolutions)),
                                    gear_ratio=gear or 1.0, polarity=int(v.get((0x607E, 0), 0)),
                                    zero_counts=int(v.get((0x607C, 0), 0)),
                                    velocity_unit=int(v.get((0x60A9, 0), VELOCITY_UNIT_URAD_PER_S)))
        self.max_torque_permille = int(v[(0x6072, 0)])
        self.heartbeat_s = int(v[(0x1017, 0)]) / 1e3
        # the RPDOs whose deadline 0x14xx:05 is watched, each on its own (CO_RPDO_process)
        self.deadline_rpdos = tuple(r for r in self.rpdos.values() if r.deadline_s > 0.0)
        self.sync_counter_overflow = overflow
        hb = int(v[(0x1016, 1)])
        self.consumer = ((hb >> 16) & 0x7F, (hb & 0xFFFF) / 1e3) if hb & 0xFFFF and (hb >> 16) & 0x7F else None
        self.sync_cob_id = int(v[(0x1005, 0)]) & 0x7FF
        self.sync_period_s = int(v[(0x1006, 0)]) * 1e-6
        emcy = int(v[(0x1014, 0)])
        # bit 31 set, or CAN-ID 0: no EMCY producer (CANopenNode OD_write_1014)
        self.emcy_cob_id = None if emcy & PDO_NOT_VALID or not emcy & 0x7FF else emcy & 0x7FF

    def _codec(self, entries: tuple[int, ...], *, receive: bool) -> PdoCodec | None:
        # the SDO rules never let an invalid mapping be enabled; a dictionary whose defaults
        # are wrong (a test's own OD) leaves that PDO out, as CANopenNode disables it
        try:
            return compile_pdo(self.od, entries, receive=receive)
        except PdoMappingError:
            return None

    # ------------------------------------------------------------------ TPDO timing
    def reset(self, *, communication_only: bool) -> None:
        """NMT reset: the power-on values of the communication area 0x1000..0x1FFF, or of
        the whole dictionary (reset node)."""
        for key, var in self.objects.variables.items():
            if not communication_only or 0x1000 <= key[0] <= 0x1FFF:
                self.objects.values[key] = var.default if var.default is not None else 0
        self.tpdos = []
        self.rpdos = {}  # and the RPDO timers: the node starts again
        self._last_statusword = None
        self.compile()

    def restart(self) -> None:
        """Entering operational: a TPDO with a SYNC start value waits for it again
        (CANopenNode resets ``syncCounter`` outside operational), and every RPDO deadline
        waits for that RPDO's next frame (``CO_RPDO_process`` resets ``timeoutTimer``
        outside operational)."""
        for slot in self._start_slots:
            slot.started = None
        for rpdo in self.rpdos.values():  # CO_RPDO_process clears timeoutTimer outside operational
            rpdo.last_s = None

    def sync_frames(self, sync_count: int, t_s: float, counter: int = 0) -> list[tuple[int, bytes]]:
        """The TPDOs due at this SYNC (the ``sync_count``-th since the drives started;
        ``counter``: the SYNC's own counter, for the start values 0x18xx:06)."""
        values = self.objects.values
        sw = values[STATUSWORD]
        changed = sw != self._last_statusword
        out = []
        for n, cob, pack, get, carries_sw, slot in self._sync_plan:
            if n == 1 or (n and sync_count % n == 0) or (changed and carries_sw):
                data = pack(*get(values))
            elif n == 0:  # acyclic synchronous: at the SYNC after its data changed
                data = pack(*get(values))
                if data == slot.last_data:
                    continue
            else:
                continue
            if n == 0:
                slot.last_data = data
            out.append((cob, data))
            if carries_sw:
                self._last_statusword = sw
        if self._start_slots:
            out += self._started_frames(sync_count, counter, changed, values)
        if self._event_slots:
            for slot in self._event_slots:
                frame = self._event_frame(slot, values, t_s)
                if frame is not None:
                    out.append(frame)
        return out

    def _started_frames(self, sync_count: int, counter: int, changed: bool, values: dict) -> list[tuple[int, bytes]]:
        """Cyclic TPDOs with a SYNC start value: the first at the SYNC whose counter is the
        start value, then every n-th SYNC (CANopenNode ``CO_TPDO_process``)."""
        out = []
        for slot in self._start_slots:
            if slot.started is None:
                if counter != slot.start:
                    continue
                slot.started = sync_count
            elif not ((sync_count - slot.started) % slot.transmission == 0 or
                      (changed and slot.carries_statusword)):
                continue
            out.append((slot.cob_id, slot.frame(values)))
            if slot.carries_statusword:
                self._last_statusword = values[STATUSWORD]
        return out

    def timer_frames(self, t_s: float) -> list[tuple[int, bytes]]:
        """Event-driven TPDOs whose event timer expired or whose inhibit time has passed."""
        out = []
        values = self.objects.values
        for slot in self.tpdos:
            if slot.transmission >= 254:
                frame = self._event_frame(slot, values, t_s, timer=True)
                if frame is not None:
                    out.append(frame)
        return out

    def _event_frame(self, slot: TpdoSlot, values: dict, t_s: float, timer: bool = False) -> tuple[int, bytes] | None:
        data = slot.frame(values)
        if data != slot.last_data:
            slot.pending = True
        if slot.event_s > 0.0 and t_s >= slot.next_event_s - 1e-12:
            slot.pending = True
        if not slot.pending or t_s - slot.last_sent_s < slot.inhibit_s - 1e-12:
            return None
        slot.pending = False
        slot.last_data, slot.last_sent_s = data, t_s
        slot.next_event_s = t_s + slot.event_s if slot.event_s > 0.0 else float("inf")
        return slot.cob_id, data
