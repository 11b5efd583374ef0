"""The host verdict: would real drives, with these watchdog settings, run from this host at
this rate, and does canarm keep the rate?

The drive side measures the gaps its watchdogs would see (`Arrivals`): between SYNCs,
between each node's valid RPDO1s, between echo requests.  `host_verdict` counts the gaps
longer than the drive's own thresholds (SYNC: ``drive.sync_timeout_periods`` periods; RPDO1:
``drive.rpdo_timeout_ms``) and finds the "fit at" rate from the measured stalls (gap − one
period): the highest standard rate at which none of them would have tripped the thresholds
scaled to that period.  A run's verdict (`run_verdict`) also counts its missed cycles by cause
(the host probe's attribution, `canarm.hil.probe`): a control cycle that never ran is a control
failure even where the drives' watchdogs are wide enough not to see it.  Scaled means kept in periods: the SYNC watchdog is k periods at any
rate, and an RPDO timeout of n periods at this rate is n periods at the other.  A stall s
trips the SYNC watchdog at period P when P + s > k P, i.e. s > (k − 1) P, and the RPDO
watchdog when s > (n − 1) P.
"""

from __future__ import annotations

from array import array
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

STANDARD_RATES_HZ = (1000.0, 500.0, 250.0, 100.0)
#: A run whose own missed cycles (the host probe was on time) exceed this share is not fit:
#: canarm is too slow for the rate.  0.1 %: one cycle in a thousand, a second a quarter hour.
OWN_MISS_LIMIT_PERCENT = 0.1
#: ... and one whose host missed cycles (the probe was late too) exceed this share: this host.
HOST_MISS_LIMIT_PERCENT = 0.1
#: Bins of the stall histogram (gap − one period), in ms, cyclictest-style: [e_i, e_i+1).
STALL_EDGES_MS = (0.0, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0)
#: At most this many long gaps are kept by value (their count and maximum are always exact).
MAX_LONG = 5000


class Arrivals:
    """Arrival times (seconds on the drive's clock) of the frames a drive's watchdogs follow."""

    def __init__(self, n_nodes: int, n_buses: int = 1) -> None:
        self.syncs = [array("d") for _ in range(n_buses)]  # each bus's SYNCs (several buses)
        self.sync = self.syncs[0]
        self.rpdo = [array("d") for _ in range(n_nodes)]
        self.echo = array("d")

    def summary(self, nodes: Sequence[int], period_s: float, sync_timeout_periods: float, rpdo_timeout_s: float,
                basis: str, channels: Sequence[str] | None = None) -> dict[str, Any]:
        """``channels``: several buses, by name: ``sync_buses`` has each bus's SYNC gaps (the
        drives of each bus follow their own bus's SYNC), ``sync`` is the first bus's."""
        cut = long_cut_s(period_s, sync_timeout_periods, rpdo_timeout_s)
        out = {
            "basis": basis,
            "period_ms": period_s * 1e3,
            "sync": gap_summary(self.sync, period_s, cut),
            "rpdo": {str(n): gap_summary(a, period_s, cut) for n, a in zip(nodes, self.rpdo)},
            "echo": gap_summary(self.echo, period_s, cut),
        }
        if channels is not None and len(self.syncs) > 1:
            out["sync_buses"] = {ch: gap_summary(a, period_s, cut) for ch, a in zip(channels, self.syncs)}
        return out


def long_cut_s(period_s: float, sync_timeout_periods: float, rpdo_timeout_s: float) -> float:
    """Gaps longer than this are kept by value: below every threshold the verdict applies."""
    return period_s * min(1.1, (1.0 + sync_timeout_periods) / 2.0, max(1.0, rpdo_timeout_s / period_s))


def gap_summary(times_s: Sequence[float] | np.ndarray, period_s: float, long_s: float) -> dict[str, Any]:
    """Intervals between consecutive arrivals: their count, the longest and when it ended,
    the stall histogram, and every interval longer than ``long_s`` with its end time."""
    t = np.asarray(times_s, dtype=float)
    hist_counts = [0] * len(STALL_EDGES_MS)
    out: dict[str, Any] = {"intervals": 0, "max_ms": None, "max_at_s": None, "max_stall_ms": 0.0,
                           "long_over_ms": long_s * 1e3, "long_count": 0, "long_ms": [], "long_at_s": [],
                           "stall_histogram": {"edges_ms": list(STALL_EDGES_MS), "counts": hist_counts}}
    if t.size < 2:
        return out
    d = np.diff(t)
    i = int(np.argmax(d))
    stall_ms = np.maximum(d - period_s, 0.0) * 1e3
    idx = np.searchsorted(np.asarray(STALL_EDGES_MS), stall_ms, side="right") - 1
    hist = np.bincount(np.clip(idx, 0, len(STALL_EDGES_MS) - 1), minlength=len(STALL_EDGES_MS))
    long = np.flatnonzero(d > long_s)
    out.update({
        "intervals": int(d.size),
        "max_ms": float(d[i]) * 1e3,
        "max_at_s": float(t[i + 1]),
        "max_stall_ms": float(stall_ms.max()),
        "long_count": int(long.size),
        "long_ms": [float(x) * 1e3 for x in d[long[:MAX_LONG]]],
        "long_at_s": [float(x) for x in t[long[:MAX_LONG] + 1]],
        "stall_histogram": {"edges_ms": list(STALL_EDGES_MS), "counts": [int(x) for x in hist]},
    })
    return out


def _over(g: Mapping[str, Any], threshold_ms: float) -> tuple[int, float | None, float | None]:
    """(how many gaps exceed the threshold, the longest, when it ended)."""
    ms = g["long_ms"]
    over = [(x, at) for x, at in zip(ms, g["long_at_s"]) if x > threshold_ms + 1e-6]
    n = len(over)
    if g["long_count"] > len(ms) and g["long_over_ms"] >= threshold_ms:  # more than were kept by value
        n += g["long_count"] - len(ms)
    if not n:
        return 0, None, None
    return n, g["max_ms"], g["max_at_s"]


def host_verdict(rate_hz: float, sync_streams: Sequence[Mapping[str, Any]], rpdo_streams: Sequence[Mapping[str, Any]],
                 sync_timeout_periods: float, rpdo_timeout_s: float, *, source: str,
                 basis: str | None = None, t_offset_s: float = 0.0) -> dict[str, Any]:
    """The verdict object (report.json ``verdict``) and its one line, from `gap_summary`s:
    the streams a drive's SYNC watchdog follows, and those its RPDO watchdog follows (one per
    node; for the floors alone, the echo requests stand for both: one per cycle).  ``t_offset_s``
    moves the streams' times onto the run's clock (bus time)."""
    period_s = 1.0 / rate_hz
    sync_ms = sync_timeout_periods * period_s * 1e3
    rpdo_ms = rpdo_timeout_s * 1e3
    base = {"rate_hz": rate_hz, "source": source, "basis": basis,
            "thresholds": {"sync_ms": sync_ms, "sync_periods": sync_timeout_periods, "rpdo_ms": rpdo_ms}}
    if not any(g["intervals"] for g in sync_streams) or not any(g["intervals"] for g in rpdo_streams):
        return {**base, "fit": None, "findings": [], "fit_at_hz": None, "largest_stall_ms": None,
                "line": f"host verdict at {rate_hz:g} Hz: unknown — no SYNC and RPDO1 gaps were measured"}
    findings = []
    for watchdog, streams, threshold_ms in (("sync", sync_streams, sync_ms), ("rpdo", rpdo_streams, rpdo_ms)):
        count, worst, at = 0, None, None
        for g in streams:
            k, w, a = _over(g, threshold_ms)
            count += k
            if w is not None and (worst is None or w > worst):
                worst, at = w, a
        if count:
            findings.append({"watchdog": watchdog, "count": count, "threshold_ms": threshold_ms, "max_gap_ms": worst,
                             "at_s": at + t_offset_s if at is not None else None})
    stall_sync = max((g["max_stall_ms"] or 0.0) for g in sync_streams) / 1e3
    stall_rpdo = max((g["max_stall_ms"] or 0.0) for g in rpdo_streams) / 1e3
    rpdo_periods = rpdo_timeout_s / period_s

    def fits(p: float) -> bool:
        return stall_sync <= (sync_timeout_periods - 1.0) * p + 1e-9 and stall_rpdo <= (rpdo_periods - 1.0) * p + 1e-9

    fit_at = next((r for r in STANDARD_RATES_HZ if fits(1.0 / r)), None)
    largest_ms = max(stall_sync, stall_rpdo) * 1e3
    cycles = max(g["intervals"] for g in sync_streams)
    fit = not findings
    if fit:
        body = (f"fit for these drives — no SYNC gap > {sync_timeout_periods:g} periods, no RPDO1 gap > {rpdo_ms:g} ms "
                f"in {cycles} cycles (largest stall {largest_ms:.1f} ms)")
    else:
        parts = []
        for f in findings:
            what = (f"SYNC gaps > {sync_timeout_periods:g} periods" if f["watchdog"] == "sync"
                    else f"RPDO1 gaps > {rpdo_ms:g} ms")
            parts.append(f"{f['count']} {what} (max {f['max_gap_ms']:.1f} ms at {f['at_s']:.1f} s)")
        body = f"NOT fit for these drives — {', '.join(parts)} in {cycles} cycles"
    if fit_at is not None:
        tail = f"; fit at {fit_at:g} Hz with these watchdogs"
    else:
        tail = (f"; not fit at {STANDARD_RATES_HZ[-1]:g} Hz or above with these watchdogs "
                f"(largest stall {largest_ms:.1f} ms)")
    return {**base, "fit": fit, "findings": findings, "fit_at_hz": fit_at, "largest_stall_ms": largest_ms,
            "line": f"host verdict at {rate_hz:g} Hz: {body}{tail}"}


def run_verdict(rate_hz: float, gaps: Mapping[str, Any] | None, sync_timeout_periods: float,
                rpdo_timeout_s: float, t_offset_s: float = 0.0, missed: Mapping[str, Any] | None = None
                ) -> dict[str, Any]:
    """The verdict of a run, from the drive side's `Arrivals.summary` (None: not measured)
    and the loop's missed cycles by cause (report.json ``timing.missed``; None: not judged);
    ``t_offset_s``: the drive's clock origin on the run's bus time."""
    v = _gap_verdict(rate_hz, gaps, sync_timeout_periods, rpdo_timeout_s, t_offset_s)
    return v if missed is None else with_missed(v, missed)


def with_missed(v: dict[str, Any], missed: Mapping[str, Any]) -> dict[str, Any]:
    """The gap verdict ``v`` judged again with the missed cycles: own misses over
    `OWN_MISS_LIMIT_PERCENT` make it "canarm is too slow for this rate", host misses over
    `HOST_MISS_LIMIT_PERCENT` "this host"; either is not fit, whatever the watchdogs saw.
    Misses the probe could not attribute count as own (the verdict does not excuse canarm
    for lack of evidence)."""
    own = (missed.get("own_percent") or 0.0) + (missed.get("unattributed_percent") or 0.0)
    host = missed.get("host_percent") or 0.0
    causes = []
    if own > OWN_MISS_LIMIT_PERCENT:
        what = "own" if not missed.get("unattributed") else "own or unattributed"
        causes.append({"cause": "canarm", "percent": own, "limit_percent": OWN_MISS_LIMIT_PERCENT,
                       "text": f"canarm is too slow for this rate: {own:.3f} % of cycles missed ({what}; limit "
                               f"{OWN_MISS_LIMIT_PERCENT:g} %)"})
    if host > HOST_MISS_LIMIT_PERCENT:
        causes.append({"cause": "host", "percent": host, "limit_percent": HOST_MISS_LIMIT_PERCENT,
                       "text": f"this host: {host:.3f} % of cycles missed in host stalls (limit "
                               f"{HOST_MISS_LIMIT_PERCENT:g} %)"})
    out = {**v, "missed": {"own_percent": own, "host_percent": host, "own_limit_percent": OWN_MISS_LIMIT_PERCENT,
                           "host_limit_percent": HOST_MISS_LIMIT_PERCENT, "findings": causes}}
    prefix = f"host verdict at {v['rate_hz']:g} Hz: "
    body = v["line"][len(prefix):] if v["line"].startswith(prefix) else v["line"]
    if causes:
        out["fit"] = False
        out["cause"] = causes[0]["cause"]
        out["line"] = prefix + "NOT fit — " + "; ".join(c["text"] for c in causes) + "; watchdogs: " + body
    else:
        out["cause"] = None if v["fit"] is not False else "watchdogs"
        out["line"] = v["line"] + f"; missed cycles own {own:.3f} %, host {host:.3f} % (limits " \
                                  f"{OWN_MISS_LIMIT_PERCENT:g} %, {HOST_MISS_LIMIT_PERCENT:g} %)"
    return out


def _gap_verdict(rate_hz: float, gaps: Mapping[str, Any] | None, sync_timeout_periods: float,
                 rpdo_timeout_s: float, t_offset_s: float) -> dict[str, Any]:
    if gaps is None:
        return {"rate_hz": rate_hz, "source": "the drive side's SYNC and RPDO1 gaps", "basis": None,
                "thresholds": {"sync_ms": sync_timeout_periods * 1e3 / rate_hz, "sync_periods": sync_timeout_periods,
                               "rpdo_ms": rpdo_timeout_s * 1e3},
                "fit": None, "findings": [], "fit_at_hz": None, "largest_stall_ms": None,
                "line": f"host verdict at {rate_hz:g} Hz: unknown — the drive side's gaps are not in this run "
                        "(with canarm control alone they are under gaps in canarm sim's JSON)"}
    sync = list(gaps["sync_buses"].values()) if gaps.get("sync_buses") else [gaps["sync"]]  # every bus's SYNC
    rpdo = list(gaps["rpdo"].values())
    return host_verdict(rate_hz, sync, rpdo, sync_timeout_periods, rpdo_timeout_s,
                        source="the drive side's SYNC and RPDO1 gaps", basis=gaps.get("basis"),
                        t_offset_s=t_offset_s)
