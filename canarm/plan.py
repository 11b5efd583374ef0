"""``canarm plan SCENARIO``: what each bus carries at the scenario's rate, and how fast every
topology (the same drives on one, two or three classic CAN buses) could run.

Loads are the nominal traffic of `protocol.busload.canarm_traffic` (per SYNC: one SYNC, per
drive one RPDO1 and one TPDO1, a TPDO2 every ``tpdo2_every`` SYNCs; heartbeats, EMCY and NMT
are sporadic and left out) with the Linux kernel's frame lengths and worst-case bit stuffing,
the figures the scenario check and the run report use.  Each bus has its own SYNC, so every
bus pays one SYNC per cycle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

from protocol.busload import load_for_cycle

from .scenario.capacity import CAPACITY_PERCENT, bus_loads, buses_of

if TYPE_CHECKING:
    from .scenario.schema import Scenario


def split(nodes: Sequence[int], k: int) -> list[tuple[int, ...]]:
    """``nodes`` over k buses as evenly as possible, in order (the first buses take the extra)."""
    n = len(nodes)
    out, i = [], 0
    for b in range(k):
        size = n // k + (1 if b < n % k else 0)
        out.append(tuple(nodes[i:i + size]))
        i += size
    return out


@dataclass(frozen=True)
class Topology:
    buses: int
    split: tuple[tuple[int, ...], ...]
    load_percent: float  # of the busiest bus at the scenario's rate
    max_rate_hz: float  # the highest rate keeping every bus <= CAPACITY_PERCENT
    max_rate_hz_at: dict[float, float]  # the same for other load ceilings


def topologies(scenario: "Scenario", counts: Sequence[int] = (1, 2, 3),
               ceilings: Sequence[float] = (55.0,)) -> list[Topology]:
    """The scenario's drives on 1, 2 and 3 buses of its bitrate (load is linear in the rate)."""
    rate = float(scenario.timing.rate_hz)
    every = int(scenario.bus.tpdo2_every)
    nodes = [n for _, ns, _ in buses_of(scenario) for n in ns]
    bitrate = min(b for _, _, b in buses_of(scenario))
    out = []
    for k in counts:
        if k > len(nodes):
            continue
        parts = split(nodes, k)
        worst = max(load_for_cycle(len(p), rate, every, bitrate) for p in parts)
        out.append(Topology(k, tuple(parts), worst, rate * CAPACITY_PERCENT / worst,
                            {c: rate * c / worst for c in ceilings}))
    return out


def format_plan(scenario: "Scenario") -> str:
    rate = float(scenario.timing.rate_hz)
    lines = [f"scenario {scenario.name}: {rate:g} Hz, TPDO2 every {scenario.bus.tpdo2_every} SYNCs",
             "", "buses as configured:"]
    for b in bus_loads(scenario):
        verdict = "refused (over capacity)" if b.load_percent > CAPACITY_PERCENT else "ok"
        lines.append(f"  {b.name:<14} nodes {','.join(map(str, b.nodes)):<12} {b.bitrate / 1e6:g} Mbit/s  "
                     f"{b.load_percent:6.1f} %  {verdict}")
    lines += ["", "the same drives on one, two, three buses:"]
    for t in topologies(scenario):
        verdict = "refused" if t.load_percent > CAPACITY_PERCENT else "fits"
        parts = " | ".join(",".join(map(str, p)) for p in t.split)
        at = "  ".join(f"{r:,.0f} Hz at {c:g} %" for c, r in t.max_rate_hz_at.items())
        lines.append(f"  {t.buses} bus{'es' if t.buses > 1 else '  '}  [{parts}]  busiest {t.load_percent:6.1f} % at "
                     f"{rate:g} Hz ({verdict});  highest rate {t.max_rate_hz:,.0f} Hz at 100 %, {at}")
    return "\n".join(lines)


__all__ = ["Topology", "format_plan", "split", "topologies"]
