"""The fixed-rate deadline scheduler and the real-time settings of the thread that runs it.

Everything here runs on integer nanoseconds of ``time.monotonic_ns`` (CLOCK_MONOTONIC, one
clock for every process of the machine).  A fixed-rate loop waits on absolute deadlines
(``deadline += period_ns``): it sleeps until ``spin_ns`` before the deadline and spins the
rest, because a sleep alone wakes tens to hundreds of microseconds late on a general-purpose
kernel.  The overrun policy is explicit: a deadline that has already passed when the loop
comes to wait for it is *missed*; the scheduler counts it and skips ahead to the next
deadline still in the future, so it never bursts to catch up.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import gc
import os
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

NS_PER_S = 1_000_000_000


class DeadlineScheduler:
    """Fixed-rate wake-ups on absolute deadlines, sleep-then-spin, skip-ahead overruns.

    ``wait()`` returns the wake time of the next cycle.  The first deadline is one period
    after ``start_ns`` (default: now).  If ``wait`` is called after its deadline has passed
    (the previous cycle overran), the deadlines that passed are *missed*: they are counted in
    ``missed`` (and the event in ``overruns``), and the scheduler waits for the next deadline
    still in the future; an overrun of 3.5 periods therefore costs 3 missed cycles and the
    loop resumes on the original grid, with no burst of catch-up cycles.

    ``clock`` (integer ns) and ``sleep`` (seconds) are injectable, so the policy is unit
    tested with a fake clock.
    """

    def __init__(self, period_ns: int, spin_ns: int, *, start_ns: int | None = None,
                 clock: Callable[[], int] = time.monotonic_ns, sleep: Callable[[float], None] = time.sleep) -> None:
        if period_ns <= 0:
            raise ValueError(f"period_ns must be positive, got {period_ns}")
        if spin_ns < 0:
            raise ValueError(f"spin_ns must be >= 0, got {spin_ns}")
        self.period_ns = int(period_ns)
        self.spin_ns = int(spin_ns)
        self._clock = clock
        self._sleep = sleep
        self.deadline_ns = (clock() if start_ns is None else int(start_ns)) + self.period_ns
        self.cycles = 0  # wake-ups delivered
        self.overruns = 0  # waits that found their deadline already past
        self.missed = 0  # deadlines skipped in total
        self.last_missed = 0  # deadlines skipped before the latest wake-up

    def wait(self) -> int:
        clock = self._clock
        now = clock()
        d = self.deadline_ns
        period = self.period_ns
        if now > d:  # overrun: skip ahead to the next deadline in the future, never burst
            k = (now - d) // period + 1
            d += k * period
            self.overruns += 1
            self.missed += k
            self.last_missed = k
        else:
            self.last_missed = 0
        rest = d - self.spin_ns - now
        if rest > 0:
            self._sleep(rest / NS_PER_S)
        t = clock()
        while t < d:
            t = clock()
        self.deadline_ns = d + period
        self.cycles += 1
        return t


# ---------------------------------------------------------------------------- RT settings
@dataclass
class Setting:
    """One real-time setting: whether it took effect, and what it is or why it did not."""

    setting: str
    applied: bool
    detail: str

    def as_dict(self) -> dict[str, Any]:
        return {"setting": self.setting, "applied": self.applied, "detail": self.detail}


def _os_reason(exc: OSError) -> str:
    name = errno.errorcode.get(exc.errno or 0, str(exc.errno))
    return f"{name}: {exc.strerror or exc}"


_PR_SET_TIMERSLACK = 29
_PR_GET_TIMERSLACK = 30
_MCL_CURRENT = 1
_MCL_FUTURE = 2


def _libc() -> Any:
    name = ctypes.util.find_library("c")
    return ctypes.CDLL(name, use_errno=True) if name else None


def default_cpus() -> tuple[int | None, int | None]:
    """(controller CPU, drive CPU): the last and the first CPU this process may use, or
    (None, None) with a single CPU."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None, None
    if len(cpus) < 2:
        return None, None
    return cpus[-1], cpus[0]


@dataclass
class RealtimeSettings:
    """Real-time settings for the calling thread, applied where permitted, restored after.

    Each is reported as applied or not, with the reason; none of them can fail a run.
    ``gc``: ``gc.freeze()`` + ``gc.disable()`` (process-wide); ``mlockall``: process-wide.
    Use as a context manager around the loop (``enabled=False`` records that none was asked).
    """

    enabled: bool = True
    priority: int = 80
    cpu: int | None = None
    lock_memory: bool = True
    manage_gc: bool = True
    settings: list[Setting] = field(default_factory=list)
    _restore: list[Callable[[], None]] = field(default_factory=list, repr=False)

    def __enter__(self) -> RealtimeSettings:
        self.apply()
        return self

    def __exit__(self, *exc: object) -> None:
        self.restore()

    def apply(self) -> list[Setting]:
        if not self.enabled:
            self.settings = [Setting("realtime", False, "not requested (--no-rt)")]
            if self.manage_gc:
                self._gc()
            return self.settings
        self._fifo()
        self._affinity()
        self._timer_slack()
        if self.manage_gc:
            self._gc()
        if self.lock_memory:
            self._mlock()
        return self.settings

    def restore(self) -> None:
        while self._restore:
            undo = self._restore.pop()
            try:
                undo()
            except OSError:  # restoring is best effort: the settings themselves were reported
                pass

    def as_list(self) -> list[dict[str, Any]]:
        return [s.as_dict() for s in self.settings]

    # -- one method per setting
    def _fifo(self) -> None:
        if not hasattr(os, "sched_setscheduler"):
            self.settings.append(Setting("sched_fifo", False, "os.sched_setscheduler is not available on this OS"))
            return
        try:
            old_policy = os.sched_getscheduler(0)
            old_param = os.sched_getparam(0)
            prio = max(os.sched_get_priority_min(os.SCHED_FIFO), min(self.priority, os.sched_get_priority_max(os.SCHED_FIFO)))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        except OSError as exc:
            hint = " (needs root, CAP_SYS_NICE or an rtprio limit)" if exc.errno == errno.EPERM else ""
            self.settings.append(Setting("sched_fifo", False, f"SCHED_FIFO {self.priority} refused: {_os_reason(exc)}{hint}"))
            return
        self.settings.append(Setting("sched_fifo", True, f"SCHED_FIFO priority {prio}"))
        self._restore.append(lambda: os.sched_setscheduler(0, old_policy, old_param))

    def _affinity(self) -> None:
        if self.cpu is None:
            self.settings.append(Setting("cpu_affinity", False, "no CPU chosen (a single CPU available)"))
            return
        if not hasattr(os, "sched_setaffinity"):
            self.settings.append(Setting("cpu_affinity", False, "os.sched_setaffinity is not available on this OS"))
            return
        try:
            old = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {self.cpu})
        except OSError as exc:
            self.settings.append(Setting("cpu_affinity", False, f"CPU {self.cpu} refused: {_os_reason(exc)}"))
            return
        self.settings.append(Setting("cpu_affinity", True, f"CPU {self.cpu}"))
        self._restore.append(lambda: os.sched_setaffinity(0, old))

    def _timer_slack(self) -> None:
        libc = _libc()
        if libc is None or not hasattr(libc, "prctl"):
            self.settings.append(Setting("timer_slack", False, "prctl is not available"))
            return
        old = libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)
        if libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(1), 0, 0, 0) != 0:
            e = ctypes.get_errno()
            self.settings.append(Setting("timer_slack", False, f"prctl(PR_SET_TIMERSLACK) failed: "
                                         f"{errno.errorcode.get(e, e)}: {os.strerror(e)}"))
            return
        self.settings.append(Setting("timer_slack", True, f"1 ns (was {old} ns)"))
        if old > 0:
            self._restore.append(lambda: libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(old), 0, 0, 0))

    def _gc(self) -> None:
        was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        self.settings.append(Setting("gc", True, "gc.collect(), gc.freeze(), gc.disable() for the loop"))

        def undo() -> None:
            gc.unfreeze()
            if was_enabled:
                gc.enable()

        self._restore.append(undo)

    def _mlock(self) -> None:
        libc = _libc()
        if libc is None or not hasattr(libc, "mlockall"):
            self.settings.append(Setting("mlockall", False, "mlockall is not available"))
            return
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            e = ctypes.get_errno()
            hint = " (raise RLIMIT_MEMLOCK, e.g. ulimit -l unlimited, or run as root)" if e in (errno.ENOMEM, errno.EPERM) else ""
            self.settings.append(Setting("mlockall", False, f"mlockall(MCL_CURRENT + MCL_FUTURE) failed: "
                                         f"{errno.errorcode.get(e, e)}: {os.strerror(e)}{hint}"))
            return
        self.settings.append(Setting("mlockall", True, "MCL_CURRENT + MCL_FUTURE"))
        self._restore.append(lambda: libc.munlockall())


def settings_line(settings: Iterable[dict[str, Any]]) -> str:
    """``sched_fifo yes, cpu_affinity yes, ...`` for the terminal summary."""
    return ", ".join(f"{s['setting']} {'yes' if s['applied'] else 'no'}" for s in settings) or "none"


def in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()
