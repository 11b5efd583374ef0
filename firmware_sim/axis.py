"""One drive node of the simulator: its configuration, its state and what it does at SYNC.

`Drive` holds one node's NMT state, its dictionary and communication (`comm.DriveComm`), its
CiA 402 state machine, the latched and active torque and its fault data; `latch` is the
cyclic synchronous torque step at SYNC and `ramp` the quick-stop / fault reaction, both by
the dictionary in force (mode 0x6061, reactions 0x605A / 0x605E, saturation 0x6072, scaling
0x6076 / 0x608F).  The simulator of all nodes and the arm is `firmware_sim.drive`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from protocol.cia402 import MODE_CST, PowerState
from protocol.nmt import NmtState
from protocol.od import SUPPORTED_MODES, DriveDefaults, build_dictionary
from protocol.scaling import DriveScaling

from .cia402 import PowerStateMachine
from .comm import CONTROLWORD, MODE, MODE_DISPLAY, TARGET_TORQUE, DriveComm, RpdoSlot

__all__ = ["Drive", "DriveConfig", "ER_GENERIC", "ER_COMMUNICATION", "ER_PROFILE", "POWERED",
           "ABORT_NONE", "ABORT_FAULT", "ABORT_DISABLE_VOLTAGE", "ABORT_QUICK_STOP", "ERROR_BEHAVIOUR"]

# Error register (CiA 301 object 0x1001) bits.
ER_GENERIC = 0x01
ER_COMMUNICATION = 0x10
ER_PROFILE = 0x20

#: Power states in which the power stage produces torque (the reactions ramp in the last two).
POWERED = (PowerState.OPERATION_ENABLED, PowerState.QUICK_STOP_ACTIVE, PowerState.FAULT_REACTION_ACTIVE)


@dataclass(frozen=True)
class DriveConfig:
    """What a drive's object dictionary would configure (scenario section ``drive``)."""

    max_torque_Nm: float = 300.0
    rpdo_timeout_s: float = 0.010  # T_wd: no valid RPDO1 this long in a powered state → fault
    sync_timeout_periods: float = 1.5  # no SYNC this many periods while operational → fault
    heartbeat_period_s: float = 0.1  # 0 disables the producer
    quick_stop_reaction: str = "torque_off"  # or "ramp"
    fault_reaction: str = "torque_off"  # or "ramp"
    ramp_Nm_per_s: float = 3000.0  # slope of the "ramp" reactions
    max_torque_rate_Nm_per_s: float | None = None
    position_limits_rad: tuple[tuple[float, float] | None, ...] = ()
    max_velocity_radps: float | None = None
    watchdogs: str = "enforce"  # or "record": an expiry is an event, not a fault (watchdog.py)

    @classmethod
    def from_scenario(cls, d: Any) -> "DriveConfig":
        """From the scenario's ``drive`` section (any object with its attributes: this package
        does not import the application's schema)."""
        return cls(
            max_torque_Nm=d.max_torque_Nm,
            rpdo_timeout_s=d.rpdo_timeout_ms / 1e3,
            sync_timeout_periods=d.sync_timeout_periods,
            heartbeat_period_s=d.heartbeat_ms / 1e3,
            quick_stop_reaction=d.quick_stop_reaction,
            fault_reaction=d.fault_reaction,
            ramp_Nm_per_s=d.ramp_Nm_per_s,
            max_torque_rate_Nm_per_s=d.max_torque_rate_Nm_per_s,
            position_limits_rad=tuple(tuple(x) if x is not None else None for x in d.position_limits_rad),
            max_velocity_radps=d.max_velocity_radps,
            watchdogs=getattr(d, "watchdogs", None) or "enforce",
        )


#: Abort connection option 0x6007 and what each code does (CiA 402).
ABORT_NONE, ABORT_FAULT, ABORT_DISABLE_VOLTAGE, ABORT_QUICK_STOP = 0, 1, 2, 3
#: Error behaviour 0x1029:1 (CiA 301): the NMT state a communication error leads to.
ERROR_BEHAVIOUR = {0: NmtState.PRE_OPERATIONAL, 2: NmtState.STOPPED}


@dataclass
class Drive:
    """One node: NMT state, dictionary and communication, CiA 402 state machine, latched and
    active torque, fault data."""

    node: int
    scaling: DriveScaling
    config: DriveConfig
    defaults: DriveDefaults | None = None
    power: PowerStateMachine = field(default_factory=PowerStateMachine)
    nmt: NmtState = NmtState.BOOTUP
    # one receive buffer per synchronous RPDO (by number): the last frame of each since the
    # last SYNC; all of them apply at the SYNC (CANopenNode 301/CO_PDO.c CANrxData per RPDO)
    pending: dict[int, tuple[RpdoSlot, tuple[int, ...]]] = field(default_factory=dict)
    limited: bool = False  # the last torque was clamped to 0x6072 (statusword bit 11)
    active_torque_raw: int = 0
    active_torque_Nm: float = 0.0
    # the SYNC watchdog's timer: the last SYNC this node took in pre-operational or
    # operational, or when it left STOPPED (CANopenNode CO_SYNC_process runs its timer in
    # pre-operational and operational and zeroes it in STOPPED); None: not armed yet
    last_sync_s: float | None = None
    error_code: int = 0
    error_register: int = 0
    next_heartbeat_s: float = 0.0
    master_heartbeat_s: float | None = None  # consumer heartbeat: armed by the first one
    errors: dict[int, int] = field(default_factory=dict)  # active errors: EMCY code -> 0x1001 bits
    rx_length_error: bool = False  # an RPDO of the wrong length came last (EMCY 0x8210 / 0x8220)
    comm: DriveComm = field(init=False)
    values: dict = field(init=False, repr=False)

    def __post_init__(self) -> None:
        defaults = self.defaults if self.defaults is not None else DriveDefaults(
            rated_torque_mNm=round(self.scaling.rated_torque_Nm * 1000),
            encoder_increments=self.scaling.counts_per_rev,
            max_torque_permille=min(0x7FFF, math.floor(self.config.max_torque_Nm / self.scaling.torque_step_Nm + 1e-9)),
            heartbeat_ms=round(self.config.heartbeat_period_s * 1000),
        )
        self.comm = DriveComm(self.node, build_dictionary(self.node, defaults), powered=lambda: self.powered,
                              operational=lambda: self.nmt is NmtState.OPERATIONAL)
        self.values = self.comm.values  # the dictionary's values (one dict for the node's life)
        self.rescale()

    def rescale(self) -> None:
        """What the dictionary in force sets: the wire scaling and saturation from 0x6076,
        0x608F and 0x6072, the RPDOs whose deadline 0x14xx:05 is watched (each on its own)."""
        self.scaling = self.comm.scaling
        self._Nm_per_raw = self.scaling.torque_step_Nm
        self._max_raw = self.comm.max_torque_permille
        self.deadline_rpdos = self.comm.deadline_rpdos
        # the clock's per-tick constants, read as plain attributes
        self.heartbeat_s = self.comm.heartbeat_s
        self.sync_timeout_s = self.config.sync_timeout_periods * self.comm.sync_period_s
        self.sdo = self.comm.sdo

    @property
    def powered(self) -> bool:
        return self.power.state in POWERED

    @property
    def mode(self) -> int:
        """Modes of operation display 0x6061."""
        return self.comm.values[MODE_DISPLAY]  # type: ignore[return-value]

    def set_torque_raw(self, raw: int) -> None:
        lim = self._max_raw
        if raw > lim or raw < -lim:  # CiA 402 statusword bit 11 "internal limit active"
            raw = lim if raw > 0 else -lim
            self.limited = True
        else:
            self.limited = False
        self.active_torque_raw = raw
        self.active_torque_Nm = raw * self._Nm_per_raw

    def apply_rpdo(self, slot: RpdoSlot, raw: tuple[int, ...]) -> None:
        """An RPDO's values into the dictionary; a controlword among them goes to the state machine."""
        values = self.comm.values
        for key, value in zip(slot.objects, raw):
            values[key] = value
        if slot.carries_mode:  # 0x6061 follows 0x6060 (a supported mode) within the cycle
            mode = values[MODE]
            if mode in SUPPORTED_MODES:
                values[MODE_DISPLAY] = mode
            else:
                values[MODE] = values[MODE_DISPLAY]  # an unsupported mode by PDO is ignored
        if slot.controlword_at is not None:
            self.power.command(raw[slot.controlword_at])

    def apply_sdo(self, index: int | None = None) -> None:
        """An SDO write of 0x6040 / 0x6060 / 0x6071 (``index``; None: all of them) takes
        effect at once, as CANopenNode writes the OD variable at once: 0x6061 follows 0x6060
        (the SDO rules refuse an unsupported mode), the controlword goes to the state machine;
        the target torque is read at the next SYNC.  Applying one controlword twice changes
        nothing (no CiA 402 command leads out of the state it leads to; fault reset acts on a
        rising edge)."""
        values = self.comm.values
        if index is None or index == 0x6060:
            values[MODE_DISPLAY] = values[MODE]
        if index is None or index == 0x6040:
            self.power.command(values[CONTROLWORD])  # type: ignore[arg-type]

    def latch(self, elapsed_s: float) -> None:
        """SYNC: every synchronous RPDO received since the last SYNC becomes active, in RPDO
        order (CANopenNode ``CO_RPDO_process`` per RPDO at SYNC)."""
        pending = self.pending
        values = self.comm.values
        if pending:
            for slot, received in (pending.values() if len(pending) == 1 else
                                   [pending[k] for k in sorted(pending)]):
                if slot.carries_mode:
                    self.apply_rpdo(slot, received)
                else:  # the cyclic case, inline: values into the dictionary, the controlword applied
                    for key, value in zip(slot.objects, received):
                        values[key] = value
                    if slot.controlword_at is not None:
                        self.power.command(received[slot.controlword_at])
            pending.clear()
        raw = values[TARGET_TORQUE]  # cyclic synchronous torque follows 0x6071 at every SYNC
        state = self.power.state
        if state is PowerState.OPERATION_ENABLED:
            if values[MODE_DISPLAY] != MODE_CST:
                raw = 0  # enabled, but not in cyclic synchronous torque: no torque
            rate = self.config.max_torque_rate_Nm_per_s
            if rate is not None:
                step = max(1, int(rate * elapsed_s / self._Nm_per_raw))
                raw = min(max(raw, self.active_torque_raw - step), self.active_torque_raw + step)
            self.set_torque_raw(raw)
        elif state is PowerState.QUICK_STOP_ACTIVE or state is PowerState.FAULT_REACTION_ACTIVE:
            self.ramp(elapsed_s)
        else:
            self.set_torque_raw(0)

    def ramp(self, elapsed_s: float) -> None:
        """Quick stop / fault reaction: torque towards zero; then Switch on disabled / Fault.

        The reaction is the dictionary's: 0x605A (quick stop) or 0x605E (fault) = 0 switches
        the torque off, 1 or 2 ramps it at ``ramp_Nm_per_s``."""
        state = self.power.state
        option = self.comm.values[(0x605A, 0) if state is PowerState.QUICK_STOP_ACTIVE else (0x605E, 0)]
        raw = self.active_torque_raw
        if option:
            step = max(1, int(self.config.ramp_Nm_per_s * elapsed_s / self._Nm_per_raw))
            raw = 0 if abs(raw) <= step else raw - step if raw > 0 else raw + step
        else:
            raw = 0
        self.set_torque_raw(raw)
        if raw == 0:  # transition 12 (quick stop option "then disable") or 14
            self.power.state = PowerState.SWITCH_ON_DISABLED if state is PowerState.QUICK_STOP_ACTIVE else PowerState.FAULT
