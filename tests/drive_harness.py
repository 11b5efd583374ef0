"""What canarm's master writes to a simulated drive while commissioning, for tests that drive
the simulator directly: the drive powers up as a CiA 301 device does (0x1019 = 0, 0x1006 = 0,
no RPDO deadline), so a test that sends canarm's SYNC (with a counter) writes these first."""

from __future__ import annotations

from typing import Any

from protocol import sdo


def commission(sim: Any, t_s: float = 0.0, *, mode: bool = True) -> None:
    """0x1019 = 240, 0x1006 = the period, 0x1400:05 = the scenario's RPDO deadline and (with
    ``mode``) 0x6060 = 10 on every drive of ``sim``, by SDO as the master does; the answers
    go out through ``sim.send`` like any other."""
    writes = [(0x1019, 0, bytes([240])), (0x1006, 0, round(sim.period_s * 1e6).to_bytes(4, "little")),
              (0x1400, 5, round(sim.config.rpdo_timeout_s * 1e3).to_bytes(2, "little"))]
    if mode:
        writes.append((0x6060, 0, bytes([10])))
    for d in sim.drives:
        for index, sub, data in writes:
            sim.handle(0x600 + d.node, sdo.encode_request(sdo.InitiateDownload(index, sub, True, len(data), data)), t_s)
