"""Supervision while running: EMCY, frames of a second master, the heartbeat consumer, a drive
that leaves Operation enabled, and missing feedback.  `check` returns what must stop the drives
(the loop quick-stops on it) or None; a missing TPDO1 below the limit is only logged (the loop
holds the last state for that cycle and freezes the adaptation).  The policies: an EMCY stops
the drives only under ``controller.on_emcy_warning: quick_stop`` (the statusword says whether a
drive faulted); a second master's frame under ``controller.on_foreign_frames: quick_stop``;
under ``drive.watchdogs: record`` the missing-feedback limit and the heartbeat consumer (the
master's watchdogs on the drives) make a ``watchdog_would_fault`` event instead of a stop."""

from __future__ import annotations

from typing import Callable, Sequence

from controller.bus_integrity import emcy_quick_stops
from controller.node import CanMaster
from protocol.cia402 import PowerState
from protocol.nmt import NmtState

Finding = tuple["int | None", str, str]  # (node, kind, detail)
EventFn = Callable[[float, "int | None", str, str], None]


class Supervisor:
    def __init__(self, master: CanMaster, heartbeat_timeout_s: "float | Sequence[float | None]", max_missed: int,
                 event: EventFn, *,
                 emcy_policy: str = "quick_stop", record_feedback_loss: bool = False, period_s: float = 0.0,
                 events: list[dict] | None = None) -> None:
        self.master = master
        self.emcy_policy = emcy_policy
        # drive.watchdogs: record: the master's watchdogs on the drives record, as the drives' do
        self.record_feedback_loss = record_feedback_loss
        self.period_s = period_s
        self.events = events if events is not None else []  # where the recorded findings go
        self._open_gaps: dict[tuple[str, int], tuple[object, dict]] = {}  # (watchdog, node) → (gap, event)
        self._runs: dict[int, int] = {}  # runs of missing feedback so far, by node
        # the heartbeat consumer time of each drive (None: not watched, it sends none), as a
        # CANopenNode consumer's 0x1016 entries (canarm.scenario.drives.heartbeat_consumer_s)
        n = len(master.nodes)
        self.heartbeat_timeouts_s: list[float | None] = (
            [float(heartbeat_timeout_s)] * n if isinstance(heartbeat_timeout_s, (int, float))
            else list(heartbeat_timeout_s))
        # (node, joint index, limit) of the watched drives only: the per-cycle loop skips the rest
        self._watched = [(nd, j, t) for j, (nd, t) in enumerate(zip(master.nodes, self.heartbeat_timeouts_s))
                         if t is not None]
        self.max_missed = max_missed
        self.event = event
        self.missed = [0] * len(master.nodes)
        self.all_fresh = True  # this cycle's feedback, as `check` found it

    def reset(self) -> None:
        self.missed = [0] * len(self.missed)

    def drain_emcy(self) -> tuple[int, str] | None:
        """Log every EMCY received; return the first that reports an error."""
        first = None
        m = self.master
        for t, j, e in m.emcy:
            node = m.nodes[j]
            detail = f"error code 0x{e.error_code:04X}, error register 0x{e.error_register:02X}"
            self.event(t, node, "emcy_received", detail)
            if first is None and emcy_quick_stops(self.emcy_policy, e.error_code):
                first = (node, detail)
        m.emcy.clear()
        return first

    def check(self, t_bus: float, emcy: tuple[int, str] | None) -> Finding | None:
        m = self.master
        if emcy is not None:
            return emcy[0], "emcy", emcy[1]
        foreign = self.foreign(t_bus)
        if foreign is not None:
            return foreign
        if m.left_operational:  # edge-triggered by a heartbeat: nothing to do in the common cycle
            left = self.left_operational()
            if left is not None:
                return left
        heartbeats = m.heartbeat_s
        for nd, j, timeout in self._watched:
            hb = heartbeats[j]
            if hb is None or t_bus - hb > timeout:
                if hb is None or not self.record_feedback_loss:
                    return nd, "heartbeat_lost", f"no heartbeat for more than {timeout * 1e3:g} ms"
                self._record(t_bus, nd, "heartbeat", hb, (t_bus - hb) * 1e3, timeout * 1e3,
                             f"heartbeat consumer: no heartbeat for {(t_bus - hb) * 1e3:.0f} ms "
                             f"(limit {timeout * 1e3:g} ms); recorded, no quick stop (drive.watchdogs: record)")
        for nd, st in zip(m.nodes, m.states):
            if st is not PowerState.OPERATION_ENABLED:
                return nd, "drive_left_enabled", f"drive reports {st.value if st else 'nothing'}"
        fresh = m.fresh
        self.all_fresh = all(fresh)
        if self.all_fresh:
            if any(self.missed):
                self.reset()
            return None
        missed = self.missed
        for j, f in enumerate(fresh):
            if f:
                missed[j] = 0
                continue
            missed[j] += 1
            self.event(t_bus, m.nodes[j], "feedback_missing", f"no TPDO1 after SYNC ({missed[j]} in a row); "
                       "last state held, adaptation frozen")
            if missed[j] >= self.max_missed:
                if not self.record_feedback_loss:
                    return m.nodes[j], "feedback_lost", f"no TPDO1 for {missed[j]} cycles"
                self._would_fault(t_bus, m.nodes[j], missed[j])
        return None

    def left_operational(self) -> Finding | None:
        """A drive whose heartbeat says it left operational (its 0x1029 error behaviour, an NMT
        command from elsewhere): no RPDO reaches it, so every drive is stopped (the loop stops
        it by SDO) and the recovery NMT-starts it again."""
        m = self.master
        states = m.nmt_states
        for j in m.take_left_operational():
            st = states[j]
            if st is not None and st is not NmtState.OPERATIONAL:
                return m.nodes[j], "drive_left_operational", (f"its heartbeat reports {st.name}: no RPDO reaches "
                                                              "it (its 0x1029 error behaviour, or another's NMT)")
        return None

    def foreign(self, t_bus: float) -> Finding | None:
        """Frames with the master's own ids that it did not send: an event for each new id;
        the first one quick-stops under ``controller.on_foreign_frames: quick_stop``."""
        watch = self.master.foreign
        new = watch.take_new()
        if not new:
            return None
        details = [f"id 0x{cid:03X} ({watch.counts[cid]} so far): a frame with this master's own COB-ID that it "
                   "did not send (a second master or a misconfigured node)" for cid in new]
        if watch.quick_stops:
            for d in details[1:]:
                self.event(t_bus, None, "foreign_master_frame", d)
            return None, "foreign_master_frame", details[0]
        for d in details:
            self.event(t_bus, None, "foreign_master_frame", d + "; recorded (controller.on_foreign_frames: record)")
        return None

    def _would_fault(self, t_bus: float, node: int, missed: int) -> None:
        """One event per run of missing feedback, its gap growing as long as the run lasts."""
        if missed == self.max_missed:
            self._runs[node] = self._runs.get(node, 0) + 1
        self._record(t_bus, node, "feedback", self._runs.get(node, 0), missed * self.period_s * 1e3,
                     self.max_missed * self.period_s * 1e3,
                     f"feedback watchdog: no TPDO1 for {missed} cycles (limit {self.max_missed}); recorded, "
                     "no quick stop (drive.watchdogs: record)")

    def _record(self, t_bus: float, node: int, watchdog: str, gap: object, gap_ms: float, threshold_ms: float,
                detail: str) -> None:
        """A ``watchdog_would_fault`` event; the same ``gap`` seen again updates it."""
        key = (watchdog, node)
        open_gap = self._open_gaps.get(key)
        if open_gap is None or open_gap[0] != gap:
            ev = {"t_s": t_bus, "source": "controller", "node": node, "kind": "watchdog_would_fault", "detail": detail,
                  "watchdog": watchdog, "gap_ms": gap_ms, "threshold_ms": threshold_ms}
            self._open_gaps[key] = (gap, ev)
            self.events.append(ev)
        else:
            ev = open_gap[1]
        ev["gap_ms"], ev["detail"] = gap_ms, detail
