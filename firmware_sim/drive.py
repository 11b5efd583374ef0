"""The drives' firmware: one CiA 402 node per joint, moving one simulated arm.

Cyclic synchronous torque semantics, as a CST drive implements them: an RPDO1 received
between two SYNCs is only latched; on SYNC the drive

1. advances the arm over the time since the previous SYNC under the torque that was active
   (plus the paper's random perturbation at the actuator output),
2. applies the latched controlword to its state machine and makes the latched target torque
   active (saturated at the maximum torque; zero unless Operation enabled),
3. samples the encoder and sends TPDO1 (and TPDO2 every N-th SYNC or when its statusword
   changed).

A torque command therefore acts from the SYNC after the one whose feedback it answers: the
one-period transport delay of any SYNC-driven CAN servo.

While no drive of the arm has been enabled the holding brakes keep the arm where it stands
(the physics is not advanced); the arm starts in the scenario's initial state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from protocol import frames as pf
from protocol.cia402 import MODE_CST, PowerState
from protocol.errors import ProtocolError
from protocol.frames import Function
from protocol.scaling import DriveScaling

from .cia402 import PowerStateMachine
from .plant import ArmPlant


class FirmwareSimError(Exception):
    """Root of the simulator's errors."""


@dataclass
class Drive:
    """One node: state machine, latched and active torque, encoder quantization."""

    node: int
    scaling: DriveScaling
    max_torque_Nm: float
    power: PowerStateMachine = field(default_factory=PowerStateMachine)
    pending: pf.Rpdo1 | None = None
    active_torque_Nm: float = 0.0
    active_torque_raw: int = 0
    last_statusword_sent: int = -1

    def __post_init__(self) -> None:
        # Saturation on the wire's integer scale: the largest per-mille value within max torque.
        self._max_raw = math.floor(self.max_torque_Nm / self.scaling.torque_step_Nm + 1e-9)
        self._Nm_per_raw = self.scaling.torque_step_Nm

    def on_sync(self) -> None:
        """Latch → active (synchronous RPDO), saturation, torque only when enabled."""
        cmd = self.pending
        raw = self.active_torque_raw
        if cmd is not None:
            self.pending = None
            self.power.command(cmd.controlword)
            raw = cmd.target_torque
        if self.power.torque_enabled:
            lim = self._max_raw
            raw = lim if raw > lim else -lim if raw < -lim else raw
        else:
            raw = 0
        self.active_torque_raw = raw
        self.active_torque_Nm = raw * self._Nm_per_raw


class DriveSimulator:
    """The drives of one arm on one bus: the hardware side of the simulated machine.

    ``send(arbitration_id, data, timestamp)`` is the only way frames leave (the runner wires
    it to a python-can bus); ``handle(arbitration_id, data, timestamp)`` is the receive path.
    """

    def __init__(
        self,
        plant: ArmPlant,
        nodes: Sequence[int],
        scaling: DriveScaling,
        max_torque_Nm: float,
        period_s: float,
        tpdo2_every: int,
        torque_noise_Nm: float,
        seed: int,
        events: Sequence[dict] = (),
        send: Callable[[int, bytes, float], None] | None = None,
    ) -> None:
        self.plant = plant
        self.drives = [Drive(n, scaling, max_torque_Nm) for n in nodes]
        self.scaling = scaling
        self.period_s = period_s
        self.tpdo2_every = tpdo2_every
        self.torque_noise_Nm = torque_noise_Nm
        self.send = send
        self.events = sorted(events, key=lambda e: e["t_s"])
        self._next_event = 0
        self.applied_events: list[dict] = []
        self.sync_count = 0
        self.last_sync_counter: int | None = None
        self.moving = False
        self.rx_errors = 0
        # Noise in blocks: one numpy call per 4096 periods instead of one per period.
        self._rng = np.random.default_rng(seed)
        self._noise: list[list[float]] = []
        self._noise_i = 0
        self._by_rpdo = {pf.cob_id(Function.RPDO1, d.node): d for d in self.drives}
        self._tpdo1_ids = [pf.cob_id(Function.TPDO1, d.node) for d in self.drives]
        self._tpdo2_ids = [pf.cob_id(Function.TPDO2, d.node) for d in self.drives]

    # ------------------------------------------------------------------ receive path
    def handle(self, arbitration_id: int, data: bytes, timestamp: float, elapsed_s: float | None = None) -> None:
        """One received frame; ``elapsed_s`` is the time since the previous SYNC (default: the
        nominal period, as in lockstep)."""
        try:
            drive = self._by_rpdo.get(arbitration_id)
            if drive is not None:
                drive.pending = pf.decode_rpdo1(drive.node, data)
            elif arbitration_id == Function.SYNC:
                counter = pf.decode_sync(data).counter
                self.on_sync(counter, timestamp, self.period_s if elapsed_s is None else elapsed_s)
            # Other frames (TPDOs of other nodes, NMT and heartbeat before their behaviour
            # exists) are not for this drive group.
        except ProtocolError:
            # A malformed frame never reaches the drive; it is counted (EMCY comes with the
            # drive-safety work).
            self.rx_errors += 1

    # ------------------------------------------------------------------ the cycle
    def _noise_sample(self) -> list[float]:
        if self._noise_i >= len(self._noise):
            block = self._rng.standard_normal((4096, len(self.drives))) * self.torque_noise_Nm
            self._noise = block.tolist()
            self._noise_i = 0
        row = self._noise[self._noise_i]
        self._noise_i += 1
        return row

    def _apply_events(self) -> None:
        while self._next_event < len(self.events) and self.events[self._next_event]["t_s"] <= self.plant.t_s + 1e-12:
            ev = self.events[self._next_event]
            self.plant.set_parameter(ev["parameter"], ev["value"])
            self.applied_events.append({"t_s": self.plant.t_s, "parameter": ev["parameter"], "value": ev["value"]})
            self._next_event += 1

    def on_sync(self, counter: int, timestamp: float, elapsed_s: float) -> None:
        self.sync_count += 1
        self.last_sync_counter = counter
        if self.moving:
            self._apply_events()
            noise = self._noise_sample()
            tau = [d.active_torque_Nm + n for d, n in zip(self.drives, noise)]
            self.plant.step(tau, elapsed_s)
        for d in self.drives:
            d.on_sync()
        if not self.moving and any(d.power.torque_enabled for d in self.drives):
            self.moving = True  # brakes released
        self._transmit(timestamp)

    def _transmit(self, timestamp: float) -> None:
        send = self.send
        if send is None:
            return
        sc = self.scaling
        q, qd = self.plant.position, self.plant.velocity
        for d, cid, x, v in zip(self.drives, self._tpdo1_ids, q, qd):
            send(cid, pf.encode_tpdo1(pf.Tpdo1(d.node, sc.rad_to_counts(x), sc.radps_to_velocity(v))), timestamp)
        periodic = self.sync_count % self.tpdo2_every == 0
        for d, cid in zip(self.drives, self._tpdo2_ids):
            sw = d.power.statusword
            if periodic or sw != d.last_statusword_sent:
                d.last_statusword_sent = sw
                send(cid, pf.encode_tpdo2(pf.Tpdo2(d.node, sw, d.active_torque_raw, 0, MODE_CST)), timestamp)

    @property
    def states(self) -> list[PowerState]:
        return [d.power.state for d in self.drives]



def initial_state(kind: str, position: Sequence[float], velocity: Sequence[float]) -> tuple[list[float], list[float]]:
    """``trajectory``: on the desired trajectory at t = 0; ``rest``: there, at zero velocity."""
    if kind == "rest":
        return list(position), [0.0] * len(position)
    return list(position), list(velocity)


__all__ = ["Drive", "DriveSimulator", "FirmwareSimError", "initial_state"]
