"""Commissioning a drive over SDO before any cyclic traffic, as Lely and ros2_canopen do it.

The order (issue 8; Lely ``nmt_boot.c`` / ``dcfgen``, ros2_canopen ``motor.cpp``):

1. 0x1000 and 0x1018:1..4, each checked against ``expect`` where a value is given;
2. 0x6502, refusing a drive without cyclic synchronous torque (bit 9);
3. the scaling: 0x6076 rated torque, 0x6072 max torque, 0x608F:1/2 encoder resolution --
   the master converts with the drive's values, not the scenario's;
4. the configuration in dcfgen's order: 0x1016 (the drive consumes the master's heartbeat),
   0x1017, then each PDO -- COB-ID with bit 31 (disabled), transmission type, event timer /
   inhibit time, mapping sub0 = 0, the entries, sub0 = n, the COB-ID enabled -- PDOs the
   plan does not use disabled, then 0x1006 and the extra ``sdo`` writes in order;
5. every value written is read back and compared;
6. 0x6060 = mode (10), then 0x6061 polled until it follows.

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
from protocol.scaling import DriveScaling
from protocol.sdo import SdoAbortCode, abort_meaning

from .adaptive import ControllerError
from .sdo_client import SdoTransfer, SdoTransferError

__all__ = [
    "CommissioningError", "Expect", "PdoConfig", "DrivePlan", "Found", "Commissioner", "MODE_CST",
    "PREDEFINED_RPDO", "PREDEFINED_TPDO",
]

MODE_CST = 10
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


class Found(NamedTuple):
    """What the master read from a drive before configuring it."""

    device_type: int
    identity: tuple[int, int, int, int]
    supported_modes: int
    rated_torque_mNm: int
    max_torque_permille: int
    encoder_increments: int
    motor_revolutions: int

    @property
    def scaling(self) -> DriveScaling:
        return DriveScaling(rated_torque_Nm=self.rated_torque_mNm / 1000.0,
                            counts_per_rev=self.encoder_increments // self.motor_revolutions)

    @property
    def max_torque_Nm(self) -> float:
        return self.max_torque_permille * self.rated_torque_mNm / 1e6


class _Read(NamedTuple):
    index: int
    sub: int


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

    def _steps(self) -> Generator[_Read | _Write, Any, None]:
        p, e = self.plan, self.plan.expect
        device_type = yield _Read(0x1000, 0)
        self._check(0x1000, 0, device_type, e.device_type)
        identity = []
        for sub, want in ((1, e.vendor_id), (2, e.product_code), (3, e.revision), (4, None)):
            value = yield _Read(0x1018, sub)
            self._check(0x1018, sub, value, want)
            identity.append(value)
        modes = yield _Read(0x6502, 0)
        if p.mode == MODE_CST and not modes & CST_SUPPORTED:
            raise CommissioningError(f"{self._where(0x6502, 0)} is 0x{modes:08X}: no cyclic synchronous torque "
                                     f"(bit 9), which canarm needs")
        rated = yield _Read(0x6076, 0)
        max_torque = yield _Read(0x6072, 0)
        increments = yield _Read(0x608F, 1)
        revolutions = yield _Read(0x608F, 2)
        if not rated:
            raise CommissioningError(f"{self._where(0x6076, 0)} is 0: no torque scaling")
        if not revolutions or increments % revolutions:
            raise CommissioningError(f"{self._where(0x608F, 1)}: {increments} increments per {revolutions} "
                                     f"revolution(s) is not a whole number of counts per revolution")
        self.found = Found(device_type, tuple(identity), modes, rated, max_torque, increments, revolutions)  # type: ignore[arg-type]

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
