"""The simulated drive at the edges of CiA 301, as CANopenNode does them (issue 25): each RPDO's
deadline on its own, the SYNC and RPDO timers across NMT states, SYNC settings per node and per
bus, the consumer heartbeat's frames, and the Low items of the second audit.

Frame by frame with explicit time, as tests/test_drive_behaviour.py (whose `Node` is used).
"""

from __future__ import annotations

import struct

from canarm import scenario
from canarm.run.setup import build
from protocol import sdo
from protocol.cia402 import ControlCommand as C
from protocol.cia402 import ErrorCode, PowerState
from protocol.emcy import Emcy
from protocol.nmt import Nmt, NmtCommand, NmtState, encode_nmt
from protocol.pdo_default import Rpdo1, encode_rpdo1
from test_drive_behaviour import T, Node, _split_rpdos


def _codes(n: Node, node: int) -> list[int]:
    return [e.error_code for e in n.emcy(node)]


def _sdo_enable(n: Node, node: int) -> None:
    """CiA 402 enable by SDO alone (0x6060 = 10, then Shutdown, Switch on, Enable operation)."""
    n.ok(node, 0x6060, 0, 10, "<b")
    for cw in (C.SHUTDOWN, C.SWITCH_ON, C.ENABLE_OPERATION):
        n.ok(node, 0x6040, 0, cw)


# ---------------------------------------------------------------------------- per-RPDO deadlines

def test_each_rpdo_has_its_own_deadline() -> None:
    """RPDO1 the controlword, RPDO2 the target torque, each 0x14xx:05 = 20 ms: RPDO2 lost for
    60 ms while RPDO1 goes on faults the drive with EMCY 0x8250 (CANopenNode CO_RPDO_process:
    one timeoutTimer per RPDO), about 20 ms after RPDO2's last frame."""
    n = Node()
    _split_rpdos(n, 1)
    n.ok(1, 0x1400, 5, 20)
    n.ok(1, 0x1401, 5, 20)
    n.ok(1, 0x6060, 0, 10, "<b")
    n.nmt(NmtCommand.START, 1)
    for cw in (C.SHUTDOWN, C.SWITCH_ON, C.ENABLE_OPERATION, C.ENABLE_OPERATION):
        n.sim.handle(0x201, struct.pack("<H", cw), n.t)
        n.sim.handle(0x301, struct.pack("<h", 100), n.t)
        n.sync()
    assert n.state() is PowerState.OPERATION_ENABLED
    last_rpdo2 = n.t
    for _ in range(60):
        n.sim.handle(0x201, struct.pack("<H", C.ENABLE_OPERATION), n.t)  # RPDO1 only
        n.sync()
    assert n.state() is PowerState.FAULT
    assert ErrorCode.RPDO_TIMEOUT in _codes(n, 1)
    (fault,) = [e for e in n.sim.events if e["kind"] == "drive_fault"]
    assert "RPDO2" in fault["detail"] and "0x1401:05" in fault["detail"]
    assert 0.020 < fault["t_s"] - last_rpdo2 <= 0.022


def test_an_unrelated_sdo_write_keeps_the_rpdo_timers_running() -> None:
    n = Node()
    n.ok(1, 0x1400, 5, 20)
    n.enable()
    n.tick(0.015)
    n.ok(1, 0x1017, 0, 200)  # recompiles the PDO tables: the deadline timer runs on
    n.tick(0.010)
    assert n.state() is PowerState.FAULT and ErrorCode.RPDO_TIMEOUT in _codes(n, 1)


def test_recorded_rpdo_deadlines_are_one_event_per_rpdo_and_gap() -> None:
    """drive.watchdogs: record: RPDO1 and RPDO2 lost 5 µs apart are two gaps, each one event
    that grows (not an event per check, the two deadlines taking turns)."""
    n = Node("drive.watchdogs=record")
    _split_rpdos(n, 1)
    n.ok(1, 0x1400, 5, 20)
    n.ok(1, 0x1401, 5, 20)
    n.ok(1, 0x6060, 0, 10, "<b")
    n.nmt(NmtCommand.START, 1)
    for cw in (C.SHUTDOWN, C.SWITCH_ON, C.ENABLE_OPERATION):
        n.sim.handle(0x201, struct.pack("<H", cw), n.t)
        n.sim.handle(0x301, struct.pack("<h", 100), n.t + 5e-6)
        n.sync()
    for _ in range(60):
        n.tick(T)
    recorded = [e for e in n.sim.events if e["kind"] == "watchdog_would_fault"]
    assert sorted(e.get("rpdo", 1) for e in recorded) == [1, 2], recorded
    assert all(e["gap_ms"] > 55 for e in recorded) and n.state() is PowerState.OPERATION_ENABLED


# ---------------------------------------------------------------------------- NMT states

def test_the_sync_watchdog_runs_in_pre_operational() -> None:
    """A powered drive in pre-operational (enabled by SDO), 0x1006 = 1 ms: no SYNC for 0.5 s
    after one is a SYNC timeout (CANopenNode CO_SYNC_process runs in pre-operational)."""
    n = Node()
    n.ok(1, 0x1006, 0, 1000, "<I")
    _sdo_enable(n, 1)
    assert n.state() is PowerState.OPERATION_ENABLED and n.sim.drives[0].nmt is NmtState.PRE_OPERATIONAL
    n.sync()  # arms the watchdog
    for _ in range(50):
        n.tick(0.010)
    assert n.state() is PowerState.FAULT and ErrorCode.SYNC_CONTROLLER in _codes(n, 1)


def test_timers_are_not_carried_from_pre_operational_into_operational() -> None:
    """50 ms in pre-operational with SYNC and RPDOs running throughout, then NMT start: the
    drive goes on as before (SYNC was watched in pre-operational; each RPDO's deadline starts
    again on entering operational, as CO_RPDO_process clears its timer outside it)."""
    n = Node()
    for node in (1, 2):
        n.ok(node, 0x1006, 0, 1000, "<I")
        n.ok(node, 0x1400, 5, 10)
    n.enable()
    for _ in range(5):
        n.rpdo1(C.ENABLE_OPERATION)
        n.sync()
    n.nmt(NmtCommand.ENTER_PRE_OPERATIONAL)
    for _ in range(50):
        n.rpdo1(C.ENABLE_OPERATION)
        n.sync()
    assert n.sim.states == [PowerState.OPERATION_ENABLED] * 2  # powered in pre-operational (CiA 402)
    n.nmt(NmtCommand.START)
    n.tick(0.0002)
    for _ in range(5):
        n.rpdo1(C.ENABLE_OPERATION)
        n.sync()
    assert n.sim.states == [PowerState.OPERATION_ENABLED] * 2
    assert not [e for e in n.sim.events if e["kind"] == "drive_fault"]


def test_the_rpdo_deadline_waits_for_the_first_rpdo_after_nmt_start() -> None:
    """Re-entering operational disarms each RPDO's deadline until its next frame."""
    n = Node()
    n.ok(1, 0x1400, 5, 10)
    n.ok(2, 0x1400, 5, 10)
    n.enable()
    n.nmt(NmtCommand.ENTER_PRE_OPERATIONAL)
    n.tick(0.050)
    n.nmt(NmtCommand.START)
    n.tick(0.050)  # no RPDO since: not armed
    assert n.sim.states == [PowerState.OPERATION_ENABLED] * 2
    n.rpdo1(C.ENABLE_OPERATION)
    n.tick(0.011)
    assert n.sim.states == [PowerState.FAULT] * 2


def test_a_quick_stop_by_sdo_acts_in_pre_operational() -> None:
    """Powered in pre-operational (no RPDO reaches it): a quick stop written by SDO takes the
    torque off at the next SYNC (0x605A = 0), as the drive's application runs there too."""
    n = Node()
    n.enable()
    n.rpdo1(C.ENABLE_OPERATION, 500)
    n.sync()
    assert n.sim.drives[0].active_torque_raw == 500
    n.nmt(NmtCommand.ENTER_PRE_OPERATIONAL, 1)
    n.ok(1, 0x6040, 0, C.QUICK_STOP)
    n.sync()
    assert n.sim.drives[0].active_torque_raw == 0 and n.state() is PowerState.SWITCH_ON_DISABLED


# ---------------------------------------------------------------------------- SYNC per node and bus

def test_sync_cob_id_is_per_drive() -> None:
    """Node 1's 0x1005 = 0x090: node 1 answers SYNC on 0x090 only, node 2 on 0x080 only."""
    n = Node()
    n.ok(1, 0x1005, 0, 0x090, "<I")
    n.nmt(NmtCommand.START)
    n.sent.clear()
    n.sim.handle(0x080, b"", 0.001)
    assert {cob for cob, _, _ in n.sent} == {0x182, 0x282}
    n.sent.clear()
    n.sim.handle(0x090, b"", 0.002)
    assert {cob for cob, _, _ in n.sent} == {0x181, 0x281}


def test_sync_counter_overflow_is_per_drive() -> None:
    """Node 2's 0x1019 = 240, node 1's 0: a 1-byte SYNC is node 2's cycle and a SYNC length
    error of node 1 only (EMCY 0x8240), a 0-byte SYNC the other way round."""
    n = Node()
    n.ok(2, 0x1019, 0, 240, "<B")
    n.nmt(NmtCommand.START)
    n.sent.clear()
    n.sim.handle(0x080, b"\x01", 0.001)
    assert 0x182 in {cob for cob, _, _ in n.sent} and 0x181 not in {cob for cob, _, _ in n.sent}
    assert _codes(n, 1) == [ErrorCode.SYNC_LENGTH] and _codes(n, 2) == []
    n.sent.clear()
    n.sim.handle(0x080, b"", 0.002)
    assert 0x181 in {cob for cob, _, _ in n.sent} and 0x182 not in {cob for cob, _, _ in n.sent}
    assert _codes(n, 1) == [ErrorCode.NO_ERROR] and _codes(n, 2) == [ErrorCode.SYNC_LENGTH]


def test_a_lost_sync_on_one_bus_fires_that_bus_drives_watchdog() -> None:
    """Two buses (node 1 on the first, node 2 on the second), each with its own SYNC: bus 2's
    SYNC lost for 50 ms faults node 2 (EMCY 0x8700), not node 1, whose SYNC goes on."""
    s = scenario.load("paper", ["bus.buses=[{channel: a, nodes: [1]}, {channel: b, nodes: [2]}]"])
    sim = build(s).simulator()
    sent: list[tuple[int, bytes, float]] = []
    sim.send = lambda cob, data, t: sent.append((cob, bytes(data), t))
    sim.start(0.0)
    for node, bus in ((1, 0), (2, 1)):
        for index, sub, data in ((0x1006, 0, (1000).to_bytes(4, "little")), (0x6060, 0, b"\x0a")):
            sim.handle(0x600 + node, sdo.encode_request(sdo.InitiateDownload(index, sub, True, len(data), data)),
                       0.0, bus=bus)
    sim.handle(0, encode_nmt(Nmt(NmtCommand.START, 0)), 0.0, bus=0)
    sim.handle(0, encode_nmt(Nmt(NmtCommand.START, 0)), 0.0, bus=1)
    t = 0.0
    for k in range(60):
        t += T
        for node, bus in ((1, 0), (2, 1)):
            if bus == 1 and k >= 10:
                continue  # bus 2's SYNC (and its RPDOs) are lost from here
            cw = (C.SHUTDOWN, C.SWITCH_ON)[k] if k < 2 else C.ENABLE_OPERATION
            sim.handle(0x200 + node, encode_rpdo1(Rpdo1(node, cw, 0)), t, bus=bus)
            sim.handle(0x080, b"", t, bus=bus)
        sim.tick(t)
    assert sim.states == [PowerState.OPERATION_ENABLED, PowerState.FAULT]
    (fault,) = [e for e in sim.events if e["kind"] == "drive_fault"]
    assert fault["node"] == 2 and "SYNC_CONTROLLER" in fault["detail"]


# ---------------------------------------------------------------------------- the Low items

def test_reset_communication_in_fault_keeps_the_error_active() -> None:
    """Reset communication while in FAULT: 0x1001 still shows the fault (the application is not
    reset), and the fault reset then sends the error-reset EMCY 0x0000."""
    n = Node()
    n.enable()
    n.sim.fault(n.sim.drives[0], ErrorCode.REFERENCE_LIMIT, 0x20, n.t, "test")
    n.sync()
    n.nmt(NmtCommand.RESET_COMMUNICATION, 1)
    assert n.state() is PowerState.FAULT
    assert n.read(1, 0x1001, fmt="<B") == 0x21
    n.sent.clear()
    n.ok(1, 0x6040, 0, C.FAULT_RESET)  # pre-operational: by SDO, at once
    assert n.state() is PowerState.SWITCH_ON_DISABLED
    assert n.emcy(1) == [Emcy(1, ErrorCode.NO_ERROR, 0, bytes(5))]
    assert n.read(1, 0x1001, fmt="<B") == 0


def test_a_sync_counter_of_0_or_above_240_is_a_sync() -> None:
    """CANopenNode's CO_SYNC_receive checks the length only: counter 0 or 250 is a good SYNC."""
    n = Node()
    for node in (1, 2):
        n.ok(node, 0x1019, 0, 240, "<B")
    n.nmt(NmtCommand.START)
    for counter in (0, 250):
        n.sent.clear()
        n.sim.handle(0x080, bytes([counter]), n.t)
        assert {0x181, 0x182} <= {cob for cob, _, _ in n.sent}
    assert _codes(n, 1) == [] and n.sim.rx_errors == 0


def test_a_write_of_0x1017_sends_a_heartbeat_at_once() -> None:
    n = Node()
    n.tick(0.030)
    n.sent.clear()
    n.ok(1, 0x1017, 0, 500)
    assert n.frames(0x701) == [(0x701, bytes([NmtState.PRE_OPERATIONAL]), 0.030)]
    n.tick(0.499)
    assert len(n.frames(0x701)) == 1  # the next one 500 ms after it (OD_write_1017 restarts the timer)
    n.tick(0.001)
    assert len(n.frames(0x701)) == 2


def test_a_heartbeat_needs_one_byte() -> None:
    """0x1016 watches node 127 for 50 ms: 0-byte frames on 0x77F are no heartbeat
    (CANopenNode CO_HBcons_receive takes DLC 1 only)."""
    n = Node()
    n.ok(1, 0x1016, 1, 0x7F << 16 | 50, "<I")
    n.sim.handle(0x77F, bytes([NmtState.OPERATIONAL]), n.t)
    for _ in range(8):
        n.t += 0.010
        n.sim.handle(0x77F, b"", n.t)
        n.sim.tick(n.t)
    assert _codes(n, 1) == [ErrorCode.HEARTBEAT]


def test_the_masters_boot_up_is_a_remote_reset_at_once() -> None:
    """A drive that watches the master (0x1016 = 50 ms) and sees its boot-up reports it at once
    (CANopenNode CO_HBconsumer_process: CO_EM_HB_CONSUMER_REMOTE_RESET, EMCY 0x8130), not 50 ms
    later as a timeout; the next heartbeat clears it."""
    n = Node()
    n.ok(1, 0x1016, 1, 0x7F << 16 | 50, "<I")
    n.sim.handle(0x77F, bytes([NmtState.OPERATIONAL]), n.t)
    n.tick(0.010)
    n.sim.handle(0x77F, bytes([NmtState.BOOTUP]), n.t)
    assert _codes(n, 1) == [ErrorCode.HEARTBEAT]
    n.tick(0.100)  # not watched until the next heartbeat: no second report
    assert _codes(n, 1) == [ErrorCode.HEARTBEAT]
    n.sim.handle(0x77F, bytes([NmtState.PRE_OPERATIONAL]), n.t)
    assert _codes(n, 1) == [ErrorCode.HEARTBEAT, ErrorCode.NO_ERROR]


def test_a_new_upload_initiate_during_a_segmented_upload_is_the_new_request() -> None:
    n = Node()
    first = n.sdo(1, sdo.InitiateUpload(0x1008, 0))  # the device name: segmented
    assert isinstance(first, sdo.UploadResponse) and not first.expedited
    assert isinstance(n.sdo(1, sdo.UploadSegment(0)), sdo.UploadSegmentResponse)
    got = n.sdo(1, sdo.InitiateUpload(0x1000, 0))
    assert isinstance(got, sdo.UploadResponse) and got.expedited and (got.index, got.sub) == (0x1000, 0)
    again = n.sdo(1, sdo.InitiateUpload(0x1008, 0))
    assert isinstance(again, sdo.UploadResponse) and again.size == first.size
    seg = n.sdo(1, sdo.UploadSegment(0))
    assert isinstance(seg, sdo.UploadSegmentResponse) and seg.data.startswith(b"canarm")


def test_a_braked_joint_reports_velocity_zero() -> None:
    """Before the first enable both joints are held: 0x6064 stands still and 0x606C reads 0
    (not the paper trajectory's 1.5 rad/s the arm starts with once released)."""
    n = Node()
    before = n.read(1, 0x6064, fmt="<i")
    n.tick(0.1)
    assert n.read(1, 0x6064, fmt="<i") == before and n.read(1, 0x606C, fmt="<i") == 0


def test_a_bad_sync_in_stopped_is_not_an_error() -> None:
    """CANopenNode's CO_SYNC_process drops a SYNC receive error outside pre-operational and
    operational: no error latched in 0x1001, no EMCY later."""
    n = Node()
    n.nmt(NmtCommand.STOP)
    n.sim.handle(0x080, b"\x01\x02\x03", n.t)
    n.nmt(NmtCommand.ENTER_PRE_OPERATIONAL)
    assert n.read(1, 0x1001, fmt="<B") == 0 and _codes(n, 1) == []


# ---------------------------------------------------------------------------- SDO-only enable

def test_sdo_only_enable_in_operational_before_any_sync() -> None:
    """A python-canopen BaseNode402-style master: NMT start, then 0x6060 and the controlword by
    SDO alone, no SYNC yet: each write acts at once, although synchronous RPDO1 maps 0x6040."""
    n = Node()
    n.nmt(NmtCommand.START)
    _sdo_enable(n, 1)
    assert n.state() is PowerState.OPERATION_ENABLED
    assert n.read(1, 0x6041) & 0x6F == 0x27  # operation enabled, as an SDO poll sees it
