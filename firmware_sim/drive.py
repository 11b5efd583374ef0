"""The drives' firmware: one CANopen / CiA 402 node per joint, moving one simulated arm.

Each drive serves its object dictionary (``protocol.od``) over SDO (0x600 + n in, 0x580 + n
out, in pre-operational and operational) and behaves by it: its PDOs follow their mapping and
communication parameters (``firmware_sim.comm``), its heartbeat 0x1017, its consumer
heartbeat 0x1016, its SYNC period 0x1006, its scaling 0x6076 / 0x608F / 0x6072, its reaction
codes 0x605A / 0x605E / 0x6007 / 0x1029, and its mode of operation: torque only while 0x6061
(which follows 0x6060 within one cycle) is 10, cyclic synchronous torque.

Cyclic synchronous torque semantics, as a CST drive implements them: a synchronous RPDO
received between two SYNCs is only buffered (one buffer per RPDO, the last frame of each);
on SYNC the drive

1. advances the arm over the time since it last did so, under the torque that was active
   (plus the paper's random perturbation at the actuator output),
2. applies every buffered RPDO in RPDO order (and a controlword written by SDO since, where a
   synchronous RPDO carries it) and makes the target torque 0x6071 active (rate-limited,
   saturated to 0x6072 with statusword bit 11; zero unless the power stage is on),
3. checks its position and velocity limits, samples the encoder and sends its TPDOs (by
   their transmission types; by default TPDO1 every SYNC and TPDO2 every N-th SYNC or when
   its statusword changed).

A torque command therefore acts from the SYNC after the one whose feedback it answers: the
one-period transport delay of any SYNC-driven CAN servo.

Around that cycle sits what a trusted drive does on its own (`tick`, called often with the
current time): the NMT state (boot-up, pre-operational, operational, stopped; PDOs only in
operational), the heartbeat producer, each RPDO's own deadline (0x14xx:05: no valid frame of
that RPDO for that long → fault, EMCY 0x8250), the SYNC watchdog of each node's own SYNC
(0x1005, 0x1019; no SYNC for 1.5 x 0x1006 → fault, in pre-operational too), the
consumer heartbeat (the master's heartbeat lost → EMCY 0x8130 and the 0x6007 reaction), the
SDO server's timeout, event-driven TPDOs, EMCY frames for every fault and for
malformed frames, and the quick-stop and fault reactions (torque off, or a torque ramp then
off).  A joint whose power stage is off is held by its holding brake.

One node's state and its SYNC step (`Drive`, `DriveConfig`) live in `firmware_sim.axis`.

One module on purpose, about 820 lines: the simulator of all nodes on their buses, its frame
dispatch and the CiA 301 services around the cycle (NMT edges, EMCY and the error objects),
which share the per-bus tables and each node's state; one node's state is in
`firmware_sim.axis`.  How the drive behaves as a CiA 301 / 402 device, item by item with its
CANopenNode or CiA source, is docs/canopen-behaviour.md.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Protocol, Sequence

import numpy as np

from protocol.cia402 import MODE_CST, SW_DRIVE_FOLLOWS_COMMAND, SW_INTERNAL_LIMIT_ACTIVE, ErrorCode, PowerState
from protocol.emcy import Emcy, encode_emcy
from protocol.errors import ProtocolError
from protocol.frames import Function, cob_id
from protocol.heartbeat import Heartbeat, encode_heartbeat
from protocol.nmt import Nmt, NmtCommand, NmtState, decode_nmt
from protocol.od import DriveDefaults
from protocol.scaling import DriveScaling
from protocol.sdo import SDO_RX_BASE, SDO_TX_BASE

from .axis import (ABORT_DISABLE_VOLTAGE, ABORT_FAULT, ABORT_QUICK_STOP, ER_COMMUNICATION, ER_GENERIC, ER_PROFILE,
                   ERROR_BEHAVIOUR, POWERED, Drive, DriveConfig)
from .cia402 import _STATUSWORD, PowerStateMachine
from .comm import ERROR_CODE, MODE, MODE_DISPLAY, POSITION, STATUSWORD, TORQUE_ACTUAL, VELOCITY, RpdoSlot
from .plant import ArmPlant
from .watchdog import WatchdogPolicy

_OPERATIONAL = NmtState.OPERATIONAL  # read every cycle: one global instead of an attribute chain
_PRE_OPERATIONAL = NmtState.PRE_OPERATIONAL
_STOPPED = NmtState.STOPPED
#: the states in which a node sends EMCY (CANopenNode CO_EM_process: pre-operational or operational)
_EMCY_STATES = (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL)
#: objects an RPDO may carry that an SDO write applies as that RPDO would
_RPDO_OBJECTS = frozenset({0x6040, 0x6060, 0x6071})
#: device-profile objects that rescale or re-time the drive (with the whole 0x1000 area)
_RESCALING = frozenset({0x6072, 0x6076, 0x608F})


class FirmwareSimError(Exception):
    """Root of the simulator's errors."""


class ParameterEvent(Protocol):
    """A change of one true parameter of the arm at plant time ``t_s`` (scenario ``plant.events``)."""

    @property
    def t_s(self) -> float: ...
    @property
    def parameter(self) -> str: ...
    @property
    def value(self) -> float: ...


@dataclasses.dataclass
class _SyncGroup:
    """The drives of one bus that take one SYNC COB-ID (0x1005) with one SYNC length (0x1019
    = 0: no data byte, else one): a SYNC is per node in CiA 301, and each group runs its own
    cycle at that SYNC (``count``: its SYNCs, for the TPDOs' every-n-th)."""

    drives: list[Drive]
    joints: list[int]
    length: int  # 0 or 1 data byte
    count: int = 0
    error: bool = False  # a SYNC of the wrong length came last: a good one clears its EMCY


class DriveSimulator:
    """The drives of one arm: the hardware side of the simulated machine.

    ``send(arbitration_id, data, timestamp)`` is the only way frames leave (the runner wires
    it to a python-can bus); ``handle(arbitration_id, data, timestamp)`` is the receive path,
    and ``tick(t_s)`` the drives' own clock (heartbeat, watchdogs).  Every fault and reaction
    is appended to ``events`` as ``{t_s, source: "drive", node, kind, detail}``.
    """

    def __init__(
        self,
        plant: ArmPlant,
        nodes: Sequence[int],
        scaling: DriveScaling,
        config: DriveConfig,
        period_s: float,
        tpdo2_every: int,
        torque_noise_Nm: float,
        seed: int,
        parameter_events: Sequence[ParameterEvent] = (),
        send: Callable[[int, bytes, float], None] | None = None,
        defaults: DriveDefaults | None = None,
        buses: Sequence[Sequence[int]] | None = None,
        max_torque_Nm: Sequence[float] | None = None,
    ) -> None:
        """``defaults``: the dictionary's power-on values (the scenario's ``drive.*``); by
        default derived from ``scaling``, ``config``, ``period_s`` and ``tpdo2_every``.
        ``buses``: the node ids on each CAN bus (default: all on one).  Each bus has its own
        SYNC: a bus's SYNC latches and samples that bus's drives; the arm advances once per
        cycle time, at the first SYNC of it.  ``max_torque_Nm``: per joint, its drive's max
        torque (0x6072; default: the config's on every joint)."""
        self.plant = plant
        self.config = config
        if defaults is None:
            defaults = DriveDefaults(
                rated_torque_mNm=round(scaling.rated_torque_Nm * 1000),
                encoder_increments=scaling.counts_per_rev,
                max_torque_permille=min(0x7FFF, math.floor(config.max_torque_Nm / scaling.torque_step_Nm + 1e-9)),
                heartbeat_ms=round(config.heartbeat_period_s * 1000),
                interpolation_period_us=round(period_s * 1e6),
                tpdo2_every=tpdo2_every,
                quick_stop_option=2 if config.quick_stop_reaction == "ramp" else 0,
                fault_reaction_option=2 if config.fault_reaction == "ramp" else 0,
            )
        self.defaults = defaults
        per_joint = [defaults] * len(nodes) if max_torque_Nm is None else [
            dataclasses.replace(defaults, max_torque_permille=min(0x7FFF, math.floor(t / scaling.torque_step_Nm + 1e-9)))
            for t in max_torque_Nm]
        self.drives = [Drive(n, scaling, config, d) for n, d in zip(nodes, per_joint)]
        self.scaling = scaling
        self.period_s = period_s
        self.tpdo2_every = tpdo2_every
        self.torque_noise_Nm = torque_noise_Nm
        self.send = send
        self.parameter_events = sorted(parameter_events, key=lambda e: e.t_s)
        self._next_parameter_event = 0
        self.applied_events: list[dict] = []
        self.events: list[dict] = []
        self.watchdog = WatchdogPolicy(config.watchdogs, self.events)
        self.sync_count = 0
        self.last_sync_counter: int | None = None
        self.last_sync_s: float | None = None
        self.t_phys_s: float | None = None  # time up to which the arm has been integrated
        self.rx_errors = 0
        self.rx_error_frames = 0
        self.sdo_requests = 0
        self.started = False
        # Noise in blocks: one numpy call per 4096 periods instead of one per period.
        self._rng = np.random.default_rng(seed)
        self._noise_block: list[list[float]] = []
        self._noise_i = 0
        self._noise = [0.0] * len(self.drives)
        self._by_node = {d.node: d for d in self.drives}
        self._has_limits = config.max_velocity_radps is not None or any(x is not None for x in config.position_limits_rad)
        for d in self.drives:
            d.comm.on_change = lambda index, sub, d=d: self._changed(d, index, sub)
            d.comm.objects.on_read = lambda d=d: self._refresh(d)
            d.power.on_fault_reset = lambda d=d: self._fault_reset(d)
        self._now = 0.0  # the time of the frame being handled (an SDO write or RPDO acting at once)
        # Several buses: which drives each bus carries (precomputed: this runs per SYNC).
        bus_nodes = [list(b) for b in buses] if buses else [list(nodes)]
        self._bus_of_node = {n: b for b, ns in enumerate(bus_nodes) for n in ns}
        self._bus_joints = [[j for j, d in enumerate(self.drives) if self._bus_of_node[d.node] == b]
                            for b in range(len(bus_nodes))]
        self._bus_drives = [[self.drives[j] for j in js] for js in self._bus_joints]
        self._sync_groups: dict[tuple[int, int, int], _SyncGroup] = {}
        self._route()
        self._sends: list[Callable[[int, bytes, float], None] | None] = [None] * len(bus_nodes)
        self._last_cycle_s: float | None = None  # time of the last SYNC that started a cycle
        self._previous_cycle_s: float | None = None

    def attach(self, bus: int, send: Callable[[int, bytes, float], None]) -> None:
        """The send function of bus ``bus`` (several buses: frames go out on their node's bus)."""
        self._sends[bus] = send
        self.send = send if len(self._sends) == 1 else self._send_on_node_bus

    def _send_on_node_bus(self, arbitration_id: int, data: bytes, timestamp: float) -> None:
        send = self._sends[self._bus_of_node.get(arbitration_id & 0x7F, 0)]  # drive frames carry their node id
        if send is not None:
            send(arbitration_id, data, timestamp)

    def _route(self) -> None:
        """The receive table from every drive's dictionary in force: RPDO COB-IDs to (drive,
        slot), SDO requests to drives, the master heartbeats each drive consumes."""
        # a PDO is a broadcast: every drive whose valid RPDO has this COB-ID receives it
        by_rpdo: dict[int, list[tuple[Drive, RpdoSlot]]] = {}
        self._by_sdo = {SDO_RX_BASE + d.node: d for d in self.drives}
        self._consumers: dict[int, list[Drive]] = {}
        for d in self.drives:
            for cob, slot in d.comm.rpdos.items():
                by_rpdo.setdefault(cob, []).append((d, slot))
            if d.comm.consumer is not None:
                self._consumers.setdefault(0x700 + d.comm.consumer[0], []).append(d)
        self._by_rpdo = {cob: tuple(route) for cob, route in by_rpdo.items()}
        # SYNC by each node's own 0x1005 and 0x1019 (CiA 301: per node, not per bus or module):
        # COB-ID -> per bus -> its groups; a group keeps its SYNC count across a re-route
        old = self._sync_groups
        groups: dict[tuple[int, int, int], _SyncGroup] = {}
        for b, drives in enumerate(self._bus_drives):
            for j, d in zip(self._bus_joints[b], drives):
                key = (d.comm.sync_cob_id, b, 1 if d.comm.sync_counter_overflow else 0)
                g = groups.get(key)
                if g is None:
                    prev = old.get(key)
                    g = groups[key] = _SyncGroup([], [], key[2], prev.count if prev is not None else 0)
                g.drives.append(d)
                g.joints.append(j)
                if ErrorCode.SYNC_LENGTH in d.errors:
                    g.error = True  # a new 0x1019 moved it here: the next good SYNC clears it
        self._sync_groups = groups
        syncs: dict[int, list[list[_SyncGroup]]] = {}
        for (cob, b, _), g in groups.items():
            syncs.setdefault(cob, [[] for _ in self._bus_drives])[b].append(g)
        self._syncs = syncs
        self._event_tpdos = any(t.transmission >= 254 for d in self.drives for t in d.comm.tpdos)

    def _changed(self, d: Drive, index: int, sub: int) -> None:
        """An SDO write was accepted: the drive follows its dictionary from now on."""
        if index in _RPDO_OBJECTS:
            self._written_as_rpdo(d, index)
            return
        if index >= 0x2000 and index not in _RESCALING:
            return  # a reaction code, the controlword's neighbours: read when they act
        self._route()
        d.rescale()
        if index == 0x1017:
            # a new producer time sends a heartbeat at once and restarts the timer from it
            # (CANopenNode OD_write_1017 zeroes HBproducerTimer; CO_NMT_process then sends)
            if d.heartbeat_s > 0.0:
                self._heartbeat(d, self._now)
            d.next_heartbeat_s = self._now + d.heartbeat_s
        if index == 0x1016:
            d.master_heartbeat_s = None  # re-armed by the next heartbeat

    def _written_as_rpdo(self, d: Drive, index: int) -> None:
        """An SDO write of 0x6040, 0x6060 or 0x6071 acts at once, in every NMT state and
        whatever RPDO maps the object: CANopenNode's SDO server writes the OD variable at once
        and the CiA 402 application reads it in its next pass; an RPDO that carries the object
        writes it again when it is processed (a synchronous one at the next SYNC), so the
        later RPDO wins.  A target torque is read at the next SYNC in every case: cyclic
        synchronous torque acts on SYNC."""
        d.apply_sdo(index)

    def _refresh(self, d: Drive) -> None:
        """The process values of drive ``d`` as a TPDO built now would carry them (before an
        SDO read of one: the cycle writes them only when it builds a TPDO)."""
        j = self.drives.index(d)
        q, qd = self.plant.position, self.plant.velocity
        self._process_values(d, float(q[j]), float(qd[j]))

    def _process_values(self, d: Drive, x: float, v: float) -> None:
        values = d.values
        sc = d.scaling
        # A multi-turn counter wraps at i32, as an encoder's does; velocity saturates.
        values[POSITION] = sc.rad_to_counts_wrapping(x)
        state = d.power.state
        # a joint whose power stage is off is held by its brake: it stands still, whatever
        # velocity the arm's initial state carries for the moment it is released
        values[VELOCITY] = sc.radps_to_velocity_saturating(v) if state in POWERED else 0
        sw = _STATUSWORD[state]
        if values[MODE_DISPLAY] != MODE_CST:
            sw &= ~SW_DRIVE_FOLLOWS_COMMAND  # the cyclic target torque is not followed
        if d.limited:
            sw |= SW_INTERNAL_LIMIT_ACTIVE  # CiA 402 bit 11: the torque is clamped to 0x6072
        values[STATUSWORD] = sw
        values[TORQUE_ACTUAL] = d.active_torque_raw
        values[ERROR_CODE] = d.error_code

    # ------------------------------------------------------------------ helpers
    def _event(self, t_s: float, node: int | None, kind: str, detail: str) -> None:
        self.events.append({"t_s": t_s, "source": "drive", "node": node, "kind": kind, "detail": detail})

    def _emcy(self, d: Drive, code: int, register: int, t_s: float) -> None:
        """Error ``code`` of drive ``d`` is active: 0x1001 from every active error with bit 0
        (generic) set (CiA 301 7.5.2.2), the error at the top of 0x1003, and an EMCY."""
        d.errors[code] = register | ER_GENERIC
        self._send_emcy(d, code, t_s)
        values = d.comm.values
        n = min(8, int(values[(0x1003, 0)]) + 1)  # newest at sub 1 (CiA 301 7.5.2.4)
        for i in range(n, 1, -1):
            values[(0x1003, i)] = values[(0x1003, i - 1)]
        values[(0x1003, 1)] = code | values[(0x1001, 0)] << 16  # type: ignore[operator]
        values[(0x1003, 0)] = n

    def _clear_error(self, d: Drive, code: int, t_s: float) -> None:
        """Error ``code`` of drive ``d`` is gone: 0x1001 from the errors still active, and the
        error-reset EMCY 0x0000 (CANopenNode ``CO_error`` with setError false)."""
        if d.errors.pop(code, None) is not None:
            self._send_emcy(d, ErrorCode.NO_ERROR, t_s)

    def _send_emcy(self, d: Drive, code: int, t_s: float) -> None:
        register = 0
        for bits in d.errors.values():
            register |= bits
        d.comm.values[(0x1001, 0)] = register
        cob = d.comm.emcy_cob_id
        # EMCY only in pre-operational and operational (CANopenNode CO_EM_process), not in
        # STOPPED, and not with the producer disabled (0x1014 bit 31)
        if self.send is not None and cob is not None and d.nmt in _EMCY_STATES:
            self.send(cob, encode_emcy(Emcy(d.node, code, register, bytes(5))), t_s)

    def _fault_reset(self, d: Drive) -> None:
        """Transition 15: the fault is acknowledged; its error is no longer active."""
        self._clear_error(d, d.error_code, self._now)

    def _heartbeat(self, d: Drive, t_s: float) -> None:
        if self.send is not None:
            self.send(cob_id(Function.HEARTBEAT, d.node), encode_heartbeat(Heartbeat(d.node, d.nmt)), t_s)

    def fault(self, d: Drive, code: int, register: int, t_s: float, detail: str) -> None:
        """A fault of drive ``d`` at ``t_s``: EMCY, fault reaction, torque off or ramped."""
        if d.power.state in (PowerState.FAULT, PowerState.FAULT_REACTION_ACTIVE):
            return  # latched: the first fault stays the reported one until a fault reset
        self.advance_to(t_s)  # the arm felt the old torque up to now, not one instant more
        d.error_code, d.error_register = code, register | ER_GENERIC
        d.power.state = PowerState.FAULT_REACTION_ACTIVE
        d.comm.values[(0x603F, 0)] = code
        if not d.comm.values[(0x605E, 0)]:
            d.ramp(0.0)  # fault reaction "disable drive function": torque off at once, state → Fault
        self._event(t_s, d.node, "drive_fault", f"{ErrorCode(code).name} (0x{code:04X}): {detail}")
        self._emcy(d, code, register | ER_GENERIC, t_s)

    # ------------------------------------------------------------------ NMT
    def start(self, t_s: float) -> None:
        """Power-up: every node sends its boot-up message and enters pre-operational."""
        self.started = True
        for d in self.drives:
            self._boot(d, t_s)

    def _boot(self, d: Drive, t_s: float) -> None:
        d.nmt = NmtState.BOOTUP
        self._heartbeat(d, t_s)
        d.nmt = NmtState.PRE_OPERATIONAL
        d.next_heartbeat_s = t_s + d.comm.heartbeat_s
        d.master_heartbeat_s = None
        d.last_sync_s = None  # the SYNC watchdog is armed by the first SYNC (CO_SYNC_init)
        self._event(t_s, d.node, "nmt_boot", "boot-up, pre-operational")

    def abort_connection(self, d: Drive, t_s: float, detail: str) -> None:
        """CiA 402 0x6007: what a powered drive does when its connection to the master is lost."""
        if not d.powered:
            return
        option = d.comm.values[(0x6007, 0)]
        if option == ABORT_FAULT:
            self.fault(d, ErrorCode.COMMUNICATION, ER_COMMUNICATION, t_s, detail)
        elif option == ABORT_DISABLE_VOLTAGE:
            self.advance_to(t_s)
            d.power.state = PowerState.SWITCH_ON_DISABLED
            d.set_torque_raw(0)
            self._event(t_s, d.node, "abort_connection", f"{detail}: disable voltage (0x6007 = 2)")
        elif option == ABORT_QUICK_STOP and d.power.state is PowerState.OPERATION_ENABLED:
            self.advance_to(t_s)
            d.power.state = PowerState.QUICK_STOP_ACTIVE
            self._event(t_s, d.node, "abort_connection", f"{detail}: quick stop (0x6007 = 3)")

    def _communication_error(self, d: Drive, t_s: float) -> None:
        """CiA 301 0x1029:1: the NMT state a communication error leads to (1: no change)."""
        target = ERROR_BEHAVIOUR.get(d.comm.values[(0x1029, 1)])  # type: ignore[arg-type]
        if target is not None and d.nmt is NmtState.OPERATIONAL:
            d.nmt = target
            d.pending.clear()  # no RPDO is processed outside operational (CO_RPDO_process)
            self._event(t_s, d.node, "nmt_state", f"OPERATIONAL -> {target.name} (0x1029 error behaviour)")
            if target is NmtState.STOPPED:
                d.sdo.reset()
                d.master_heartbeat_s = None
            if d.heartbeat_s > 0.0:  # a heartbeat on the state change, as _state_changed
                self._heartbeat(d, t_s)
                d.next_heartbeat_s = t_s + d.heartbeat_s

    def _nmt(self, msg: Nmt, t_s: float, bus: int = 0) -> None:
        on_bus = self._bus_drives[bus]  # NMT addresses the nodes of its bus
        targets = on_bus if msg.node == 0 else [d for d in on_bus if d.node == msg.node]
        for d in targets:
            before = d.nmt
            # CiA 402 (IEC 61800-7-201, 0x6007 abort connection option code): the reaction
            # is for bus-off, heartbeat or life guarding lost, "NMT stopped state entered",
            # reset application and reset communication -- not for entering pre-operational
            # (the power stage keeps doing what its controlword says; no RPDO updates it)
            if msg.command is NmtCommand.STOP or msg.command is NmtCommand.RESET_COMMUNICATION:
                if d.powered and before is not NmtState.STOPPED:
                    self.abort_connection(d, t_s, f"NMT {msg.command.name.lower().replace('_', ' ')} while powered")
            if msg.command is NmtCommand.START:
                d.nmt = NmtState.OPERATIONAL
                if before is not NmtState.OPERATIONAL:
                    d.comm.restart()
            elif msg.command is NmtCommand.STOP:
                d.nmt = NmtState.STOPPED
                d.pending.clear()  # CO_RPDO_process clears the receive buffers outside operational
                d.sdo.reset()  # no abort frame: nothing but the heartbeat leaves a stopped node
                d.master_heartbeat_s = None  # the consumer heartbeat is not watched in STOPPED
            elif msg.command is NmtCommand.ENTER_PRE_OPERATIONAL:
                d.nmt = NmtState.PRE_OPERATIONAL
                d.pending.clear()
            else:  # reset node / reset communication: the node reboots
                if msg.command is NmtCommand.RESET_NODE:
                    self.advance_to(t_s)
                    d.power = PowerStateMachine()
                    d.set_torque_raw(0)
                    d.error_code = d.error_register = 0
                # CiA 301: reset node restores the whole dictionary's power-on values, reset
                # communication those of the communication area 0x1000..0x1FFF
                d.comm.reset(communication_only=msg.command is not NmtCommand.RESET_NODE)
                d.rescale()
                self._route()
                d.pending.clear()
                d.errors.clear()  # the EMCY object starts again (0x1001, 0x1003 reset above)
                d.rx_length_error = False
                self._boot(d, t_s)
                if d.power.state in (PowerState.FAULT, PowerState.FAULT_REACTION_ACTIVE):
                    # reset communication leaves the application, and its fault, as it was: the
                    # fault is active in the new EMCY object too (0x1001, 0x1003, its EMCY), so
                    # that its reset sends the error-reset EMCY (CiA 301 7.5.2.2; CANopenNode's
                    # CO_EM_init clears the error bits and the application reports it again)
                    self._emcy(d, d.error_code, d.error_register, t_s)
                continue  # the boot-up message is its heartbeat
            if before is _STOPPED and d.last_sync_s is not None:
                d.last_sync_s = t_s  # CO_SYNC_process zeroes its timer in STOPPED
            if d.nmt is not before:
                self._state_changed(d, before, t_s)

    def _state_changed(self, d: Drive, before: NmtState, t_s: float) -> None:
        """A new NMT state: recorded, and the heartbeat sent at once with its timer restarted
        (CANopenNode ``CO_NMT_process``: a heartbeat on every change of the operating state)."""
        self._event(t_s, d.node, "nmt_state", f"{before.name} -> {d.nmt.name}")
        if d.heartbeat_s > 0.0:
            self._heartbeat(d, t_s)
            d.next_heartbeat_s = t_s + d.heartbeat_s

    # ------------------------------------------------------------------ receive path
    def handle(self, arbitration_id: int, data: bytes, timestamp: float, elapsed_s: float | None = None,
               is_error_frame: bool = False, bus: int = 0) -> None:
        """One received frame at time ``timestamp`` on bus ``bus``.  ``elapsed_s`` overrides the
        time since the previous SYNC (the real-time runner passes the measured wall time)."""
        if is_error_frame:
            self.rx_error_frames += 1
            return
        route = self._by_rpdo.get(arbitration_id)
        if route is not None:
            for drive, slot in route:  # a PDO is a broadcast: every consumer gets it
                if drive.nmt is _OPERATIONAL:
                    if len(data) != slot.length or drive.rx_length_error:
                        frame = self._rpdo_length(drive, slot, data, timestamp, bus)
                        if frame is None:
                            continue  # too short: not processed
                        raw = slot.unpack(frame)
                    else:
                        raw = slot.unpack(data)
                    if slot.synchronous:  # its own buffer: the last frame before the SYNC acts
                        drive.pending[slot.number] = (slot, raw)
                    else:  # event-driven RPDO (254/255): acts at once
                        self._now = timestamp
                        drive.apply_rpdo(slot, raw)
                    slot.last_s = timestamp  # only a valid RPDO feeds its deadline
            return
        syncs = self._syncs.get(arbitration_id)
        if syncs is not None:
            # each node's own 0x1019: 0 -> a SYNC of 0 data bytes, else 1 (the counter, any
            # value: CANopenNode CO_SYNC_receive checks the length only)
            n = len(data)
            bad = False
            for group in syncs[bus]:
                if n == group.length:
                    self.on_sync(data[0] if n else 0, timestamp, elapsed_s, bus, group)
                else:
                    bad = True
                    self._sync_length(group, n, timestamp)
            if bad:
                self.rx_errors += 1  # the frame is counted; the drives that took it report it
            return
        if arbitration_id == Function.NMT:
            try:
                nmt = decode_nmt(data)
            except ProtocolError:
                self.rx_errors += 1  # a malformed or unknown NMT command is ignored, silently
                return
            self._nmt(nmt, timestamp, bus)
            return
        sdo = self._by_sdo.get(arbitration_id)
        if sdo is not None:
            self._sdo(sdo, data, timestamp)
        elif arbitration_id in self._consumers:
            self._master_heartbeat(self._consumers[arbitration_id], data, timestamp)
        # anything else is not for these drives (other nodes' PDOs, EMCY)

    def _master_heartbeat(self, consumers: list[Drive], data: bytes, t_s: float) -> None:
        """A heartbeat of the node the drives' 0x1016 watch (CANopenNode CO_HBcons_receive /
        CO_HBconsumer_process): only a 1-byte frame is one; a boot-up while watched is a remote
        reset, reported at once (EMCY 0x8130) and watched again from the next heartbeat."""
        if len(data) != 1:
            self.rx_errors += 1
            return
        for d in consumers:
            if d.nmt is _STOPPED:  # watched in pre-operational and operational only
                continue
            if data[0] == NmtState.BOOTUP:
                if d.master_heartbeat_s is not None:
                    consumer = d.comm.consumer
                    node = consumer[0] if consumer is not None else 0
                    self._consumer_error(d, t_s, f"node {node} sent a boot-up: it was reset (remote reset)")
                continue
            d.master_heartbeat_s = t_s
            if ErrorCode.HEARTBEAT in d.errors:  # the master is back
                self._clear_error(d, ErrorCode.HEARTBEAT, t_s)

    def _sync_length(self, group: _SyncGroup, n: int, t_s: float) -> None:
        """A SYNC whose length is not the one 0x1019 gives, for the drives of ``group``:
        EMCY 0x8240 once per drive until a good SYNC clears it, in pre-operational and
        operational only (CANopenNode CO_SYNC_process drops the receive error in STOPPED)."""
        detail = f"SYNC: expected {group.length} data bytes (0x1019 {'> 0' if group.length else '= 0'}), got {n}"
        code = ErrorCode.SYNC_LENGTH
        for d in group.drives:
            if d.nmt is not _PRE_OPERATIONAL and d.nmt is not _OPERATIONAL:
                continue
            group.error = True
            self._event(t_s, d.node, "malformed_frame", detail)
            if code not in d.errors:  # once, until a good SYNC clears it (CANopenNode CO_errorReport)
                self._emcy(d, code, ER_COMMUNICATION, t_s)

    def _rpdo_length(self, d: Drive, slot: RpdoSlot, data: bytes, t_s: float, bus: int) -> bytes | None:
        """An RPDO whose length is not its mapping's, or the first right one after such: as
        CANopenNode ``CO_PDO_receive`` / ``CO_RPDO_process``, a longer one is processed from
        its first bytes with EMCY 0x8220, a shorter one is not processed (EMCY 0x8210);
        each EMCY once, until an RPDO of the right length clears it (EMCY 0x0000)."""
        n = len(data)
        if n == slot.length:
            d.rx_length_error = False
            self._clear_error(d, ErrorCode.PDO_LENGTH, t_s)
            self._clear_error(d, ErrorCode.PDO_LENGTH_EXCEEDED, t_s)
            return data
        d.rx_length_error = True
        code = ErrorCode.PDO_LENGTH if n < slot.length else ErrorCode.PDO_LENGTH_EXCEEDED
        detail = f"RPDO{slot.number} of node {d.node}: expected {slot.length} data bytes, got {n}"
        if n < slot.length:
            self.rx_errors += 1
            self._event(t_s, d.node, "malformed_frame", detail)
        if code not in d.errors:
            if n > slot.length:
                self._event(t_s, d.node, "rpdo_too_long", detail + " (the first ones used)")
            self._emcy(d, code, ER_COMMUNICATION, t_s)
        return None if n < slot.length else bytes(data[:slot.length])

    def _sdo(self, d: Drive, data: bytes, t_s: float) -> None:
        """An SDO request: answered at once, in pre-operational and operational only."""
        self.sdo_requests += 1
        if d.nmt is not NmtState.PRE_OPERATIONAL and d.nmt is not NmtState.OPERATIONAL:
            return
        self._now = t_s
        response = d.comm.sdo.handle(data, t_s)
        if response is not None and self.send is not None:
            self.send(SDO_TX_BASE + d.node, response, t_s)

    # ------------------------------------------------------------------ physics
    def _next_noise(self) -> None:
        if self._noise_i >= len(self._noise_block):
            # torque_noise_Nm: one sigma for every joint, or one per joint
            block = self._rng.standard_normal((4096, len(self.drives))) * np.asarray(self.torque_noise_Nm, dtype=float)
            self._noise_block = block.tolist()
            self._noise_i = 0
        self._noise = self._noise_block[self._noise_i]
        self._noise_i += 1

    def _apply_parameter_events(self) -> None:
        ev = self.parameter_events
        while self._next_parameter_event < len(ev) and ev[self._next_parameter_event].t_s <= self.plant.t_s + 1e-12:
            e = ev[self._next_parameter_event]
            self.plant.set_parameter(e.parameter, e.value)
            self.applied_events.append({"t_s": self.plant.t_s, "parameter": e.parameter, "value": e.value})
            self._next_parameter_event += 1

    def advance_to(self, t_s: float) -> None:
        """Integrate the arm up to ``t_s`` under the active torques; an unpowered joint is held
        by its brake.  The arm's clock (``plant.t_s``, trajectory time) starts at the first
        enable; before that every brake holds it in its initial state."""
        last = self.t_phys_s
        self.t_phys_s = t_s
        if last is None or t_s <= last:
            return
        # the torques, and which joints their brakes hold (one pass: this runs every cycle)
        tau = []
        held = 0
        for d, n in zip(self.drives, self._noise):
            if d.power.state in POWERED:
                tau.append(d.active_torque_Nm + n)
            else:
                tau.append(d.active_torque_Nm)
                held += 1
        plant = self.plant
        locked = None
        if held:
            if held == len(tau) and plant.t_s == 0.0:
                return  # not yet started: time stands still for the arm
            locked = [d.power.state not in POWERED for d in self.drives]
        if self._next_parameter_event < len(self.parameter_events):
            self._apply_parameter_events()
        plant.step(tau, t_s - last, locked)

    # ------------------------------------------------------------------ the cycle
    def on_sync(self, counter: int, timestamp: float, elapsed_s: float | None = None, bus: int = 0,
                group: _SyncGroup | None = None) -> None:
        """A good SYNC for the drives of ``group`` (default: the first of bus ``bus``)."""
        if group is None:
            group = self._syncs[self.drives[0].comm.sync_cob_id][bus][0]
        drives = group.drives
        if group.error:
            group.error = False
            for d in drives:
                self._clear_error(d, ErrorCode.SYNC_LENGTH, timestamp)
        self.last_sync_s = timestamp
        for d in drives:
            if d.nmt is _OPERATIONAL:
                break
        else:
            running = False
            for d in drives:
                if d.nmt is _PRE_OPERATIONAL:
                    d.last_sync_s = timestamp  # the SYNC watchdog runs in pre-operational too (CO_SYNC_process)
                    if d.power.state in POWERED:
                        running = True  # its CiA 402 application (a quick stop's ramp) runs on
            if not running:
                return  # SYNC is for PDO communication, which only runs in operational
        # The first SYNC of a cycle time moves the arm; the other buses' SYNCs of the same cycle
        # only latch and sample their own drives.
        first = timestamp != self._last_cycle_s
        if elapsed_s is None:
            last = self._last_cycle_s if first else self._previous_cycle_s
            elapsed_s = self.period_s if last is None else timestamp - last
        if first:
            self._previous_cycle_s, self._last_cycle_s = self._last_cycle_s, timestamp
            self.sync_count += 1
        group.count += 1
        self.last_sync_counter = counter
        self._now = timestamp
        self.advance_to(timestamp)
        for d in drives:
            # outside operational no RPDO is buffered: the drive follows its dictionary (a
            # controlword written by SDO) as CANopenNode's application does in any NMT state
            if d.nmt is not _STOPPED:
                d.last_sync_s = timestamp  # the SYNC watchdog's timer (CO_SYNC_process)
                d.latch(elapsed_s)
        if first:
            self._next_noise()
            if self._has_limits:
                self._check_limits(timestamp)
        self._transmit(timestamp, group)

    def _check_limits(self, t_s: float) -> None:
        cfg = self.config
        q, qd = self.plant.position, self.plant.velocity
        for j, d in enumerate(self.drives):
            if not d.powered:
                continue
            lim = cfg.position_limits_rad[j] if j < len(cfg.position_limits_rad) else None
            if lim is not None and not lim[0] <= q[j] <= lim[1]:
                self.fault(d, ErrorCode.REFERENCE_LIMIT, ER_PROFILE, t_s,
                           f"position {q[j]:.4f} rad outside [{lim[0]:g}, {lim[1]:g}]")
            elif cfg.max_velocity_radps is not None and abs(qd[j]) > cfg.max_velocity_radps:
                self.fault(d, ErrorCode.VELOCITY_CONTROLLER, ER_PROFILE, t_s,
                           f"velocity {qd[j]:.3f} rad/s above {cfg.max_velocity_radps:g}")

    def tick(self, t_s: float) -> None:
        """The drives' own clock at time ``t_s``: heartbeats, the SDO timeout, event-driven
        TPDOs, the consumer heartbeat, the RPDO and SYNC watchdogs."""
        self.last_tick_s = t_s
        send = self.send
        operational = NmtState.OPERATIONAL
        for d in self.drives:
            hb = d.heartbeat_s
            if hb > 0.0 and t_s >= d.next_heartbeat_s - 1e-9:
                self._heartbeat(d, t_s)
                d.next_heartbeat_s += hb * max(1, math.floor((t_s - d.next_heartbeat_s) / hb + 1e-9) + 1)
            if d.sdo._transfer is not None:  # a segmented transfer in progress
                abort = d.sdo.check_timeout(t_s)
                if abort is not None and send is not None:
                    send(SDO_TX_BASE + d.node, abort, t_s)
            if d.master_heartbeat_s is not None:  # armed only outside STOPPED (see handle)
                consumer = d.comm.consumer
                if consumer is not None and t_s - d.master_heartbeat_s > consumer[1] + 1e-9:
                    self._heartbeat_lost(d, t_s, t_s - d.master_heartbeat_s, consumer)
            if d.nmt is not operational:
                if d.nmt is _PRE_OPERATIONAL:  # the SYNC watchdog runs here too (CO_SYNC_process)
                    last = d.last_sync_s
                    if last is not None and d.sync_timeout_s and t_s - last > d.sync_timeout_s + 1e-9 \
                            and d.power.state in POWERED:
                        self._watchdog_expired(d, "sync", t_s, t_s - last, d.sync_timeout_s)
                continue
            if self._event_tpdos and send is not None:
                self._refresh(d)  # an event-driven TPDO carries the values of now
                for cob, data in d.comm.timer_frames(t_s):
                    send(cob, data, t_s)
            if d.power.state not in POWERED:
                continue
            for slot in d.deadline_rpdos:  # each RPDO's own deadline (CO_RPDO_process)
                last = slot.last_s
                if last is not None and t_s - last > slot.deadline_s + 1e-9 and \
                        self._watchdog_expired(d, "rpdo", t_s, t_s - last, slot.deadline_s, slot.number):
                    break  # faulted: the SYNC watchdog has nothing left to stop
            else:
                sync_timeout = d.sync_timeout_s
                last = d.last_sync_s
                if sync_timeout and last is not None and t_s - last > sync_timeout + 1e-9:
                    self._watchdog_expired(d, "sync", t_s, t_s - last, sync_timeout)

    last_tick_s: float | None = None

    def _watchdog_expired(self, d: Drive, kind: str, t_s: float, gap_s: float, threshold_s: float,
                          rpdo: int = 1) -> bool:
        """Every watchdog expiry of a drive comes here: ``kind`` is "rpdo" (0x14xx:05 of RPDO
        number ``rpdo``) or "sync" (factor x 0x1006).  The watchdog policy
        (firmware_sim/watchdog.py) decides whether the drive faults (True) or only records the
        gap (False)."""
        if not self.watchdog.expired(kind, t_s, d.node, gap_s, threshold_s, rpdo if kind == "rpdo" and rpdo > 1 else 0):
            return False  # recorded, not faulted
        if kind == "rpdo":
            what = "RPDO" if rpdo == 1 else f"RPDO{rpdo}"  # RPDO1's words as before
            self.fault(d, ErrorCode.RPDO_TIMEOUT, ER_COMMUNICATION, t_s,
                       f"no valid {what} for {gap_s * 1e3:.1f} ms (0x{0x1400 + rpdo - 1:04X}:05 deadline "
                       f"{threshold_s * 1e3:g} ms)")
        else:
            self.fault(d, ErrorCode.SYNC_CONTROLLER, ER_COMMUNICATION, t_s,
                       f"no SYNC for {gap_s * 1e3:.1f} ms ({self.config.sync_timeout_periods:g} x 0x1006 = "
                       f"{threshold_s * 1e3:g} ms)")
        self._communication_error(d, t_s)
        return True

    def _heartbeat_lost(self, d: Drive, t_s: float, gap_s: float, consumer: tuple[int, float]) -> None:
        """The consumer heartbeat 0x1016 timed out."""
        self._consumer_error(d, t_s, f"no heartbeat from node {consumer[0]} for {gap_s * 1e3:.1f} ms "
                                     f"(0x1016 consumer time {consumer[1] * 1e3:g} ms)")

    def _consumer_error(self, d: Drive, t_s: float, detail: str) -> None:
        """The node 0x1016 watches timed out or was reset (CANopenNode CO_HBconsumer_process:
        CO_EM_HEARTBEAT_CONSUMER / CO_EM_HB_CONSUMER_REMOTE_RESET, both EMCY 0x8130): the 0x6007
        reaction when powered, the 0x1029 error behaviour; watched again from its next heartbeat."""
        d.master_heartbeat_s = None
        self._event(t_s, d.node, "heartbeat_lost", detail)
        if d.powered:
            self.abort_connection(d, t_s, detail)
        # its own error (a fault of the 0x6007 reaction is another), reset when the master is back
        self._emcy(d, ErrorCode.HEARTBEAT, ER_COMMUNICATION | ER_GENERIC, t_s)
        self._communication_error(d, t_s)

    def stop(self, t_s: float) -> None:
        """The simulator is shut down: power stages off, brakes on."""
        self.advance_to(t_s)
        for d in self.drives:
            if d.powered:
                self._event(t_s, d.node, "drive_stopped", "simulator stopped: torque off")
            d.power.state = PowerState.SWITCH_ON_DISABLED
            d.set_torque_raw(0)

    def _transmit(self, timestamp: float, group: _SyncGroup) -> None:
        """The dictionary's process values after this SYNC, then each drive's TPDOs that are
        due (the drives of ``group``, counted by that group's SYNCs)."""
        send = self.send
        if send is None:
            return
        q, qd = self.plant.position, self.plant.velocity
        if isinstance(q, np.ndarray):  # an n-joint plant's state: scaled one float at a time below
            q, qd = q.tolist(), qd.tolist()
        drives = group.drives
        if len(drives) != len(self.drives):
            joints = group.joints
            q, qd = [q[j] for j in joints], [qd[j] for j in joints]
        count = group.count
        due: list[list[tuple[int, bytes]]] = []
        counter = self.last_sync_counter
        process_values = self._process_values
        for d, x, v in zip(drives, q, qd):
            if d.nmt is not _OPERATIONAL:
                continue
            process_values(d, x, v)
            due.append(d.comm.sync_frames(count, timestamp, counter))
        # the first TPDO of every drive, then the second, ...: the order of today's wire
        more = False
        for frames in due:
            if frames:
                cob, data = frames[0]
                send(cob, data, timestamp)
                more = more or len(frames) > 1
        if more:
            for frames in due:
                for cob, data in frames[1:]:
                    send(cob, data, timestamp)

    @property
    def states(self) -> list[PowerState]:
        return [d.power.state for d in self.drives]


def initial_state(kind: str, position: Sequence[float], velocity: Sequence[float]) -> tuple[list[float], list[float]]:
    """``trajectory``: on the desired trajectory at t = 0; ``rest``: there, at zero velocity."""
    if kind == "rest":
        return list(position), [0.0] * len(position)
    return list(position), list(velocity)


__all__ = ["Drive", "DriveConfig", "DriveSimulator", "FirmwareSimError", "initial_state"]
