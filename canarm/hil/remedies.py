"""What to change when the verdict is "NOT fit": the first remedy for each cause.

The verdict (`canarm.hil.verdict`) names its causes: canarm's own missed cycles (``canarm``),
the host's (``host``), and the drives' watchdogs (``sync``, ``rpdo``: gaps longer than their
thresholds).  `REMEDIES` maps each cause to a function that gives the first thing to change,
from the verdict and what the run knows of itself (`Context`); the docs' section "Making a
host fit" (docs/realtime-timing.md) lists every remedy of each cause, in order.  A new cause is
one more entry in `REMEDIES`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

#: Where the whole list is, as the line says it.
SEE = 'see "Making a host fit" in the docs'
#: How a cause is named in the line's remedy part.
LABELS = {"canarm": "canarm's own misses", "host": "the host's misses",
          "sync": "the SYNC gaps", "rpdo": "the RPDO1 gaps"}


@dataclass(frozen=True)
class Context:
    """What the run knows of itself that decides which remedy comes first."""

    interface: str = "virtual"
    #: The controller's real-time settings (``{setting, applied, detail}``, as report.json has them).
    settings: Sequence[Mapping[str, Any]] = field(default_factory=tuple)
    #: Whether the lockstep hot path is compiled (`canarm.compiled.compiled_modules`).
    compiled: bool = True

    def applied(self, setting: str) -> bool | None:
        for s in self.settings:
            if s.get("setting") == setting:
                return bool(s.get("applied"))
        return None


def _canarm(v: Mapping[str, Any], c: Context) -> str:
    if not c.compiled:
        return ("install canarm compiled (pip install ., not an editable or CANARM_PURE_PYTHON install): "
                "its cycle is about 1.5x faster")
    if c.interface == "virtual":
        return ("run the drives in a process of their own (--interface udp_multicast inside scripts/in-private-net, "
                "or socketcan): on virtual they are a thread that holds the loop's GIL")
    rate = v["rate_hz"]
    return f"a lower rate (--set timing.rate_hz={rate / 2:g}: twice the time for each cycle)"


def _host(v: Mapping[str, Any], c: Context) -> str:
    if c.applied("sched_fifo") is False:
        return ("let the loop run at SCHED_FIFO: as root, or with an RT priority limit (rtprio 80 in "
                "/etc/security/limits.conf, or ulimit -r 80)")
    return ("keep every other task off the loop's CPU: isolate it (isolcpus=N nohz_full=N on the kernel command "
            "line) and pin the loop to it (--cpu N)")


def _watchdog(kind: str) -> Callable[[Mapping[str, Any], Context], str]:
    def remedy(v: Mapping[str, Any], c: Context) -> str:
        th = v["thresholds"]
        period_ms = 1e3 / v["rate_hz"]
        if kind == "rpdo" and th["rpdo_ms"] <= period_ms:
            return (f"drive.rpdo_timeout_ms {th['rpdo_ms']:g} ms is not longer than one period ({period_ms:g} ms), so "
                    "every RPDO1 trips it: set it to what the real drives use (at least two periods)")
        fit_at = v.get("fit_at_hz")
        if fit_at is not None and fit_at < v["rate_hz"]:
            return f"a lower rate: these stalls fit at {fit_at:g} Hz (--set timing.rate_hz={fit_at:g})"
        stall = v.get("largest_stall_ms")
        what = f"the host stalls for up to {stall:.1f} ms" if stall is not None else "the host stalls"
        return (f"{what}: find what takes the CPU (an isolated CPU for the loop, a PREEMPT_RT kernel, no VM steal "
                "time), or, where the real drives allow it, wider watchdogs (drive.sync_timeout_periods, "
                "drive.rpdo_timeout_ms)")
    return remedy


def _unknown(v: Mapping[str, Any], c: Context) -> str:
    return "no first remedy is known for this cause"  # a cause REMEDIES lacks (tests/test_remedies.py fails)


#: The first remedy of each cause.
REMEDIES: dict[str, Callable[[Mapping[str, Any], Context], str]] = {
    "canarm": _canarm,
    "host": _host,
    "sync": _watchdog("sync"),
    "rpdo": _watchdog("rpdo"),
}


def causes(v: Mapping[str, Any]) -> list[str]:
    """The verdict's causes, in the order its line names them: missed cycles, then watchdogs."""
    out = [f["cause"] for f in (v.get("missed") or {}).get("findings", [])]
    out += [f["watchdog"] for f in v.get("findings", [])]
    return list(dict.fromkeys(out))


def with_remedies(v: dict[str, Any], context: Context) -> dict[str, Any]:
    """``v`` with ``remedies`` (``[{cause, remedy}]``, one per cause) and, when it is not fit,
    its line ending in the first remedy of each cause."""
    remedies = [{"cause": c, "remedy": REMEDIES.get(c, _unknown)(v, context)} for c in causes(v)]
    out = {**v, "remedies": remedies}
    if v.get("fit") is False and remedies:
        parts = [f"for {LABELS.get(r['cause'], r['cause'])}, {r['remedy']}" for r in remedies]
        out["line"] = f"{v['line']}. First remedy: {'; '.join(parts)} ({SEE})"
    return out


def context(interface: str, settings: Sequence[Mapping[str, Any]] | None) -> Context:
    """The `Context` of this process: the interface, the controller's settings, and whether
    canarm runs compiled."""
    from ..compiled import compiled_modules

    return Context(interface=interface, settings=tuple(settings or ()), compiled=bool(compiled_modules()))
