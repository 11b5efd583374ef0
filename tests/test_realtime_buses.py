"""Real time on several CAN buses (``bus.buses``), functionally: a run on ``virtual`` (the
drives in a thread) and on ``udp_multicast`` (two processes, one group per bus, inside a
private network namespace) completes; every bus carries its own SYNC in every cycle, its
drives' feedback and the commands of the same cycle; the report has a section per bus, the
verdict follows every bus's SYNC, and bus.log names each frame's bus.  And the one-line
errors of ``--channel`` with several buses.  No timing is asserted (see tests/test_realtime.py).
"""

from __future__ import annotations

import json
import re
import subprocess
from collections import defaultdict
from pathlib import Path

import pytest

from canarm.cli import main
from canarm.hil.buses import log_channel
from test_realtime import (IN_PRIVATE_NET, ROOT, TOLERANT, _cli, _converged_directionally, _one_line_exit_2,
                           needs_netns)

TWO_BUSES = ["--set", "bus.buses=[{channel: can0, nodes: [1]}, {channel: can1, nodes: [2]}]"]
GROUPS = ["239.74.163.2", "239.74.163.3"]  # one IPv4 group per bus, inside the private namespace only


def _log_by_bus(bus_log: Path) -> dict[str, dict[str, list[str]]]:
    """bus.log: per interface column, the timestamps of SYNCs, RPDO1s (sent) and TPDO1s (received)."""
    out: dict[str, dict[str, list[str]]] = defaultdict(lambda: defaultdict(list))
    for line in bus_log.read_text().splitlines():
        m = re.match(r"^\((\d+\.\d+)\) (\S+) ([0-9A-F]{3})#[0-9A-F]* ([RT])$", line)
        assert m, line
        ts, name, cid, _ = m.groups()
        cob = int(cid, 16)
        kind = "SYNC" if cob == 0x080 else {0x180: "TPDO1", 0x200: "RPDO1"}.get(cob & 0x780)  # by function code
        if kind:
            out[name][kind].append(ts)
    return out


def _check_buses(out: Path, channels: list[str], nodes: list[list[int]]) -> dict:
    r = json.loads((out / "report.json").read_text())
    assert r["status"] == "completed", r["error"]
    b = r["bus"]
    assert [x["channel"] for x in b["buses"]] == channels
    assert [x["nodes"] for x in b["buses"]] == nodes
    cycles = r["timing"]["syncs"]  # the bus cycles after commissioning
    # one nominal load per bus, computed once (canarm.scenario.capacity.bus_loads): the busiest is the run's
    assert b["nominal_load_percent"] == max(x["nominal_load_percent"] for x in b["buses"])
    for x in b["buses"]:
        assert x["frames"]["SYNC"] == cycles, x["channel"]  # its own SYNC in every cycle
        assert x["frames"]["TPDO1"] > 0 and x["frames"]["RPDO1"] > 0, x["channel"]
        assert x["rtt_us"]["n"] > 0, x["channel"]  # its drives' feedback, matched to its SYNCs
        assert 0 < x["nominal_load_percent"] < 100 and 0 < x["load_percent"] < 100
        d = x["drive_side"]
        assert 0 < d["syncs"] <= cycles and d["frames_rx"]["SYNC"] == d["syncs"], x["channel"]
    gaps = r["drive_side"]["gaps"]
    assert list(gaps["sync_buses"]) == channels and all(g["intervals"] > 0 for g in gaps["sync_buses"].values())
    assert r["verdict"]["line"].startswith("host verdict at 1000 Hz:") and r["verdict"]["fit"] is not None
    # bus.log: each bus under its own name; every SYNC on every bus, and the commands of one
    # cycle on every bus at the same bus time
    log = _log_by_bus(out / "bus.log")
    names = [log_channel(c) for c in channels]
    assert set(log) == set(names)
    for name in names:
        assert len(log[name]["SYNC"]) == cycles and log[name]["TPDO1"], name
    assert all(log[n]["SYNC"] == log[names[0]]["SYNC"] for n in names)
    assert all(set(log[n]["RPDO1"]) == set(log[names[0]]["RPDO1"]) for n in names)
    md = (out / "report.md").read_text()
    assert all(f"| {c} | " in md for c in channels)
    return r


def test_two_buses_on_virtual_in_real_time(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "rt"
    rc = main(["run", "--realtime", "--duration", "1.5", "--out", str(out), "--floor-cycles", "300", "--quiet",
               "--no-plots", *TWO_BUSES, *TOLERANT])
    assert rc == 0, capsys.readouterr().err
    r = _check_buses(out, ["can0", "can1"], [[1], [2]])
    _converged_directionally(r)
    text = capsys.readouterr().out
    assert "bus can0 (nodes [1])" in text and "bus can1 (nodes [2])" in text


def test_three_buses_of_ur5_payload_on_virtual_in_real_time(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    pytest.importorskip("pinocchio")
    out = tmp_path / "ur5"
    # the payload is picked up within the run (the scenario's t = 10 s is beyond it): the drive
    # side's report carries the event's value as plain JSON
    pick_up = "plant.events=[{t_s: 0.3, parameter: payload, value: {mass_kg: 1.5, com_m: [0, 0, 0.05]}}]"
    rc = main(["run", "ur5-payload", "--realtime", "--duration", "1", "--out", str(out), "--floor-cycles", "200",
               "--quiet", "--no-plots", "--set", "output.compare_baseline=false", "--set", pick_up, *TOLERANT])
    assert rc == 0, capsys.readouterr().err
    r = _check_buses(out, ["can0", "can1", "can2"], [[1, 2], [3, 4], [5, 6]])
    assert [e["value"]["mass_kg"] for e in r["plant_events"]] == [1.5]
    assert json.loads((out / "sim.json").read_text())["plant_events"][0]["value"]["com_m"] == [0, 0, 0.05]


@needs_netns
def test_two_buses_on_udp_multicast_in_a_private_namespace(tmp_path: Path) -> None:
    pytest.importorskip("msgpack")
    out = tmp_path / "udp"
    cmd = [str(IN_PRIVATE_NET), *_cli("run", "--realtime", "--interface", "udp_multicast", "--channel", ",".join(GROUPS),
                                      "--duration", "1.5", "--out", str(out), "--floor-cycles", "300", "--quiet",
                                      "--no-plots", *TWO_BUSES, *TOLERANT)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    r = _check_buses(out, GROUPS, [[1], [2]])
    _converged_directionally(r)
    sim = json.loads((out / "sim.json").read_text())
    assert sim["interface"] == "udp_multicast" and sim["status"] == "stopped"
    assert [x["channel"] for x in sim["buses"]] == GROUPS


def test_fault_injection_on_two_buses_in_real_time(tmp_path: Path) -> None:
    """The faults of tests/test_realtime.py on two buses: each frame is dropped on its own bus
    (node 1's TPDO1 on can0 by the drive side, node 2's RPDO1 on can1 by the controller)."""
    out = tmp_path / "rt-faults"
    faults = ("faults=[{kind: drop, frames: [TPDO1], nodes: [1], t_start_s: 0.3, count: 2}, "
              "{kind: drop, frames: [RPDO1], nodes: [2], t_start_s: 0.3, count: 2}]")
    rc = main(["run", "--realtime", "--duration", "1.0", "--out", str(out), "--floor-cycles", "0", "--quiet",
               "--no-plots", *TWO_BUSES, *TOLERANT, "--set", faults])
    r = json.loads((out / "report.json").read_text())
    assert rc == 0 and r["status"] == "completed", r["error"]
    drops = [e for e in r["events"] if e["source"] == "injector" and e["kind"] == "drop"]
    assert sorted(e["detail"][:5] for e in drops) == ["RPDO1", "RPDO1", "TPDO1", "TPDO1"]
    assert any(e["kind"] == "feedback_missing" and e["node"] == 1 for e in r["events"])
    can0, can1 = r["bus"]["buses"]
    assert can0["drive_side"]["frames_rx"]["RPDO1"] == can0["frames"]["RPDO1"]  # nothing dropped on can0's RPDO1
    assert can1["drive_side"]["frames_rx"]["RPDO1"] == can1["frames"]["RPDO1"] - 2  # sent (logged), then dropped


# ---------------------------------------------------------------------------- user errors
def test_channel_with_several_buses_is_one_channel_per_bus(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    for cmd in (["run", "--realtime"], ["control"], ["sim"]):
        _one_line_exit_2(capsys, [*cmd, "--interface", "udp_multicast", "--channel", GROUPS[0], *TWO_BUSES,
                                  "--out", str(tmp_path)], "--channel", "2 buses", "2 channels")


def test_each_bus_channel_must_work_on_the_interface(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    _one_line_exit_2(capsys, ["run", "--realtime", "--interface", "udp_multicast", *TWO_BUSES, "--out", str(tmp_path)],
                     "bus.buses[0].channel", "multicast", "'can0'")
    _one_line_exit_2(capsys, ["control", "--interface", "udp_multicast", "--channel", f"{GROUPS[0]},{GROUPS[0]}",
                              *TWO_BUSES, "--out", str(tmp_path)], "bus.buses[1].channel", "its own")
