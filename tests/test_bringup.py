"""Finding the drives at bring-up, in lockstep (bus time, deterministic): the drive's frames are
shaped by fault injection so that it is heard only by its heartbeat, only by the SDO probe,
only after the master's NMT reset communication, or not at all."""

from __future__ import annotations

import pytest

from canarm import scenario as scn
from canarm.run.bringup import LISTEN_S
from canarm.run.lockstep import run_lockstep
from canarm.run.report import build_report


def _run(faults: str, *more: str) -> dict:
    s = scn.load("paper", ["timing.duration_s=1.5", "output.plots=false", f"faults={faults}", *more])
    return build_report(run_lockstep(s))


def test_drives_that_boot_with_the_run_are_found_by_their_boot_up() -> None:
    rep = _run("[]")
    assert rep["status"] == "completed"
    assert rep["drives"]["found"] == {str(n): {"how": "boot-up", "t_s": 0.0, "nmt_state": None, "probes": 0,
                                               "reset_s": None, "reboots": 0} for n in (1, 2)}
    # nothing probed, nothing waited for: 76 SDO transfers of commissioning (the factor group read, 0x1019
    # written and read back) and 4 cycles of NMT start and enable
    assert rep["timing"]["bringup_cycles"] == 80


def test_a_drive_heard_only_by_its_heartbeat() -> None:
    rep = _run("[{kind: drop, frames: [HEARTBEAT], from: drive, nodes: [2], t_end_s: 0.05}]")  # its boot-up lost
    assert rep["status"] == "completed", rep["error"]
    two = rep["drives"]["found"]["2"]
    assert two["how"] == "heartbeat" and two["t_s"] == pytest.approx(0.1) and two["nmt_state"] == "PRE_OPERATIONAL"
    assert two["probes"] == 0 and rep["drives"]["found"]["1"]["how"] == "boot-up"


def test_a_silent_drive_answers_the_sdo_probe() -> None:
    rep = _run("[{kind: drop, frames: [HEARTBEAT], from: drive, nodes: [2], t_end_s: 0.3}]")  # heartbeat off, in effect
    assert rep["status"] == "completed", rep["error"]
    two = rep["drives"]["found"]["2"]
    assert two["how"] == "SDO probe" and two["probes"] == 1 and two["reset_s"] is None
    assert two["t_s"] == pytest.approx(LISTEN_S + 0.001)  # the answer, a cycle after the probe
    # the trajectory starts once its first heartbeat has come (0x1017 is written only in
    # commissioning): no heartbeat_lost at the start of the run
    assert not [e for e in rep["events"] if e["kind"] in ("heartbeat_lost", "quick_stop")]


def test_a_drive_that_answers_no_sdo_is_reset_and_found_by_its_boot_up() -> None:
    """Its first probe unanswered (as in STOPPED), the master resets its communication one SDO
    timeout (500 ms) later, and the boot-up that follows finds it."""
    rep = _run("[{kind: drop, frames: [SDO], from: drive, nodes: [2], t_end_s: 0.5},"
               " {kind: drop, frames: [HEARTBEAT], from: drive, nodes: [2], t_end_s: 0.75}]")
    assert rep["status"] == "completed", rep["error"]
    two = rep["drives"]["found"]["2"]
    assert two["how"] == "after reset" and two["probes"] == 1
    assert two["reset_s"] == pytest.approx(LISTEN_S + 0.5 + 0.001) and two["t_s"] == pytest.approx(two["reset_s"] + 0.001)


def test_without_reset_the_master_keeps_probing() -> None:
    rep = _run("[{kind: drop, frames: [SDO], from: drive, nodes: [2], t_end_s: 0.5},"
               " {kind: drop, frames: [HEARTBEAT], from: drive, nodes: [2], t_end_s: 0.8}]", "master.reset_on_start=false")
    assert rep["status"] == "completed", rep["error"]
    two = rep["drives"]["found"]["2"]
    assert two["how"] == "SDO probe" and two["probes"] == 2 and two["reset_s"] is None


def test_a_missing_drive_is_named_with_what_was_tried() -> None:
    rep = _run("[{kind: drop, from: drive, nodes: [2]}]", "master.reset_on_start=false", "master.boot_timeout_s=2")
    assert rep["status"] == "bringup_failed"
    assert rep["error"] == ("drive node(s) 2 not found within 2 s (master.boot_timeout_s): no boot-up or heartbeat; "
                            "node 2: 4 SDO upload(s) of 0x1000 unanswered, no NMT reset (master.reset_on_start: false)")
    assert rep["drives"]["found"]["1"]["how"] == "boot-up"
    commissioned = [e for e in rep["events"] if e["kind"] == "commissioned"]
    assert [e["node"] for e in commissioned] == [1]  # node 1 commissioned while node 2 was looked for


@pytest.mark.parametrize("key, value", [("master.boot_timeout_s", "0"), ("master.boot_timeout_s", "soon"),
                                        ("master.reset_on_start", "maybe"), ("drives.default.sdo_timeout_ms", "0")])
def test_bad_values_are_one_line(key: str, value: str) -> None:
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-m", "canarm.cli", "validate", "paper", "--set", f"{key}={value}"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and key in p.stderr and "Traceback" not in p.stderr


def test_a_drive_whose_heartbeat_never_comes_is_named_before_the_run() -> None:
    rep = _run("[{kind: drop, frames: [HEARTBEAT], from: drive, nodes: [2]}]")
    assert rep["status"] == "bringup_failed"
    assert rep["error"] == "drive node(s) 2 sent no heartbeat within 0.5 s of NMT start (0x1017 was written in commissioning)"
    assert rep["drives"]["found"]["2"]["how"] == "SDO probe"
