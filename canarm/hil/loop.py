"""The controller side of a real-time run: the options, the floors call, and the HIL loop.

`run_control` measures the floors first (wake-up probe, echo probe against the drive
process), then runs `ControllerLoop` on wall-clock deadlines: at each deadline SYNC, wait for
every TPDO1 (up to what is left of the period after the spin and a compute margin),
`after_feedback` (control law, RPDO1 out), drain what else arrived, sleep-then-spin to the
next deadline.  Several buses (``bus.buses``): one `CanMaster` per bus (`MasterGroup`), a SYNC
on every bus at the deadline, the wait is for every bus's TPDO1s (received as one through
`BusSet`), then every bus's RPDO1s go out; the echo floor runs on the first bus.

Ctrl-C and SIGTERM only set a flag; the loop sees it at the next cycle boundary and lets the
controller shut the drives down (torque ramped to zero, Shutdown, NMT stop) before the
outputs are closed.
"""

from __future__ import annotations

import os
import threading
import time
from array import array
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TextIO

from dynamics.linalg import NotPositiveDefiniteError
from protocol.cia402 import ControlCommand
from protocol.echo import ECHO_REQUEST_ID
from protocol.errors import ProtocolError
from protocol.frames import Function, cob_id

from . import floors as fl
from .buses import LOOPBACK_INTERFACES, kind_table
from .busset import BusSet
from .matching import FeedbackMatcher
from .scheduler import DeadlineScheduler, RealtimeSettings, default_cpus
from .outputs import LoopOutputs
from .probe import HostProbe, ProbeRecord, probe_cpu
from ..run.loop import ControllerLoop
from ..run.progress import Progress
from ..run.records import BringupError, RunError, RunResult
from ..run.setup import RunSetup
from ..scenario.schema import Timing


# ---------------------------------------------------------------------------- signals
class Stopper:
    """A stop request as the loops read it: ``stop()`` is true once requested, ``requested``
    says why.  Wraps the CLI's `canarm.interrupt.StopFlag` (set by SIGINT/SIGTERM, read
    once per cycle), a plain callable (a thread's event), or nothing."""

    def __init__(self, source: Any = None) -> None:
        self.source = source

    def __call__(self) -> bool:
        s = self.source
        if s is None:
            return False
        return bool(s()) if callable(s) else bool(s)

    @property
    def requested(self) -> str | None:
        if not self():
            return None
        return getattr(self.source, "reason", None) or "stop requested"


# ---------------------------------------------------------------------------- options
@dataclass
class RealtimeOptions:
    """How a real-time run is set up (the CLI's flags)."""

    realtime_settings: bool = True  # try SCHED_FIFO, CPU affinity, mlockall, timer slack
    priority: int = 80
    controller_cpu: int | None = -1  # -1: automatic (the last CPU); None: do not pin
    sim_cpu: int | None = -1  # -1: automatic (the first CPU); None: do not pin
    floor_cycles: int | None = None  # None: as many as the run has cycles; 0: no floors
    ready_timeout_s: float = 20.0
    echo_wait_s: float = 5.0  # control alone: how long to look for an echo peer
    progress: TextIO | None = None
    label: str = "realtime"
    strict: bool = False  # drive.watchdogs: enforce, whatever the scenario says
    probe: bool = True  # the host probe beside the loop (attributes missed cycles to host or own)

    def cpus(self) -> tuple[int | None, int | None]:
        auto_ctrl, auto_sim = default_cpus()
        ctrl = auto_ctrl if self.controller_cpu == -1 else self.controller_cpu
        sim = auto_sim if self.sim_cpu == -1 else self.sim_cpu
        return ctrl, sim


def spin_ns(t: Timing) -> int:
    """``timing.spin_us`` (default 200 µs), in ns, at most one period."""
    period_ns = round(1e9 / t.rate_hz)
    return min(period_ns, int(round(t.spin_us * 1e3)))


def feedback_wait_ns(period_ns: int, spin: int) -> int:
    """How long after its SYNC a cycle waits for feedback: what is left of the period after
    the spin and a compute margin (a quarter period, at least 150 µs), at least a quarter
    period.  Feedback later than that is handled as missing (the controller holds its last
    state), because a cycle that overran would cost a SYNC, and the drives' SYNC watchdog
    is stricter than the controller's missing-feedback rule.  1 kHz, 200 µs spin: 550 µs."""
    return max(period_ns // 4, period_ns - spin - max(150_000, period_ns // 4))


class Peer(Protocol):
    """The drive side as the loop sees it (`SimThread`, `SimProcess`): ``check()`` raises
    when it has failed."""

    def check(self) -> None: ...


MAX_FLOOR_CYCLES = 10_000


@dataclass
class ControlRecords:
    """Per bus cycle (SYNC), in the order sent."""

    sync_ns: array = field(default_factory=lambda: array("q"))  # monotonic, at the deadline wake-up
    sync_epoch: array = field(default_factory=lambda: array("d"))  # wall clock, same instant
    expect: array = field(default_factory=lambda: array("b"))  # the drives were to answer
    compute_ns: array = field(default_factory=lambda: array("q"))  # last TPDO1 in → after_feedback out
    command_ns: array = field(default_factory=lambda: array("q"))  # last TPDO1 in → last RPDO1 sent
    update_ns: array = field(default_factory=lambda: array("q"))  # the control law's update() alone
    fresh: array = field(default_factory=lambda: array("b"))  # every TPDO1 in before the wait limit
    missed_before: array = field(default_factory=lambda: array("q"))  # deadlines skipped before it
    # ns in each of probe.PHASES (feedback wait, the law, sending, records), 4 per cycle
    phases_ns: array = field(default_factory=lambda: array("q"))
    # time waiting on a run queue so far (schedstat), read after each SYNC: the loop thread's,
    # plus the drives' thread's when they run in this process
    runq_ns: array = field(default_factory=lambda: array("q"))
    # ns inside the interface's send calls this cycle (SYNC, RPDOs, anything else sent), and the
    # part of it in the command path (the RPDOs' sends, within command_ns)
    send_ns: array = field(default_factory=lambda: array("q"))
    command_send_ns: array = field(default_factory=lambda: array("q"))


@dataclass
class ControlRun:
    """What `run_control` measured (the timing report is built from it)."""

    result: RunResult
    records: ControlRecords
    matcher: FeedbackMatcher
    period_ns: int
    spin_ns: int
    wait_ns: int
    missed: int = 0
    overruns: int = 0
    hil_s: float = 0.0
    wakeup_floor: fl.WakeupFloor | None = None
    echo_floor: fl.EchoFloor | None = None
    echo_unavailable: str | None = None
    settings: list[dict[str, Any]] = field(default_factory=list)
    interrupted: str | None = None
    forced_stop: bool = False
    events: list[dict] = field(default_factory=list)
    frames_rx_by_kind: Counter = field(default_factory=Counter)  # by the controller, in the loop
    ctrl_tx: Counter = field(default_factory=Counter)  # sent by the controller, by kind
    bus_timestamps: str = "bus"
    t0_ns: int = 0  # CLOCK_MONOTONIC of bus time 0 (the first deadline)
    foreign_frames: dict[str, int] = field(default_factory=dict)  # frames with our ids we did not send, by id
    probe: ProbeRecord | None = None  # the host probe's record (None: see probe_unavailable)
    probe_unavailable: str | None = None


def _force_safe_stop(loop: ControllerLoop, period_s: float, t0_ns: int) -> None:
    """Zero torque with Disable operation, SYNC, zero torque with Shutdown, SYNC: whatever
    state the loop is in, the drives end with no torque (and the log says so)."""
    m = loop.master
    n = len(m.nodes)
    zeros = [0.0] * n
    for word in (ControlCommand.DISABLE_OPERATION, ControlCommand.SHUTDOWN):
        t_bus = (time.monotonic_ns() - t0_ns) / 1e9
        m.write(zeros, [word] * n, t_bus)
        time.sleep(period_s)
        m.send_sync((time.monotonic_ns() - t0_ns) / 1e9)
        time.sleep(period_s)


def run_control(
    setup: RunSetup,
    bus: Any,
    out_dir: Path | None,
    *,
    opts: RealtimeOptions,
    stop: Callable[[], bool],
    peer: Peer | None = None,
    channel_name: str | list[str] | None = None,
    adaptive: bool | None = None,
) -> ControlRun:
    """Floors, then the real-time control loop until the controller has shut the drives down.
    ``bus`` and ``channel_name``: one each, or a list (one per bus of ``setup.bus_nodes``)."""
    s = setup.scenario
    buses = bus if isinstance(bus, list) else [bus]
    several = len(buses) > 1
    names = channel_name if isinstance(channel_name, list) else [channel_name] * len(buses)
    period_ns = round(setup.period_s * 1e9)
    spin = spin_ns(s.timing)
    wait = feedback_wait_ns(period_ns, spin)
    nodes = list(s.bus.nodes)
    n = len(nodes)
    progress = opts.progress
    loop = ControllerLoop(setup, buses if several else buses[0], out_dir, adaptive=adaptive,
                          channel_name=names if several else names[0], progress=progress, label=opts.label)
    masters = loop.master.masters if several else [loop.master]
    rec = ControlRecords()
    injected: list[dict] = []
    horizon = max(2, int(round(0.05 / setup.period_s)))  # 50 ms of cycles
    matcher = FeedbackMatcher(n, horizon, rec.sync_ns, rec.sync_epoch)
    run = ControlRun(loop.result, rec, matcher, period_ns, spin, wait)
    watch = loop.master.foreign
    loopback = s.bus.interface in LOOPBACK_INTERFACES
    for m in masters:
        m.foreign.loopback = loopback
        if loopback and s.faults:
            # The injector may change or drop a frame after the master sent it, so its loopback
            # would not match: no second-master watch in that combination.
            m.foreign.enabled = False
    ctrl_cpu, sim_cpu = opts.cpus()
    check_peer = peer.check if peer is not None else (lambda: None)
    rts = RealtimeSettings(enabled=opts.realtime_settings, priority=opts.priority, cpu=ctrl_cpu)
    probe = _start_probe(run, opts, out_dir, ctrl_cpu, sim_cpu)
    try:
        rts.apply()
        run.settings = rts.as_list()
        floor_cycles = default_floor_cycles(setup.cycles) if opts.floor_cycles is None else opts.floor_cycles
        if floor_cycles > 0 and not stop():
            _floors(run, buses[0], floor_cycles, opts, stop)
        if not stop():
            for b in buses:
                _drain(b)
            injectors = []
            if s.faults:  # the controller's frames through the fault injector, on bus time
                from ..run.faults import FaultInjector

                for m, b in zip(masters, buses):
                    m.bus = FaultInjector(b, s.faults, "controller", s.seed,
                                          lambda: (time.monotonic_ns() - run.t0_ns) / 1e9 if run.t0_ns else 0.0,
                                          injected)
                    injectors.append(m.bus)
            # Received straight from the buses: the injector changes what is sent, not what comes.
            rx = BusSet(buses, "canarm-ctrl-rx")
            try:
                _hil(run, loop, rx, stop, check_peer, nodes, [m.handle for m in masters], peer)
            finally:
                rx.close()
                for inj in injectors:
                    inj.shutdown()
        elif run.interrupted is None:
            run.interrupted = stop_reason(stop)
            loop.fail("interrupted", f"interrupted ({run.interrupted}) before the control loop started")
    finally:
        rts.restore()
        if probe is not None:
            run.probe, run.probe_unavailable = probe.finish()
        run.events = list(getattr(loop, "events", [])) + injected
        loop.close()
        for (kind, _dlc), cnt in loop.master.tx.items():
            run.ctrl_tx[kind] += cnt
        run.foreign_frames = {f"0x{cid:03X}": n for cid, n in sorted(watch.counts.items())}
    return run


def _open_schedstat(tid: int | None = None) -> int:
    """A thread's /proc schedstat (time on the CPU, time waiting on a run queue, slices): this
    one's, or thread ``tid`` of this process; -1 where there is none.  The loop reads how long
    it waited for its CPU each cycle, so a stall of the controller's own CPU (another task at its
    priority, the hypervisor) counts as the host's, which a probe on the other CPU cannot see;
    and, with the drives in a thread of this process (virtual), how long that thread waited for
    its CPU: the loop cannot run while a thread that holds the GIL is kept off its CPU."""
    try:
        return os.open("/proc/thread-self/schedstat" if tid is None else f"/proc/self/task/{tid}/schedstat",
                       os.O_RDONLY)
    except OSError:
        return -1


def _start_probe(run: ControlRun, opts: RealtimeOptions, out_dir: Path | None, ctrl_cpu: int | None,
                 sim_cpu: int | None) -> HostProbe | None:
    """The host probe, running before this returns (or the reason it is not, in the run)."""
    if not opts.probe:
        run.probe_unavailable = "not requested (--no-probe)"
        return None
    import tempfile

    where = out_dir if out_dir is not None else Path(tempfile.gettempdir())
    probe = HostProbe(run.period_ns, where / f".canarm-probe-{os.getpid()}.bin", cpu=probe_cpu(ctrl_cpu, sim_cpu),
                      priority=opts.priority, rt=opts.realtime_settings)
    why = probe.wait_ready(opts.ready_timeout_s)
    if why is not None:
        run.probe_unavailable = why
        return None
    return probe


def default_floor_cycles(run_cycles: int) -> int:
    """Each floor probe is as long as the run, at most `MAX_FLOOR_CYCLES`: the floors must not
    double a long run, and 10 000 cycles resolve a 0.1 % miss rate."""
    return min(run_cycles, MAX_FLOOR_CYCLES)


def stop_reason(stop: Callable[[], bool]) -> str:
    return getattr(stop, "requested", None) or "stop requested"


def _drain(bus: Any) -> None:
    while bus.recv(0.0) is not None:
        pass


def _floors(run: ControlRun, bus: Any, cycles: int, opts: RealtimeOptions, stop: Callable[[], bool]) -> None:
    p = opts.progress
    seconds = cycles * run.period_ns / 1e9
    if p is not None:
        p.write(f"floor: wake-up probe, {cycles} cycles ({seconds:g} s)\n")
        p.flush()
    bar = Progress(seconds, p, "wake-up floor")
    run.wakeup_floor = fl.wakeup_probe(cycles, run.period_ns, run.spin_ns, stop=stop,
                                       progress=lambda i: bar.update(i * run.period_ns / 1e9))
    bar.done()
    if stop():
        return
    if not fl.echo_ping(bus, opts.echo_wait_s, stop=stop):
        run.echo_unavailable = f"no echo peer answered id 0x{ECHO_REQUEST_ID:03X} within {opts.echo_wait_s:g} s " \
                               "(canarm sim answers it)"
        if p is not None:
            p.write(f"floor: echo probe skipped: {run.echo_unavailable}\n")
        return
    if p is not None:
        p.write(f"floor: echo round trip, {cycles} cycles ({seconds:g} s)\n")
        p.flush()
    _drain(bus)
    bar = Progress(seconds, p, "echo floor")
    run.echo_floor = fl.echo_probe(bus, cycles, run.period_ns, run.spin_ns, run.wait_ns, stop=stop,
                                   progress=lambda i: bar.update(i * run.period_ns / 1e9))
    bar.done()


def _hil(run: ControlRun, loop: ControllerLoop, rx: BusSet, stop: Callable[[], bool], check_peer: Callable[[], None],
         nodes: list[int], handlers: list[Callable[[Any], None]], peer: Any = None) -> None:
    """The loop proper.  Errors end it with a forced safe stop; a stop request hands it to
    the controller's own shutdown (torque ramp, Shutdown, NMT stop).  ``handlers``: each bus's
    master's ``handle``, by the bus index `BusSet.recv` gives."""
    rec = run.records
    matcher = run.matcher
    period_ns, wait_ns = run.period_ns, run.wait_ns
    master = loop.master
    recv = rx.recv
    mono = time.monotonic_ns
    wall = time.time
    tpdo1_joint = {cob_id(Function.TPDO1, nd): j for j, nd in enumerate(nodes)}
    # The master's own ids go to the master, which tells its own frames looped back from a
    # second master's; the echo probe's requests are ours alone.
    master_ids = frozenset({int(Function.NMT), int(Function.SYNC)} | {cob_id(Function.RPDO1, nd) for nd in nodes})
    kinds = kind_table(nodes)
    rx_kinds = run.frames_rx_by_kind
    t0 = 0
    period_s = period_ns / 1e9
    bus_ts: bool | None = None  # are the bus's timestamps on this machine's wall clock?
    prev_wake: int | None = None
    shutdown_cycles = 0
    max_shutdown_cycles = max(100, int(round(2.0 / period_s)))
    has_interrupt = hasattr(loop, "interrupt")
    c = -1
    # The command path is feedback in → law → RPDO1s out; bus.log lines are formatted after it.
    command_ns = rec.command_ns
    phases = rec.phases_ns
    runq = rec.runq_ns
    pread = os.pread
    runq_fd = _open_schedstat()
    peer_tid = getattr(peer, "native_id", None) if isinstance(peer, threading.Thread) else None
    peer_fd = _open_schedstat(peer_tid) if runq_fd >= 0 and peer_tid is not None else -1
    out = LoopOutputs(loop, rec.update_ns)  # (starts threads: before the first deadline is set)
    sched = DeadlineScheduler(period_ns, run.spin_ns)
    t0 = run.t0_ns = sched.deadline_ns  # bus time 0 is the first deadline
    t_start = mono()

    def take(got: tuple[int, Any], c_now: int) -> None:
        nonlocal bus_ts
        t_rx = mono()
        i, msg = got
        handle = handlers[i]
        cid = msg.arbitration_id
        if cid in master_ids:  # our own, looped back (udp_multicast), or a second master's
            msg.timestamp = (t_rx - t0) / 1e9
            handle(msg)
            return
        if cid == ECHO_REQUEST_ID:  # the echo probe's, looped back
            return
        rx_kinds[kinds.get(cid, "other")] += 1
        j = tpdo1_joint.get(cid)
        if j is not None and c_now >= 0:
            if bus_ts is None:
                bus_ts = abs(msg.timestamp - wall()) < 0.5
                run.bus_timestamps = "bus" if bus_ts else "handled"
            arrived = msg.timestamp if bus_ts else rec.sync_epoch[c_now] + (t_rx - rec.sync_ns[c_now]) / 1e9
            matcher.on_tpdo1(j, c_now, t_rx, arrived)
        msg.timestamp = (t_rx - t0) / 1e9  # bus.log: the time this node handled it, on the run's clock
        handle(msg)

    try:
        while not loop.done:
            if stop():
                if run.interrupted is None:
                    run.interrupted = stop_reason(stop)
                    if has_interrupt:
                        loop.interrupt(f"interrupted ({run.interrupted})")
                    else:
                        raise KeyboardInterrupt(run.interrupted)
                shutdown_cycles += 1
                if shutdown_cycles > max_shutdown_cycles:
                    raise RunError(f"the controller did not finish its shutdown within {max_shutdown_cycles} cycles")
            wake = sched.wait()
            epoch = wall()
            c += 1
            t_bus = (wake - t0) / 1e9
            out.send_ns = out.command_send_ns = 0
            loop.sync(t_bus)
            t_synced = mono()
            if runq_fd >= 0:  # (while the feedback is on its way)
                w = int(pread(runq_fd, 64, 0).split()[1])
                if peer_fd >= 0:
                    w += int(pread(peer_fd, 64, 0).split()[1])
                runq.append(w)
            rec.sync_ns.append(wake)
            rec.sync_epoch.append(epoch)
            rec.missed_before.append(sched.last_missed)
            expect = loop.k >= 0
            rec.expect.append(expect)
            matcher.on_sync(c, expect)
            limit = wake + wait_ns
            t_fb = -1
            # Wait for this cycle's feedback (every TPDO1), up to the wait limit.
            while not master.all_fresh:
                left = limit - mono()
                got = recv(left / 1e9 if left > 0 else 0.0)
                if got is None:
                    if mono() >= limit:
                        break
                    continue
                take(got, c)
                if master.all_fresh:
                    t_fb = mono()
            fresh = master.all_fresh
            out.law_ns = 0
            t_waited = mono()
            loop.after_feedback((t_waited - t0) / 1e9, (wake - prev_wake) / 1e9 if prev_wake is not None else None,
                                skipped_cycles=sched.last_missed)
            done = mono()
            rec.fresh.append(fresh)
            ok = fresh and t_fb >= 0
            rec.compute_ns.append(done - t_fb if ok else -1)
            t_cmd = out.t_cmd
            command_ns.append(t_cmd - t_fb if ok and t_cmd > t_fb else -1)
            rec.command_send_ns.append(out.command_send_ns if ok and t_cmd > t_fb else -1)
            prev_wake = wake
            out.flush()
            # Whatever else came (TPDO2, heartbeats, our own frames looped back) is handled now,
            # so that it is logged before the next SYNC.
            got = recv(0.0)
            while got is not None:
                take(got, c)
                got = recv(0.0)
            # the cycle's time by phase: SYNC and RPDO1s out are "sending", trace and bus.log "records"
            law = out.law_ns
            sent = t_cmd if t_cmd > t_waited else t_waited + law
            phases.extend((t_waited - t_synced, law, t_synced - wake + sent - t_waited - law, mono() - sent))
            rec.send_ns.append(out.send_ns)
            if c & 255 == 0:
                check_peer()
    except NotPositiveDefiniteError as exc:
        loop.fail("failed", f"M^ not positive definite at cycle {loop.result.cycles_done}: {exc}")
        loop.result.mass_matrix_not_pd = True
        run.forced_stop = True
    except RunError as exc:  # BringupError: a drive that does not answer, the set-up's fault (exit 2)
        loop.fail("bringup_failed" if isinstance(exc, BringupError) else "failed", str(exc))
        run.forced_stop = True
    except ProtocolError as exc:  # a value the wire cannot carry: the set-up's, reported as exit 2
        loop.fail("protocol_error", f"{type(exc).__name__}: {exc}")
        run.forced_stop = True
    except KeyboardInterrupt:  # only with a ControllerLoop that has no interrupt()
        loop.fail("interrupted", f"interrupted at cycle {loop.result.cycles_done} of {loop.n_cycles}")
        run.forced_stop = True
    finally:
        run.hil_s = (mono() - t_start) / 1e9
        for fd in (runq_fd, peer_fd):
            if fd >= 0:
                os.close(fd)
        run.missed, run.overruns = sched.missed, sched.overruns
        if run.forced_stop:
            _force_safe_stop(loop, period_s, t0)
        # Stragglers: a late TPDO1 is still matched, a TPDO2 still logged.
        end = mono() + max(20_000_000, 3 * period_ns)
        while True:
            left = end - mono()
            if left <= 0:
                break
            got = recv(left / 1e9)
            if got is not None:
                take(got, c)
        matcher.finish()
        out.close()
        if run.interrupted is not None:
            loop.fail("interrupted", f"interrupted ({run.interrupted}) at cycle {loop.result.cycles_done} of {loop.n_cycles}; "
                                     "drives shut down")
