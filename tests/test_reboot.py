"""A drive that resets itself (faults kind ``reset``: a watchdog reset, a brown-out) during
bring-up or mid-run, in lockstep: the master commissions it again, NMT-starts it and
re-enables every drive (``controller.recovery``), or stops the run naming the reboot; it sends
the rebooted drive no RPDO while that drive is not operational."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from canarm import scenario as scn
from canarm.run.lockstep import run_lockstep
from canarm.run.report import build_report


def _rpdo_times(bus_log: Path, cob: str) -> list[float]:
    out = []
    for line in bus_log.read_text().splitlines():
        t, _, frame = line.split()[:3]
        if frame.startswith(cob + "#"):
            out.append(float(t.strip("()")))
    return out


def _kinds(rep: dict, node: int | None = None) -> list[tuple[float, str]]:
    return [(e["t_s"], e["kind"]) for e in rep["events"] if e["source"] == "controller" and
            (node is None or e["node"] == node)]


def test_a_drive_that_resets_mid_run_is_commissioned_again_and_the_run_finishes(tmp_path: Path) -> None:
    r = run_lockstep(scn.load("faults/drive-reset", ["output.plots=false"]), tmp_path)
    rep = build_report(r)
    assert rep["status"] == "completed", rep["error"]
    assert rep["drives"]["found"]["2"]["reboots"] == 1 and rep["drives"]["found"]["1"]["reboots"] == 0
    mine = _kinds(rep, 2)
    reboot = next(t for t, k in mine if k == "drive_rebooted")
    assert reboot == 1.0
    again = [t for t, k in mine if k == "commissioned" and t > reboot]
    started = [t for t, k in mine if k == "nmt_start" and t > reboot]
    assert len(again) == 1 and started == again  # NMT start for node 2 once it is commissioned again
    quick = [t for t, k in _kinds(rep) if k == "quick_stop"]
    recovered = [t for t, k in _kinds(rep) if k == "recovered"]
    assert quick == [reboot] and len(recovered) == 1 and recovered[0] > started[0]
    assert not [k for _, k in _kinds(rep) if k == "recovery_failed"]
    # no RPDO to the pre-operational drive: none between its reboot and its NMT start
    rpdo2 = _rpdo_times(tmp_path / "bus.log", "202")
    assert not [t for t in rpdo2 if reboot <= t < started[0]]
    assert max(rpdo2) > recovered[0]  # and it is driven again afterwards


def test_without_recovery_the_run_stops_naming_the_reboot(tmp_path: Path) -> None:
    r = run_lockstep(scn.load("faults/drive-reset", ["output.plots=false", "controller.recovery=false"]), tmp_path)
    rep = build_report(r)
    assert rep["status"] == "stopped"
    assert rep["error"].startswith("drive_rebooted: node 2 sent a boot-up while running")
    assert "no recovery (controller.recovery)" in rep["error"]
    rpdo2 = _rpdo_times(tmp_path / "bus.log", "202")
    assert not [t for t in rpdo2 if t >= 1.0]  # the rebooted drive gets nothing; the others ramp down
    assert _rpdo_times(tmp_path / "bus.log", "201")[-1] >= 1.0  # node 1's quick stop
    assert not [k for _, k in _kinds(rep) if k in ("recovery_failed", "commissioned") and _ > 0.5]


def test_a_drive_that_resets_during_commissioning_is_commissioned_from_the_start(tmp_path: Path) -> None:
    s = scn.load("faults/drive-reset", ["output.plots=false", "timing.duration_s=1",
                                        "faults=[{kind: reset, from: drive, nodes: [2], t_start_s: 0.03}]"])
    rep = build_report(run_lockstep(s, tmp_path))
    assert rep["status"] == "completed", rep["error"]
    mine = _kinds(rep, 2)
    assert [k for _, k in mine].count("commissioned") == 1
    assert ("drive_rebooted" in [k for _, k in mine]) and rep["drives"]["found"]["2"]["reboots"] == 1
    done = {e["node"]: e["t_s"] for e in rep["events"] if e["kind"] == "commissioned"}
    assert done[2] == pytest.approx(0.106) and done[1] == pytest.approx(0.076)  # node 2 from the start again at 0.03 s


def test_a_reset_fault_needs_nodes_in_one_line() -> None:
    p = subprocess.run([sys.executable, "-m", "canarm.cli", "validate", "faults/drive-reset", "--set",
                        "faults=[{kind: reset, from: drive}]"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "faults[0].nodes" in p.stderr
