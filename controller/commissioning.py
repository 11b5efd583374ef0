"""Commissioning a drive over SDO before any cyclic traffic, as Lely and ros2_canopen do it.

The order (Lely ``nmt_boot.c`` / ``dcfgen``, ros2_canopen ``motor.cpp``):

1. 0x1000, refusing a device whose profile is not CiA 402 (a drive); 0x1018:1, and 0x1018:2..4
   where the EDS has them, each checked against ``expect`` where a value is given;
2. 0x6502 where the EDS has it, refusing a drive without cyclic synchronous torque (bit 9);
   without it, CST is checked by step 6;
3. the scaling: 0x6076 rated torque; and where the EDS has them 0x6072 max torque, 0x608F:1/2
   encoder resolution, 0x6091 gear, 0x607E polarity, 0x607C home offset (the joint's zero,
   unless the plan gives ``zero_counts``), 0x60A9 velocity unit -- the master converts with
   the drive's values, and uses the plan's (the scenario's) where an optional one is absent;
4. the configuration in dcfgen's order: 0x1016 (the drive consumes the master's heartbeat),
   0x1017, then each PDO -- COB-ID with bit 31 (disabled), transmission type, event timer /
   inhibit time, mapping sub0 = 0, the entries, sub0 = n, the COB-ID enabled -- PDOs the
   plan does not use disabled, then 0x1006 = 0, 0x1019 (CiA 301 lets it change only while
   0x1006 is 0), 0x1006 and the extra ``sdo`` writes in order;
5. every value written is read back and compared;
6. 0x6060 = mode (10), then 0x6061 polled until it follows.

An optional object the EDS lists but the drive answers "no such object" (0x06020000,
0x06090011) for is absent too.  Every object left out is a line of ``skipped``
("absent: 0x6072, the torque limit is the scenario's drive.max_torque_Nm (300 Nm)"), shown by
``canarm control --configure-only``; the plan (``canarm.scenario.drives``) leaves out the
writes the EDS has no object for.

NMT start and the CiA 402 enable sequence come after, from the loop.

:class:`Commissioner` runs the plan for one drive as a step machine on bus time: no
threads, no waiting, one SDO transfer in flight (a server has one channel).  ``step(t)``
returns the requests to send on 0x600 + n; ``on_response(data)`` takes what came on 0x580 + n.
Each transfer has a timeout (500 ms by default: CANopenNode's client default; python-canopen
waits 300 ms) and ``retries`` more attempts; a timeout or abort is a
:class:`CommissioningError` of one line naming the node, the object (index:sub and its
EDS name), the abort code and its meaning (``flush()`` then gives the client's abort).

A timed-out attempt is aborted (0x05040000), and the retry goes out only after one more
timeout of quiet: SDO carries no transaction id, so an answer that comes in that time is the
late answer of the attempt given up on and is dropped, never taken as the retry's (its
lateness is measured and named if the transfer fails).  Answers to other requests are
dropped too (:class:`~controller.sdo_client.SdoTransfer` matches object and step).  An
expedited upload carrying more bytes than the object (a U32 for a U16, or the size not
indicated) is cut to the object's size, as python-canopen's client does.
"""

from __future__ import annotations

from collections.abc import Generator
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from canopen.objectdictionary import ObjectDictionary, ObjectDictionaryError, ODVariable

from protocol.od import CST_SUPPORTED, PDO_NOT_VALID, RPDO_COMM, RPDO_MAP, TPDO_COMM, TPDO_MAP, map_entry
from protocol.scaling import (VELOCITY_UNIT_INC_PER_S, VELOCITY_UNIT_NAMES, VELOCITY_UNIT_RPM,
                              VELOCITY_UNIT_URAD_PER_S, DriveScaling)
from protocol.sdo import SdoAbortCode, abort_meaning

from .adaptive import ControllerError
from .sdo_client import SdoTransfer, SdoTransferError

__all__ = [
    "CommissioningError", "Expect", "PdoConfig", "DrivePlan", "Found", "Commissioner", "MODE_CST", "TorqueLimit",
    "torque_limit",
    "PREDEFINED_RPDO", "PREDEFINED_TPDO", "PROFILE_DRIVE",
]

MODE_CST = 10
#: CiA 402 in 0x1000's low 16 bits: a drive.
PROFILE_DRIVE = 402
#: Aborts that say an object is not there (an optional read then answers None).
_ABSENT = frozenset({SdoAbortCode.NO_OBJECT, SdoAbortCode.NO_SUBINDEX})
PREDEFINED_RPDO = (0x200, 0x300, 0x400, 0x500)
PREDEFINED_TPDO = (0x180, 0x280, 0x380, 0x480)


class CommissioningError(ControllerError):
    """A drive that cannot be commissioned; the message is one line for the user."""


@dataclass(frozen=True)
class Expect:
    """Which drive the master expects; None (or 0, as Lely reads it) checks nothing."""

    device_type: int | None = None
    vendor_id: int | None = None
    product_code: int | None = None
    revision: int | None = None


@dataclass(frozen=True)
class PdoConfig:
    """One PDO: its number (1..4), mapping entries (index, sub, bits), transmission type."""

    number: int
    mapping: tuple[tuple[int, int, int], ...]
    transmission: int = 1
    event_timer_ms: int | None = None
    inhibit_100us: int | None = None
    cob_id: int | None = None  # default: the predefined connection set's


@dataclass(frozen=True)
class DrivePlan:
    """What the master writes to one drive (the scenario's ``drives:`` entry for a node)."""

    node: int
    od: ObjectDictionary
    eds_name: str
    expect: Expect = Expect()
    rpdo: tuple[PdoConfig, ...] = ()
    tpdo: tuple[PdoConfig, ...] = ()
    heartbeat_producer_ms: int | None = None
    heartbeat_consumer: tuple[int, int] | None = None  # (master node id, time ms)
    sync_period_us: int | None = None
    mode: int = MODE_CST
    sdo: tuple[tuple[int, int, Any], ...] = ()
    mode_timeout_s: float = 0.5
    sync_counter_overflow: int | None = None  # 0x1019, when the master's SYNC carries a counter
    #: what the master uses where the drive lacks the optional object
    max_torque_Nm: float = 300.0  # 0x6072
    counts_per_rev: int = 2**20  # 0x608F
    zero_counts: int | None = None  # the joint's zero; None: 0x607C where the drive has it
    skipped: tuple[str, ...] = ()  # what the plan left out, and why (the --configure-only table)


class Found(NamedTuple):
    """What the master read from a drive before configuring it (None: the object is absent)."""

    device_type: int
    identity: tuple[int, int | None, int | None, int | None]
    supported_modes: int | None
    rated_torque_mNm: int
    max_torque_permille: int | None
    encoder_increments: int
    motor_revolutions: int
    max_torque_Nm: float
    gear: tuple[int, int] = (1, 1)  # 0x6091:1 motor / 0x6091:2 shaft revolutions
    polarity: int = 0  # 0x607E
    zero_counts: int = 0  # 0x607C, or the plan's zero_counts
    velocity_unit: int = VELOCITY_UNIT_URAD_PER_S  # 0x60A9

    @property
    def scaling(self) -> DriveScaling:
        return DriveScaling(rated_torque_Nm=self.rated_torque_mNm / 1000.0,
                            counts_per_rev=self.encoder_increments // self.motor_revolutions,
                            gear_ratio=self.gear[0] / self.gear[1], polarity=self.polarity,
                            zero_counts=self.zero_counts, velocity_unit=self.velocity_unit)


class TorqueLimit(NamedTuple):
    """A joint's torque limit in force once its drive is commissioned: the smaller of the
    master's own and the drive's 0x6072 (``from_drive``: the drive's is the smaller).
    ``refused``: the line that refuses a limit the wire cannot carry (its per mille of 0x6076
    outside the target torque's i16); ``warning``: the master's own limit is above 0x6072."""

    limit_Nm: float
    from_drive: bool
    refused: str | None = None
    warning: str | None = None


def torque_limit(node: int, joint: int, own_Nm: float, found: Found) -> TorqueLimit:
    """The limit in force for ``joint`` (1-based) on drive ``node`` (see `TorqueLimit`)."""
    drive = found.max_torque_Nm if found.max_torque_permille is not None else None
    from_drive = drive is not None and drive < own_Nm
    limit = drive if from_drive else own_Nm
    sc = found.scaling
    rated = f"0x6076 = {found.rated_torque_mNm} mNm"
    if limit > sc.max_torque_Nm * (1.0 + 1e-12):
        where = "the drive's 0x6072" if from_drive else "the master's torque limit (drive.max_torque_Nm)"
        return TorqueLimit(limit, from_drive, refused=(
            f"node {node} (joint {joint}): {where} of {limit:g} N·m is {limit / sc.rated_torque_Nm * 1000:.0f} "
            f"per mille of the drive's rated torque ({rated}), outside the i16 target torque 0x6071; the largest "
            f"limit that fits is {sc.max_torque_Nm:g} N·m"))
    warning = None
    if drive is not None and own_Nm > drive:
        warning = (f"node {node} (joint {joint}): the master's torque limit {own_Nm:g} N·m is above the drive's "
                   f"0x6072 = {found.max_torque_permille} per mille ({drive:g} N·m of {rated}): {drive:g} N·m in force")
    return TorqueLimit(limit, from_drive, warning=warning)


class _Read(NamedTuple):
    index: int
    sub: int
    optional: bool = False  # an abort "no such object" answers None instead of failing


class _Write(NamedTuple):
    index: int
    sub: int
    value: Any


@dataclass
class Commissioner:
    """Runs a :class:`DrivePlan` against one drive, on bus time."""

    plan: DrivePlan
    timeout_s: float = 0.5
    retries: int = 1
    found: Found | None = None
    written: list[tuple[int, int, str, Any]] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)  # "absent: 0x6072, ..." lines for the table
    started_s: float | None = None
    finished_s: float | None = None
    error: CommissioningError | None = None
    transfers: int = 0
    _gen: Generator[_Read | _Write, Any, None] | None = None
    _op: _Read | _Write | None = None
    _transfer: SdoTransfer | None = None
    _sent_s: float = 0.0
    _attempts: int = 0
    _quiet_until: float | None = None  # a timed-out attempt's late answer is awaited, then dropped
    _late_s: float | None = None  # how late the latest such answer came after its request
    strays: int = 0  # answers dropped: late ones, or ones to another request
    _now: float = 0.0
    _outbox: list[bytes] = field(default_factory=list)
    _absent: bool = False

    @property
    def node(self) -> int:
        return self.plan.node

    @property
    def done(self) -> bool:
        return self.finished_s is not None

    @property
    def seconds(self) -> float | None:
        """Commissioning time on bus time, once done."""
        if self.started_s is None or self.finished_s is None:
            return None
        return self.finished_s - self.started_s

    # ------------------------------------------------------------------ naming
    def _var(self, index: int, sub: int) -> ODVariable | None:
        obj = self.plan.od.get(index)
        if obj is None:
            return None
        if isinstance(obj, ODVariable):
            return obj if sub == 0 else None
        return obj.subindices.get(sub)

    def _name(self, index: int, sub: int) -> str:
        var = self._var(index, sub)
        if var is None:
            return f"(not in {self.plan.eds_name})"
        parent = self.plan.od.get(index)
        if parent is not None and not isinstance(parent, ODVariable):
            return f"{parent.name}: {var.name}"
        return var.name

    def _where(self, index: int, sub: int) -> str:
        if self._var(index, sub) is None:
            return f"node {self.node}: 0x{index:04X}:{sub:02X} (not in {self.plan.eds_name})"
        return f"node {self.node}: 0x{index:04X}:{sub:02X} {self._name(index, sub)} ({self.plan.eds_name})"

    def _fail(self, message: str) -> CommissioningError:
        self.error = CommissioningError(message)
        self._gen = None
        self._transfer = None
        return self.error

    # ------------------------------------------------------------------ running
    def start(self, t_s: float) -> list[bytes]:
        """Begin at bus time ``t_s``; the first request(s) to send."""
        self.started_s = self._now = t_s
        self._gen = self._steps()
        self._advance(None)
        return self.flush()

    def on_response(self, data: bytes | bytearray, t_s: float) -> list[bytes]:
        """A frame from the drive's SDO server; the request(s) it leads to."""
        self._now = t_s
        tr = self._transfer
        if tr is None:
            return []  # late or duplicate answer to a transfer already over
        if self._quiet_until is not None:  # the attempt given up on answers late: never the retry's answer
            self.strays += 1
            self._late_s = t_s - self._sent_s
            return self.flush()
        strays = tr.strays
        try:
            nxt = tr.on_response(data)
        except SdoTransferError as exc:
            op = self._op
            if exc.by_server and isinstance(op, _Read) and op.optional and exc.code in _ABSENT:
                self._transfer = None  # an optional object the EDS lists but the drive lacks
                self._absent = True
                self._advance(None)
                return self.flush()
            if tr.abort_request is not None:
                self._outbox.append(tr.abort_request)
            raise self._fail(f"{self._where(exc.index, exc.sub)}: {'' if exc.by_server else 'client '}abort "
                             f"0x{exc.code:08X} ({abort_meaning(exc.code)})") from None
        if nxt is not None:
            self._send(nxt)
        elif tr.done:
            self._transfer = None
            self._advance(tr.value)
        elif tr.strays != strays:
            self.strays += 1
        return self.flush()

    def step(self, t_s: float) -> list[bytes]:
        """The clock: retry or give up a transfer whose answer is late."""
        self._now = t_s
        tr = self._transfer
        if tr is None:
            return self.flush()
        if self._quiet_until is not None:
            if t_s >= self._quiet_until - 1e-12:
                self._quiet_until = None
                self._attempts += 1
                self._send(tr.first())
        elif t_s - self._sent_s > self.timeout_s + 1e-12:
            tr.abort(SdoAbortCode.TIMEOUT)  # CiA 301: the client aborts a transfer it gives up
            self._outbox.append(tr.abort_request or b"")
            if self._attempts <= self.retries:
                self._quiet_until = t_s + self.timeout_s  # then the retry (see the module's docstring)
            else:
                late = (f"; an answer came {self._late_s * 1e3:.0f} ms after its request: raise "
                        f"drives.{self.node}.sdo_timeout_ms" if self._late_s is not None else "")
                raise self._fail(f"{self._where(tr.index, tr.sub)}: no answer within {self.timeout_s * 1e3:g} ms "
                                 f"({self.retries + 1} attempts; abort 0x{SdoAbortCode.TIMEOUT:08X}, "
                                 f"{abort_meaning(SdoAbortCode.TIMEOUT)}{late})")
        return self.flush()

    def flush(self) -> list[bytes]:
        """Requests not yet handed out: after a CommissioningError, the client's abort."""
        out, self._outbox = [x for x in self._outbox if x], []
        return out

    def _send(self, request: bytes) -> None:
        self._sent_s = self._now
        self._outbox.append(request)

    def _advance(self, raw: bytes | None) -> None:
        """Feed the last result to the plan; start its next transfer (or finish)."""
        gen = self._gen
        if gen is None:
            return
        op = self._op
        result: Any = None
        if raw is not None and isinstance(op, _Read):
            var = self._var(op.index, op.sub)
            if var is not None and var.fixed_size and len(raw) > len(var) // 8:
                raw = raw[:len(var) // 8]  # a U32 for a U16, or an expedited size not indicated
            try:
                result = var.decode_raw(raw) if var is not None else raw
            except ObjectDictionaryError as exc:  # python-canopen's size mismatch
                raise self._fail(f"{self._where(op.index, op.sub)}: {len(raw)} bytes do not fit its type ({exc})") \
                    from None
        try:
            op = gen.send(result) if self._op is not None else next(gen)
        except StopIteration:
            self._op = None
            self._gen = None
            self.finished_s = self._now
            return
        except CommissioningError as exc:
            raise self._fail(str(exc)) from None
        self._op = op
        self.transfers += 1
        self._attempts = 1
        self._late_s = None
        if isinstance(op, _Read):
            self._transfer = SdoTransfer(op.index, op.sub)
        else:
            var = self._var(op.index, op.sub)
            if var is None:
                raise self._fail(f"{self._where(op.index, op.sub)}: the EDS has no such object to write")
            try:
                data = var.encode_raw(op.value)
            except (ValueError, TypeError) as exc:
                raise self._fail(f"{self._where(op.index, op.sub)}: cannot encode {op.value!r} ({exc})") from None
            self._transfer = SdoTransfer(op.index, op.sub, data)
        self._send(self._transfer.first())

    # ------------------------------------------------------------------ the plan
    def _check(self, index: int, sub: int, got: int, want: int | None) -> None:
        if want and got != want:  # 0 / None: not checked (Lely)
            raise CommissioningError(f"{self._where(index, sub)} is 0x{got:08X}, expected 0x{want:08X}")

    def _has(self, index: int, sub: int = 0) -> bool:
        return self._var(index, sub) is not None

    def _skip(self, index: int, sub: int | None, why: str) -> None:
        self.skipped.append(f"absent: 0x{index:04X}{'' if sub is None else f':{sub:02X}'}, {why}")

    def _read_optional(self, index: int, sub: int, why: str) -> Generator[_Read, Any, Any]:
        """An optional object: read where the EDS lists it, None (and a table line) where the
        EDS or the drive lacks it."""
        if not self._has(index, sub):
            self._skip(index, sub if sub and self._has(index, 0) else None, why)  # the whole object, or one sub
            return None
        self._absent = False
        value = yield _Read(index, sub, optional=True)
        if self._absent:
            self._skip(index, sub if sub else None, f"{why} (the drive answered: no such object)")
            return None
        return self._integer(index, sub, value)

    def _integer(self, index: int, sub: int, value: Any) -> int:
        if not isinstance(value, int) or isinstance(value, bool):
            raise CommissioningError(f"{self._where(index, sub)}: expected an integer, got {value!r}")
        return value

    def _steps(self) -> Generator[_Read | _Write, Any, None]:
        p, e = self.plan, self.plan.expect
        device_type = self._integer(0x1000, 0, (yield _Read(0x1000, 0)))
        self._check(0x1000, 0, device_type, e.device_type)
        if device_type & 0xFFFF != PROFILE_DRIVE:
            raise CommissioningError(f"{self._where(0x1000, 0)} is 0x{device_type:08X}: device profile "
                                     f"{device_type & 0xFFFF}, not CiA 402; canarm drives CiA 402 drives only")
        identity: list[int | None] = [self._integer(0x1018, 1, (yield _Read(0x1018, 1)))]
        self._check(0x1018, 1, identity[0], e.vendor_id)  # type: ignore[arg-type]
        for sub, want, what in ((2, e.product_code, "product code"), (3, e.revision, "revision"),
                                (4, None, "serial number")):
            if want and not self._has(0x1018, sub):
                raise CommissioningError(f"{self._where(0x1018, sub)}: expected {what} 0x{want:08X}, "
                                         f"but the EDS has no such object")
            value = yield from self._read_optional(0x1018, sub, f"the {what} is not checked")
            if value is None and want:
                raise CommissioningError(f"{self._where(0x1018, sub)}: expected {what} 0x{want:08X}, "
                                         f"but the drive has no such object")
            if value is not None:
                self._check(0x1018, sub, value, want)
            identity.append(value)
        modes = yield from self._read_optional(0x6502, 0, "CST is checked by writing 0x6060 = 10 and reading 0x6061")
        if modes is not None and p.mode == MODE_CST and not modes & CST_SUPPORTED:
            raise CommissioningError(f"{self._where(0x6502, 0)} is 0x{modes:08X}: no cyclic synchronous torque "
                                     f"(bit 9), which canarm needs")
        rated = self._integer(0x6076, 0, (yield _Read(0x6076, 0)))
        if not rated:
            raise CommissioningError(f"{self._where(0x6076, 0)} is 0: no torque scaling")
        max_torque = yield from self._read_optional(
            0x6072, 0, f"the torque limit is the scenario's drive.max_torque_Nm ({p.max_torque_Nm:g} Nm)")
        increments = yield from self._read_optional(
            0x608F, 1, f"the encoder resolution is the scenario's drive.encoder_counts_per_rev ({p.counts_per_rev})")
        revolutions = (yield from self._read_optional(0x608F, 2, "1 motor revolution")) if increments is not None \
            else None
        if increments is None:
            increments, revolutions = p.counts_per_rev, 1
        revolutions = 1 if revolutions is None else revolutions
        if increments <= 0 or revolutions <= 0 or increments % revolutions:
            raise CommissioningError(f"{self._where(0x608F, 1)}: {increments} increments per {revolutions} "
                                     f"revolution(s) is not a whole number of counts per revolution")
        motor = yield from self._read_optional(0x6091, 1, "gear 1:1")
        shaft = (yield from self._read_optional(0x6091, 2, "gear 1:1")) if motor is not None else None
        if motor is not None and (not motor or shaft == 0):
            raise CommissioningError(f"{self._where(0x6091, 1 if not motor else 2)} is 0: no gear ratio")
        polarity = yield from self._read_optional(0x607E, 0, "polarity 0 (neither position nor velocity negated)")
        if p.zero_counts is not None:
            zero = p.zero_counts
        else:
            zero = yield from self._read_optional(0x607C, 0, "the joint's zero is 0x6064 = 0")
        unit = yield from self._read_optional(0x60A9, 0, "velocity taken in increments/s (CiA 402's unit)")
        if unit is None:
            unit = VELOCITY_UNIT_INC_PER_S
        if unit not in VELOCITY_UNIT_NAMES:
            raise CommissioningError(f"{self._where(0x60A9, 0)} is 0x{unit:08X}: a velocity unit canarm cannot "
                                     f"convert (it knows 1e-6 rad/s 0x{VELOCITY_UNIT_URAD_PER_S:08X}, increments/s "
                                     f"0x{VELOCITY_UNIT_INC_PER_S:08X} and rpm 0x{VELOCITY_UNIT_RPM:08X})")
        self.found = Found(device_type, tuple(identity), modes, rated, max_torque, increments,  # type: ignore[arg-type]
                           revolutions,
                           max_torque * rated / 1e6 if max_torque is not None else p.max_torque_Nm,
                           (motor, shaft or 1) if motor is not None else (1, 1), polarity or 0, zero or 0, unit)
        self.skipped += p.skipped

        writes: list[_Write] = []
        if p.heartbeat_consumer is not None:
            master, ms = p.heartbeat_consumer
            writes.append(_Write(0x1016, 1, master << 16 | ms))
        if p.heartbeat_producer_ms is not None:
            writes.append(_Write(0x1017, 0, p.heartbeat_producer_ms))
        for configs, comm, mapping, bases in ((p.rpdo, RPDO_COMM, RPDO_MAP, PREDEFINED_RPDO),
                                              (p.tpdo, TPDO_COMM, TPDO_MAP, PREDEFINED_TPDO)):
            by_number = {c.number: c for c in configs}
            for k in range(4):
                if comm + k not in p.od:
                    continue
                cfg = by_number.get(k + 1)
                cob = (cfg.cob_id if cfg is not None and cfg.cob_id is not None else bases[k] + p.node)
                writes.append(_Write(comm + k, 1, cob | PDO_NOT_VALID))
                if cfg is None:
                    continue  # a PDO the plan does not use stays disabled
                writes.append(_Write(comm + k, 2, cfg.transmission))
                if cfg.inhibit_100us is not None:
                    writes.append(_Write(comm + k, 3, cfg.inhibit_100us))
                if cfg.event_timer_ms is not None:
                    writes.append(_Write(comm + k, 5, cfg.event_timer_ms))
                writes.append(_Write(mapping + k, 0, 0))
                for i, (index, sub, bits) in enumerate(cfg.mapping, start=1):
                    writes.append(_Write(mapping + k, i, map_entry(index, sub, bits)))
                writes.append(_Write(mapping + k, 0, len(cfg.mapping)))
                writes.append(_Write(comm + k, 1, cob))
        if p.sync_counter_overflow is not None:
            # CiA 301 (CO_SYNC.c): 0x1019 changes only while 0x1006 is 0, so 0x1006 goes to 0 first
            if self._has(0x1006):
                writes.append(_Write(0x1006, 0, 0))
            writes.append(_Write(0x1019, 0, p.sync_counter_overflow))
        if p.sync_period_us is not None:
            writes.append(_Write(0x1006, 0, p.sync_period_us))
        writes += [_Write(i, s, v) for i, s, v in p.sdo]
        final: dict[tuple[int, int], Any] = {}
        for w in writes:
            yield w
            final[(w.index, w.sub)] = w.value
            self.written.append((w.index, w.sub, self._name(w.index, w.sub), w.value))
        for (index, sub), want in final.items():
            got = yield _Read(index, sub)
            if got != want:
                shown = (f"0x{got:08X}, wrote 0x{want:08X}" if isinstance(got, int) and isinstance(want, int)
                         else f"{got!r}, wrote {want!r}")
                raise CommissioningError(f"{self._where(index, sub)} reads back {shown}")
        yield _Write(0x6060, 0, p.mode)
        self.written.append((0x6060, 0, self._name(0x6060, 0), p.mode))
        since = self._now
        while True:
            shown = yield _Read(0x6061, 0)
            if shown == p.mode:
                break
            if self._now - since > p.mode_timeout_s:
                raise CommissioningError(f"{self._where(0x6061, 0)} is {shown}, not {p.mode}, "
                                         f"{p.mode_timeout_s:g} s after 0x6060 = {p.mode}")
