"""The controller's CAN node: the CANopen master side of the loop (the "hardware" role).

It produces SYNC and its own heartbeat, commissions each drive over SDO
(:mod:`controller.commissioning`; responses on 0x580 + n go to ``sdo_inbox``), sends one
command RPDO per joint and collects the drives' TPDOs -- each packed and unpacked by a
``struct.Struct`` compiled from the mapping the master configured (by default today's wire:
RPDO1 controlword + target torque, TPDO1 position + velocity, TPDO2 statusword + torque actual
+ error code + mode display) -- and converts with each drive's own scaling (0x6076, 0x608F,
0x6072, as commissioning read it).  It brings each drive to Operation enabled with the CiA 402
controlword sequence Shutdown → Switch on → Enable operation.  It does no control: the runner
calls ``read()`` → controller ``update()`` → ``write()``.

Every frame it sends or receives is handed to ``listener`` (a python-can Listener, e.g. the
candump-format writer of bus.log), so the log is the bus as this node saw it.
"""

from __future__ import annotations

from collections import Counter
from typing import Sequence

import can

from protocol.cia402 import MODE_CST, SW_INTERNAL_LIMIT_ACTIVE, ControlCommand, PowerState, state_from_statusword
from protocol.emcy import Emcy, decode_emcy
from protocol.errors import FrameLengthError, ProtocolError
from protocol.frames import Function, cob_id
from protocol.heartbeat import decode_heartbeat
from protocol.message import Frame
from protocol.nmt import Nmt, NmtCommand, NmtState, encode_nmt
from protocol.od import DEFAULT_RPDO_MAPS, DEFAULT_TPDO_MAPS, build_dictionary, map_entry
from protocol.pdo import PdoCodec, compile_pdo
from protocol.scaling import DriveScaling
from protocol.sdo import SDO_RX_BASE, SDO_TX_BASE
from protocol.sync import SYNC_COUNTER_MAX, encode_sync, next_sync_counter

from .adaptive import JointState
from .bus_integrity import ForeignFrameWatch
from .commissioning import PREDEFINED_RPDO, PREDEFINED_TPDO, CommissioningError, DrivePlan, Found, torque_limit

#: The controlword that moves a drive one step towards Operation enabled, by its state.
ENABLE_SEQUENCE: dict[PowerState, int] = {
    PowerState.SWITCH_ON_DISABLED: ControlCommand.SHUTDOWN,
    PowerState.READY_TO_SWITCH_ON: ControlCommand.SWITCH_ON,
    PowerState.SWITCHED_ON: ControlCommand.ENABLE_OPERATION,
    PowerState.OPERATION_ENABLED: ControlCommand.ENABLE_OPERATION,
}



def _no_counter(counter: int) -> bytes:
    """A SYNC without a counter: 0 data bytes (0x1019 = 0)."""
    return b""

_NMT_OPERATIONAL = NmtState.OPERATIONAL
_NOT_OPERATIONAL = (NmtState.PRE_OPERATIONAL, NmtState.STOPPED)  # a boot-up has its own path

#: Which limit clamped a joint's torque (`CanMaster.clamped`, trace.csv ``sat<j>``).
CLAMP_NONE, CLAMP_MASTER, CLAMP_DRIVE = 0, 1, 2
CLAMP_NAMES = {CLAMP_MASTER: "master", CLAMP_DRIVE: "drive 0x6072"}


class CanMaster:
    """Master for the drives ``nodes`` (joint j is driven by ``nodes[j]``) on ``bus``."""

    def __init__(
        self,
        bus: can.BusABC,
        nodes: Sequence[int],
        scaling: DriveScaling,
        max_torque_Nm: float,
        listener: can.Listener | None = None,
        channel_name: str | None = None,
    ) -> None:
        self.bus = bus
        # A bus that takes frames as (id, bytes, time) and holds what it received in an inbox
        # (canarm.run.lockbus, both sides in one thread): no message object per frame.
        self._send_raw = getattr(bus, "send_raw", None)
        self._inbox = getattr(bus, "inbox", None) if self._send_raw is not None else None
        self.nodes = list(nodes)
        self.scaling = scaling
        self.max_torque_Nm = max_torque_Nm
        self.listener = listener
        self.channel_name = channel_name
        self.sync_counter = SYNC_COUNTER_MAX  # so that the first SYNC carries 1
        self._sync_payload = encode_sync  # or _no_counter: SYNC with 0 data bytes (counted_sync)
        n = len(self.nodes)
        self.position_counts = [0] * n
        self.velocity_raw = [0] * n
        self.fresh = [False] * n  # the position TPDO received since the last SYNC
        self.states: list[PowerState | None] = [None] * n
        self.torque_actual_raw = [0] * n
        self.error_codes = [0] * n  # 0x603F as the last TPDO reported it
        self.mode_display: list[int | None] = [None] * n  # 0x6061 where a TPDO carries it
        self.last_controlwords = [0] * n
        self.now_s = 0.0  # the runner's clock, for heartbeat and EMCY receipt times
        self.heartbeat_s: list[float | None] = [None] * n  # last heartbeat (or boot-up) received
        self.nmt_states: list[NmtState | None] = [None] * n
        self.booted = [False] * n
        self.bootups: list[tuple[float, int]] = []  # (receipt time, joint) of each boot-up, unread
        self.left_operational: list[int] = []  # joints whose heartbeat left operational, unread
        self.emcy: list[tuple[float, int, Emcy]] = []  # (receipt time, joint, frame), unread
        self.sdo_inbox: list[list[bytes]] = [[] for _ in range(n)]  # SDO responses, unread
        self.sdo_listening = [False] * n  # a commissioning of drive j waits for its answers
        self.error_frames = 0
        self.ignored: Counter = Counter()  # 29-bit ("extended") and RTR ("remote") frames, never handled
        self.sent = 0  # frames sent in all
        # frames sent and received, by (kind, data length): plain dicts, not Counters (a dict
        # subclass misses the interpreter's fast path for d[k] += 1, and this runs per frame)
        self._tx: dict[tuple[str, int], int] = {}
        self._rx: dict[tuple[str, int], int] = {}
        self.rx_errors = Counter()  # undecodable frames, by reason
        self.master_node = 127
        self.heartbeat_period_s = 0.0  # the master's own heartbeat; 0: none
        self._next_heartbeat_s = 0.0
        self._joint_of_heartbeat = {cob_id(Function.HEARTBEAT, node): j for j, node in enumerate(self.nodes)}
        self._joint_of_emcy = {cob_id(Function.SYNC, node): j for j, node in enumerate(self.nodes)}
        self._joint_of_sdo = {SDO_TX_BASE + node: j for j, node in enumerate(self.nodes)}
        self.scalings = [scaling] * n
        # The torque limit in force per joint: the master's own (the scenario's) until
        # commissioning reads the drive's 0x6072, then the smaller of the two.  ``limit_source``
        # says which one it is (CLAMP_MASTER / CLAMP_DRIVE); ``clamped`` is this cycle's write,
        # per joint: 0, or the limit that clamped it.  Statusword bit 11 (internal limit
        # active) is counted per joint where a TPDO carries the statusword.
        self.own_max_torques_Nm = [max_torque_Nm] * n
        self.max_torques_Nm = [max_torque_Nm] * n
        self.limit_source = [CLAMP_MASTER] * n
        self.clamped = [CLAMP_NONE] * n
        self.clamped_any = False
        self.peak_clamped_Nm = [0.0] * n  # the largest |demanded torque| of a clamped cycle
        self.peak_clamped_s: list[float | None] = [None] * n
        self.statuswords = [0] * n  # statuswords received
        self.limit_active = [0] * n  # of which with bit 11 set
        self.limit_active_first_s: list[float | None] = [None] * n
        self.limit_warnings: list[str] = []  # the master's own limit above a drive's 0x6072
        self.joint_offset = 0  # this bus's first joint in the run's joint order (several buses)
        self._tpdo_in: dict[int, tuple] = {}
        self._rpdo_out: list[tuple] = [()] * n
        for j, node in enumerate(self.nodes):
            od = build_dictionary(node)
            rp = [(k + 1, PREDEFINED_RPDO[k] + node, compile_pdo(od, m, receive=True))
                  for k, m in enumerate(DEFAULT_RPDO_MAPS) if m]
            tp = [(k + 1, PREDEFINED_TPDO[k] + node, compile_pdo(od, m, receive=False))
                  for k, m in enumerate(DEFAULT_TPDO_MAPS) if m]
            self._set_layout(j, rp, tp)
        self._rescale()
        # Frames with this master's own ids that it did not send (the runner sets the policy,
        # and loopback on an interface that echoes a sender's frames back to it).
        rpdo1_ids = [cob_id(Function.RPDO1, node) for node in self.nodes]
        self.foreign = ForeignFrameWatch(dict(zip(rpdo1_ids, self.nodes)), loopback=False)

    # ------------------------------------------------------------------ what commissioning found
    def configure(self, j: int, plan: DrivePlan, found: Found) -> None:
        """Drive ``j`` was commissioned: its PDOs as ``plan`` mapped them, its own scaling."""
        node = self.nodes[j]
        rp = [(c.number, c.cob_id if c.cob_id is not None else PREDEFINED_RPDO[c.number - 1] + node,
               compile_pdo(plan.od, [map_entry(*e) for e in c.mapping], receive=True)) for c in plan.rpdo]
        tp = [(c.number, c.cob_id if c.cob_id is not None else PREDEFINED_TPDO[c.number - 1] + node,
               compile_pdo(plan.od, [map_entry(*e) for e in c.mapping], receive=False)) for c in plan.tpdo]
        self._set_layout(j, rp, tp)
        lim = torque_limit(node, j + 1 + self.joint_offset, self.own_max_torques_Nm[j], found)
        if lim.refused is not None:  # before NMT start: the caller stops the bring-up with this line
            raise CommissioningError(lim.refused)
        if lim.warning is not None:
            self.limit_warnings.append(lim.warning)
        self.scalings[j] = found.scaling
        self.max_torques_Nm[j], self.limit_source[j] = lim.limit_Nm, CLAMP_DRIVE if lim.from_drive else CLAMP_MASTER
        self._rescale()

    def _set_layout(self, j: int, rpdos: list[tuple[int, int, PdoCodec]], tpdos: list[tuple[int, int, PdoCodec]]) -> None:
        for cob in [c for c, entry in self._tpdo_in.items() if entry[0] == j]:
            del self._tpdo_in[cob]
        for number, cob, codec in tpdos:
            index = {key: i for i, key in enumerate(codec.objects)}
            self._tpdo_in[cob] = (j, f"TPDO{number}", codec.length, codec.codec.unpack, index.get((0x6064, 0)),
                                  index.get((0x606C, 0)), index.get((0x6041, 0)), index.get((0x6077, 0)),
                                  index.get((0x603F, 0)), index.get((0x6061, 0)))
        out = []
        for number, cob, codec in rpdos:
            objects = codec.objects
            if (0x6040, 0) not in objects and (0x6071, 0) not in objects:
                continue  # an RPDO the cyclic command does not use
            template = [MODE_CST if key == (0x6060, 0) else 0 for key in objects]
            cw_i = objects.index((0x6040, 0)) if (0x6040, 0) in objects else None
            tq_i = objects.index((0x6071, 0)) if (0x6071, 0) in objects else None
            simple = objects == ((0x6040, 0), (0x6071, 0))  # today's RPDO1: one pack call, no template
            out.append((f"RPDO{number}", cob, codec.codec.pack, simple, template, cw_i, tq_i))
        self._rpdo_out[j] = tuple(out)

    def rebooted(self, j: int) -> None:
        """Drive ``j`` reset itself: what the master knew of it is gone (its state, its
        feedback), and it gets no RPDO until it is commissioned again (`configure`)."""
        self.states[j] = None
        self.fresh[j] = False
        self._rpdo_out[j] = ()

    def take_left_operational(self) -> list[int]:
        """The joints whose heartbeat reported leaving operational since the last call."""
        out, self.left_operational = self.left_operational, []
        return out

    def take_bootups(self) -> list[tuple[float, int]]:
        """The boot-ups received since the last call, as (receipt time, joint)."""
        out, self.bootups = self.bootups, []
        return out

    def _rescale(self) -> None:
        self._rad_per_count = [sc.rad_per_count for sc in self.scalings]
        self._zero_rad = [sc.zero_rad for sc in self.scalings]  # the joint's zero (0x607C or zero_counts)
        self._radps_per_raw = [sc.radps_per_raw for sc in self.scalings]  # the 0x60A9 unit, 0x607E sign
        self._to_permille = [sc.torque_to_permille for sc in self.scalings]
        self._to_Nm = [sc.permille_to_torque for sc in self.scalings]
        self.scaling = self.scalings[0]
        self.max_torque_Nm = self.max_torques_Nm[0]

    @property
    def listener(self) -> can.Listener | None:
        """Where every frame sent and received goes (bus.log): a python-can Listener; one with
        ``log(t, id, data, is_rx, channel)`` (`canarm.run.buslog.BusLog`) gets the frames of a
        raw bus that way, without a message object."""
        return self._listener

    @listener.setter
    def listener(self, listener: can.Listener | None) -> None:
        self._listener = listener
        self._log_raw = getattr(listener, "log", None) if self._send_raw is not None else None

    # ------------------------------------------------------------------ sending
    def _send(self, kind: str, arbitration_id: int, data: bytes, timestamp: float) -> None:
        raw = self._send_raw
        if raw is not None:
            raw(arbitration_id, data, timestamp, self.channel_name)
            msg = None
        else:
            msg = Frame.standard(arbitration_id, data, timestamp, self.channel_name)
            self.bus.send(msg)
        if self.foreign.loopback:
            self.foreign.sent(arbitration_id, data)
        self.sent += 1
        key = (kind, len(data))
        self._tx[key] = self._tx.get(key, 0) + 1
        if self._listener is not None:
            if msg is None:
                if self._log_raw is not None:
                    self._log_raw(timestamp, arbitration_id, data, False, self.channel_name)
                    return
                msg = Frame.standard(arbitration_id, data, timestamp, self.channel_name)
            self._listener.on_message_received(msg)

    def send_sync(self, timestamp: float) -> int:
        """Start a cycle: SYNC with the next counter (1…240), and the master's heartbeat when it
        is due; feedback becomes stale."""
        self.sync_counter = next_sync_counter(self.sync_counter)
        self.fresh = [False] * len(self.nodes)
        self._send("SYNC", Function.SYNC, self._sync_payload(self.sync_counter), timestamp)
        if self.heartbeat_period_s > 0.0 and timestamp >= self._next_heartbeat_s - 1e-9:
            self.heartbeat(timestamp)
        return self.sync_counter

    @property
    def counted_sync(self) -> bool:
        """Whether SYNC carries the counter (1 byte; the drives' 0x1019 = 240) or nothing (0 bytes,
        0x1019 = 0, as python-canopen and Lely send it by default)."""
        return self._sync_payload is encode_sync

    @counted_sync.setter
    def counted_sync(self, on: bool) -> None:
        self._sync_payload = encode_sync if on else _no_counter

    def clamp_torque(self, torque_Nm: float, j: int = 0) -> int:
        """Saturate at joint ``j``'s limit in force and quantize to the wire's per mille; a
        clamped torque sets ``clamped[j]`` to the limit that clamped it."""
        t = self.max_torques_Nm[j]
        if torque_Nm != torque_Nm:  # NaN: never put it on the wire
            torque_Nm = 0.0
        if torque_Nm > t or torque_Nm < -t:
            self._clamp(j, torque_Nm)
            torque_Nm = t if torque_Nm > t else -t
        return self._to_permille[j](torque_Nm)

    def _clamp(self, j: int, torque_Nm: float) -> None:
        """A clamped cycle of joint ``j`` (rare: off the common path of `clamp_torque`)."""
        self.clamped[j] = self.limit_source[j]
        self.clamped_any = True
        if abs(torque_Nm) > self.peak_clamped_Nm[j]:
            self.peak_clamped_Nm[j] = abs(torque_Nm)
            self.peak_clamped_s[j] = self.now_s

    def write(self, torques_Nm: Sequence[float], controlwords: Sequence[int], timestamp: float) -> list[int]:
        """The command RPDO(s) of every joint; returns the raw per-mille torques actually sent."""
        if self.clamped_any:  # the last write clamped: this one starts clean
            self.clamped = [CLAMP_NONE] * len(self.nodes)
            self.clamped_any = False
        raws = [self.clamp_torque(t, j) for j, t in enumerate(torques_Nm)]
        send = self._send
        for layout, cw, raw in zip(self._rpdo_out, controlwords, raws):
            for kind, cob, pack, simple, template, cw_i, tq_i in layout:
                if simple:
                    data = pack(cw, raw)
                else:
                    values = list(template)
                    if cw_i is not None:
                        values[cw_i] = cw
                    if tq_i is not None:
                        values[tq_i] = raw
                    data = pack(*values)
                send(kind, cob, data, timestamp)
        self.last_controlwords = list(controlwords)
        return raws

    def torques_Nm(self, raws: Sequence[int]) -> list[float]:
        """Per-mille torques in N·m, each with its drive's rated torque."""
        return [f(x) for f, x in zip(self._to_Nm, raws)]

    def send_sdo(self, j: int, data: bytes, timestamp: float) -> None:
        """An SDO request to drive ``j`` (0x600 + n)."""
        self._send("SDO", SDO_RX_BASE + self.nodes[j], data, timestamp)

    def heartbeat(self, timestamp: float) -> None:
        """The master's own heartbeat (0x700 + its node id), every ``heartbeat_period_s`` (sent
        with the SYNC that is due; a runner may also call it between SYNCs)."""
        period = self.heartbeat_period_s
        if period > 0.0 and timestamp >= self._next_heartbeat_s - 1e-9:
            self._send("HEARTBEAT", 0x700 + self.master_node, bytes([NmtState.OPERATIONAL]), timestamp)
            self._next_heartbeat_s = timestamp + period

    def send_nmt(self, command: NmtCommand, timestamp: float, node: int = 0) -> None:
        """NMT node control (node 0: every node)."""
        self._send("NMT", Function.NMT, encode_nmt(Nmt(command, node)), timestamp)

    # ------------------------------------------------------------------ receiving
    def handle(self, msg: can.Message) -> None:
        """One received frame."""
        if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
            self._not_canopen(msg)
            return
        self._receive(msg.arbitration_id, msg.data, 0.0, None, msg)

    def _receive(self, cid: int, data: bytes, timestamp: float, channel: object, msg: can.Message | None) -> None:
        """A received frame that is not an error frame: ``msg`` itself (``timestamp`` and
        ``channel`` unused), or (id, data, time) from a raw bus's inbox (``msg`` None;
        ``channel`` the sender's)."""
        entry = self._tpdo_in.get(cid)
        try:
            if entry is not None:
                j, kind, length, unpack, pos_i, vel_i, sw_i, tq_i, err_i, mode_i = entry
                if len(data) != length:
                    raise FrameLengthError(f"{kind} of node {self.nodes[j]}: expected {length} data bytes, "
                                              f"got {len(data)}")
                values = unpack(data)
                if pos_i is not None:
                    self.position_counts[j] = values[pos_i]
                    self.fresh[j] = True
                if vel_i is not None:
                    self.velocity_raw[j] = values[vel_i]
                if sw_i is not None:
                    sw = values[sw_i]
                    self.states[j] = state_from_statusword(sw)
                    self.statuswords[j] += 1
                    if sw & SW_INTERNAL_LIMIT_ACTIVE:
                        self._limit_active(j)
                if tq_i is not None:
                    self.torque_actual_raw[j] = values[tq_i]
                if err_i is not None:
                    self.error_codes[j] = values[err_i]
                if mode_i is not None:
                    self.mode_display[j] = values[mode_i]
            elif cid in self._joint_of_sdo:
                j = self._joint_of_sdo[cid]
                if self.sdo_listening[j]:  # an answer nobody waits for is only counted
                    self.sdo_inbox[j].append(bytes(data))
                kind = "SDO"
            elif cid in self._joint_of_heartbeat:
                j = self._joint_of_heartbeat[cid]
                hb = decode_heartbeat(self.nodes[j], data)
                self.heartbeat_s[j] = self.now_s
                if self.nmt_states[j] is _NMT_OPERATIONAL and hb.state in _NOT_OPERATIONAL:
                    # left operational by itself (0x1029 error behaviour) or by another's NMT:
                    # no RPDO reaches it now (the supervisor stops, the recovery restarts it)
                    self.left_operational.append(j)
                self.nmt_states[j] = hb.state
                if hb.state is NmtState.BOOTUP:
                    self.booted[j] = True
                    self.bootups.append((self.now_s, j))
                kind = "HEARTBEAT"
            elif cid in self._joint_of_emcy:
                j = self._joint_of_emcy[cid]
                self.emcy.append((self.now_s, j, decode_emcy(self.nodes[j], data)))
                kind = "EMCY"
            elif cid in self.foreign.own_ids:
                if not self.foreign.received(cid, data):
                    return  # our own frame, looped back: neither counted nor logged again
                kind = "foreign"
            else:
                kind = "other"
        except ProtocolError as exc:
            # Counted and kept out of the loop; the drive-safety work turns it into events.
            self.rx_errors[type(exc).__name__] += 1
            kind = "invalid"
        key = (kind, len(data))
        self._rx[key] = self._rx.get(key, 0) + 1
        if self._listener is not None:
            if msg is None:
                if self.channel_name is not None:
                    channel = self.channel_name
                if self._log_raw is not None:
                    self._log_raw(timestamp, cid, data, True, channel)
                    return
                msg = Frame.standard(cid, data, timestamp, channel, True)
            else:
                if self.channel_name is not None:
                    msg.channel = self.channel_name
                msg.is_rx = True  # a lockstep bus hands over the sender's frame as it was sent
            self._listener.on_message_received(msg)

    def _not_canopen(self, msg: can.Message) -> None:
        """An error frame, or a frame no CANopen service uses: CANopen is 11-bit with data
        (CiA 301), so a 29-bit id 0x702 is no boot-up and an RTR to 0x181 no TPDO1 (CANopenNode's
        receive filters match IDE and RTR too).  Counted by kind and logged, never handled."""
        if msg.is_error_frame:
            self.error_frames += 1
            key = ("error_frame", 0)
        else:
            kind = "extended" if msg.is_extended_id else "remote"
            self.ignored[kind] += 1
            key = (kind, len(msg.data))
        self._rx[key] = self._rx.get(key, 0) + 1
        if self.listener is not None:
            if self.channel_name is not None:
                msg.channel = self.channel_name
            self.listener.on_message_received(msg)

    def _limit_active(self, j: int) -> None:
        self.limit_active[j] += 1
        if self.limit_active_first_s[j] is None:
            self.limit_active_first_s[j] = self.now_s

    @property
    def tx(self) -> Counter:
        """Frames sent, by (kind, data length)."""
        return Counter(self._tx)

    @property
    def rx(self) -> Counter:
        """Frames received, by (kind, data length)."""
        return Counter(self._rx)

    def poll(self, timeout_s: float = 0.0, count: int | None = None) -> int:
        """Handle every frame already received (waiting up to ``timeout_s`` for the first), or
        exactly ``count`` frames when the caller knows how many are waiting (lockstep)."""
        inbox = self._inbox
        if inbox is not None:  # a raw bus: its inbox read in place
            return self._poll_inbox(inbox, count)
        n = 0
        recv = self.bus.recv
        handle = self.handle
        if count is not None:
            while n < count and (msg := recv(0.0)) is not None:
                handle(msg)
                n += 1
            return n
        msg = recv(timeout_s)
        while msg is not None:
            handle(msg)
            n += 1
            msg = recv(0.0)
        return n

    def _poll_inbox(self, inbox: "Inbox", count: int | None) -> int:  # noqa: F821 - canarm.run.lockbus
        head, tail = inbox.head, inbox.tail
        if count is not None and count < tail - head:
            tail = head + count
        ts, ids, datas, channels, frames = inbox.t, inbox.ids, inbox.data, inbox.channels, inbox.frames
        receive = self._receive
        for i in range(head, tail):
            msg = frames[i]
            if msg is None:
                receive(ids[i], datas[i], ts[i], channels[i], None)
            else:
                frames[i] = None
                self.handle(msg)
        if tail == inbox.tail:
            inbox.clear()
        else:
            inbox.head = tail
        return tail - head

    def read(self) -> JointState:
        """The latest feedback, in rad and rad/s."""
        if len(self.nodes) == 2:  # the paper's arm: no list comprehensions for two values
            (c1, c2), (p1, p2), (z1, z2) = self.position_counts, self._rad_per_count, self._zero_rad
            (v1, v2), (w1, w2) = self.velocity_raw, self._radps_per_raw
            return JointState([c1 * p1 - z1, c2 * p2 - z2], [v1 * w1, v2 * w2])
        return JointState([c * p - z for c, p, z in zip(self.position_counts, self._rad_per_count, self._zero_rad)],
                          [v * w for v, w in zip(self.velocity_raw, self._radps_per_raw)])

    def frame_counts(self) -> dict[str, int]:
        """Frames seen on the bus (sent and received), by kind."""
        out: Counter = Counter()
        for (kind, _), n in (self.tx + self.rx).items():
            out[kind] += n
        return dict(out)

    @property
    def all_fresh(self) -> bool:
        return all(self.fresh)

    # ------------------------------------------------------------------ CiA 402
    def enable_controlwords(self) -> list[int]:
        """The next controlword of the enable sequence for each drive (unknown state: Shutdown).

        A drive in Fault gets a fault reset, which acts on the rising edge of bit 7: the word
        alternates 0x0080 / 0x0000 until the drive leaves Fault."""
        out = []
        for st, last in zip(self.states, self.last_controlwords):
            if st is PowerState.FAULT:
                out.append(0 if last & ControlCommand.FAULT_RESET else ControlCommand.FAULT_RESET)
            else:
                out.append(ENABLE_SEQUENCE.get(st, ControlCommand.SHUTDOWN) if st is not None else ControlCommand.SHUTDOWN)
        return out

    @property
    def all_enabled(self) -> bool:
        return all(s is PowerState.OPERATION_ENABLED for s in self.states)
