"""Real time on an ordinary host: the watchdog policy, the host verdict, the second-master
watch, EMCY warnings, the drive process's lifetime, check-host, and the load generator."""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest

from canarm import scenario
from canarm.cli import main
from canarm.hil.loop import MAX_FLOOR_CYCLES, default_floor_cycles
from canarm.hil.verdict import STALL_EDGES_MS, gap_summary, long_cut_s, run_verdict
from canarm.run.lockstep import run_lockstep
from canarm.run.report import build_report
from controller.bus_integrity import ForeignFrameWatch, emcy_quick_stops
from protocol.cia402 import ControlCommand, ErrorCode, PowerState
from protocol.errors import ProtocolError
from protocol.nmt import Nmt, NmtCommand, encode_nmt
from protocol.sync import encode_sync
from tests.test_safety import Drives

T = 1e-3


# ------------------------------------------------------------------ the watchdog policy (drive side)

def _stall_commands(d: Drives, seconds: float) -> None:
    """SYNC keeps coming, the RPDO1s stop for ``seconds``, then resume."""
    for _ in range(int(round(seconds / d.T))):
        d.cycle(None)
    for _ in range(5):
        d.cycle(ControlCommand.ENABLE_OPERATION, 0)


def test_record_policy_keeps_the_drive_enabled_and_records_one_event_per_gap() -> None:
    d = Drives("drive.watchdogs=record")
    d.enable()
    _stall_commands(d, 0.020)
    assert d.sim.states == [PowerState.OPERATION_ENABLED] * 2
    ev = [e for e in d.sim.events if e["kind"] == "watchdog_would_fault"]
    assert sorted(e["node"] for e in ev) == [1, 2] and all(e["watchdog"] == "rpdo" for e in ev)
    for e in ev:
        assert e["threshold_ms"] == pytest.approx(10.0)
        assert 19.0 <= e["gap_ms"] <= 21.0 + 1e-6  # grew to the whole gap, one event per gap
        assert {"t_s", "source", "node", "kind", "detail"} <= set(e)
    # no EMCY for a recorded expiry
    assert not [cid for cid, _, _ in d.frames(0x080) if cid != 0x080]


def test_enforce_policy_faults_as_before() -> None:
    d = Drives("drive.watchdogs=enforce")
    d.enable()
    _stall_commands(d, 0.020)
    assert d.sim.states == [PowerState.FAULT] * 2
    assert not [e for e in d.sim.events if e["kind"] == "watchdog_would_fault"]


def test_record_policy_records_sync_loss_too() -> None:
    d = Drives("drive.watchdogs=record")
    d.enable()
    d.t += 3 * d.T
    d.sim.tick(d.t)
    d.t += 2 * d.T
    d.sim.tick(d.t)
    ev = [e for e in d.sim.events if e["kind"] == "watchdog_would_fault" and e["watchdog"] == "sync"]
    assert len(ev) == 2 and all(e["gap_ms"] == pytest.approx(5.0) for e in ev)
    assert d.sim.states == [PowerState.OPERATION_ENABLED] * 2


# ------------------------------------------------------------------ the verdict

def _gaps(sync_times: np.ndarray, rpdo_times: np.ndarray, period_s: float = T) -> dict:
    cut = long_cut_s(period_s, 1.5, 0.010)
    return {"basis": "test", "sync": gap_summary(sync_times, period_s, cut),
            "rpdo": {"1": gap_summary(rpdo_times, period_s, cut)}, "echo": gap_summary(sync_times, period_s, cut)}


def host_verdict_of(gaps: dict | None) -> dict:
    return run_verdict(1000.0, gaps, 1.5, 0.010)


def test_gap_summary_counts_and_histogram() -> None:
    t = np.arange(1000) * T
    t[500:] += 0.016  # one 17 ms gap
    g = gap_summary(t, T, 1.1 * T)
    assert g["intervals"] == 999 and g["long_count"] == 1
    assert g["max_ms"] == pytest.approx(17.0) and g["max_at_s"] == pytest.approx(t[500])
    assert g["max_stall_ms"] == pytest.approx(16.0)
    counts = g["stall_histogram"]["counts"]
    assert sum(counts) == 999 and counts[STALL_EDGES_MS.index(10.0)] == 1


def test_verdict_fit_when_no_gap_exceeds_the_thresholds() -> None:
    t = np.arange(5000) * T + np.random.default_rng(1).uniform(0, 50e-6, 5000)
    v = host_verdict_of(_gaps(t, t))
    assert v["fit"] is True and v["findings"] == [] and v["fit_at_hz"] == 1000.0
    assert v["line"].startswith("host verdict at 1000 Hz: fit for these drives")


def test_verdict_counts_gaps_and_finds_the_fit_at_rate() -> None:
    t = np.arange(5000) * T
    t[1000:] += 0.0008  # SYNC 1.8 periods: trips 1.5 periods
    t[3000:] += 0.0012  # 2.2 periods
    r = np.arange(5000) * T
    r[2000:] += 0.0115  # RPDO1 gap 12.5 ms > 10 ms
    v = host_verdict_of(_gaps(t, r))
    assert v["fit"] is False
    f = {x["watchdog"]: x for x in v["findings"]}
    assert f["sync"]["count"] == 2 and f["sync"]["max_gap_ms"] == pytest.approx(2.2)
    assert f["rpdo"]["count"] == 1 and f["rpdo"]["max_gap_ms"] == pytest.approx(12.5)
    # largest SYNC stall 1.2 ms needs (1.5 − 1) P >= 1.2 ms: P >= 2.4 ms → 250 Hz; RPDO stall
    # 11.5 ms needs (10 − 1) P >= 11.5 ms: P >= 1.28 ms → 500 Hz and below.  Both: 250 Hz.
    assert v["fit_at_hz"] == 250.0
    assert "NOT fit" in v["line"] and "2 SYNC gaps > 1.5 periods" in v["line"] and "fit at 250 Hz" in v["line"]


def test_verdict_with_a_stall_too_long_for_any_standard_rate() -> None:
    t = np.arange(3000) * T
    t[1500:] += 0.028
    v = host_verdict_of(_gaps(t, t))
    assert v["fit"] is False and v["fit_at_hz"] is None and "not fit at 100 Hz or above" in v["line"]


def test_verdict_without_measurements_is_unknown() -> None:
    assert host_verdict_of(None)["fit"] is None


def test_floors_default_to_the_run_at_most_10000_cycles() -> None:
    assert default_floor_cycles(3000) == 3000
    assert default_floor_cycles(30_000) == MAX_FLOOR_CYCLES == 10_000


# ------------------------------------------------------------------ second master, EMCY warnings

def test_foreign_frame_watch_tells_loopback_from_a_second_master() -> None:
    w = ForeignFrameWatch({0x201: 1}, loopback=True)
    for c in range(1, 6):
        w.sent(0x080, encode_sync(c))
        w.sent(0x201, b"\x0f\x00\x10\x00")
    for c in range(1, 4):  # our loopbacks, in order
        assert not w.received(0x080, encode_sync(c))
        assert not w.received(0x201, b"\x0f\x00\x10\x00")
    assert not w.received(0x080, encode_sync(5))  # the loopback of 4 was lost: resync
    assert w.received(0x080, encode_sync(77))  # nobody here sent this one
    assert w.take_new() == [0x080] and w.counts[0x080] == 1
    assert w.received(0x080, encode_sync(78)) and w.take_new() == ()  # counted, not new
    with pytest.raises(ProtocolError):  # a too-short RPDO1 is malformed, not a second master's
        w.received(0x201, b"\x0f")
    assert 0x201 not in w.counts
    no_loop = ForeignFrameWatch({0x201: 1}, loopback=False)
    assert no_loop.received(0x080, encode_sync(1))  # without loopback, any is foreign
    assert no_loop.received(0x000, encode_nmt(Nmt(NmtCommand.STOP, 0)))


def test_emcy_policy() -> None:
    assert not emcy_quick_stops("record", ErrorCode.PDO_LENGTH)
    assert emcy_quick_stops("quick_stop", ErrorCode.PDO_LENGTH)
    assert not emcy_quick_stops("quick_stop", 0)


def _events(rep: dict, kind: str) -> list[dict]:
    return [e for e in rep["events"] if e["kind"] == kind]


def test_too_short_rpdo1_is_an_emcy_warning_not_a_stop() -> None:
    rep = build_report(run_lockstep(scenario.load("faults/wrong-length")))
    assert rep["status"] == "completed"
    assert [e for e in _events(rep, "emcy_received") if "0x8210" in e["detail"]]
    assert not _events(rep, "quick_stop")
    strict = build_report(run_lockstep(scenario.load("faults/wrong-length", ["controller.on_emcy_warning=quick_stop"])))
    assert _events(strict, "quick_stop")


def test_a_drive_fault_still_quick_stops_under_the_record_policy() -> None:
    rep = build_report(run_lockstep(scenario.load("faults/rpdo-watchdog")))  # EMCY 0x8250 + statusword Fault
    assert _events(rep, "drive_fault") and _events(rep, "quick_stop")
    first_fault = _events(rep, "drive_fault")[0]["t_s"]
    assert _events(rep, "drive_left_enabled")[0]["t_s"] - first_fault <= 2e-3 + 1e-9  # the next TPDO2


# ------------------------------------------------------------------ the drive process's lifetime

def test_drive_side_ignores_foreign_traffic_and_follows_its_parent() -> None:
    """No idle timeout for a controller's drive side: a burst of SYNCs from elsewhere, then
    silence, does not end it; its parent going away does, even while frames keep coming."""
    from canarm.hil.drives import run_sim
    from canarm.run.setup import build

    setup = build(scenario.load("paper", ["timing.mode=realtime"]))
    ch = f"life-{os.getpid()}"
    a = can.Bus(interface="virtual", channel=ch)
    b = can.Bus(interface="virtual", channel=ch)
    stop = threading.Event()
    out: dict = {}
    th = threading.Thread(target=lambda: out.update(run_sim(setup, a, stop=stop.is_set, idle_timeout_s=0.0)))
    try:
        th.start()
        for c in range(1, 20):
            b.send(can.Message(arbitration_id=0x080, data=encode_sync(c), is_extended_id=False))
        time.sleep(0.5)
        assert th.is_alive()  # an idle timeout would have ended it after the burst
        stop.set()
        th.join(5)
        assert not th.is_alive() and out["stop_reason"] == "stop requested"
        out.clear()
        spray = threading.Event()

        def sprayer() -> None:
            while not spray.is_set():
                b.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
                time.sleep(0.0002)

        sp = threading.Thread(target=sprayer)
        sp.start()
        t0 = time.monotonic()
        try:
            res = run_sim(setup, a, parent_pid=-1, idle_timeout_s=0.0)  # never our parent: orphaned at once
        finally:
            spray.set()
            sp.join()
        assert res["stop_reason"] == "parent process exited" and time.monotonic() - t0 < 2.0
    finally:
        stop.set()
        th.join(5)
        a.shutdown()
        b.shutdown()


def test_drive_side_ignores_29_bit_and_rtr_frames_for_its_11_bit_services() -> None:
    """A 29-bit NMT start or SYNC, an RTR SYNC or RPDO1: not canarm's services (CANopen's are
    11-bit data frames; CANopenNode filters on IDE and RTR).  The drives stay pre-operational,
    count no SYNC, and an 11-bit NMT start still starts them."""
    from canarm.hil.drives import run_sim
    from canarm.run.setup import build

    setup = build(scenario.load("paper", ["timing.mode=realtime"]))
    ch = f"ide-rtr-{os.getpid()}"
    a = can.Bus(interface="virtual", channel=ch)
    b = can.Bus(interface="virtual", channel=ch)
    stop = threading.Event()
    out: dict = {}
    ready = threading.Event()
    th = threading.Thread(target=lambda: out.update(run_sim(setup, a, stop=stop.is_set, idle_timeout_s=0.0,
                                                            on_ready=ready.set)))

    def heartbeat_states(seconds: float) -> set[int]:
        seen: set[int] = set()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            m = b.recv(0.05)
            if m is not None and m.arbitration_id == 0x701 and len(m.data) == 1:
                seen.add(m.data[0])
        return seen

    start_all = bytes([0x01, 0x00])
    try:
        th.start()
        assert ready.wait(10)
        b.send(can.Message(arbitration_id=0x000, data=start_all, is_extended_id=True))
        for c in range(1, 6):
            b.send(can.Message(arbitration_id=0x080, data=encode_sync(c), is_extended_id=True))
            b.send(can.Message(arbitration_id=0x080, is_remote_frame=True, dlc=1, is_extended_id=False))
            b.send(can.Message(arbitration_id=0x201, is_remote_frame=True, dlc=4, is_extended_id=False))
        states = heartbeat_states(0.5)
        assert 0x7F in states and 0x05 not in states, states  # pre-op: the 29-bit NMT start was not one
        b.send(can.Message(arbitration_id=0x000, data=start_all, is_extended_id=False))
        assert 0x05 in heartbeat_states(0.5)  # operational: the 11-bit one is
    finally:
        stop.set()
        th.join(5)
        a.shutdown()
        b.shutdown()
    assert out["syncs"] == 0 and out["frames_rx"].get("SYNC", 0) == 0, out["frames_rx"]
    assert out["ignored_frames"] == {"extended": 6, "remote": 10}
    assert out["rx_errors"] == 0  # an RTR RPDO1 is not a too-short RPDO1 either


# ------------------------------------------------------------------ real time, end to end (virtual)

def _rt(tmp_path: Path, name: str, *extra: str) -> dict:
    out = tmp_path / name
    rc = main(["run", "--realtime", "--duration", "1.0", "--out", str(out), "--floor-cycles", "0", "--quiet",
               "--no-plots", *extra])
    report = json.loads((out / "report.json").read_text())
    report["_rc"] = rc
    return report


STALL = ["--set", "faults=[{kind: drop, frames: [RPDO1], t_start_s: 0.5, t_end_s: 0.52}]"]


def test_strict_faults_on_a_20_ms_stall_and_record_gives_a_verdict(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # (the SYNC watchdog and the master's feedback rule widened, so that a stall of this host
    # cannot fault the drives or stop the run first)
    strict = _rt(tmp_path, "strict", "--strict", "--set", "drive.sync_timeout_periods=200",
                 "--set", "controller.max_missed_feedback=200", *STALL)
    assert strict["timing"]["watchdogs"] == "enforce"
    faults = _events(strict, "drive_fault")
    assert faults and all("RPDO_TIMEOUT" in e["detail"] for e in faults), faults
    assert not _events(strict, "watchdog_would_fault")
    # the RPDO1 gap the drives faulted on makes the verdict NOT fit: --strict's exit status 3
    assert strict["status"] == "stopped" and strict["verdict"]["fit"] is False, (strict["status"], strict["error"])
    assert strict["_rc"] == 3
    capsys.readouterr()
    rec = _rt(tmp_path, "record", *STALL)
    printed = capsys.readouterr().out
    assert rec["timing"]["watchdogs"] == "record" and rec["status"] == "completed", rec["error"]
    assert not _events(rec, "drive_fault")
    would = [e for e in _events(rec, "watchdog_would_fault") if e["watchdog"] == "rpdo"]
    assert {e["node"] for e in would} == {1, 2} and all(e["gap_ms"] > 10.0 for e in would), would
    v = rec["verdict"]
    assert v["fit"] is False and any(f["watchdog"] == "rpdo" and f["count"] >= 2 for f in v["findings"]), v
    assert v["line"] in printed and "watchdog policy: record" in printed
    t = rec["timing"]
    assert t["command_latency_us"]["n"] > 0 and t["update_us"]["n"] > 0
    # the command is out before the cycle is done, and the law is part of it
    assert t["update_us"]["p50"] <= t["command_latency_us"]["p50"] <= t["compute_us"]["p50"]
    # the interface's send calls: every cycle sends (its SYNC at least); the command latency is
    # the interface's part (its RPDOs' sends) plus canarm's own, cycle by cycle
    assert t["send_us"]["n"] == t["bus_cycles"] and t["send_us"]["p50"] > 0
    assert t["command_send_us"]["n"] == t["command_own_us"]["n"] == t["command_latency_us"]["n"]
    assert 0 < t["command_send_us"]["p50"] < t["command_latency_us"]["p50"]
    assert t["command_own_us"]["max"] <= t["command_latency_us"]["max"]
    assert "canarm's own part" in printed


def test_check_host_judges_the_floors_alone(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    rc = main(["check-host", "--seconds", "1", "--rate", "500", "--out", str(tmp_path), "--quiet"])
    printed = capsys.readouterr().out
    r = json.loads((tmp_path / "check-host.json").read_text())
    v = r["verdict"]
    assert rc == (0 if v["fit"] else 1) and v["fit"] is not None
    assert v["line"] in printed and v["line"].startswith("host verdict at 500 Hz:")
    assert r["wakeup_floor"]["cycles"] == 250 and r["echo_floor"]["cycles"] == 250
    assert r["responder_gaps"]["intervals"] >= 200  # the probe's requests, as the responder saw them
    assert sum(r["stall_histogram"]["counts"]) == r["wakeup_gaps"]["intervals"] + r["responder_gaps"]["intervals"]


def test_check_host_bad_seconds_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["check-host", "--seconds", "0", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--seconds" in err


# ------------------------------------------------------------------ bus integrity on udp_multicast (private namespace)

from tests.test_realtime import GROUP, IN_PRIVATE_NET, ROOT, _converged_directionally, needs_netns  # noqa: E402


def _with_garbage(tmp_path: Path, name: str, seconds: float, *garbage: str) -> tuple[dict, str]:
    pytest.importorskip("msgpack")
    import shlex
    import subprocess
    import sys

    out = tmp_path / name
    node = [sys.executable, str(ROOT / "tests" / "garbage_node.py"), "--channel", GROUP, "--seconds",
            str(seconds + 30), *garbage]
    run = [sys.executable, "-m", "canarm.cli", "run", "--realtime", "--interface", "udp_multicast", "--channel", GROUP,
           "--duration", str(seconds), "--out", str(out), "--floor-cycles", "500", "--quiet", "--no-plots"]
    script = (f"{shlex.join(node)} & g=$!; {shlex.join(run)}; rc=$?; kill $g; wait $g 2>/dev/null; exit $rc")
    p = subprocess.run([str(IN_PRIVATE_NET), "bash", "-c", script], capture_output=True, text=True, timeout=120,
                       cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    return json.loads((out / "report.json").read_text()), p.stderr


@needs_netns
def test_garbage_on_other_ids_and_short_rpdo1s_do_not_stop_the_run(tmp_path: Path) -> None:
    r, err = _with_garbage(tmp_path, "garbage", 3.0)
    assert r["status"] == "completed", (r["error"], err)
    assert not _events(r, "quick_stop") and not _events(r, "foreign_master_frame")
    assert [e for e in _events(r, "emcy_received") if "0x8210" in e["detail"]]  # warnings, recorded
    assert r["drive_side"]["rx_errors"] > 100  # the too-short RPDO1s, counted and ignored
    _converged_directionally(r)


@needs_netns
def test_a_second_sync_producer_makes_the_master_quick_stop(tmp_path: Path) -> None:
    r, err = _with_garbage(tmp_path, "second-master", 3.0, "--sync-after", "0")
    foreign = _events(r, "foreign_master_frame")
    assert foreign and "0x080" in foreign[0]["detail"], (r["error"], err)
    assert _events(r, "quick_stop") and r["status"] == "stopped"
    assert r["bus"]["foreign_master_frames"].get("0x080", 0) >= 1


# ------------------------------------------------------------------ canarm bench --load

def _cpu_ticks(pid: int) -> int:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])  # utime + stime


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_cpu_hog_burns_a_cpu_and_ends_with_the_block() -> None:
    from canarm.hil.bench import cpu_hog

    with cpu_hog(None) as proc:
        time.sleep(0.1)
        before = _cpu_ticks(proc.pid)
        # 5 ticks of 10 ms of CPU: it runs, not waits (a sleeping process gets none).  How soon
        # depends on how many others want the CPUs (at load 12 it got 1 tick in 0.4 s): wait
        # for the ticks, not for a fixed time.
        end = time.monotonic() + 30.0
        while _cpu_ticks(proc.pid) - before < 5 and time.monotonic() < end:
            time.sleep(0.05)
        assert _cpu_ticks(proc.pid) - before >= 5
        state = Path(f"/proc/{proc.pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        assert state == "R", state  # runnable: it never sleeps
    assert proc.poll() is not None


def test_record_policy_makes_the_masters_watchdogs_record_too() -> None:
    """Under drive.watchdogs: record, a lost heartbeat and missing feedback are findings,
    not stops (in a rehearsal a stall of the simulated drive is not the host's verdict)."""
    drop = "faults=[{kind: drop, frames: [TPDO1, HEARTBEAT], nodes: [2], t_start_s: 1.0, t_end_s: 1.4}]"
    rec = build_report(run_lockstep(scenario.load("paper", ["timing.duration_s=2", "drive.watchdogs=record", drop])))
    assert rec["status"] == "completed" and not _events(rec, "quick_stop")
    found = {e["watchdog"]: e for e in _events(rec, "watchdog_would_fault") if e["source"] == "controller"}
    assert set(found) == {"feedback", "heartbeat"} and all(e["node"] == 2 for e in found.values())
    assert found["feedback"]["gap_ms"] == pytest.approx(400.0, abs=2.0)
    assert found["heartbeat"]["gap_ms"] > found["heartbeat"]["threshold_ms"] == 250.0
    enforce = build_report(run_lockstep(scenario.load("paper", ["timing.duration_s=2", drop])))
    assert enforce["status"] == "stopped" and _events(enforce, "feedback_lost")


def test_verdict_times_are_on_the_runs_clock() -> None:
    t = np.arange(3000) * T
    t[1500:] += 0.005
    v = run_verdict(1000.0, _gaps(t, t), 1.5, 0.010, t_offset_s=-20.0)  # the drive started 20 s before bus time 0
    assert v["findings"][0]["at_s"] == pytest.approx(t[1500] - 20.0)
    assert f"at {t[1500] - 20.0:.1f} s" in v["line"]
