"""The host probe: a process of its own that deadline-sleeps at the run's period for the whole
of a real-time run, on a CPU the controller does not use, and records how late it woke each
period.  It does no work, so when it is late the host was stalling (a hypervisor steal, an
interrupt storm, another process at its priority), not canarm.

`attribute` then tells each missed cycle of the control loop apart: ``host`` when the probe was
also late by more than `probe_threshold_ns` in the same window (from the deadline of the last
cycle that ran to the next wake-up), or the loop waited that long on its run queue, ``own`` when
neither.  Both sides read CLOCK_MONOTONIC in
integer nanoseconds (``time.monotonic_ns``), one clock for every process of the machine, so the
probe's deadlines and the loop's wake-ups are compared as they are, with no offset.

The probe sleeps (never spins: it shares its CPU with the drive process) with a timer slack of
1 ns, at the loop's SCHED_FIFO priority where real-time settings are permitted: at that priority
it waits behind what the drives wait behind (another real-time task on their CPU), while the
drive process's own work delays it by less than one drive cycle (well under the threshold).  A
stall of the controller's own CPU is not seen by a probe on the other CPU; the loop reads its
own run-queue wait (``/proc/thread-self/schedstat``) after each SYNC for that, and a miss with
neither sign is ``own``, which errs on the side of blaming canarm.

Run as ``python -m canarm.hil.probe PERIOD_NS OUT_FILE [--cpu N] [--priority P] [--no-rt]
[--parent PID]``: it prints `READY_LINE` with its settings as JSON, stops on SIGTERM or when its
parent exits, and writes its record to OUT_FILE (`ProbeRecord.read`).
"""

from __future__ import annotations

import json
import os
import selectors
import signal
import subprocess
import sys
import time
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

READY_LINE = "canarm probe: ready"
_FORMAT = 1
#: At most this many of the longest own misses are listed in the report.
LONGEST_OWN = 10


def probe_threshold_ns(period_ns: int) -> int:
    """The probe counts as late (the host stalled) when it woke more than a quarter period
    after its deadline, at least 100 µs (1 kHz: 250 µs).  Its usual lateness, asleep on a
    general-purpose kernel, is tens of µs; a stall that makes a cycle of the loop miss its
    deadline is of the order of the period."""
    return max(100_000, period_ns // 4)


# ---------------------------------------------------------------------------- the child
def run_probe(period_ns: int, stopped: Callable[[], bool], parent_pid: int | None = None
              ) -> tuple[array, array, int]:
    """Sleep to each deadline until ``stopped()``; (deadlines, lateness, deadlines skipped)."""
    mono = time.monotonic_ns
    sleep = time.sleep
    deadlines = array("q")
    lates = array("q")
    skipped = 0
    d = mono() + period_ns
    i = 0
    while not stopped():
        t = mono()
        while t < d:  # time.sleep ends on time or late, never early, but a signal may cut it short
            sleep((d - t) / 1e9)
            t = mono()
        deadlines.append(d)
        lates.append(t - d)
        d += period_ns
        if t >= d:  # slept through whole periods: skip ahead, as the loop's scheduler does
            k = (t - d) // period_ns + 1
            skipped += k
            d += k * period_ns
        i += 1
        if parent_pid is not None and i % 128 == 0 and os.getppid() != parent_pid:
            break
    return deadlines, lates, skipped


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    from .scheduler import RealtimeSettings

    p = argparse.ArgumentParser(prog="python -m canarm.hil.probe")
    p.add_argument("period_ns", type=int)
    p.add_argument("out", type=Path)
    p.add_argument("--cpu", type=int, default=None)
    p.add_argument("--priority", type=int, default=81)
    p.add_argument("--no-rt", action="store_true")
    p.add_argument("--parent", type=int, default=None)
    a = p.parse_args(argv)
    if a.period_ns <= 0:
        p.error(f"period_ns must be positive, got {a.period_ns}")
    stop = [False]

    def on_term(_sig: int, _frame: Any) -> None:
        stop[0] = True

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C is the parent's to handle
    with RealtimeSettings(enabled=not a.no_rt, priority=a.priority, cpu=a.cpu, lock_memory=False) as rts:
        print(f"{READY_LINE} {json.dumps(rts.as_list())}", flush=True)
        deadlines, lates, skipped = run_probe(a.period_ns, lambda: stop[0], a.parent)
    tmp = a.out.with_name(a.out.name + ".part")
    with open(tmp, "wb") as f:
        array("q", [_FORMAT, a.period_ns, skipped, len(deadlines)]).tofile(f)
        deadlines.tofile(f)
        lates.tofile(f)
    os.replace(tmp, a.out)
    return 0


# ---------------------------------------------------------------------------- the parent
@dataclass
class ProbeRecord:
    """What the probe measured: each wake-up's deadline and lateness (ns), deadlines skipped."""

    period_ns: int
    deadline_ns: Any  # np.ndarray, int64
    late_ns: Any
    skipped: int
    cpu: int | None = None
    settings: list[dict[str, Any]] = field(default_factory=list)

    @classmethod
    def read(cls, path: Path) -> ProbeRecord:
        import numpy as np

        raw = np.fromfile(path, dtype=np.int64)
        if raw.size < 4 or raw[0] != _FORMAT or raw.size != 4 + 2 * int(raw[3]):
            raise ValueError(f"{path}: not a probe record of format {_FORMAT}")
        n = int(raw[3])
        return cls(int(raw[1]), raw[4:4 + n].copy(), raw[4 + n:].copy(), int(raw[2]))


class HostProbe:
    """The probe as a child process, from before the loop's first deadline to after its last."""

    def __init__(self, period_ns: int, out_file: Path, *, cpu: int | None, priority: int, rt: bool) -> None:
        self.out_file = out_file
        self.cpu = cpu
        self.settings: list[dict[str, Any]] = []
        out_file.unlink(missing_ok=True)
        cmd = [sys.executable, "-m", "canarm.hil.probe", str(period_ns), str(out_file),
               "--priority", str(priority), "--parent", str(os.getpid())]
        if cpu is not None:
            cmd += ["--cpu", str(cpu)]
        if not rt:
            cmd.append("--no-rt")
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parent.parent.parent)  # the repository, above canarm/
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                                     start_new_session=True, env=env, text=True)

    def wait_ready(self, timeout_s: float) -> str | None:
        """None once the probe runs, else why it does not."""
        assert self.proc.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        end = time.monotonic() + timeout_s
        try:
            while time.monotonic() < end:
                if not sel.select(timeout=0.1):
                    continue
                line = self.proc.stdout.readline()
                if not line:
                    self.proc.wait()
                    err = (self.proc.stderr.read() if self.proc.stderr else "").strip().splitlines()
                    return f"the probe process exited with status {self.proc.returncode}" + \
                        (f": {err[-1]}" if err else "")
                if line.startswith(READY_LINE):
                    self.settings = json.loads(line[len(READY_LINE):])
                    return None
        finally:
            sel.close()
        self.stop()
        return f"the probe process was not ready within {timeout_s:g} s"

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for f in (self.proc.stdout, self.proc.stderr):
            if f is not None:
                f.close()

    def finish(self) -> tuple[ProbeRecord | None, str | None]:
        """Stop the probe and read its record: (record, None) or (None, why not)."""
        self.stop()
        try:
            rec = ProbeRecord.read(self.out_file)
        except (OSError, ValueError) as exc:
            return None, f"the probe wrote no record (status {self.proc.returncode}): {exc}"
        finally:
            self.out_file.unlink(missing_ok=True)
        rec.cpu = self.cpu
        rec.settings = self.settings
        return rec, None


def probe_cpu(ctrl_cpu: int | None, sim_cpu: int | None) -> int | None:
    """A CPU the controller does not use: the drive's, else any other this process may use;
    None (unpinned) when the controller is not pinned or there is no other."""
    if ctrl_cpu is None:
        return None
    if sim_cpu is not None and sim_cpu != ctrl_cpu:
        return sim_cpu
    try:
        others = sorted(os.sched_getaffinity(0) - {ctrl_cpu})
    except (AttributeError, OSError):
        return None
    return others[0] if others else None


# ---------------------------------------------------------------------------- attribution
PHASES = ("waiting for feedback", "the law", "sending", "records")
#: What a miss can be doing besides the cycle's phases: the wake-up before the cycle came late
#: (the loop was asleep or spinning to its deadline, and got its CPU, or the GIL, late).
WAKING = "waking up"


def attribute(probe: ProbeRecord | None, wake_ns: Any, missed_before: Any, phases_ns: Any, period_ns: int,
              t0_ns: int, runq_ns: Any = None) -> dict[str, Any]:
    """report.json ``timing.missed``: the loop's missed cycles split into ``host`` and ``own``.

    ``wake_ns``: each cycle's wake-up; ``missed_before``: the deadlines skipped before it (so
    the cycle before it overran); ``phases_ns``: per cycle, the ns spent in each of `PHASES`
    (rows; -1 where unknown); ``runq_ns``: per cycle, the loop thread's time on a run queue so
    far (None: not measured).  An overrun before cycle c is a host miss when a probe wake-up
    more than the threshold late overlaps [wake of c − 1, wake of c] (the probe was asleep
    through a stall the loop lived through too), or when the loop itself waited on its run
    queue longer than the threshold between the SYNCs of c − 1 and c (the CPU was taken from
    it: a task at its priority, the hypervisor).  Without a probe record every miss is
    ``unattributed``."""
    import numpy as np

    wake = np.asarray(wake_ns, dtype=np.int64)
    skipped = np.asarray(missed_before, dtype=np.int64)[: wake.size]
    thr = probe_threshold_ns(period_ns)
    events = np.flatnonzero(skipped > 0)
    total = int(skipped.sum())
    # Each wake-up's deadline, on the grid: every wake-up takes one deadline, every miss skips one.
    deadline = t0_ns + (np.arange(wake.size, dtype=np.int64) + np.cumsum(skipped)) * period_ns
    woke_late = wake - deadline
    # The window of an overrun before cycle e: from the deadline of cycle e − 1 (a stall in the
    # sleep before it makes that wake-up late, and the skip shows one cycle on) to the wake-up of e.
    starts = np.where(events > 0, deadline[np.maximum(events - 1, 0)], t0_ns - period_ns)
    ends = wake[events]
    out: dict[str, Any] = {"total": total, "host": None, "own": None, "unattributed": total,
                           "host_events": None, "own_events": None, "host_events_by": None, "threshold_us": thr / 1e3,
                           "basis": "host: the probe late, or the loop waiting on its run queue, by more than the "
                                    "threshold within the overrunning cycle",
                           "longest_own": []}
    if probe is None:
        return out
    d = np.asarray(probe.deadline_ns, dtype=np.int64)
    late = np.asarray(probe.late_ns, dtype=np.int64)
    stalled = late > thr
    sd, sw = d[stalled], (d + late)[stalled]  # each stall of the probe: [deadline, wake-up]
    if sd.size and events.size:
        reach = np.maximum.accumulate(sw)  # the latest wake-up of the stalls that began by then
        k = np.searchsorted(sd, ends, side="left") - 1  # the last stall that began before the window ended
        host = (k >= 0) & (reach[np.maximum(k, 0)] > starts)
        # a window the probe did not cover at all (it started late or ended early) is not judged
        covered = (starts >= d[0]) & (ends <= d[-1] + period_ns)
    else:
        host = np.zeros(events.size, dtype=bool)
        covered = (starts >= d[0]) & (ends <= d[-1] + period_ns) if d.size else np.zeros(events.size, dtype=bool)
    by_probe = host.copy()
    waited = np.full(events.size, -1, dtype=np.int64)
    if runq_ns is not None and len(runq_ns) and events.size:
        rq = np.asarray(runq_ns, dtype=np.int64)
        # read after each SYNC: from the SYNC of e − 2 to that of e covers the window
        ok = (events > 0) & (events < rq.size)
        waited[ok] = rq[events[ok]] - rq[np.maximum(events[ok] - 2, 0)]
        host = host | (waited > thr)
        covered = covered | (waited > thr)
    own = ~host & covered
    out.update({
        "host": int(skipped[events[host]].sum()),
        "own": int(skipped[events[own]].sum()),
        "unattributed": int(skipped[events[~host & ~covered]].sum()),
        "host_events": int(np.count_nonzero(host)),
        "own_events": int(np.count_nonzero(own)),
        "host_events_by": {"probe": int(np.count_nonzero(by_probe)),
                           "run_queue": int(np.count_nonzero(waited > thr)) if runq_ns is not None else None},
    })
    ph = np.asarray(phases_ns, dtype=np.int64).reshape(-1, len(PHASES)) if len(phases_ns) else \
        np.empty((0, len(PHASES)), dtype=np.int64)
    longest = []
    for i in np.flatnonzero(own):
        e = events[i]
        c = int(e) - 1  # the cycle that overran
        row = ph[c] if 0 <= c < ph.shape[0] else np.full(len(PHASES), -1)
        spent = {WAKING: float(woke_late[c]) / 1e3 if c >= 0 else None}
        spent.update({name: (float(x) / 1e3 if x >= 0 else None) for name, x in zip(PHASES, row)})
        known = [(v, name) for name, v in spent.items() if v is not None]
        longest.append({
            "cycle": c,
            "t_bus_s": (int(wake[c]) - t0_ns) / 1e9 if c >= 0 else None,
            "missed": int(skipped[e]),
            "cycle_us": (int(wake[e]) - int(wake[c])) / 1e3 if c >= 0 else None,
            "phases_us": spent,
            "run_queue_wait_us": float(waited[i]) / 1e3 if waited[i] >= 0 else None,
            "doing": (max(known)[1] if known else None) if c >= 0 else "starting the loop",
        })
    longest.sort(key=lambda x: (-x["missed"], -(x["cycle_us"] or 0.0)))
    out["longest_own"] = longest[:LONGEST_OWN]
    return out


def probe_summary(probe: ProbeRecord | None, unavailable: str | None,
                  window_ns: tuple[int, int] | None = None) -> dict[str, Any]:
    """report.json ``timing.probe``: the probe's lateness percentiles and its own figures, over
    its deadlines within ``window_ns`` (the loop's; None: all)."""
    import numpy as np

    from .floors import stats_us

    if probe is None:
        return {"available": False, "unavailable": unavailable, "cpu": None, "wakeups": 0, "skipped": None,
                "late_us": stats_us([]), "late_over_threshold": None, "threshold_us": None, "settings": []}
    late = np.asarray(probe.late_ns, dtype=np.int64)
    if window_ns is not None:
        d = np.asarray(probe.deadline_ns, dtype=np.int64)
        late = late[(d >= window_ns[0]) & (d <= window_ns[1])]
    thr = probe_threshold_ns(probe.period_ns)
    return {"available": True, "unavailable": None, "cpu": probe.cpu, "wakeups": int(late.size),
            "skipped": probe.skipped, "late_us": stats_us(late), "late_over_threshold": int(np.count_nonzero(late > thr)),
            "threshold_us": thr / 1e3, "settings": probe.settings}


if __name__ == "__main__":
    sys.exit(main())
