"""Bring-up against drives canarm did not write, as real ones come: python-canopen LocalNode
drives (a vendor-style EDS; tests/interop/local_drive.py --cycle runs the vendor's firmware
cycle) already powered when ``canarm control`` starts, with their heartbeat at 1 s (the EDS
default) or off, or booting 2 s after canarm, or not there at all.  canarm runs with no
bring-up flag, over udp_multicast inside ``scripts/in-private-net``."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.test_interop import ACME, GROUP, INTEROP, ROOT
from tests.test_realtime import IN_PRIVATE_NET, needs_netns

#: This vendor has no 0x603F; its statusword goes in TPDO2 at every SYNC.
TPDOS = {1: {"mapping": [[0x6064, 0, 32], [0x606C, 0, 32]]},
         2: {"mapping": [[0x6041, 0, 16], [0x6077, 0, 16]], "transmission": 1}}


def _scenario(tmp_path: Path, eds: Path = ACME, **master: object) -> Path:
    """Two joints on nodes 3 and 5, 50 Hz for 2 s: the rate a python-canopen drive in a test
    process keeps on a busy machine (its SYNC callbacks run in python-can's notifier thread)."""
    path = tmp_path / "local.yaml"
    path.write_text(yaml.safe_dump({
        "name": "local", "arm": {"model": "two_link"}, "bus": {"nodes": [3, 5]},
        "timing": {"rate_hz": 50, "duration_s": 2},
        "controller": {"max_missed_feedback": 10, "heartbeat_timeout_ms": 1000},
        "output": {"plots": False},
        **({"master": master} if master else {}),
        "drives": {"default": {"eds": str(eds), "expect": {"vendor_id": 0x000A0C3E, "product_code": 0x42},
                               "tpdo": TPDOS}}}))
    return path


def _run(tmp_path: Path, scenario: Path, drives: list[dict]) -> dict:
    cmd = [str(IN_PRIVATE_NET), sys.executable, str(INTEROP / "bringup_local.py"), GROUP, str(scenario),
           str(tmp_path), json.dumps(drives)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def _silent_eds(tmp_path: Path) -> Path:
    """The same product shipped with its heartbeat off (0x1017 = 0, a common factory default)."""
    text = ACME.read_text()
    block = text.split("[1017]", 1)[1].split("\n\n", 1)[0]
    assert "DefaultValue=1000" in block
    eds = tmp_path / "acme-silent.eds"
    eds.write_text(text.replace("[1017]" + block, "[1017]" + block.replace("DefaultValue=1000", "DefaultValue=0")))
    return eds


def _ran(out: dict, nodes: tuple[int, ...] = (3, 5)) -> dict:
    assert out["returncode"] == 0, out["stderr"][-2000:]
    rep = out["report"]
    assert rep["status"] == "completed", rep["error"]
    assert rep["timing"]["cycles"] >= 50  # of 100 (2 s at 50 Hz; a deadline the scheduler skips is not a cycle)
    kinds = [e["kind"] for e in rep["events"] if e["source"] == "controller"]
    assert kinds.count("commissioned") == len(nodes) and "enabled" in kinds and "end_of_run" in kinds
    assert "quick_stop" not in kinds
    for values in out["values"]:
        for node, v in values.items():
            assert v["1A00:00"] == 2 and v["1801:02"] == 1 and v["6061:00"] == 10  # commissioned
    return rep["drives"]["found"]


@needs_netns
def test_drives_with_a_1_s_heartbeat_already_running(tmp_path: Path) -> None:
    pytest.importorskip("msgpack")
    found = _ran(_run(tmp_path, _scenario(tmp_path), [{"eds": str(ACME), "nodes": [3, 5], "after_s": None}]))
    for node in ("3", "5"):  # its heartbeat, or the SDO probe at 0.25 s if that came first
        assert found[node]["how"] in ("heartbeat", "SDO probe"), found
        assert found[node]["reset_s"] is None and found[node]["t_s"] < 1.5


@needs_netns
def test_drives_with_the_heartbeat_off_are_found_by_sdo(tmp_path: Path) -> None:
    pytest.importorskip("msgpack")
    eds = _silent_eds(tmp_path)
    found = _ran(_run(tmp_path, _scenario(tmp_path, eds), [{"eds": str(eds), "nodes": [3, 5], "after_s": None}]))
    for node in ("3", "5"):
        assert found[node]["how"] == "SDO probe" and found[node]["probes"] >= 1 and found[node]["reset_s"] is None


@needs_netns
def test_a_drive_that_boots_2_s_after_canarm(tmp_path: Path) -> None:
    pytest.importorskip("msgpack")
    drives = [{"eds": str(ACME), "nodes": [3], "after_s": None}, {"eds": str(ACME), "nodes": [5], "after_s": 2.0}]
    found = _ran(_run(tmp_path, _scenario(tmp_path), drives))
    # node 5 boots 2 s after canarm's first SYNC (bus time 0), after canarm probed it (0.25,
    # 0.75 s ...) and reset it (0.75 s) in vain; its own boot-up finds it
    five, three = found["5"], found["3"]
    assert five["how"] in ("boot-up", "SDO probe"), found
    assert five["t_s"] > 2.0 and five["probes"] >= 3 and five["reset_s"] is not None, found
    assert three["t_s"] < 1.5 and three["reset_s"] is None


@needs_netns
def test_a_node_that_is_not_there_is_named_in_one_line(tmp_path: Path) -> None:
    pytest.importorskip("msgpack")
    out = _run(tmp_path, _scenario(tmp_path), [{"eds": str(ACME), "nodes": [3], "after_s": None}])
    assert out["returncode"] == 2 and out["stderr"].count("\n") == 1, out["stderr"]
    err = out["stderr"]
    assert err.startswith("canarm: error: drive node(s) 5 not found within 5 s (master.boot_timeout_s): no boot-up "
                          "or heartbeat; node 5: "), err
    assert re.search(r"node 5: \d+ SDO upload\(s\) of 0x1000 unanswered, NMT reset communication at 0\.\d\d s, "
                     r"no boot-up after it \(report: ", err), err
    assert out["report"]["status"] == "bringup_failed"
    assert out["report"]["drives"]["found"]["3"]["how"] in ("heartbeat", "SDO probe")


@needs_netns
def test_configure_only_finds_drives_with_the_heartbeat_off(tmp_path: Path) -> None:
    """A LocalNode announces no reset by network command and, with 0x1017 = 0, sends nothing:
    ``--configure-only`` finds it by its answer to the SDO probe of 0x1000."""
    pytest.importorskip("msgpack")
    from tests.test_interop import _configure

    eds = _silent_eds(tmp_path)
    out = _configure(tmp_path, _scenario(tmp_path, eds), nodes=[3, 5], eds=eds)
    assert out["returncode"] == 0, out["stderr"]
    for node in (3, 5):
        assert f"node {node} (acme-silent.eds)" in out["stdout"]
        assert out["values"][str(node)]["6061:00"] == 10 and out["values"][str(node)]["1017:00"] == 100


@needs_netns
def test_a_second_control_run_finds_the_drives_the_first_left_stopped(tmp_path: Path) -> None:
    """``canarm sim`` stays up; the first ``canarm control`` ends with NMT stop.  The second
    hears heartbeats that say STOPPED (a stopped drive answers no SDO), resets their
    communication and commissions them after their boot-up."""
    path = tmp_path / "twice.yaml"
    path.write_text(yaml.safe_dump({"name": "twice", "timing": {"rate_hz": 100, "duration_s": 1},
                                    "drive": {"rpdo_timeout_ms": 100, "sync_timeout_periods": 10},
                                    "controller": {"max_missed_feedback": 10}, "output": {"plots": False}}))
    p = subprocess.run([str(IN_PRIVATE_NET), sys.executable, str(INTEROP / "twice_control.py"), GROUP, str(path),
                        str(tmp_path)], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    first, second = json.loads(p.stdout.strip().splitlines()[-1])["runs"]
    for run in (first, second):
        assert run["returncode"] in (0, 1), run["stderr"]  # bring-up passed (a bring-up failure is 2)
        assert run["report"]["timing"]["cycles"] > 0
    assert {first["report"]["drives"]["found"][n]["how"] for n in ("1", "2")} <= {"heartbeat", "boot-up"}
    for n in ("1", "2"):
        found = second["report"]["drives"]["found"][n]
        assert found["how"] == "after reset" and found["nmt_state"] == "STOPPED" and found["reset_s"] is not None, found
