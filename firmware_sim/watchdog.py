"""What a drive does when one of its communication watchdogs expires.

``enforce`` (the firmware's behaviour, and the default): the drive faults.  ``record`` (a
deployment rehearsal on an ordinary host): the drive keeps running and the expiry becomes a
``watchdog_would_fault`` event, so that a run on a host that stalls now and then still
finishes and says which gaps real drives with these settings would have faulted on.

The drive calls `WatchdogPolicy.expired` at every check that finds a watchdog expired (its
``tick``, many times during one long gap); the policy answers whether to fault.  In record
mode one gap is one event: its ``gap_ms`` grows to the longest the gap was seen to last.
"""

from __future__ import annotations

from typing import Any

POLICIES = ("enforce", "record")


class WatchdogPolicy:
    """``expired(...) -> bool``: fault now?  ``events`` receives the recorded expiries as
    ``{t_s, source: "drive", node, kind: "watchdog_would_fault", detail, watchdog, gap_ms,
    threshold_ms}`` (``t_s``: when the watchdog first expired in this gap)."""

    def __init__(self, mode: str = "enforce", events: list[dict[str, Any]] | None = None) -> None:
        if mode not in POLICIES:
            raise ValueError(f"watchdog policy: expected one of {', '.join(POLICIES)}, got {mode!r}")
        self.mode = mode
        self.enforce = mode == "enforce"
        self.events: list[dict[str, Any]] = [] if events is None else events
        # (watchdog, node, which RPDO) → (gap start, event)
        self._open: dict[tuple[str, int, int], tuple[float, dict[str, Any]]] = {}

    def expired(self, watchdog: str, t_s: float, node: int, gap_s: float, threshold_s: float, rpdo: int = 0) -> bool:
        """``rpdo``: for the "rpdo" watchdog of an RPDO other than RPDO1, its number (each
        RPDO's deadline is its own gap)."""
        if self.enforce:
            return True
        start = t_s - gap_s
        key = (watchdog, node, rpdo)
        last = self._open.get(key)
        if last is not None and abs(last[0] - start) < 1e-6:  # the same gap, seen again
            ev = last[1]
            ev["gap_ms"] = max(ev["gap_ms"], gap_s * 1e3)
            ev["detail"] = (f"RPDO{rpdo}: " if rpdo else "") + _detail(watchdog, ev["gap_ms"], ev["threshold_ms"])
            return False
        ev = {"t_s": t_s, "source": "drive", "node": node, "kind": "watchdog_would_fault",
              "detail": _detail(watchdog, gap_s * 1e3, threshold_s * 1e3),
              "watchdog": watchdog, "gap_ms": gap_s * 1e3, "threshold_ms": threshold_s * 1e3}
        if rpdo:
            ev["rpdo"] = rpdo
            ev["detail"] = f"RPDO{rpdo}: " + ev["detail"]
        self._open[key] = (start, ev)
        self.events.append(ev)
        return False


def _detail(watchdog: str, gap_ms: float, threshold_ms: float) -> str:
    return f"{watchdog} watchdog: gap {gap_ms:.1f} ms > {threshold_ms:g} ms; recorded, not faulted (drive.watchdogs: record)"
