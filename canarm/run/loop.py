"""The controller's side of a run, whatever paces it: the phase machine of a careful CANopen
master around the controller.

`ControllerLoop` owns the CAN master, the controller and the run's records.  A schedule drives
it: the lockstep runner calls ``sync`` → (drives answer) → ``master.poll`` → ``after_feedback``
in one thread with simulated time; a real-time runner calls the same methods at wall-clock
deadlines.  Each phase's body lives in a room of its own: `bringup.Bringup` (boot, NMT start,
enable), `supervision.Supervisor` (EMCY, heartbeat, missing feedback), `shutdown.Shutdown`, and
`records.Records` (arrays, trace.csv); this module holds the phase machine and the cycle
(read → law → write).
"""

from __future__ import annotations

import time
from enum import Enum
from pathlib import Path
from typing import TextIO

import can

from controller.buses import MasterGroup
from controller.node import CLAMP_NAMES, CanMaster
from protocol import sdo as _sdo
from protocol.cia402 import ControlCommand
from protocol.nmt import NmtCommand, NmtState

from ..commission.plans import commissioners
from ..scenario.drives import heartbeat_consumer_s
from ..interrupt import StopFlag
from .bringup import Bringup
from .buslog import BusLog
from .progress import Progress
from .records import BringupError, Records, RunError, RunResult, TraceWriter, trace_every
from .setup import RunSetup
from .shutdown import Shutdown
from .supervision import Supervisor

__all__ = ["BringupError", "ControllerLoop", "Phase", "Progress", "RunError", "RunResult"]


class Phase(Enum):
    BOOT = "waiting for boot-up"
    CONFIGURE = "commissioning"
    ENABLE = "enabling"
    RUN = "running"
    RECOVER = "recovering"
    SHUTDOWN = "shutting down"
    DONE = "done"


#: The quick stop by SDO, for a drive no RPDO reaches (an expedited download of 0x6040).
_SDO_QUICK_STOP = _sdo.encode_request(_sdo.InitiateDownload(
    0x6040, 0, True, 2, int(ControlCommand.QUICK_STOP).to_bytes(2, "little")))

#: Read every cycle: module globals, not enum attribute lookups.
_RUN, _BOOT, _CONFIGURE = Phase.RUN, Phase.BOOT, Phase.CONFIGURE


class ControllerLoop:
    """A careful CANopen master around the controller, one `after_feedback` per SYNC.

    Bring-up: every node's boot-up or heartbeat, NMT start, the CiA 402 enable sequence, each
    step with a timeout (`BringupError` names the drive that does not answer).  Running: an
    EMCY, a lost heartbeat or a drive that leaves Operation enabled quick-stops every drive; a
    missing TPDO1 holds the last state for that cycle (adaptation frozen), ``max_missed_feedback``
    in a row quick-stop.  After a quick stop the run recovers (fault reset, re-enable) when the
    scenario allows it, else it shuts down.  Every reaction is appended to ``events`` as
    ``{t_s, source: "controller", node, kind, detail}``.
    """

    def __init__(
        self,
        setup: RunSetup,
        bus: "can.BusABC | list[can.BusABC]",
        out_dir: Path | None = None,
        *,
        adaptive: bool | None = None,
        channel_name: "str | list[str] | None" = None,
        progress: TextIO | None = None,
        label: str = "run",
        stop: StopFlag | None = None,
    ) -> None:
        s = setup.scenario
        c = s.controller
        self.stop = stop
        self.setup = setup
        self.period_s = setup.period_s
        self.n_cycles = setup.cycles
        self.ctl = setup.controller(adaptive)
        # Several buses (bus.buses): one master each, driven as one (controller.buses).
        buses = bus if isinstance(bus, list) else [bus]
        names = channel_name if isinstance(channel_name, list) else [channel_name] * len(buses)
        masters = [CanMaster(b, nodes, setup.scaling, s.drive.max_torque_Nm, channel_name=name)
                   for b, nodes, name in zip(buses, setup.bus_nodes, names)]
        for m0 in masters:  # a URDF arm's effort limits are the master's own limits too
            for j0, node in enumerate(m0.nodes):
                lim = setup.master_limits_Nm[setup.joint_of_node(node)]
                m0.own_max_torques_Nm[j0] = m0.max_torques_Nm[j0] = lim
        self.master = m = masters[0] if len(masters) == 1 else MasterGroup(masters)
        channel_name = names[0]
        self.result = RunResult(setup=setup, adaptive=self.ctl.adaptation.enabled)
        self.events: list[dict] = []
        self.phase = Phase.BOOT
        self.k = -1  # trajectory cycle; -1 until the drives are first enabled
        self.c = 0  # bus cycle (SYNC count), bring-up included
        self.log: can.Listener | None = None
        n = setup.model.n_joints
        self._zeros = [0.0] * n
        self._no_clamp = [0] * n
        # the torque actually sent goes back to the law when its saturation policy uses it
        self._applied = self.ctl.applied if self.ctl.uses_applied else None
        self._enable_words = [ControlCommand.ENABLE_OPERATION] * n
        m.master_node = s.master.node_id
        m.heartbeat_period_s = s.master.heartbeat_ms / 1e3
        m.counted_sync = s.master.sync_counter
        self.bringup = Bringup(m, c.bringup_timeout_s, self._event, commissioners(s),
                               boot_timeout_s=s.master.boot_timeout_s, reset_on_start=s.master.reset_on_start,
                               heartbeats=[t is not None for t in heartbeat_consumer_s(s)])
        self.supervisor = Supervisor(m, heartbeat_consumer_s(s), c.max_missed_feedback, self._event,
                                     emcy_policy=c.on_emcy_warning, period_s=self.period_s, events=self.events,
                                     record_feedback_loss=s.drive.watchdogs == "record")
        m.foreign.policy = c.on_foreign_frames
        self.shutdown = Shutdown(m, max(1, round(c.shutdown_ramp_s / self.period_s)), self._event)
        self._recovery = c.recovery
        self._recoveries_left = c.max_recoveries
        self._last_torque = [0.0] * n
        self._stop_reason: str | None = None
        self._events = s.plant.events  # sorted by time
        self._next_event = 0
        self._true_now = list(setup.true_parameters)
        self.progress = Progress(self.n_cycles * self.period_s, progress, label)
        self._t_wall0 = time.perf_counter()
        trace = None
        if out_dir is not None:
            self.log = m.listener = BusLog(out_dir / "bus.log", channel=channel_name)
            trace = TraceWriter(out_dir / "trace.csv", setup.names, n, trace_every(s.timing, s.output))
        self.records = Records(trace)

    # ------------------------------------------------------------------ the phase machine
    def after_feedback(self, t_bus: float, measured_period_s: float | None = None, skipped_cycles: int = 0) -> None:
        """The feedback of this cycle's SYNC is in: one step of the run.

        ``skipped_cycles``: deadlines the real-time scheduler skipped before this SYNC.  The
        trajectory's clock follows the SYNC grid over them (the arm moved on), and the next
        acceleration estimate is differenced over the whole gap with the adaptation frozen."""
        if skipped_cycles and self.k >= 0:
            self.k = min(self.k + skipped_cycles, self.n_cycles - 1)
            self.ctl.skip(skipped_cycles)
        if self.stop and self.phase not in (Phase.SHUTDOWN, Phase.DONE):
            self.fail("interrupted", f"{self.stop.reason} at cycle {self.result.cycles_done} of {self.n_cycles}")
            self.interrupt(self.stop.reason or "interrupted")
        emcy = self.supervisor.drain_emcy()
        phase = self.phase
        if self.master.bootups and phase in (Phase.ENABLE, Phase.RUN, Phase.RECOVER):
            self._rebooted(t_bus)
            if self.phase is not phase:  # quick-stopped: this cycle's RPDOs are sent
                self.c += 1
                return
        if phase is Phase.BOOT:
            if self.bringup.boot(t_bus):
                self._enter(Phase.CONFIGURE, t_bus)
        elif phase is Phase.CONFIGURE:
            if self.bringup.configure(t_bus):
                self.result.commissioning_s = {c.node: c.seconds for c in self.bringup.commissioners}
                self.result.drive_scaling = {
                    node: {"rated_torque_Nm": sc.rated_torque_Nm, "counts_per_rev": sc.counts_per_rev,
                           "max_torque_Nm": t, "gear_ratio": sc.gear_ratio, "polarity": sc.polarity,
                           "zero_counts": sc.zero_counts, "velocity_unit": sc.velocity_unit_name,
                           # what one count of 0x6064 / 0x606C is at the joint
                           "position_resolution_rad": sc.position_step_rad,
                           "velocity_resolution_radps": sc.velocity_step_radps}
                    for node, sc, t in zip(self.master.nodes, self.master.scalings, self.master.max_torques_Nm)}
                self._feasibility(t_bus)
                self._enter(Phase.ENABLE, t_bus)
        elif phase is Phase.ENABLE:
            if self.bringup.again and self.bringup.recommission(t_bus):
                self.bringup.restart(t_bus)
            if self.bringup.enable(t_bus, self._zeros):  # this feedback is the trajectory's t = 0
                self._start_trajectory(t_bus)
                self._control(t_bus, measured_period_s, emcy)
        elif phase is Phase.RUN:
            self._control(t_bus, measured_period_s, emcy)
        elif phase is Phase.RECOVER:
            if self.bringup.again and self.bringup.recommission(t_bus):
                self.bringup.restart(t_bus)  # the re-enable's timeout from the drive's NMT start
            done = self.bringup.reenable(t_bus, self._zeros)
            if done:
                self._event(t_bus, None, "recovered", "every drive re-enabled; control resumes")
                self._enter(Phase.RUN, t_bus)
                self.supervisor.reset()
                self._control(t_bus, measured_period_s, None)
            else:
                if done is None:
                    self._stop_reason = f"recovery failed within {4 * self.bringup.timeout_s:g} s"
                    self._event(t_bus, None, "recovery_failed", self._stop_reason)
                    self._enter(Phase.SHUTDOWN, t_bus)
                self._record_idle(t_bus)
        elif phase is Phase.SHUTDOWN:
            if self.shutdown.step(t_bus, self._last_torque, self.k >= 0, self._stop_reason):
                self._finish()
        self.c += 1

    def _feasibility(self, t_bus: float) -> None:
        """Before the drives are enabled: the torque the desired trajectory needs against each
        joint's limit in force (commissioning has read the drives' 0x6072); an event per joint
        over it."""
        from .feasibility import needs, section

        found = needs(self.setup, self.master.max_torques_Nm)
        self.result.feasibility = section(found)
        for x in found:
            if not x.fits:
                self._event(t_bus, x.node, "torque_infeasible", x.line())

    @property
    def done(self) -> bool:
        return self.phase is Phase.DONE

    def _event(self, t_s: float, node: int | None, kind: str, detail: str) -> None:
        self.events.append({"t_s": t_s, "source": "controller", "node": node, "kind": kind, "detail": detail})

    def _enter(self, phase: Phase, t_bus: float) -> None:
        self.phase = phase
        self.bringup.restart(t_bus)

    def _start_trajectory(self, t_bus: float) -> None:
        self.k = 0
        self.result.bringup_cycles = self.c
        self.result.trajectory_start_bus_s = t_bus
        self._event(t_bus, None, "enabled", "every drive in Operation enabled; trajectory starts")
        self._enter(Phase.RUN, t_bus)

    def _finish(self) -> None:
        if self._stop_reason is not None and self.result.status == "completed":
            self.result.status = "stopped"
            self.result.error = self._stop_reason
        self.phase = Phase.DONE

    def sync(self, t_bus: float) -> None:
        """Start a cycle: SYNC at bus time ``t_bus`` (also the master's clock for receipts)."""
        self.master.now_s = t_bus
        phase = self.phase
        if phase is not _RUN and (phase is _BOOT or phase is _CONFIGURE):
            # no SYNC before every drive is commissioned: its 0x1019 may not yet expect the
            # counter canarm's SYNC carries (CiA 301 devices power up with 0x1019 = 0)
            self.master.heartbeat(t_bus)
            self.result.syncless_cycles += 1
            return
        self.master.send_sync(t_bus)

    def interrupt(self, reason: str = "interrupted") -> None:
        """Ctrl-C / SIGTERM: shut down safely from whatever phase the run is in."""
        if self.phase not in (Phase.SHUTDOWN, Phase.DONE):
            self._stop_reason = self._stop_reason or reason
            self._event(self.master.now_s, None, "shutdown_requested", reason)
            self._enter(Phase.SHUTDOWN, self.master.now_s)

    def quick_stop(self, t_bus: float, node: int | None, kind: str, detail: str) -> None:
        """Stop every drive now (CiA 402 quick stop), then recover or shut down."""
        self._event(t_bus, node, kind, detail)
        self.master.write(self._zeros, [ControlCommand.QUICK_STOP] * len(self._zeros), t_bus)
        self._event(t_bus, None, "quick_stop", "quick stop sent to every drive")
        self._stop_off_pdo(t_bus)
        self._last_torque = list(self._zeros)
        if self._recovery and self._recoveries_left > 0:
            self._recoveries_left -= 1
            self._event(t_bus, None, "recovery_started", f"fault reset and re-enable ({self._recoveries_left} left)")
            self._enter(Phase.RECOVER, t_bus)
        else:
            self._stop_reason = f"{kind}: {detail}"
            self._enter(Phase.SHUTDOWN, t_bus)

    def _stop_off_pdo(self, t_bus: float) -> None:
        """A drive that is not operational takes no RPDO: in pre-operational the quick stop goes
        by SDO (0x6040 = quick stop, acted on at once); a stopped drive takes nothing but NMT, so
        it is sent to pre-operational first (not one of CiA 402's 0x6007 events: its power stage
        keeps doing what it did, e.g. with 0x6007 = 0) and then quick-stopped by SDO."""
        m = self.master
        word = f"0x6040 = 0x{int(ControlCommand.QUICK_STOP):04X}"
        for j, st in enumerate(m.nmt_states):
            if m.sdo_listening[j]:
                continue  # being commissioned: its SDO channel is commissioning's
            if st is NmtState.STOPPED:
                m.send_nmt(NmtCommand.ENTER_PRE_OPERATIONAL, t_bus, m.nodes[j])
                m.send_sdo(j, _SDO_QUICK_STOP, t_bus)
                self._event(t_bus, m.nodes[j], "quick_stop_sdo", f"stopped: NMT enter pre-operational, then quick "
                            f"stop by SDO ({word}), no RPDO reaches it")
            elif st is NmtState.PRE_OPERATIONAL:
                m.send_sdo(j, _SDO_QUICK_STOP, t_bus)
                self._event(t_bus, m.nodes[j], "quick_stop_sdo", f"pre-operational: quick stop by SDO ({word}), "
                            "no RPDO reaches it")

    def _rebooted(self, t_bus: float) -> None:
        """A boot-up past NMT start: the drive reset itself (a watchdog, a brown-out) and is
        pre-operational with its power-on dictionary; its joint has no torque.  Every drive is
        quick-stopped (the arm must not follow the trajectory with a limp joint).  Where the
        scenario allows recovery (``controller.recovery``), that drive is commissioned again,
        NMT-started and every drive re-enabled, as after any quick stop; otherwise the run stops
        with the reboot as its reason.  Either way it gets no RPDO while it is not operational.
        During the enable sequence the drive is commissioned again and the sequence goes on."""
        phase = self.phase
        again = phase is Phase.ENABLE or (phase is Phase.RECOVER) or (self._recovery and self._recoveries_left > 0)
        js = self.bringup.rebooted(t_bus, commission=again)
        nodes = ", ".join(str(self.master.nodes[j]) for j in js)
        what = (f"node {nodes} sent a boot-up while {phase.value}: the drive reset itself and is pre-operational "
                "with its power-on values")
        if phase is Phase.RUN:
            self.quick_stop(t_bus, self.master.nodes[js[0]], "drive_rebooted",
                            what + ("; commissioning it again" if again else "; no recovery (controller.recovery)"))
        else:
            self._event(t_bus, self.master.nodes[js[0]], "drive_rebooted", what + "; commissioning it again")
            if phase is Phase.RECOVER:
                self.bringup.restart(t_bus)

    def fail(self, status: str, message: str) -> None:
        self.result.status = status
        self.result.error = message

    # ------------------------------------------------------------------ the cycle
    def _control(self, t_bus: float, measured_period_s: float | None, emcy: tuple[int, str] | None) -> None:
        finding = self.supervisor.check(t_bus, emcy)
        if finding is not None:
            return self.quick_stop(t_bus, *finding)
        self._cycle(t_bus, measured_period_s, self.supervisor.all_fresh, running=True)

    def _cycle(self, t_bus: float, measured_period_s: float | None, fresh: bool, running: bool) -> None:
        """One trajectory cycle: read → control law → write (``running``), or zero torque
        (recovering), then the records."""
        m = self.master
        k = self.k
        period = self.period_s
        state = m.read()
        t_s = k * period
        out = self.ctl.update(t_s, period if measured_period_s is None else measured_period_s, state,
                              adapt=running, fresh=fresh)
        if running:
            raws = m.write(out.effort, self._enable_words, t_bus)
            sent = m.torques_Nm(raws)
            self._last_torque = sent
            clamped = m.clamped
            # the law hears of a clamp, and of the cycles after it while its history remembers one
            if self._applied is not None and (m.clamped_any or self.ctl.clamp_history):
                self._applied(out.effort, sent, clamped)
        else:
            sent = self._zeros
            clamped = self._no_clamp
        true = self._true_parameters(t_s) if self._next_event < len(self._events) else self._true_now
        self.records.append(k, t_s, out.estimates, out.error, state.position, sent, true, clamped)
        self.result.cycles_done += 1
        if k % 500 == 0:
            self.progress.update(t_s)
        if k % 50 == 0 and self.log is not None:
            # bus.log in chunks of ~250 frames (BusLog buffers them): a larger buffer outlives
            # the garbage collector's young generation and costs more than it saves
            self.log.flush()
        self.k = k + 1
        if self.k >= self.n_cycles:
            self._event(t_bus, None, "end_of_run", f"{self.n_cycles} cycles done")
            self._enter(Phase.SHUTDOWN, t_bus)

    def _record_idle(self, t_bus: float) -> None:
        """While recovering the trajectory's clock runs on; the records say so (zero torque)."""
        if 0 <= self.k < self.n_cycles:
            self._cycle(t_bus, None, all(self.master.fresh), running=False)

    def _true_parameters(self, t_s: float) -> list[float]:
        """The scenario's true arm at trajectory time t_s (its events applied in order)."""
        ev = self._events
        while self._next_event < len(ev) and ev[self._next_event].t_s <= t_s + 1e-12:
            e = ev[self._next_event]
            change = getattr(self.setup.model, "changed_parameters", None)
            if change is None:
                self._true_now[self.setup.names.index(e.parameter)] = e.value
            elif e.parameter in self.setup.names or (
                    e.parameter == "payload" and any(g.body == "payload" for g in self.setup.model.groups)):
                # a URDF arm: the event in the controller's parameters (if it adapts them at all)
                self._true_now = list(change(self._true_now, e.parameter, e.value))
            self._next_event += 1
        return self._true_now

    def close(self) -> RunResult:
        """Flush and close the outputs, and turn the records into the result's arrays."""
        self.progress.update(self.result.cycles_done * self.period_s)
        self.progress.done()
        r = self.result
        r.wall_s = time.perf_counter() - self._t_wall0
        self.records.close()
        if self.log is not None:
            self.log.stop()
        self.records.into(r, self.setup.model.n_joints, len(self.setup.names))
        r.resets = self.ctl.resets
        r.frozen_updates = self.ctl.frozen_updates
        r.projections, r.inconsistent_cycles = self.ctl.projections, self.ctl.inconsistent_cycles
        r.drives_found = {node: d.as_dict() for node, d in zip(self.master.nodes, self.bringup.found)}
        r.bus_frames = self.master.frame_counts()
        r.bus_frame_lengths = dict(self.master.tx + self.master.rx)
        masters = self.master.masters if isinstance(self.master, MasterGroup) else [self.master]
        # one SYNC per cycle and bus, and the cycles of boot-up and commissioning, which send none
        quiet_s = r.syncless_cycles * self.period_s
        r.bus_time_s = masters[0].frame_counts().get("SYNC", 0) * self.period_s + quiet_s
        if len(masters) > 1:
            r.buses = [{"channel": m.channel_name, "nodes": list(m.nodes), "frames": m.frame_counts(),
                        "frame_lengths": dict(m.tx + m.rx),
                        "seconds": m.frame_counts().get("SYNC", 0) * self.period_s + quiet_s}
                       for m in masters]
        r.rx_errors = {"controller": dict(self.master.rx_errors)}
        m = self.master
        r.commissioned = {c.node: {"done": c.done, "transfers": c.transfers,
                                   "found": c.found._asdict() if c.found is not None else None,
                                   "written": [[f"0x{i:04X}:{sub:02X}", name, value] for i, sub, name, value in c.written],
                                   "skipped": list(c.skipped)}
                          for c in self.bringup.commissioners if c.started_s is not None}
        r.limit_warnings = list(m.limit_warnings)
        r.limits = [{"node": node, "limit_Nm": lim, "source": CLAMP_NAMES[src], "master_limit_Nm": own,
                     "peak_clamped_Nm": peak if t is not None else None, "peak_clamped_t_s": t,
                     "statuswords": sw, "statusword_bit11": b11, "statusword_bit11_first_s": b11_s}
                    for node, lim, src, own, peak, t, sw, b11, b11_s in zip(
                        m.nodes, m.max_torques_Nm, m.limit_source, m.own_max_torques_Nm, m.peak_clamped_Nm,
                        m.peak_clamped_s, m.statuswords, m.limit_active, m.limit_active_first_s)]
        return r
