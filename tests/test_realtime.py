"""Real-time mode, functionally: the deadline scheduler's overrun policy (fake clock), the
statistics helpers, the feedback matching, short real-time runs on ``virtual`` (in-process)
and on ``udp_multicast`` (two processes, inside a private network namespace), a SIGTERM in
the middle of a run, and the one-line errors for interfaces that cannot work.

Timing itself is measured by ``canarm bench`` and reported, never asserted here.  The runs
use a generous SYNC watchdog and missed-feedback limit, so that a stall of this shared
machine cannot turn a functional test into a timing test.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from array import array
from pathlib import Path

import numpy as np
import pytest

from canarm.cli import main
from canarm.hil.buses import socketcan_available
from canarm.hil.floors import period_errors_ns, ratio, stats_us
from canarm.hil.matching import FeedbackMatcher
from canarm.hil.scheduler import DeadlineScheduler, RealtimeSettings

ROOT = Path(__file__).resolve().parent.parent
IN_PRIVATE_NET = ROOT / "scripts" / "in-private-net"
GROUP = "239.74.163.2"  # an IPv4 group: IPv6 multicast does not loop back on lo here
#: Functional runs: watchdogs wide enough that a stall of this machine does not stop them.
TOLERANT = ["--set", "drive.sync_timeout_periods=200", "--set", "drive.rpdo_timeout_ms=500",
            "--set", "controller.max_missed_feedback=200", "--set", "controller.heartbeat_timeout_ms=2000"]


# ---------------------------------------------------------------------------- scheduler
class FakeClock:
    """Integer ns; every read advances 1 µs (so a spin ends), a sleep advances exactly."""

    def __init__(self, start_ns: int = 10_000_000) -> None:
        self.now = start_ns
        self.sleeps: list[float] = []

    def __call__(self) -> int:
        self.now += 1_000
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.now += int(round(s * 1e9))


P = 1_000_000  # 1 ms


def _sched(clock: FakeClock, spin_ns: int = 200_000) -> DeadlineScheduler:
    return DeadlineScheduler(P, spin_ns, clock=clock, sleep=clock.sleep)


def test_scheduler_wakes_on_absolute_deadlines_by_sleeping_then_spinning() -> None:
    clock = FakeClock()
    sched = _sched(clock)
    first = sched.deadline_ns
    wakes = [sched.wait() for _ in range(5)]
    # Each wake-up is at (or within the fake clock's 1 µs read step after) its deadline.
    for i, w in enumerate(wakes):
        assert first + i * P <= w < first + i * P + 2_000
    assert sched.missed == 0 and sched.overruns == 0
    # It slept until spin_ns before each deadline and spun the rest.
    assert all(abs(s - (P - 200_000) / 1e9) < 5e-6 for s in clock.sleeps[1:])


def test_an_overrun_of_three_and_a_half_periods_misses_three_cycles_and_never_bursts() -> None:
    clock = FakeClock()
    sched = _sched(clock)
    d0 = sched.deadline_ns
    w0 = sched.wait()
    clock.now = w0 + 3 * P + P // 2  # the cycle's work takes 3.5 periods
    w1 = sched.wait()
    assert sched.missed == 3 and sched.overruns == 1 and sched.last_missed == 3
    assert d0 + 4 * P <= w1 < d0 + 4 * P + 2_000  # back on the original grid, at the next future deadline
    w2 = sched.wait()
    assert sched.last_missed == 0 and sched.missed == 3
    assert w2 - w1 >= P - 2_000  # no catch-up burst: the next cycle is a full period later
    assert d0 + 5 * P <= w2 < d0 + 5 * P + 2_000


def test_a_small_overrun_still_skips_the_passed_deadline() -> None:
    clock = FakeClock()
    sched = _sched(clock)
    w0 = sched.wait()
    clock.now = w0 + P + 10_000  # 10 µs past the next deadline
    sched.wait()
    assert sched.missed == 1 and sched.overruns == 1


def test_scheduler_refuses_nonsense() -> None:
    with pytest.raises(ValueError):
        DeadlineScheduler(0, 0)
    with pytest.raises(ValueError):
        DeadlineScheduler(P, -1)


# ---------------------------------------------------------------------------- statistics
def test_stats_us_gives_percentiles_in_microseconds() -> None:
    ns = np.arange(1, 1001) * 1_000  # 1..1000 µs
    st = stats_us(ns)
    assert st["n"] == 1000
    assert st["p50"] == pytest.approx(500.5)
    assert st["p99"] == pytest.approx(np.percentile(np.arange(1, 1001), 99))
    assert st["p999"] == pytest.approx(np.percentile(np.arange(1, 1001), 99.9))
    assert st["max"] == 1000.0
    empty = stats_us([])
    assert empty["n"] == 0 and empty["p99"] is None and set(empty) == set(st)


def test_period_errors_skip_intervals_that_span_missed_cycles() -> None:
    wake = np.array([0, P + 3_000, 2 * P, 5 * P, 6 * P - 1_000])
    err = period_errors_ns(wake, P)
    assert sorted(err.tolist()) == [1_000, 3_000, 3_000]  # the 3-period interval is not a period error
    assert period_errors_ns(np.array([5]), P).size == 0


def test_ratio_handles_missing_and_zero_floors() -> None:
    assert ratio(3.0, 2.0) == 1.5
    assert ratio(None, 2.0) is None and ratio(1.0, None) is None and ratio(1.0, 0.0) is None


def test_feedback_matcher_tells_on_time_late_and_lost_apart() -> None:
    sync_ns = array("q")
    sync_epoch = array("d")
    m = FeedbackMatcher(1, horizon=2, sync_ns=sync_ns, sync_epoch=sync_epoch)
    for c in range(6):
        sync_ns.append(c * P)
        sync_epoch.append(c * 1e-3)
        m.on_sync(c, expect=True)
        if c == 0:  # on time
            m.on_tpdo1(0, 0, 100_000, 0.0001)
        elif c == 2:  # cycle 1's answer arrives after SYNC 2, then cycle 2's own
            m.on_tpdo1(0, 2, 2 * P + 50_000, 0.00205)
            m.on_tpdo1(0, 2, 2 * P + 60_000, 0.00206)
        # cycles 3, 4, 5: never answered
    m.finish()
    assert m.late == 1
    assert m.lost == 3
    rtt = np.frombuffer(m.rtt_ns, dtype=np.int64)
    assert rtt[0] == 100_000 and rtt[1] > 0 and rtt[2] > 0 and np.all(rtt[3:] == -1)


def test_realtime_settings_are_reported_and_never_fail() -> None:
    with RealtimeSettings(priority=10, cpu=10_000, lock_memory=False) as rts:
        names = {s.setting: s for s in rts.settings}
    assert {"sched_fifo", "cpu_affinity", "gc"} <= set(names)
    aff = names["cpu_affinity"]
    assert not aff.applied and "CPU 10000" in aff.detail
    assert all(isinstance(s.detail, str) and s.detail for s in rts.settings)
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # restored


# ---------------------------------------------------------------------------- runs
STAT_KEYS = {"p50", "p99", "p999", "max"}


def _check_report_shape(r: dict) -> None:
    t = r["timing"]
    assert t["mode"] == "realtime"
    assert isinstance(t["cycles"], int) and t["cycles"] > 0
    assert isinstance(t["missed_cycles"], int)
    for key in ("period_error_us", "compute_us", "rtt_us", "sync_jitter_us"):
        assert STAT_KEYS <= set(t[key]), key
        assert t[key]["n"] > 0, key
    for key in ("wakeup_error_us", "echo_rtt_us"):
        assert STAT_KEYS <= set(t["floor"][key]), key
        assert t["floor"][key]["n"] > 0, key
    rs = t["realtime_settings"]
    assert {"controller", "drive"} <= set(rs)
    for side in ("controller", "drive"):
        assert all({"setting", "applied", "detail"} <= set(x) for x in rs[side])
    b = r["bus"]
    assert isinstance(b["load_percent"], float) and 0 < b["load_percent"] < 100
    assert isinstance(b["lost_frames"], int)
    assert r["drive_side"]["syncs"] > 0
    # the host probe ran beside the loop, and every missed cycle has a cause
    p, m = t["probe"], t["missed"]
    assert p["available"], p["unavailable"]
    assert p["wakeups"] > 0 and p["late_us"]["n"] > 0 and p["late_us"]["p50"] >= 0
    assert m["host"] + m["own"] + m["unattributed"] == m["total"] == t["missed_cycles"]
    assert len(m["longest_own"]) <= min(10, m["own_events"])
    v = r["verdict"]
    if m["own_percent"] + m["unattributed_percent"] > v["missed"]["own_limit_percent"]:
        assert v["fit"] is False and "canarm is too slow for this rate" in v["line"]


def _converged_directionally(r: dict) -> None:
    """The estimates as a whole moved toward the truth: the parameter error fell below 0.7 of
    its start.  (Not each mass on its own: in lockstep m1 overshoots to 4.20 at 1 s, then
    swings back to 3.17 at 3 s, so a run whose cycles fall differently on the trajectory can
    end a short run with m1 a little below its 3.0 start and still be adapting as it should.
    Lockstep gives 0.48, 0.45, 0.42 of the start at 1, 1.5, 3 s.)"""
    p = r["parameters"]
    final, true, initial = (np.asarray(p[k], dtype=float) for k in ("final", "true", "initial"))
    ratio = float(np.linalg.norm(final - true) / np.linalg.norm(initial - true))
    t = r["timing"]
    cycles = t["bus_cycles"] + t["missed_cycles"]
    disturbed = (t["missed_cycles"] + t["feedback_timeouts"]) / cycles if cycles else 1.0
    if disturbed > DISTURBED:
        # The run measured that its control was disturbed (cycles skipped, feedback held): a
        # short run then says nothing about the adaptation; its report and verdict say why.
        return
    assert ratio < 0.7, (ratio, disturbed, dict(zip(p["names"], p["final"])))


#: Above this share of cycles missed or held (feedback timeouts), a short real-time run's
#: estimates are not judged (at load 7 with a CPU hog beside it, one 1.5 s virtual run in ~50
#: ended with m1 at 9.96 from 3.0, another at 0.706 of the start error).
DISTURBED = 0.01


def test_virtual_realtime_run_completes_and_converges(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "rt"
    rc = main(["run", "--realtime", "--duration", "1.5", "--out", str(out), "--floor-cycles", "300", "--quiet",
               *TOLERANT])
    assert rc == 0, capsys.readouterr().err
    r = json.loads((out / "report.json").read_text())
    assert r["status"] == "completed", r["error"]
    _check_report_shape(r)
    _converged_directionally(r)
    # every trajectory cycle was either computed or a skipped deadline (the clock follows the SYNC grid)
    assert r["timing"]["cycles"] <= 1500 <= r["timing"]["cycles"] + r["timing"]["missed_cycles"]
    assert any(e["kind"] == "end_of_run" for e in r["events"])
    for f in ("report.md", "timing.csv", "bus.log", "trace.csv", "sim.json", "timing_period_error.png", "timing_rtt.png"):
        assert (out / f).is_file(), f
    text = capsys.readouterr().out
    assert "round trip SYNC -> last TPDO1" in text and "wake-up floor" in text
    assert "missed cycles by cause: own " in text and r["verdict"]["line"] in text


def _unshare_works() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    try:
        return subprocess.run([str(IN_PRIVATE_NET), "true"], capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


needs_netns = pytest.mark.skipif(not _unshare_works(), reason="unshare -n is not permitted here (needs root or "
                                 "user namespaces), so udp_multicast cannot be kept on this machine")


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "canarm.cli", *args]


@needs_netns
def test_udp_multicast_two_process_run_in_a_private_namespace(tmp_path: Path) -> None:
    pytest.importorskip("msgpack")
    out = tmp_path / "udp"
    cmd = [str(IN_PRIVATE_NET), *_cli("run", "--realtime", "--interface", "udp_multicast", "--channel", GROUP,
                                      "--duration", "1.5", "--out", str(out), "--floor-cycles", "300", "--quiet",
                                      "--no-plots", *TOLERANT)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    r = json.loads((out / "report.json").read_text())
    assert r["status"] == "completed", r["error"]
    _check_report_shape(r)
    _converged_directionally(r)
    sim = json.loads((out / "sim.json").read_text())
    assert sim["interface"] == "udp_multicast" and sim["status"] == "stopped"
    # no SYNC before both drives are commissioned (their 0x1019 powers up 0)
    assert 0 < r["timing"]["syncs"] < r["timing"]["bus_cycles"]
    assert sim["frames_rx"]["SYNC"] == r["timing"]["syncs"] - r["bus"]["lost_by_kind"]["SYNC"]


def _last_rpdo1_torques(bus_log: Path) -> dict[str, str]:
    last = {}
    for line in bus_log.read_text().splitlines():
        m = re.match(r"^\(\d+\.\d+\) \S+ (20[0-9A-F])#([0-9A-F]{8}) T$", line)
        if m:
            last[m.group(1)] = m.group(2)[4:]  # target torque, i16 little endian
    return last


def _sigterm_run(cmd: list[str], out: Path) -> subprocess.CompletedProcess:
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    trace = out / "trace.csv"
    end = time.monotonic() + 30
    while time.monotonic() < end:  # wait until the control loop is running (trace rows appear)
        if trace.exists() and trace.stat().st_size > 2000:
            break
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=30)
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)


def _check_interrupted(out: Path, p: subprocess.CompletedProcess) -> None:
    assert p.returncode == 130, p.stderr
    r = json.loads((out / "report.json").read_text())
    assert r["status"] == "interrupted"
    last = _last_rpdo1_torques(out / "bus.log")
    assert set(last) == {"201", "202"} and all(v == "0000" for v in last.values()), last
    lines = (out / "bus.log").read_text().splitlines()
    assert lines and all(re.match(r"^\(\d+\.\d+\) \S+ [0-9A-F]{3}#[0-9A-F]* [RT]$", x) for x in lines)
    sim = json.loads((out / "sim.json").read_text())
    assert all(t == 0.0 for t in sim["torque_at_stop_Nm"])


def test_sigterm_during_a_virtual_realtime_run_shuts_the_drives_down(tmp_path: Path) -> None:
    out = tmp_path / "term"
    p = _sigterm_run(_cli("run", "--realtime", "--duration", "30", "--out", str(out), "--floor-cycles", "0",
                          "--quiet", *TOLERANT), out)
    _check_interrupted(out, p)


@needs_netns
def test_sigterm_during_a_two_process_run_stops_both(tmp_path: Path) -> None:
    pytest.importorskip("msgpack")
    out = tmp_path / "term-udp"
    p = _sigterm_run([str(IN_PRIVATE_NET), *_cli("run", "--realtime", "--interface", "udp_multicast", "--channel",
                                                 GROUP, "--duration", "30", "--out", str(out), "--floor-cycles", "0",
                                                 "--quiet", *TOLERANT)], out)
    _check_interrupted(out, p)
    assert json.loads((out / "sim.json").read_text())["status"] == "stopped"


# ---------------------------------------------------------------------------- user errors
def _one_line_exit_2(capsys: pytest.CaptureFixture, argv: list[str], *needles: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for n in needles:
        assert n in err, err


def test_unknown_interface_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    _one_line_exit_2(capsys, ["run", "--realtime", "--interface", "no-such-bus", "--out", str(tmp_path)],
                     "no-such-bus", "unknown")


@pytest.mark.skipif(socketcan_available(), reason="this kernel has SocketCAN; the vcan tier tests it instead")
def test_socketcan_on_a_kernel_without_af_can_is_one_line_and_exit_2(tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture) -> None:
    _one_line_exit_2(capsys, ["run", "--realtime", "--interface", "socketcan", "--channel", "vcan0",
                              "--out", str(tmp_path)], "socketcan", "vcan0", "cannot open")


def test_virtual_cannot_span_processes(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    _one_line_exit_2(capsys, ["sim", "--interface", "virtual", "--json", str(tmp_path / "s.json")], "virtual")
    _one_line_exit_2(capsys, ["control", "--interface", "virtual", "--out", str(tmp_path)], "virtual")


def test_udp_multicast_needs_a_group_address(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    _one_line_exit_2(capsys, ["run", "--realtime", "--interface", "udp_multicast", "--channel", "canarm",
                              "--out", str(tmp_path)], "multicast")


def test_bus_interface_flags_need_realtime(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    _one_line_exit_2(capsys, ["run", "--interface", "virtual", "--out", str(tmp_path)], "--realtime")


def test_bus_options_merge_into_the_scenario() -> None:
    from canarm.cli import _load, make_parser

    args = make_parser().parse_args(["run", "--realtime", "--interface", "udp_multicast", "--channel", GROUP,
                                     "--bitrate", "800000", "--bus-option", "port=43114",
                                     "--bus-option", "hop_limit=1"])
    s = _load(args)
    assert s.bus.interface == "udp_multicast" and s.bus.channel == GROUP
    assert s.bus.bitrate == 800000
    assert s.bus.options == {"port": 43114, "hop_limit": 1}


def test_fault_injection_in_real_time(tmp_path: Path) -> None:
    """The same `faults:` as in lockstep, on wall-clock bus time: dropped TPDO1 (drive side)
    and RPDO1 (controller side) are injected, counted, and answered by the controller."""
    out = tmp_path / "rt-faults"
    faults = ("faults=[{kind: drop, frames: [TPDO1], nodes: [1], t_start_s: 0.3, count: 2}, "
              "{kind: drop, frames: [RPDO1], nodes: [2], t_start_s: 0.3, count: 2}]")
    rc = main(["run", "--realtime", "--duration", "1.0", "--out", str(out), "--floor-cycles", "0", "--quiet",
               "--no-plots", *TOLERANT, "--set", faults])
    r = json.loads((out / "report.json").read_text())
    assert rc == 0 and r["status"] == "completed", r["error"]
    drops = [e for e in r["events"] if e["source"] == "injector" and e["kind"] == "drop"]
    assert sorted(e["detail"][:5] for e in drops) == ["RPDO1", "RPDO1", "TPDO1", "TPDO1"]
    assert all(e["t_s"] >= 0.3 - 0.05 for e in drops)
    assert any(e["kind"] == "feedback_missing" and e["node"] == 1 for e in r["events"])
    assert r["bus"]["lost_frames"] >= 4
