"""canarm.plan: per-bus loads and the highest rate of each topology, from the kernel's frame
lengths (protocol.busload), checked against the frame bits counted by hand; the per-bus
capacity check of the scenario."""

from __future__ import annotations

import pytest

from canarm import scenario
from canarm.cli import main
from canarm.plan import format_plan, split, topologies
from canarm.scenario.capacity import bus_loads, capacity_violation
from protocol.busload import frame_bits

def _six():
    """The paper scenario's numbers with six drives (a two-joint arm: only the bus is looked at)."""
    import msgspec

    s = scenario.load("paper")
    return msgspec.structs.replace(s, bus=msgspec.structs.replace(s.bus, nodes=(1, 2, 3, 4, 5, 6)))


def _bits_per_cycle(n: int, every: int = 20) -> float:
    # SYNC 1 byte, RPDO1 4, TPDO1 8, TPDO2 7
    return frame_bits(1) + n * (frame_bits(4) + frame_bits(8) + frame_bits(7) / every)


def test_six_drives_on_one_bus_at_1khz_is_the_issues_figure() -> None:
    s = _six()
    (b,) = bus_loads(s)
    assert frame_bits(1) + 6 * (frame_bits(4) + frame_bits(8)) == 1445  # the issue's count
    assert b.load_percent == pytest.approx(_bits_per_cycle(6) * 1000 / 1e6 * 100)
    assert "bus canarm" in capacity_violation(s) and "148.2 %" in capacity_violation(s)


def test_each_bus_pays_its_own_sync() -> None:
    import msgspec

    from canarm.scenario.schema import BusSpec

    s = _six()
    buses = tuple(BusSpec(channel=c, nodes=n) for c, n in (("a", (1, 2)), ("b", (3, 4)), ("c", (5, 6))))
    s = msgspec.structs.replace(s, bus=msgspec.structs.replace(s.bus, buses=buses))
    loads = bus_loads(s)
    assert [b.name for b in loads] == ["a", "b", "c"]
    for b in loads:
        assert b.load_percent == pytest.approx(_bits_per_cycle(2) / 10)
        assert b.load_percent <= 55.0
    assert capacity_violation(s) is None


def test_topologies_split_evenly_and_scale_linearly() -> None:
    assert split([1, 2, 3, 4, 5], 2) == [(1, 2, 3), (4, 5)]
    one, two, three = topologies(_six())
    assert two.split == ((1, 2, 3), (4, 5, 6))
    assert two.load_percent == pytest.approx(_bits_per_cycle(3) / 10)
    assert three.max_rate_hz == pytest.approx(1e6 / _bits_per_cycle(2))
    assert three.max_rate_hz_at[55.0] == pytest.approx(0.55e6 / _bits_per_cycle(2))
    assert one.load_percent > 100.0 and three.load_percent < 55.0
    text = format_plan(_six())
    assert "refused" in text and "3 buses" in text


def test_a_bus_over_capacity_is_one_line_naming_it(capsys) -> None:
    over = "bus.buses=[{channel: slow, nodes: [1], bitrate: 125000}, {channel: fast, nodes: [2]}]"
    assert main(["validate", "paper", "--set", over]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("canarm: error: bus.buses: bus slow:") and "\n" not in err
    assert main(["plan", "paper", "--set", "bus.buses=[{channel: x, nodes: [1]}, {channel: y, nodes: [2]}]"]) == 0
    out = capsys.readouterr().out
    assert "x " in out and "y " in out and "2 buses" in out
