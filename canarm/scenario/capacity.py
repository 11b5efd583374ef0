"""The buses a scenario describes and their nominal loads; the scenario check refuses a bus over
capacity.

Below both the loader (which refuses a topology over capacity) and ``canarm plan`` (which prints
the loads and the other topologies), so neither imports the other.  Loads are the nominal traffic
of `protocol.busload.canarm_traffic` with the kernel's frame lengths and worst-case stuffing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from protocol.busload import load_for_cycle

if TYPE_CHECKING:
    from .schema import Scenario

__all__ = ["BusPlan", "CAPACITY_PERCENT", "bus_loads", "buses_of", "capacity_violation"]

#: Above this a topology is refused (the scenario check): the bus would be saturated.
CAPACITY_PERCENT = 100.0


@dataclass(frozen=True)
class BusPlan:
    name: str  # the channel (what bus.log's interface column shows)
    nodes: tuple[int, ...]
    bitrate: int
    load_percent: float


def buses_of(scenario: "Scenario") -> list[tuple[str, tuple[int, ...], int]]:
    """(channel, nodes, bitrate) per bus: ``bus.buses`` when given, else the one bus of
    ``bus.channel`` / ``bus.nodes`` / ``bus.bitrate``."""
    bus = scenario.bus
    if not bus.buses:
        return [(bus.channel, tuple(bus.nodes), int(bus.bitrate))]
    return [(b.channel, tuple(b.nodes), int(b.bitrate or bus.bitrate)) for b in bus.buses]


def bus_loads(scenario: "Scenario") -> list[BusPlan]:
    rate = float(scenario.timing.rate_hz)
    every = int(scenario.bus.tpdo2_every)
    return [BusPlan(name, nodes, bitrate, load_for_cycle(len(nodes), rate, every, bitrate))
            for name, nodes, bitrate in buses_of(scenario)]


def capacity_violation(scenario: "Scenario") -> str | None:
    """One line naming the first bus over capacity, or None."""
    for b in bus_loads(scenario):
        if b.load_percent > CAPACITY_PERCENT:
            return (f"bus {b.name}: {len(b.nodes)} drives at {scenario.timing.rate_hz:g} Hz load it to "
                    f"{b.load_percent:.1f} % of {b.bitrate} bit/s (at most {CAPACITY_PERCENT:g} %); "
                    f"spread the nodes over more buses (bus.buses) or lower timing.rate_hz")
    return None
