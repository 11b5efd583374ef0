"""Bring-up: find every drive, commission it over SDO (:mod:`controller.commissioning`:
identity, CST, scaling, PDOs, heartbeats, mode), NMT start, then the CiA 402 enable sequence
(also used to re-enable after a quick stop), each step with a timeout that names the drive
that does not answer.  A drive that boots again (a boot-up mid-run) is commissioned again.

Finding the drives, as CiA 302 and Lely's "boot slave" do it: real drives are often powered
before the master, send their boot-up long before it listens, have their heartbeat off
(0x1017 = 0) or at 1 s, or take seconds to boot.  So the master

1. takes a boot-up or a heartbeat when one comes (found by "boot-up" or "heartbeat");
2. after ``LISTEN_S`` of silence, probes each silent node with an SDO upload of 0x1000, again
   every SDO timeout of that drive ("SDO probe": any answer, even an abort, proves it there);
3. where ``master.reset_on_start`` allows, sends NMT reset communication to a node whose first
   probe went unanswered (a drive in STOPPED answers no SDO) and to one that reports
   operational or stopped (a previous master's PDOs are live), then waits for its boot-up
   ("after reset": a boot-up within one SDO timeout of the reset);
4. names, after ``master.boot_timeout_s``, every node still missing and what was tried, in one
   line (a BringupError: canarm exits 2).

Each drive's commissioning starts as soon as it is found.  Drives that boot with the run
(lockstep, ``canarm run --realtime``) are heard before anything is probed: the wire is that of
a master that only listens.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from controller.commissioning import Commissioner, CommissioningError
from controller.node import CanMaster
from protocol import sdo as ps
from protocol.nmt import NmtCommand, NmtState

from .records import BringupError

EventFn = Callable[[float, "int | None", str, str], None]

#: Silence before the first probe: a boot-up in flight, or a 100 ms heartbeat twice over, is
#: heard first (the realtime runner drains the bus before its loop, boot-ups included).
LISTEN_S = 0.25
PROBE = ps.encode_request(ps.InitiateUpload(0x1000, 0))


@dataclass
class Discovery:
    """How one drive was found at bring-up (report.json ``drives.found``)."""

    how: str | None = None  # "boot-up", "heartbeat", "SDO probe", "after reset"
    t_s: float | None = None  # bus time it was found
    nmt_state: str | None = None  # what its heartbeat said, if it came by heartbeat
    probes: int = 0  # SDO uploads of 0x1000 sent
    probe_s: float | None = None  # the last one's bus time
    reset_s: float | None = None  # NMT reset communication sent at
    reboots: int = 0  # boot-ups after it was found (reset itself, commissioned again)

    def as_dict(self) -> dict:
        return {"how": self.how, "t_s": self.t_s, "nmt_state": self.nmt_state, "probes": self.probes,
                "reset_s": self.reset_s, "reboots": self.reboots}


class Bringup:
    def __init__(self, master: CanMaster, timeout_s: float, event: EventFn,
                 commissioners: list[Commissioner] | None = None, *, boot_timeout_s: float = 5.0,
                 reset_on_start: bool = True, heartbeats: list[bool] | None = None) -> None:
        """``heartbeats``: per drive, whether it sends a heartbeat the master consumes (a drive
        whose 0x1017 is 0 sends none, and none is awaited after NMT start)."""
        self.master = master
        self.timeout_s = timeout_s
        self.boot_timeout_s = boot_timeout_s
        self.reset_on_start = reset_on_start
        self.event = event
        self.commissioners = commissioners or []
        self.found = [Discovery() for _ in master.nodes]
        self.since = 0.0  # bus time the current phase started
        self._step_since: list[tuple[object, float]] = [(None, 0.0)] * len(master.nodes)  # (state, since) per drive
        self.again: list[int] = []  # joints being commissioned again after a reboot
        self.heartbeats = heartbeats if heartbeats is not None else [True] * len(master.nodes)
        self._nmt_started: dict[int, float] = {}  # joint -> NMT start sent in recovery

    def restart(self, t_bus: float) -> None:
        """A new phase starts its timeouts now."""
        self.since = t_bus
        self._step_since = [(None, t_bus)] * len(self._step_since)

    # ------------------------------------------------------------------ finding the drives
    def _probe_timeout(self, j: int) -> float:
        return self.commissioners[j].timeout_s if j < len(self.commissioners) else self.timeout_s

    def _found(self, j: int, how: str, t_bus: float) -> None:
        d = self.found[j]
        d.how, d.t_s = how, t_bus
        m = self.master
        m.sdo_inbox[j] = []  # probe answers are not commissioning's
        if j < len(self.commissioners):
            m.sdo_listening[j] = True
            for req in self.commissioners[j].start(t_bus):
                m.send_sdo(j, req, t_bus)

    def _reset(self, j: int, t_bus: float) -> None:
        self.found[j].reset_s = t_bus
        self.master.send_nmt(NmtCommand.RESET_COMMUNICATION, t_bus, self.master.nodes[j])

    def boot(self, t_bus: float) -> bool:
        """Find the drives (see the module's docstring); each found drive's commissioning starts
        at once and runs here too.  True once every drive is found; raises past the boot wait."""
        m = self.master
        found = self.found
        started = [d.how is not None for d in found]
        for t, j in m.take_bootups():
            d = found[j]
            if d.how is None:
                after = d.reset_s is not None and t - d.reset_s <= self._probe_timeout(j) + 1e-9
                self._found(j, "after reset" if after else "boot-up", t_bus)
            elif started[j]:
                self._commission_again(j, t_bus, "during commissioning")
        for j, d in enumerate(found):
            if d.how is not None:
                continue
            hb, state = m.heartbeat_s[j], m.nmt_states[j]
            if hb is not None and state is not NmtState.BOOTUP and (d.reset_s is None or hb > d.reset_s):
                if state in (NmtState.OPERATIONAL, NmtState.STOPPED) and d.reset_s is None:
                    d.nmt_state = state.name
                    if self.reset_on_start:
                        self._reset(j, t_bus)  # a previous master's configuration: start from power-on values
                        continue
                    m.send_nmt(NmtCommand.ENTER_PRE_OPERATIONAL, t_bus, m.nodes[j])
                d.nmt_state = state.name if state is not None else None
                self._found(j, "heartbeat", t_bus)
                continue
            if m.sdo_listening[j] and m.sdo_inbox[j]:  # any answer to a probe, even an abort
                self._found(j, "SDO probe", t_bus)
                continue
            if t_bus - self.since < LISTEN_S - 1e-9:
                continue
            wait = self._probe_timeout(j)
            if d.probe_s is None or t_bus - d.probe_s > wait + 1e-9:
                if d.probe_s is not None and d.reset_s is None and self.reset_on_start:
                    self._reset(j, t_bus)  # the next probe one timeout later, not into its reset
                    d.probe_s = t_bus
                    continue
                m.sdo_listening[j] = True
                m.send_sdo(j, PROBE, t_bus)
                d.probes += 1
                d.probe_s = t_bus
        self._commission(t_bus, before=started, only=None)
        if all(d.how is not None for d in found):
            at_once = all(d.t_s == t_bus for d in found)
            self.event(t_bus, None, "booted", "every node booted; commissioning starts" if at_once else
                       "every node found (report.json drives.found); each commissioned from when it was found")
            return True
        if t_bus - self.since > self.boot_timeout_s:
            raise BringupError(self._missing(t_bus))
        return False

    def _missing(self, t_bus: float) -> str:
        """One line: the missing nodes and what was tried on each."""
        m = self.master
        parts = []
        for j, d in enumerate(self.found):
            if d.how is not None:
                continue
            tried = [f"{d.probes} SDO upload(s) of 0x1000 unanswered"]
            if d.reset_s is not None:
                tried.append(f"NMT reset communication at {d.reset_s:.2f} s, no boot-up after it")
            elif not self.reset_on_start:
                tried.append("no NMT reset (master.reset_on_start: false)")
            parts.append(f"node {m.nodes[j]}: {', '.join(tried)}")
        missing = [str(m.nodes[j]) for j, d in enumerate(self.found) if d.how is None]
        return (f"drive node(s) {', '.join(missing)} not found within {self.boot_timeout_s:g} s "
                f"(master.boot_timeout_s): no boot-up or heartbeat; {'; '.join(parts)}")

    # ------------------------------------------------------------------ commissioning
    def _commission(self, t_bus: float, before: list[bool] | None, only: list[int] | None) -> None:
        """One step of the drives' commissioning: those started and not done (``before``: only
        those started before this cycle; ``only``: just these joints).  A drive that cannot be
        commissioned is a BringupError."""
        m = self.master
        for j, c in enumerate(self.commissioners):
            if c.done or c.started_s is None or (before is not None and not before[j]) or (only is not None and j not in only):
                continue
            inbox, m.sdo_inbox[j] = m.sdo_inbox[j], []
            try:
                for data in inbox:
                    for req in c.on_response(data, t_bus):
                        m.send_sdo(j, req, t_bus)
                for req in c.step(t_bus):
                    m.send_sdo(j, req, t_bus)
            except CommissioningError as exc:
                for req in c.flush():
                    m.send_sdo(j, req, t_bus)
                raise BringupError(str(exc)) from None
            if c.done and c.found is not None:
                m.sdo_listening[j] = False
                warned = len(m.limit_warnings)
                try:
                    m.configure(j, c.plan, c.found)  # refuses a torque limit the wire cannot carry
                except CommissioningError as exc:
                    raise BringupError(str(exc)) from None
                for line in m.limit_warnings[warned:]:
                    self.event(t_bus, m.nodes[j], "torque_limit", line)
                self.event(t_bus, m.nodes[j], "commissioned",
                           f"{c.transfers} SDO transfers in {c.seconds * 1e3:.1f} ms ({c.plan.eds_name})")

    def configure(self, t_bus: float) -> bool:
        """One step of every drive's commissioning; True once all are done (NMT start then
        sent).  A drive that cannot be commissioned is a BringupError of one line."""
        for t, j in self.master.take_bootups():
            self._commission_again(j, t_bus, "during commissioning")
        self._commission(t_bus, before=None, only=None)
        if all(c.done for c in self.commissioners):
            self.again = []  # commissioned again before NMT start: the broadcast starts them too
            self.master.send_nmt(NmtCommand.START, t_bus)
            self.event(t_bus, None, "nmt_start", "every drive commissioned; NMT start sent")
            return True
        return False

    def _commission_again(self, j: int, t_bus: float, when: str | None) -> None:
        """Drive ``j`` booted again: its dictionary is at power-on values, so it is commissioned
        from the start (then NMT start for it alone, once bring-up is past NMT start).
        ``when``: the event's words (None: the caller reports it)."""
        m = self.master
        self.found[j].reboots += 1
        m.rebooted(j)
        if when is not None:
            self.event(t_bus, m.nodes[j], "drive_rebooted", f"boot-up {when}: the drive reset itself (power-on "
                       "values, pre-operational); commissioning it again")
        if j >= len(self.commissioners):
            return
        old = self.commissioners[j]
        c = self.commissioners[j] = Commissioner(old.plan, timeout_s=old.timeout_s, retries=old.retries)
        m.sdo_inbox[j] = []
        m.sdo_listening[j] = True
        for req in c.start(t_bus):
            m.send_sdo(j, req, t_bus)
        if j not in self.again:
            self.again.append(j)

    def rebooted(self, t_bus: float, commission: bool) -> list[int]:
        """Boot-ups past NMT start: the joints of the drives that sent one.  Each gets no RPDO
        from now on, and with ``commission`` it is commissioned again (`recommission`)."""
        js = sorted({j for _, j in self.master.take_bootups()})
        for j in js:
            if commission:
                self._commission_again(j, t_bus, None)
            else:
                self.found[j].reboots += 1
                self.master.rebooted(j)
        return js

    def recommission(self, t_bus: float) -> bool:
        """One step of commissioning the rebooted drives again; True once none is left (each
        sent NMT start as it finished).  A failure is a BringupError."""
        self._commission(t_bus, before=None, only=self.again)
        m = self.master
        for j in [j for j in self.again if self.commissioners[j].done]:
            self.again.remove(j)
            m.send_nmt(NmtCommand.START, t_bus, m.nodes[j])
            self._nmt_started[j] = t_bus  # its heartbeat says operational by the next cycle
            self.event(t_bus, m.nodes[j], "nmt_start", "commissioned again after its reboot; NMT start sent")
        return not self.again

    # ------------------------------------------------------------------ enabling
    def enable(self, t_bus: float, zeros: list[float]) -> bool:
        """True once every drive is in Operation enabled; else the next enable step is sent."""
        m = self.master
        if m.all_enabled and not self.again:
            # Lely's boot slave: a heartbeat the master consumes is awaited once (a drive found
            # by its SDO probe has sent none yet; its 0x1017 was written in commissioning)
            waiting = [nd for nd, hb, sends in zip(m.nodes, m.heartbeat_s, self.heartbeats) if hb is None and sends]
            if not waiting:
                return True
            if t_bus - self.since > self.timeout_s:
                raise BringupError(f"drive node(s) {', '.join(map(str, waiting))} sent no heartbeat within "
                                   f"{self.timeout_s:g} s of NMT start (0x1017 was written in commissioning)")
            m.write(zeros, m.enable_controlwords(), t_bus)
            return False
        self.check_steps(t_bus, "the enable sequence")
        m.write(zeros, m.enable_controlwords(), t_bus)
        return False

    def reenable(self, t_bus: float, zeros: list[float]) -> bool | None:
        """After a quick stop: True once re-enabled with fresh feedback, None once recovery has
        taken too long (4 bring-up timeouts), else False with the next step sent.  A drive whose
        heartbeat says it left operational (0x1029 error behaviour: CiA 301's default 0 goes to
        pre-operational) is NMT-started again first, once per bring-up timeout: no RPDO of the
        enable sequence reaches it before."""
        m = self.master
        if m.all_enabled and m.all_fresh and not self.again:
            return True
        if t_bus - self.since > 4 * self.timeout_s:
            return None
        for j, st in enumerate(m.nmt_states):
            if st is NmtState.PRE_OPERATIONAL or st is NmtState.STOPPED:
                if j in self.again:
                    continue  # commissioned again: NMT start when that is done
                sent = self._nmt_started.get(j)
                if sent is None or t_bus - sent > self.timeout_s:
                    self._nmt_started[j] = t_bus
                    m.send_nmt(NmtCommand.START, t_bus, m.nodes[j])
                    self.event(t_bus, m.nodes[j], "nmt_start", f"its heartbeat reports {st.name}: NMT start "
                               "again, then the enable sequence")
            else:
                self._nmt_started.pop(j, None)
        m.write(zeros, m.enable_controlwords(), t_bus)
        return False

    def check_steps(self, t_bus: float, what: str) -> None:
        """A drive whose state has not moved for the timeout is named (bring-up, recovery)."""
        m = self.master
        for j, (st, cw) in enumerate(zip(m.states, m.last_controlwords)):
            prev, since = self._step_since[j]
            if st is not prev or j in self.again:
                self._step_since[j] = (st, t_bus)
            elif t_bus - since > self.timeout_s:
                state = st.value if st is not None else "no statusword received"
                raise BringupError(f"drive node {m.nodes[j]} did not answer {what} (controlword 0x{cw:04X}) "
                                   f"within {self.timeout_s:g} s; its state: {state}")
