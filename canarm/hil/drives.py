"""The drive side of a real-time run: the simulated drives on a real bus, alone (``canarm
sim``), in a thread of the controller's process, or as its child process.

`run_sim` uses a blocking receive with a timeout; every frame goes to `DriveSimulator.handle`
with the drive's own clock (monotonic seconds since it started); on each SYNC the measured
wall time since the previous SYNC is passed as ``elapsed_s``, so the controller's jitter
reaches the plant, and the SYNC inter-arrival jitter is recorded as a drive would measure it.
``tick(t_s)`` runs on every iteration.  It answers echo requests at once, for the echo floor.
Its lifetime is its controller's: a thread is stopped by it, a child process by SIGTERM, and
ends by itself when its parent exits.  Alone (``canarm sim``), it also stops after
``idle_timeout_s`` without SYNC once SYNCs have started.  It then switches the power stages
off and always writes its JSON.

Several buses (``bus.buses``): one `SimBusNode` per bus on one `DriveSimulator`, every bus
received through one `BusSet`.  Each bus's SYNC latches and samples that bus's drives, with
the wall time since that bus's previous SYNC; the SYNCs of one cycle (one per bus, within half
a period of the first) carry the first one's time, so the arm advances once per cycle.  The
report's SYNC figures are the first bus's, and ``buses`` has each bus's own.
"""

from __future__ import annotations

import inspect
import json
import os
import selectors
import signal
import subprocess
import sys
import threading
import time
from array import array
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from protocol.echo import ECHO_REPLY_ID, ECHO_REQUEST_ID, echo_sequence
from protocol.errors import ProtocolError
from protocol.frames import Function, cob_id
from protocol.pdo_default import RPDO1_FRAME
from protocol.sync import SYNC_COUNTER_MAX, decode_sync

from .buses import BusOpenError, kind_table
from .busset import BusSet
from .floors import PING_BASE, stats_us
from .loop import Stopper
from .scheduler import RealtimeSettings
from .verdict import Arrivals
from ..run.records import RunError
from ..run.report import write_json
from ..run.setup import RunSetup
from ..scenario.schema import to_plain

SIM_JSON = "sim.json"
SIM_REPORT_VERSION = 1
READY_LINE = "canarm sim: ready"


def run_sim(
    setup: RunSetup,
    bus: Any,
    *,
    channel_name: str | list[str] | None = None,
    stop: Any = None,
    idle_timeout_s: float = 2.0,
    parent_pid: int | None = None,
    on_ready: Callable[[], None] | None = None,
    settings: list[dict[str, Any]] | None = None,
    interface: str = "",
    channel: str = "",
    progress: TextIO | None = None,
    json_path: Path | None = None,
) -> dict[str, Any]:
    """The drives on ``bus`` until stopped, orphaned (``parent_pid``: checked every 100 ms,
    whatever the traffic) or, with ``idle_timeout_s`` > 0, idle; returns the drive-side report
    (also written to ``json_path``, whatever ended the loop).

    It also measures what a drive's watchdogs would see: the gaps between SYNCs, between the
    valid RPDO1s of each node and between echo requests, on the bus's timestamps when they are
    on this machine's wall clock (the time the frame reached this side, before this process
    got to run), else on the time it handled the frame.  ``bus`` and ``channel_name``: one
    each, or a list (one per bus of ``setup.bus_nodes``)."""
    from firmware_sim.node import SimBusNode

    s = setup.scenario
    nodes = list(s.bus.nodes)
    sim = setup.simulator()
    raw_buses = bus if isinstance(bus, list) else [bus]
    n_bus = len(raw_buses)
    several = n_bus > 1
    names = channel_name if isinstance(channel_name, list) else [channel_name] * n_bus
    # Fault injection on the frames the drives send; its clock, like the controller's, is
    # bus time: seconds since the first SYNC (0 until then).
    first_sync: list[int] = []
    injected: list[dict] = []
    tx_buses = list(raw_buses)
    if s.faults:
        from ..run.faults import FaultInjector

        tx_buses = [FaultInjector(b, s.faults, "drive", s.seed,
                                  lambda: (time.monotonic_ns() - first_sync[0]) / 1e9 if first_sync else 0.0, injected)
                    for b in raw_buses]
    resetters = [(i, b) for i, b in enumerate(tx_buses) if any(f.kind == "reset" for f in s.faults)]
    if resetters:
        from ..run.faults import reset_node_frame
    sim_nodes = [SimBusNode(b, sim, name, i if several else None) for i, (b, name) in enumerate(zip(tx_buses, names))]
    kinds = kind_table(nodes)
    tx: Counter = Counter()
    rx: Counter = Counter()
    base_send = sim.send

    def send(cid: int, data: bytes, timestamp: float) -> None:
        base_send(cid, data, timestamp)
        tx[kinds.get(cid, "other")] += 1

    sim.send = send
    own = {cob_id(fn, n) for n in nodes for fn in (Function.TPDO1, Function.TPDO2, Function.HEARTBEAT)}
    own |= {cob_id(Function.SYNC, n) for n in nodes} | {ECHO_REPLY_ID}  # EMCY, echo replies
    stop = Stopper(stop)
    sync_id = int(Function.SYNC)
    handle = sim.handle
    takes_error_flag = "is_error_frame" in inspect.signature(handle).parameters
    tick = getattr(sim, "tick", None)
    import can

    mono = time.monotonic_ns
    period_ns = round(setup.period_s * 1e9)
    idle_ns = int(idle_timeout_s * 1e9) if idle_timeout_s > 0 else None
    timeout_s = max(setup.period_s / 2, 1e-4)
    t0 = mono()
    epoch0 = time.time()
    rpdo_index = {cob_id(Function.RPDO1, n): j for j, n in enumerate(nodes)}
    rpdo_len = RPDO1_FRAME.codec.size
    arrivals = Arrivals(len(nodes), n_bus)
    on_wall: bool | None = None  # are the bus's timestamps on this machine's wall clock?
    next_parent_check = t0
    if hasattr(sim, "start"):
        sim.start(0.0)
    if on_ready is not None:
        on_ready()
    sync_ns = [array("q") for _ in range(n_bus)]  # per bus
    counters = [array("h") for _ in range(n_bus)]
    rx_bus = [Counter() for _ in range(n_bus)]
    last_syncs: list[int | None] = [None] * n_bus
    last_sync: int | None = None  # any bus's
    cycle_ns = 0  # several buses: the first SYNC of this cycle, and the buses whose SYNC came since
    cycle_buses: set[int] = set()
    half_period_ns = period_ns // 2
    echoes = 0
    error_frames = 0
    ignored: Counter = Counter()  # 29-bit and RTR frames
    reason = "stopped"
    error: str | None = None
    rx_set = BusSet(raw_buses, "canarm-sim-rx")
    recv = rx_set.recv
    t = t0
    try:
        while True:
            if stop():
                reason = stop.requested or "stop requested"
                break
            got = recv(timeout_s)
            t = mono()
            ts = (t - t0) / 1e9
            if got is not None:
                i, msg = got
                cid = msg.arbitration_id
                if on_wall is None:
                    on_wall = abs(msg.timestamp - time.time()) < 0.5
                at = msg.timestamp - epoch0 if on_wall else ts
                if (msg.is_extended_id or msg.is_remote_frame) and not msg.is_error_frame:
                    # Every service here is 11-bit with data: a 29-bit frame whose id happens to
                    # be 0x080 is not a SYNC, nor an RTR to 0x201 an RPDO1 (CANopenNode filters
                    # on IDE and RTR too).  Counted, never handled.
                    ignored["extended" if msg.is_extended_id else "remote"] += 1
                elif cid == ECHO_REQUEST_ID:
                    if len(msg.data) == 8 and echo_sequence(msg.data) < PING_BASE:  # a probe cycle, not a ping
                        arrivals.echo.append(at)
                    tx_buses[i].send(can.Message(arbitration_id=ECHO_REPLY_ID, data=msg.data, is_extended_id=False))
                    echoes += 1
                elif msg.is_error_frame:
                    error_frames += 1
                    if several:
                        handle(cid, msg.data, ts, None, True, i)
                    elif takes_error_flag:
                        handle(cid, msg.data, ts, is_error_frame=True)
                elif cid not in own:
                    kind = kinds.get(cid, "other")
                    rx[kind] += 1
                    if several:
                        rx_bus[i][kind] += 1
                    j = rpdo_index.get(cid)
                    if j is not None and len(msg.data) == rpdo_len:
                        arrivals.rpdo[j].append(at)
                    if cid == sync_id:
                        arrivals.syncs[i].append(at)
                        prev = last_syncs[i]
                        elapsed = (t - prev) / 1e9 if prev is not None else None
                        last_sync = last_syncs[i] = t
                        if not first_sync:
                            first_sync.append(t)
                        sync_ns[i].append(t)
                        try:
                            counters[i].append(decode_sync(msg.data).counter)
                        except ProtocolError:
                            counters[i].append(-1)
                        if several:
                            if i in cycle_buses or t - cycle_ns > half_period_ns:  # a new cycle
                                cycle_ns = t
                                cycle_buses.clear()
                            cycle_buses.add(i)
                            handle(cid, msg.data, (cycle_ns - t0) / 1e9, elapsed, False, i)
                        else:
                            handle(cid, msg.data, ts, elapsed)
                    elif several:
                        handle(cid, msg.data, ts, None, False, i)
                    else:
                        handle(cid, msg.data, ts)
            for i, inj in resetters:  # a drive that resets itself (faults kind reset)
                for node in inj.resets_due():
                    handle(0x000, reset_node_frame(node), ts, None, False, i) if several else \
                        handle(0x000, reset_node_frame(node), ts)
            if tick is not None:
                tick(ts)
            if idle_ns is not None and last_sync is not None and t - last_sync > idle_ns:
                reason = f"no SYNC for {idle_timeout_s:g} s"
                break
            if parent_pid is not None and t >= next_parent_check:
                next_parent_check = t + 100_000_000
                if os.getppid() != parent_pid:
                    reason = "parent process exited"
                    break
    except BaseException as exc:  # recorded in the JSON, then raised on
        error = f"{type(exc).__name__}: {exc}"
        raise
    finally:
        rx_set.close()
        t_stop = (mono() - t0) / 1e9
        if hasattr(sim, "stop"):
            sim.stop(t_stop)
        else:  # older simulators: power stages off by hand
            for d in sim.drives:
                d.active_torque_raw = 0
                d.active_torque_Nm = 0.0
        out = _sim_report(setup, sim, sync_ns[0], counters[0], period_ns, tx, injected,
                          (first_sync[0] - t0) / 1e9 if first_sync else None, rx, echoes, error_frames,
                          status="failed" if error else "stopped", reason=error or reason,
                          settings=settings or [], interface=interface, channel=channel,
                          wall_s=(mono() - t0) / 1e9, node_tx=sum(x.tx for x in sim_nodes), t0_ns=t0)
        out["ignored_frames"] = {"extended": ignored["extended"], "remote": ignored["remote"]}
        if several:
            out["buses"] = [{"channel": ch, "nodes": list(ns), **_sync_figures(sync_ns[b], counters[b], period_ns),
                             "frames_rx": dict(sorted(rx_bus[b].items())), "frames_tx_total": sim_nodes[b].tx}
                            for b, (ch, ns) in enumerate(zip(setup.bus_channels, setup.bus_nodes))]
        out["gaps"] = arrivals.summary(nodes, setup.period_s, s.drive.sync_timeout_periods,
                                       s.drive.rpdo_timeout_ms / 1e3, "bus timestamps" if on_wall else "handled times",
                                       setup.bus_channels if several else None)
        sim.send = base_send
        if s.faults:
            for b in tx_buses:
                b.shutdown()  # the fault injectors only: the caller closes the buses it opened
        if json_path is not None:
            write_json(json_path, out)
        if progress is not None:
            j = out["sync_jitter_us"]
            p99 = f"{j['p99']:.1f} us" if j["p99"] is not None else "n/a"
            progress.write(f"canarm sim: {out['syncs']} SYNCs, jitter p99 {p99}, stopped ({out['stop_reason']})\n")
            progress.flush()
    return out


def _sync_figures(sync_ns: array, counters: array, period_ns: int) -> dict[str, Any]:
    """One bus's SYNCs as a drive on it measures them."""
    t = np.frombuffer(sync_ns, dtype=np.int64)
    d = np.diff(t) if t.size > 1 else np.empty(0, dtype=np.int64)
    k = np.maximum(1, np.rint(d / period_ns)).astype(np.int64) if d.size else d
    c = np.frombuffer(counters, dtype=np.int16).astype(np.int64)
    if c.size > 1 and c.max() >= 0:  # all -1: SYNC without a counter (master.sync_counter: false)
        step = (np.diff(c) - 1) % SYNC_COUNTER_MAX
        counter_gaps = int(np.count_nonzero(step))
    else:
        counter_gaps = 0
    return {
        "syncs": int(t.size),
        # What a drive measures: |SYNC inter-arrival − nominal period| (intervals spanning a
        # skipped cycle are counted in sync_gaps instead).
        "sync_jitter_us": stats_us(np.abs(d - k * period_ns)[k == 1] if d.size else d),
        "sync_interval_us": stats_us(d),
        "sync_gaps": int(np.count_nonzero(k > 1)) if d.size else 0,
        "sync_counter_gaps": counter_gaps,
    }


def _sim_report(setup: RunSetup, sim: Any, sync_ns: array, counters: array, period_ns: int, tx: Counter,
                injected_events: list[dict], first_sync_s: float | None,
                rx: Counter, echoes: int, error_frames: int, *, status: str, reason: str,
                settings: list[dict[str, Any]], interface: str, channel: str, wall_s: float, node_tx: int,
                t0_ns: int) -> dict[str, Any]:
    drives = getattr(sim, "drives", [])
    return {
        "canarm_sim": SIM_REPORT_VERSION,
        "status": status,
        "stop_reason": reason,
        "interface": interface,
        "channel": channel,
        "nodes": list(setup.scenario.bus.nodes),
        "rate_hz": setup.scenario.timing.rate_hz,
        **_sync_figures(sync_ns, counters, period_ns),
        "frames_rx": dict(sorted(rx.items())),
        "frames_tx": dict(sorted(tx.items())),
        "frames_tx_total": node_tx,
        "echo_replies": echoes,
        "error_frames": error_frames,
        "rx_errors": getattr(sim, "rx_errors", 0),
        "drive_states": [st.value for st in sim.states],
        "torque_at_stop_Nm": [float(getattr(dr, "active_torque_Nm", 0.0)) for dr in drives],
        # a payload event's value is a struct: plain JSON (as the lockstep report has it)
        "plant_events": [{**e, "value": to_plain(e["value"])} for e in getattr(sim, "applied_events", [])],
        "events": list(getattr(sim, "events", [])) + [
            {**e, "t_s": e["t_s"] + (first_sync_s or 0.0)} for e in injected_events],
        "realtime_settings": settings,
        "wall_s": wall_s,
        # The drive's clock (event times, t_s) is CLOCK_MONOTONIC since this instant.
        "clock_origin_monotonic_ns": t0_ns,
    }


class SimThread(threading.Thread):
    """The drives in a thread of this process (virtual buses are in-process).  A failure is
    stored in ``error`` and re-raised by the control loop."""

    def __init__(self, setup: RunSetup, bus: Any, channel_name: str | list[str], *, rt: bool, priority: int,
                 cpu: int | None, interface: str, channel: str) -> None:
        """``bus`` and ``channel_name``: one each, or a list (several buses), as `run_sim` takes them."""
        super().__init__(name="canarm-sim", daemon=True)
        self.setup, self.bus, self.channel_name = setup, bus, channel_name
        self.rt, self.priority, self.cpu = rt, priority, cpu
        self.interface, self.channel = interface, channel
        self.stop_event = threading.Event()
        self.ready = threading.Event()
        self.error: BaseException | None = None
        self.result: dict[str, Any] | None = None

    def run(self) -> None:
        try:
            with RealtimeSettings(enabled=self.rt, priority=self.priority, cpu=self.cpu, lock_memory=False,
                                     manage_gc=False) as rts:
                self.result = run_sim(self.setup, self.bus, channel_name=self.channel_name, stop=self.stop_event.is_set,
                                      idle_timeout_s=0.0, on_ready=self.ready.set,
                                      settings=rts.as_list(), interface=self.interface, channel=self.channel)
        except BaseException as exc:  # stored; the control loop re-raises it
            self.error = exc
        finally:
            self.ready.set()

    def check(self) -> None:
        if self.error is not None:
            raise RunError(f"drive simulator thread failed: {type(self.error).__name__}: {self.error}") from self.error

    def finish(self, timeout_s: float = 10.0) -> dict[str, Any] | None:
        self.stop_event.set()
        self.join(timeout_s)
        return self.result


class SimProcess:
    """``python -m canarm.cli sim`` as a child process, in its own session (a terminal's
    Ctrl-C reaches the parent only; the parent stops the child after the drives are shut
    down, and the child exits by itself if the parent dies)."""

    def __init__(self, scenario_file: Path, bus_args: list[str], out_dir: Path, *, rt: bool, priority: int,
                 cpu: int | None) -> None:
        self.json_path = out_dir / SIM_JSON
        cmd = [sys.executable, "-m", "canarm.cli", "sim", str(scenario_file), *bus_args,
               "--json", str(self.json_path), "--idle-timeout", "0",
               "--exit-with-parent", str(os.getpid()), "--priority", str(priority), "--quiet"]
        cmd += ["--cpu", str(cpu)] if cpu is not None else ["--no-cpu"]
        if not rt:
            cmd.append("--no-rt")
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parent.parent.parent)  # the repository, above canarm/
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self.stderr_path = out_dir / "sim.stderr"
        self._stderr = open(self.stderr_path, "w+")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self._stderr, stdin=subprocess.DEVNULL,
                                     start_new_session=True, env=env, text=True)

    def _last_error_line(self) -> str:
        self._stderr.flush()
        self._stderr.seek(0)
        lines = [x.strip() for x in self._stderr.read().splitlines() if x.strip()]
        return lines[-1] if lines else f"exited with status {self.proc.returncode}"

    def wait_ready(self, timeout_s: float, stop: Callable[[], bool]) -> None:
        assert self.proc.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        end = time.monotonic() + timeout_s
        try:
            while time.monotonic() < end and not stop():
                if not sel.select(timeout=0.1):
                    continue
                line = self.proc.stdout.readline()
                if not line:  # EOF: the child exited before it was ready
                    rc = self.proc.wait()
                    msg = self._last_error_line().removeprefix("canarm: error: ")
                    if rc == 2:
                        raise BusOpenError(msg)
                    raise RunError(f"drive simulator process exited with status {rc}: {msg}")
                if line.startswith(READY_LINE):
                    return
        finally:
            sel.close()
        if not stop():
            raise RunError(f"drive simulator process not ready within {timeout_s:g} s")

    def check(self) -> None:
        rc = self.proc.poll()
        if rc is not None:
            raise RunError(f"drive simulator process exited with status {rc} during the run: {self._last_error_line()}")

    def finish(self, timeout_s: float = 10.0) -> dict[str, Any] | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self._stderr.close()
        if self.stderr_path.stat().st_size == 0:  # kept only when the drive process had something to say
            self.stderr_path.unlink()
        try:
            return json.loads(self.json_path.read_text())
        except (OSError, ValueError):
            return None
