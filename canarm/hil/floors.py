"""The machine's timing floors and the statistics every timing figure is stated in.

The floors are measured with the same strategy as the control loop and no work:
`wakeup_probe` (the deadline scheduler alone) and `echo_probe` (one frame out, the same frame
back from a peer on the same bus).  A run's figures are stated as ratios to the floors of the
same run, because this machine's timing varies from run to run.
"""

from __future__ import annotations

import math
import time
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

# Echo probe frames (measurement only, not part of the drive protocol), defined in protocol/.
from protocol.echo import ECHO_REPLY_ID, ECHO_REQUEST_ID, encode_echo

from .scheduler import NS_PER_S, DeadlineScheduler

#: Echo requests from this sequence number on are `echo_ping`'s (not a probe's cycles).
PING_BASE = 0xFFFF_0000


# ---------------------------------------------------------------------------- statistics
def stats_us(values_ns: Sequence[int] | np.ndarray) -> dict[str, Any]:
    """``{n, p50, p99, p999, max, mean}`` in microseconds of a sample in nanoseconds
    (all ``None`` for an empty sample).  Percentiles interpolate linearly (numpy's default)."""
    a = np.asarray(values_ns, dtype=float)
    if a.size == 0:
        return {"n": 0, "p50": None, "p99": None, "p999": None, "max": None, "mean": None}
    p50, p99, p999 = np.percentile(a, [50.0, 99.0, 99.9])
    return {"n": int(a.size), "p50": float(p50) / 1e3, "p99": float(p99) / 1e3, "p999": float(p999) / 1e3,
            "max": float(a.max()) / 1e3, "mean": float(a.mean()) / 1e3}


def period_errors_ns(wake_ns: Sequence[int] | np.ndarray, period_ns: int) -> np.ndarray:
    """|measured period − nominal| of consecutive wake-ups, skipping the intervals that span a
    missed cycle (those are counted as missed cycles, not as period error)."""
    t = np.asarray(wake_ns, dtype=np.int64)
    if t.size < 2:
        return np.empty(0, dtype=np.int64)
    d = np.diff(t)
    k = np.maximum(1, np.rint(d / period_ns)).astype(np.int64)
    return np.abs(d - k * period_ns)[k == 1]


def ratio(value: float | None, floor: float | None) -> float | None:
    """value / floor, or None when either is unknown or the floor is zero."""
    if value is None or floor is None or not floor > 0 or not math.isfinite(value):
        return None
    return value / floor


# ---------------------------------------------------------------------------- floors
@dataclass
class WakeupFloor:
    period_ns: int
    wake_ns: np.ndarray  # wake-up times
    late_ns: np.ndarray  # wake-up time − its deadline
    missed: int

    def summary(self) -> dict[str, Any]:
        return {
            "cycles": int(self.wake_ns.size),
            "missed_cycles": self.missed,
            "wakeup_error_us": stats_us(period_errors_ns(self.wake_ns, self.period_ns)),
            "wakeup_latency_us": stats_us(self.late_ns),
        }


def wakeup_probe(cycles: int, period_ns: int, spin_ns: int, *, stop: Callable[[], bool] = lambda: False,
                 progress: Callable[[int], None] | None = None) -> WakeupFloor:
    """The scheduler alone: the same sleep-then-spin wait, no work, ``cycles`` wake-ups."""
    sched = DeadlineScheduler(period_ns, spin_ns)
    wake = array("q")
    late = array("q")
    for i in range(cycles):
        d = sched.deadline_ns
        t = sched.wait()
        wake.append(t)
        late.append(t - (d + sched.last_missed * period_ns))
        if i & 255 == 0:
            if stop():
                break
            if progress is not None:
                progress(i)
    return WakeupFloor(period_ns, np.frombuffer(wake, dtype=np.int64).copy(),
                       np.frombuffer(late, dtype=np.int64).copy(), sched.missed)


@dataclass
class EchoFloor:
    rtt_ns: np.ndarray  # per answered request
    sent: int
    lost: int
    missed: int

    def summary(self) -> dict[str, Any]:
        return {"cycles": self.sent, "lost": self.lost, "missed_cycles": self.missed,
                "echo_rtt_us": stats_us(self.rtt_ns)}


def _echo_message(seq: int) -> Any:
    import can

    return can.Message(arbitration_id=ECHO_REQUEST_ID, data=encode_echo(seq), is_extended_id=False)


def echo_ping(bus: Any, timeout_s: float, *, stop: Callable[[], bool] = lambda: False) -> bool:
    """Is there a peer answering echo requests on ``bus``?  Retries every 50 ms."""
    end = time.monotonic() + timeout_s
    seq = PING_BASE
    while time.monotonic() < end and not stop():
        seq += 1
        bus.send(_echo_message(seq))
        until = min(end, time.monotonic() + 0.05)
        while True:
            left = until - time.monotonic()
            if left <= 0:
                break
            msg = bus.recv(left)
            if msg is not None and msg.arbitration_id == ECHO_REPLY_ID and bytes(msg.data) == encode_echo(seq):
                return True
    return False


def echo_probe(bus: Any, cycles: int, period_ns: int, spin_ns: int, wait_ns: int, *,
               stop: Callable[[], bool] = lambda: False, progress: Callable[[int], None] | None = None) -> EchoFloor:
    """Raw round trip on ``bus``: at each deadline one request out, wait up to ``wait_ns`` for
    its echo, as the control loop waits for its feedback.  Frames that are not this request's
    reply (own frames looped back, heartbeats, a late reply) are skipped."""
    sched = DeadlineScheduler(period_ns, spin_ns)
    clock = time.monotonic_ns
    rtt = array("q")
    lost = 0
    recv = bus.recv
    send = bus.send
    for i in range(cycles):
        t_sync = sched.wait()
        key = encode_echo(i)
        send(_echo_message(i))
        limit = t_sync + wait_ns
        while True:
            left = limit - clock()
            msg = recv(left / NS_PER_S if left > 0 else 0.0)
            if msg is None:
                if clock() >= limit:
                    lost += 1
                    break
                continue
            if msg.arbitration_id == ECHO_REPLY_ID and bytes(msg.data) == key:
                rtt.append(clock() - t_sync)
                break
        if i & 255 == 0:
            if stop():
                break
            if progress is not None:
                progress(i)
    return EchoFloor(np.frombuffer(rtt, dtype=np.int64).copy(), sched.cycles, lost, sched.missed)
