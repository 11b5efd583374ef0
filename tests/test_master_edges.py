"""The master at the edges of CiA 301 (issue 25): its heartbeat consumer per drive, the frames
it must not take for CANopen, the consumer and SYNC times it writes, and the recovery of a
drive that left operational.  CANopenNode's consumer (CO_HBconsumer.c) watches each node at its
own 0x1016 time; its receive filters match the 11-bit id with IDE and RTR clear.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import can
import pytest

from canarm import scenario as scn
from canarm.run.lockstep import run_lockstep
from canarm.run.report import build_report
from controller.node import CanMaster
from protocol.nmt import NmtState
from protocol.pdo_default import Tpdo1, encode_tpdo1
from protocol.scaling import DriveScaling
from test_realtime import GROUP, IN_PRIVATE_NET, ROOT, needs_netns

# ---------------------------------------------------------------------------- heartbeat consumer


@pytest.mark.parametrize("heartbeat_ms", [500, 1000, 0])
def test_canarm_run_completes_with_slow_or_no_drive_heartbeats(heartbeat_ms: int) -> None:
    """Each drive is watched at its own 0x1017 + controller.heartbeat_margin_ms (none when its
    0x1017 is 0): a 500 ms, a 1000 ms and no heartbeat all complete, with no heartbeat stop."""
    r = run_lockstep(scn.load("paper", ["timing.duration_s=2.5", "output.plots=false",
                                        f"drive.heartbeat_ms={heartbeat_ms}"]))
    rep = build_report(r)
    assert rep["status"] == "completed", rep.get("error")
    assert not [e for e in rep["events"] if "heartbeat" in e["kind"] or e.get("watchdog") == "heartbeat"]


def test_a_drive_with_a_slow_heartbeat_is_still_watched() -> None:
    """500 ms heartbeat, margin 150 ms: the drive's heartbeat lost from t = 1 s stops the run
    about 650 ms after its last heartbeat, naming the limit."""
    r = run_lockstep(scn.load("faults/heartbeat-loss", ["output.plots=false", "drive.heartbeat_ms=500"]))
    rep = build_report(r)
    assert rep["status"] == "stopped" and "heartbeat_lost" in rep["error"] and "650 ms" in rep["error"]


@pytest.mark.parametrize(("overrides", "key"), [
    (["drives.default.heartbeat_consumer_ms=50"], "drives.default.heartbeat_consumer_ms"),  # master sends every 100 ms
    (["drive.heartbeat_ms=500", "controller.heartbeat_timeout_ms=250"], "controller.heartbeat_timeout_ms"),
    (["drives.default.sync_period_us=500"], "drives.default.sync_period_us"),  # SYNC every 1000 µs
])
def test_consumer_and_sync_times_shorter_than_their_producer_are_refused(overrides: list[str], key: str) -> None:
    with pytest.raises(scn.ScenarioError, match=key.replace(".", r"\.")):
        scn.load("paper", overrides)


def test_the_consumer_time_follows_each_drive_and_the_timeout_key() -> None:
    from canarm.scenario.drives import heartbeat_consumer_s

    assert heartbeat_consumer_s(scn.load("paper")) == [0.25, 0.25]  # 100 ms + 150 ms, as before
    assert heartbeat_consumer_s(scn.load("paper", ["drives.2.heartbeat_producer_ms=1000"])) == [0.25, 1.15]
    assert heartbeat_consumer_s(scn.load("paper", ["drive.heartbeat_ms=0"])) == [None, None]
    assert heartbeat_consumer_s(scn.load("paper", ["controller.heartbeat_timeout_ms=400"])) == [0.4, 0.4]


@needs_netns
def test_canarm_control_completes_with_slow_or_no_drive_heartbeats(tmp_path: Path) -> None:
    """`canarm control` against `canarm sim` in their own processes (udp_multicast in a private
    network namespace), drive heartbeats 500 ms, 1000 ms and none: each run completes with no
    heartbeat stop and no recorded heartbeat expiry."""
    pytest.importorskip("msgpack")
    wide = ["--set", "drive.sync_timeout_periods=200", "--set", "drive.rpdo_timeout_ms=500",
            "--set", "controller.max_missed_feedback=200"]  # a stall of this busy host stops nothing else
    bus = ["--interface", "udp_multicast", "--channel", GROUP]
    cli = [sys.executable, "-m", "canarm.cli"]
    script = []
    for hb in (500, 1000, 0):
        hb_set = ["--set", f"drive.heartbeat_ms={hb}"]
        sim = [*cli, "sim", *bus, *hb_set, *wide, "--json", str(tmp_path / f"sim{hb}.json"), "--quiet", "--no-rt",
               "--idle-timeout", "3"]
        control = [*cli, "control", *bus, *hb_set, *wide, "--duration", "2", "--out", str(tmp_path / f"c{hb}"),
                   "--quiet", "--no-plots", "--no-rt", "--floor-cycles", "0"]
        # the sim in the background; control finds it by its boot-up or its SDO probe
        script.append(f"{subprocess.list2cmdline(sim)} & {subprocess.list2cmdline(control)}; rc=$?; wait; "
                      f"[ $rc -eq 0 ] || exit $rc")
    p = subprocess.run([str(IN_PRIVATE_NET), "bash", "-c", "\n".join(script)], capture_output=True, text=True,
                       timeout=180, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-2000:]
    for hb in (500, 1000, 0):
        r = json.loads((tmp_path / f"c{hb}" / "report.json").read_text())
        assert r["status"] == "completed", (hb, r["error"])
        assert not [e for e in r["events"] if "heartbeat" in e["kind"] or e.get("watchdog") == "heartbeat"], hb


# ---------------------------------------------------------------------------- not CANopen


class _Bus(can.BusABC):
    def __init__(self) -> None:
        super().__init__(channel="test")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False


def test_the_master_ignores_29_bit_and_rtr_frames_and_counts_them() -> None:
    """A 29-bit id 0x702 with data 00 is no boot-up of node 2, a 29-bit 0x181 no TPDO1 of node
    1, a 29-bit 0x081 no EMCY; nor is an RTR to 0x181 a TPDO1.  Each is counted."""
    m = CanMaster(_Bus(), [1, 2], DriveScaling(rated_torque_Nm=100.0, counts_per_rev=2**20), 300.0)
    m.handle(can.Message(arbitration_id=0x702, data=b"\x00", is_extended_id=True))
    m.handle(can.Message(arbitration_id=0x181, data=encode_tpdo1(Tpdo1(1, 12345, 678)), is_extended_id=True))
    m.handle(can.Message(arbitration_id=0x081, data=bytes(8), is_extended_id=True))
    m.handle(can.Message(arbitration_id=0x181, is_remote_frame=True, dlc=8, is_extended_id=False))
    assert m.bootups == [] and m.booted == [False, False] and m.nmt_states == [None, None]
    assert m.position_counts == [0, 0] and not m.fresh[0]
    assert m.emcy == []
    assert m.ignored == {"extended": 3, "remote": 1}
    assert m.frame_counts() == {"extended": 3, "remote": 1}
    m.handle(can.Message(arbitration_id=0x702, data=b"\x00", is_extended_id=False))  # the real one
    assert m.booted == [False, True] and m.nmt_states[1] is NmtState.BOOTUP


# ---------------------------------------------------------------------------- recovery


def test_recovery_nmt_starts_a_drive_that_left_operational() -> None:
    """Drives with CiA 301's 0x1029 = 0 (a communication error takes the node to pre-operational):
    node 2's RPDO1 lost for 30 ms faults it (0x8250) and it leaves operational.  The master sees
    it in its heartbeat, quick-stops node 2 by SDO (no RPDO reaches it), NMT-starts it again in
    the recovery, and the run completes."""
    r = run_lockstep(scn.load("faults/rpdo-watchdog", [
        "output.plots=false", "drives.default.sdo=[[0x1029, 1, 0]]",
        "faults=[{kind: drop, frames: [RPDO1], nodes: [2], t_start_s: 1.0, t_end_s: 1.03}]"]))
    rep = build_report(r)
    assert rep["status"] == "completed", rep.get("error")
    kinds = [(e["source"], e["node"], e["kind"]) for e in rep["events"]]
    assert ("controller", 2, "drive_left_operational") in kinds
    assert ("controller", 2, "quick_stop_sdo") in kinds
    i = kinds.index(("controller", 2, "drive_left_operational"))
    assert ("controller", 2, "nmt_start") in kinds[i:] and ("controller", None, "recovered") in kinds[i:]
    assert [k for k in kinds if k[2] == "recovered"]


def test_a_stopped_powered_drive_is_stopped_by_nmt_and_sdo_then_started_again(tmp_path: Path) -> None:
    """Node 2 watches the master's heartbeat (0x1016 = 300 ms), with no 0x6007 reaction and
    0x1029 = 2: the master's heartbeat lost takes it to STOPPED with its power stage on.  The
    master sees STOPPED in its heartbeat, sends NMT enter pre-operational and the quick stop by
    SDO (CiA 402: entering pre-operational is no 0x6007 event), then NMT-starts it in the
    recovery; the run completes."""
    r = run_lockstep(scn.load("paper", [
        "timing.duration_s=3", "output.plots=false", "controller.recovery=true",
        "drives.2.heartbeat_consumer_ms=300", "drives.2.sdo=[[0x6007, 0, 0], [0x1029, 1, 2]]",
        "faults=[{kind: drop, frames: [HEARTBEAT], from: controller, t_start_s: 1.0, t_end_s: 1.5}]"]), tmp_path)
    rep = build_report(r)
    assert rep["status"] == "completed", rep.get("error")
    drive = [e for e in rep["events"] if e["source"] == "drive" and e["node"] == 2]
    assert any("-> STOPPED" in e["detail"] for e in drive if e["kind"] == "nmt_state")
    log = (tmp_path / "bus.log").read_text().splitlines()
    nmt = [i for i, x in enumerate(log) if " 000#8002 " in x]  # enter pre-operational, node 2
    sdo = [i for i, x in enumerate(log) if " 602#2B40600002000000 " in x]  # 0x6040 = quick stop
    assert nmt and sdo and nmt[0] < sdo[0]
    assert [e for e in rep["events"] if e["kind"] == "recovered"]
