"""Drive safety and fault tolerance: watchdogs, NMT, reactions, fault injection, bad input."""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from canarm import scenario
from canarm.run.lockstep import run_lockstep
from canarm.run.report import build_report
from canarm.run.setup import build
from controller.node import CanMaster
from protocol import sdo
from protocol.cia402 import ControlCommand, ErrorCode, PowerState
from protocol.dispatch import decode
from protocol.emcy import decode_emcy
from protocol.errors import ProtocolError
from protocol.nmt import Nmt, NmtCommand, NmtState, encode_nmt
from protocol.pdo_default import Rpdo1, encode_rpdo1
from protocol.sync import encode_sync
from tests.drive_harness import commission

PAPER_TOLERANCE = {"m1": 0.02, "m2": 0.02, "k1": 0.10, "v1": 0.15, "k2": 0.05, "v2": 0.05}


class Drives:
    """The drive simulator with no bus: frames out are collected, time is explicit."""

    def __init__(self, *overrides: str) -> None:
        self.setup = build(scenario.load("paper", list(overrides)))
        self.sim = self.setup.simulator()
        self.sent: list[tuple[int, bytes, float]] = []
        self.sim.send = lambda cid, data, t: self.sent.append((cid, data, t))
        self.T = self.setup.period_s
        self.t = 0.0
        self.sim.start(0.0)
        commission(self.sim)  # what canarm's master writes first, 0x1019 and 0x6060 = 10 (CST) among them
        self.sent = [f for f in self.sent if f[0] & 0x780 != 0x580]

    def nmt(self, command: NmtCommand, node: int = 0) -> None:
        self.sim.handle(0x000, encode_nmt(Nmt(command, node)), self.t)

    def cycle(self, controlword: int | None = ControlCommand.ENABLE_OPERATION, torque: int = 0) -> None:
        """One period: RPDO1 to every node (unless None), then SYNC and the drives' clock."""
        if controlword is not None:
            for d in self.sim.drives:
                self.sim.handle(0x200 + d.node, encode_rpdo1(Rpdo1(d.node, controlword, torque)), self.t)
        self.t += self.T
        self.sim.handle(0x080, encode_sync(1), self.t)
        self.sim.tick(self.t)

    def enable(self) -> None:
        self.nmt(NmtCommand.START)
        for cw in (ControlCommand.SHUTDOWN, ControlCommand.SWITCH_ON, ControlCommand.ENABLE_OPERATION):
            self.cycle(cw)
        self.cycle(ControlCommand.ENABLE_OPERATION, 500)
        assert self.sim.states == [PowerState.OPERATION_ENABLED] * 2

    def frames(self, base: int) -> list[tuple[int, bytes, float]]:
        return [f for f in self.sent if f[0] & 0x780 == base]


# ------------------------------------------------------------------ NMT and heartbeat

def test_boot_up_then_pdos_only_in_operational() -> None:
    d = Drives()
    assert [(cid, data) for cid, data, _ in d.sent] == [(0x701, b"\x00"), (0x702, b"\x00")]  # boot-up
    d.cycle(ControlCommand.SHUTDOWN)
    assert not d.frames(0x180) and not any(x.pending for x in d.sim.drives)  # pre-operational: no PDOs
    d.nmt(NmtCommand.START)
    d.cycle(ControlCommand.SHUTDOWN)
    assert len(d.frames(0x180)) == 2 and d.sim.states == [PowerState.READY_TO_SWITCH_ON] * 2
    d.nmt(NmtCommand.STOP, node=2)
    n = len(d.frames(0x180))
    d.cycle(ControlCommand.SHUTDOWN)
    assert [cid for cid, _, _ in d.frames(0x180)[n:]] == [0x181]  # node 2 stopped: silent


def test_heartbeat_producer_period() -> None:
    d = Drives("drive.heartbeat_ms=20")
    d.nmt(NmtCommand.START)
    for _ in range(100):
        d.cycle()
    beats = [t for cid, data, t in d.sent if cid == 0x701 and data == bytes([NmtState.OPERATIONAL])]
    # one at once on the NMT change (CANopenNode CO_NMT_process), then every 20 ms from it
    assert len(beats) == 6 and beats[0] == 0.0 and all(b - a == pytest.approx(0.02) for a, b in zip(beats, beats[1:]))


def test_reset_node_reboots_and_clears_the_fault() -> None:
    d = Drives()
    d.enable()
    d.sim.fault(d.sim.drives[0], ErrorCode.GENERIC, 1, d.t, "test")
    assert d.sim.states[0] is PowerState.FAULT
    d.nmt(NmtCommand.RESET_NODE, node=1)
    assert d.sim.states[0] is PowerState.SWITCH_ON_DISABLED and d.sim.drives[0].nmt is NmtState.PRE_OPERATIONAL
    assert d.sent[-1][:2] == (0x701, b"\x00")  # boot-up again


def test_stopped_while_powered_is_a_fault_with_emcy() -> None:
    """CiA 402 0x6007 = 1: "NMT stopped state entered" is a fault; entering pre-operational is
    not among the 0x6007 events, so the drives stay enabled there."""
    d = Drives()
    d.enable()
    d.nmt(NmtCommand.ENTER_PRE_OPERATIONAL)
    assert d.sim.states == [PowerState.OPERATION_ENABLED] * 2 and not d.frames(0x080)
    d.nmt(NmtCommand.STOP)
    assert d.sim.states == [PowerState.FAULT] * 2
    codes = [decode_emcy(cid - 0x80, data).error_code for cid, data, _ in d.frames(0x080) if cid != 0x080]
    assert codes == [ErrorCode.COMMUNICATION] * 2
    assert all(x.active_torque_Nm == 0 for x in d.sim.drives)


# ------------------------------------------------------------------ watchdogs

def test_rpdo_watchdog_1000_seeded_trials() -> None:
    """The command stream is cut at a random cycle; torque is zero no later than T_wd plus one
    period after the last valid RPDO1, every time (status polls and malformed frames do not
    feed the watchdog)."""
    rng = random.Random(1234)
    d = Drives("plant.torque_noise_Nm=0")
    T_wd = d.sim.config.rpdo_timeout_s
    worst = 0.0
    for trial in range(1000):
        if trial % 50 == 0:  # a fresh pair of drives now and then, so the arm stays near home
            d = Drives("plant.torque_noise_Nm=0")
            d.enable()
        if d.sim.states != [PowerState.OPERATION_ENABLED] * 2:
            for x in d.sim.drives:  # reset both drives between trials
                if x.power.state is PowerState.FAULT:
                    d.cycle(0)
                    d.cycle(ControlCommand.FAULT_RESET)
            for cw in (ControlCommand.SHUTDOWN, ControlCommand.SWITCH_ON, ControlCommand.ENABLE_OPERATION):
                d.cycle(cw)
        for _ in range(rng.randrange(1, 40)):
            d.cycle(ControlCommand.ENABLE_OPERATION, rng.randrange(-2000, 2000))
        last_valid = d.t - d.T  # the RPDO1 of the last cycle was received at its start
        for _ in range(rng.randrange(0, 3)):  # junk that must not feed the watchdog
            d.sim.handle(0x201, b"\x0f\x00\x10", d.t)
        zero_at = None
        for _ in range(100):
            d.cycle(None)
            if zero_at is None and all(x.active_torque_Nm == 0 and not x.powered for x in d.sim.drives):
                zero_at = d.t - last_valid
            if all(x.power.state is PowerState.FAULT for x in d.sim.drives):
                break
        assert zero_at is not None and zero_at <= T_wd + d.T + 1e-9, f"trial {trial}: torque zero after {zero_at}"
        assert all(x.power.state is PowerState.FAULT for x in d.sim.drives)
        worst = max(worst, zero_at)
    assert worst <= T_wd + d.T + 1e-9


def test_sync_loss_faults_the_drive_with_emcy() -> None:
    d = Drives()
    d.enable()
    d.t += 1.6 * d.T  # no SYNC for 1.6 periods
    d.sim.tick(d.t)
    assert d.sim.states == [PowerState.FAULT] * 2
    emcy = [decode_emcy(cid - 0x80, data) for cid, data, _ in d.frames(0x080) if cid != 0x080]
    assert [e.error_code for e in emcy] == [ErrorCode.SYNC_CONTROLLER] * 2


def test_fault_is_latched_until_a_rising_edge_of_fault_reset() -> None:
    d = Drives()
    d.enable()
    d.t += 2 * d.T
    d.sim.tick(d.t)
    for cw in (ControlCommand.ENABLE_OPERATION, ControlCommand.SHUTDOWN):  # no reset: stays in fault
        d.cycle(cw)
        assert d.sim.states == [PowerState.FAULT] * 2
    d.cycle(ControlCommand.FAULT_RESET)
    assert d.sim.states == [PowerState.SWITCH_ON_DISABLED] * 2


def test_malformed_frames_are_counted_and_reported_never_fatal() -> None:
    d = Drives()
    d.enable()
    before = len(d.frames(0x080))
    d.sim.handle(0x201, b"\x0f", d.t)
    d.sim.handle(0x080, b"\x01\x02", d.t)
    assert d.sim.rx_errors == 2 and d.sim.states == [PowerState.OPERATION_ENABLED] * 2
    codes = [decode_emcy(cid - 0x80, data).error_code for cid, data, _ in d.frames(0x080)[before:] if cid != 0x080]
    assert ErrorCode.PDO_LENGTH in codes and ErrorCode.SYNC_LENGTH in codes


# ------------------------------------------------------------------ limits and reactions

def test_torque_rate_limit() -> None:
    d = Drives("drive.max_torque_rate_Nm_per_s=1000")
    d.enable()
    assert d.sim.drives[0].active_torque_Nm == pytest.approx(1.0)  # 50 Nm asked: 1000 Nm/s x 1 ms
    d.cycle(ControlCommand.ENABLE_OPERATION, 3000)  # 300 Nm asked for at once
    assert d.sim.drives[0].active_torque_Nm == pytest.approx(2.0)
    d.cycle(ControlCommand.ENABLE_OPERATION, -3000)
    assert d.sim.drives[0].active_torque_Nm == pytest.approx(1.0)


def test_velocity_limit_faults() -> None:
    d = Drives("drive.max_velocity_radps=0.1", "plant.initial_state=rest")
    d.enable()
    for _ in range(50):
        d.cycle(ControlCommand.ENABLE_OPERATION, 2000)
    assert PowerState.FAULT in d.sim.states
    assert any(e["kind"] == "drive_fault" and "VELOCITY" in e["detail"] for e in d.sim.events)


@pytest.mark.parametrize("reaction", ["torque_off", "ramp"])
def test_quick_stop_reaction(reaction: str) -> None:
    d = Drives(f"drive.quick_stop_reaction={reaction}", "drive.ramp_Nm_per_s=10000")
    d.enable()
    torques = []
    for _ in range(8):
        d.cycle(ControlCommand.QUICK_STOP, 0)
        torques.append(d.sim.drives[0].active_torque_Nm)
    assert d.sim.states[0] is PowerState.SWITCH_ON_DISABLED and torques[-1] == 0
    if reaction == "ramp":  # 50 Nm down at 10 Nm per period
        assert torques[:5] == pytest.approx([40.0, 30.0, 20.0, 10.0, 0.0])
    else:
        assert torques[0] == 0


def test_fault_reaction_ramp_goes_through_fault_reaction_active() -> None:
    d = Drives("drive.fault_reaction=ramp", "drive.ramp_Nm_per_s=10000")
    d.enable()
    d.sim.fault(d.sim.drives[0], ErrorCode.GENERIC, 1, d.t, "test")
    assert d.sim.states[0] is PowerState.FAULT_REACTION_ACTIVE
    d.cycle(ControlCommand.ENABLE_OPERATION, 500)
    assert d.sim.drives[0].active_torque_Nm == pytest.approx(40.0)
    for _ in range(5):
        d.cycle(ControlCommand.ENABLE_OPERATION, 500)
    assert d.sim.states[0] is PowerState.FAULT and d.sim.drives[0].active_torque_Nm == 0


# ------------------------------------------------------------------ the master and the injector, end to end

def _run(name: str, *overrides: str) -> dict:
    r = run_lockstep(scenario.load(name, list(overrides)))
    return build_report(r)


def _events(rep: dict, kind: str) -> list[dict]:
    return [e for e in rep["events"] if e["kind"] == kind]


def test_one_percent_frame_loss_no_fault_every_loss_counted() -> None:
    rep = _run("faults/frame-loss")
    assert rep["status"] == "completed", rep["error"]
    assert not _events(rep, "drive_fault") and not _events(rep, "quick_stop")
    drops = _events(rep, "drop")
    assert rep["bus"]["lost_frames"] == len(drops) > 1000
    # every lost TPDO1 (or the TPDO1s of a lost SYNC) shows up as missing feedback
    lost_tpdo1 = sum(1 for e in drops if e["detail"].startswith("TPDO1"))
    lost_sync = sum(1 for e in drops if e["detail"].startswith("SYNC"))
    missing = len(_events(rep, "feedback_missing"))
    assert lost_tpdo1 <= missing <= lost_tpdo1 + 2 * lost_sync
    p = rep["parameters"]
    for name, true, final in zip(p["names"], p["true"], p["final"]):
        assert abs(final - true) <= 2 * PAPER_TOLERANCE[name] * true, name


def test_link_cut_quick_stop_fault_and_recovery() -> None:
    rep = _run("faults/link-cut")
    assert rep["status"] == "completed", rep["error"]
    s = rep["scenario"]
    T = 1.0 / s["timing"]["rate_hz"]
    N = s["controller"]["max_missed_feedback"]
    cut = _events(rep, "cut")[0]["t_s"]
    quick = _events(rep, "quick_stop")[0]["t_s"]
    assert quick - cut <= (N + 1) * T + 1e-9
    faults = _events(rep, "drive_fault")
    assert len(faults) == 2 and all(f["t_s"] - cut <= s["drive"]["rpdo_timeout_ms"] / 1e3 + 1e-9 for f in faults)
    assert _events(rep, "recovered") and _events(rep, "end_of_run")
    assert rep["timing"]["cycles"] == s["timing"]["duration_s"] * s["timing"]["rate_hz"]


def test_heartbeat_loss_stops_the_run() -> None:
    rep = _run("faults/heartbeat-loss")
    assert rep["status"] == "stopped" and "heartbeat" in rep["error"]
    lost = _events(rep, "heartbeat_lost")[0]
    assert lost["node"] == 2 and 1.0 < lost["t_s"] <= 1.0 + 0.25 + 0.1 + 0.002
    assert _events(rep, "nmt_stop")


def test_single_missing_feedback_is_bridged_three_stop() -> None:
    one = _run("paper", "timing.duration_s=1", "faults=[{kind: drop, frames: [TPDO1], nodes: [1], t_start_s: 0.5, count: 2}]")
    assert one["status"] == "completed" and len(_events(one, "feedback_missing")) == 2
    three = _run("paper", "timing.duration_s=1", "faults=[{kind: drop, frames: [TPDO1], nodes: [1], t_start_s: 0.5, count: 3}]")
    assert three["status"] == "stopped" and _events(three, "feedback_lost")


def test_adaptation_frozen_while_feedback_is_missing() -> None:
    s = scenario.load("paper", ["timing.duration_s=1",
                                "faults=[{kind: drop, frames: [TPDO1], nodes: [2], t_start_s: 0.5, count: 2}]"])
    r = run_lockstep(s)
    k = int(round((0.5 - r.trajectory_start_bus_s) / r.setup.period_s))
    window = r.estimates[k - 2:k + 6]
    changes = [bool((b != a).any()) for a, b in zip(window, window[1:])]
    assert changes.count(False) >= 3  # two stale samples + the first fresh one after them


@pytest.mark.parametrize("name", sorted(p.stem for p in (Path(__file__).parent.parent / "scenarios" / "faults").glob("*.yaml")))
def test_every_fault_scenario_runs_and_reports(name: str, tmp_path: Path) -> None:
    s = scenario.load(f"faults/{name}")
    if name == "frame-loss":
        s = scenario.load(f"faults/{name}", ["timing.duration_s=3"])
    r = run_lockstep(s, tmp_path)
    rep = build_report(r)
    assert rep["status"] in ("completed", "stopped", "bringup_failed")
    times = [e["t_s"] for e in rep["events"]]
    assert times == sorted(times)
    assert all(set(e) == {"t_s", "source", "node", "kind", "detail"} for e in rep["events"])
    assert {e["source"] for e in rep["events"]} <= {"drive", "controller", "injector"}
    assert (tmp_path / "bus.log").read_text().endswith("\n")


def test_silent_drive_is_named_in_one_line_exit_2(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "canarm.cli", "run", "faults/silent-drive", "--out", str(tmp_path),
                           "--quiet", "--no-plots"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "node(s) 2" in proc.stderr and "Traceback" not in proc.stderr
    assert json.loads((tmp_path / "report.json").read_text())["status"] == "bringup_failed"


# ------------------------------------------------------------------ bad input

_frames = st.lists(st.tuples(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=12)), min_size=100, max_size=100)


@settings(max_examples=1000, deadline=None)
@given(_frames)
def test_fuzz_100k_frames_decoders_and_receive_paths(batch: list[tuple[int, bytes]]) -> None:
    """1000 examples x 100 frames: decode raises only ProtocolError; both nodes' receive
    paths survive every frame."""
    for cid, data in batch:
        try:
            decode(cid, data)
        except ProtocolError:
            pass
        _SIM.handle(cid, data, 0.0)
        _MASTER.handle(_Msg(cid, data))


class _Msg:
    """The few fields CanMaster.handle reads from a can.Message."""

    is_error_frame = False
    is_extended_id = False  # CANopen's frames: 11-bit, with data
    is_remote_frame = False
    channel = None

    def __init__(self, cid: int, data: bytes) -> None:
        self.arbitration_id = cid
        self.data = data


_SETUP = build(scenario.load("paper"))
_SIM = _SETUP.simulator()
_SIM.send = lambda *a: None
_SIM.start(0.0)
_SIM.handle(0x000, b"\x01\x00", 0.0)  # operational, so PDO paths are exercised too


class _NoBus:
    def send(self, msg: object) -> None:
        pass


_MASTER = CanMaster(_NoBus(), [1, 2], _SETUP.scaling, 300.0)  # type: ignore[arg-type]


@pytest.mark.parametrize("trial", range(10))
def test_interrupt_at_a_random_moment_leaves_valid_outputs(trial: int, tmp_path: Path) -> None:
    rng = random.Random(trial)
    proc = subprocess.Popen([sys.executable, "-m", "canarm.cli", "run", "--duration", "600", "--out", str(tmp_path),
                             "--quiet", "--no-plots"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (tmp_path / "trace.csv").exists():
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.02)
    time.sleep(rng.uniform(0.0, 1.5))
    proc.send_signal(rng.choice([signal.SIGINT, signal.SIGTERM]))
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "Traceback" not in err, err
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["status"] == "interrupted"
    rpdo = [line.split()[2] for line in (tmp_path / "bus.log").read_text().splitlines() if line.split()[2][:3] in ("201", "202")]
    last = {cid: data for cid, data in (x.split("#") for x in rpdo)}
    for data in last.values():
        b = bytes.fromhex(data)
        assert int.from_bytes(b[2:4], "little", signed=True) == 0  # torque zero
        assert int.from_bytes(b[:2], "little") == ControlCommand.SHUTDOWN  # drive disabled
    sent = [line.split()[2] for line in (tmp_path / "bus.log").read_text().splitlines() if line.endswith(" T")]
    assert sent[-1] == "000#0200"  # the controller's last word: NMT stop, all nodes
