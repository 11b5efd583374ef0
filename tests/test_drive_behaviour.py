"""The simulated drive as a CiA 301 / 402 device, as CANopenNode and a foreign master expect it:
process data by SDO, several RPDOs, EMCY and the error objects, the NMT edges.

Every test here drives the simulator frame by frame with explicit time (no bus); a SYNC
carries a counter only when the drive's 0x1019 asks for one, so the tests hold whatever the
power-on defaults are.
"""

from __future__ import annotations

import struct

import pytest
from canopen.objectdictionary import import_od

from canarm import scenario
from canarm.run.lockstep import run_lockstep
from canarm.run.report import build_report
from canarm.run.setup import build
from protocol import sdo
from protocol.cia402 import ControlCommand as C, ErrorCode, PowerState, state_from_statusword, statusword_for
from protocol.eds import EDS_PATH
from protocol.emcy import Emcy, decode_emcy
from protocol.nmt import Nmt, NmtCommand, NmtState, encode_nmt
from protocol.od import PDO_NOT_VALID, build_dictionary, map_entry
from protocol.pdo import PdoMappingError, compile_pdo
from protocol.pdo_default import Rpdo1, encode_rpdo1
from protocol.sdo import SdoAbortCode as A
from protocol.sync import encode_sync

T = 0.001


class Node:
    """The paper's two drives with no bus: frames out are collected, time is explicit."""

    def __init__(self, *overrides: str) -> None:
        self.sim = build(scenario.load("paper", list(overrides))).simulator()
        self.sent: list[tuple[int, bytes, float]] = []
        self.sim.send = lambda cob, data, t: self.sent.append((cob, bytes(data), t))
        self.t = 0.0
        self.counter = 0
        self.sim.start(0.0)

    # -------------------------------------------------------------- services
    def sdo(self, node: int, request: sdo.SdoRequest) -> sdo.SdoResponse:
        before = len(self.sent)
        self.sim.handle(0x600 + node, sdo.encode_request(request), self.t)
        (raw,) = [data for cob, data, _ in self.sent[before:] if cob == 0x580 + node]
        return sdo.decode_response(raw)

    def read(self, node: int, index: int, sub: int = 0, fmt: str = "<H") -> int:
        got = self.sdo(node, sdo.InitiateUpload(index, sub))
        assert isinstance(got, sdo.UploadResponse), got
        return struct.unpack(fmt, got.data[:struct.calcsize(fmt)])[0]

    def write(self, node: int, index: int, sub: int, value: int, fmt: str = "<H") -> sdo.SdoResponse:
        data = struct.pack(fmt, value)
        return self.sdo(node, sdo.InitiateDownload(index, sub, True, len(data), data))

    def ok(self, node: int, index: int, sub: int, value: int, fmt: str = "<H") -> None:
        got = self.write(node, index, sub, value, fmt)
        assert got == sdo.DownloadResponse(index, sub), got

    def nmt(self, command: NmtCommand, node: int = 0) -> None:
        self.sim.handle(0x000, encode_nmt(Nmt(command, node)), self.t)

    def sync(self) -> None:
        self.t += T
        overflow = self.sim.drives[0].comm.values[(0x1019, 0)]
        self.counter = self.counter % overflow + 1 if overflow else 0
        self.sim.handle(0x080, encode_sync(self.counter) if overflow else b"", self.t)
        self.sim.tick(self.t)

    def rpdo1(self, cw: int, torque: int = 0, nodes: tuple[int, ...] = (1, 2)) -> None:
        for n in nodes:
            self.sim.handle(0x200 + n, encode_rpdo1(Rpdo1(n, cw, torque)), self.t)

    def tick(self, dt: float) -> None:
        self.t += dt
        self.sim.tick(self.t)

    def frames(self, cob: int) -> list[tuple[int, bytes, float]]:
        return [f for f in self.sent if f[0] == cob]

    def emcy(self, node: int) -> list[Emcy]:
        return [decode_emcy(node, data) for cob, data, _ in self.sent if cob == 0x80 + node]

    def state(self, node: int = 1) -> PowerState:
        return self.sim.drives[node - 1].power.state

    def enable(self) -> None:
        self.ok(1, 0x6060, 0, 10, "<b")
        self.ok(2, 0x6060, 0, 10, "<b")
        self.nmt(NmtCommand.START)
        for cw in (C.SHUTDOWN, C.SWITCH_ON, C.ENABLE_OPERATION):
            self.rpdo1(cw)
            self.sync()
        assert self.sim.states == [PowerState.OPERATION_ENABLED] * 2


def _sw(state: PowerState) -> int:
    return statusword_for(state, follows_command=False)


# ---------------------------------------------------------------------------- process data by SDO

def test_process_values_are_current_in_pre_operational() -> None:
    """An SDO read gives what a TPDO built now would carry, before any SYNC or operational."""
    n = Node()
    assert n.read(1, 0x6041) == _sw(PowerState.SWITCH_ON_DISABLED)  # not 0x0000 (not ready to switch on)
    counts = n.sim.drives[1].scaling.rad_to_counts_wrapping(0.5)  # joint 2 stands at 0.5 rad
    assert counts != 0 and n.read(2, 0x6064, fmt="<i") == counts
    n.ok(1, 0x6040, 0, C.SHUTDOWN)  # pre-operational: no PDO runs, the controlword acts at once
    assert n.read(1, 0x6041) == _sw(PowerState.READY_TO_SWITCH_ON)
    assert n.read(2, 0x6077, fmt="<h") == 0 and n.read(2, 0x606C, fmt="<i") == 0 and n.read(2, 0x603F) == 0


def test_process_values_are_current_in_operational_between_syncs() -> None:
    n = Node()
    n.enable()
    n.rpdo1(C.ENABLE_OPERATION, 250)
    n.sync()
    assert n.read(1, 0x6077, fmt="<h") == 250
    assert state_from_statusword(n.read(1, 0x6041)) is PowerState.OPERATION_ENABLED
    n.sim.fault(n.sim.drives[0], ErrorCode.GENERIC, 0x01, n.t, "test")  # between two SYNCs
    assert n.read(1, 0x603F) == ErrorCode.GENERIC
    assert state_from_statusword(n.read(1, 0x6041)) in (PowerState.FAULT, PowerState.FAULT_REACTION_ACTIVE)


def test_event_driven_tpdo_reports_a_state_change_without_sync() -> None:
    """Event-driven RPDO1 and TPDO2 (255), no SYNC at all: the drive enables and TPDO2 says so."""
    n = Node()
    for node in (1, 2):
        n.ok(node, 0x1400, 2, 255, "<B")
        n.ok(node, 0x1801, 2, 255, "<B")
    n.nmt(NmtCommand.START)
    n.tick(T)
    n.rpdo1(C.SHUTDOWN)
    n.tick(T)
    words = [struct.unpack_from("<H", data)[0] for _, data, _ in n.frames(0x281)]
    assert state_from_statusword(words[-1]) is PowerState.READY_TO_SWITCH_ON, [hex(w) for w in words]


def test_sdo_controlword_acts_at_once_and_a_later_rpdo_wins() -> None:
    """Operational, RPDO1 synchronous and carrying 0x6040: an SDO write of 0x6040 acts at once
    (CANopenNode writes the OD variable at once); an RPDO1 received after it is applied at the
    next SYNC and wins; 0x6071 by SDO is the torque from the next SYNC."""
    n = Node()
    n.ok(1, 0x6060, 0, 10, "<b")
    n.nmt(NmtCommand.START)
    n.ok(1, 0x6040, 0, C.SHUTDOWN)
    assert n.state() is PowerState.READY_TO_SWITCH_ON  # at once, before any SYNC
    n.ok(1, 0x6040, 0, C.SWITCH_ON)
    n.ok(1, 0x6040, 0, C.ENABLE_OPERATION)
    assert n.state() is PowerState.OPERATION_ENABLED
    n.ok(1, 0x6071, 0, 321, "<h")
    assert n.sim.drives[0].active_torque_raw == 0
    n.sync()
    assert n.sim.drives[0].active_torque_raw == 321
    n.ok(1, 0x6040, 0, C.DISABLE_VOLTAGE)
    n.rpdo1(C.ENABLE_OPERATION, 100, nodes=(1,))  # the later RPDO carries the controlword too
    assert n.state() is PowerState.SWITCH_ON_DISABLED
    n.sync()
    assert n.read(1, 0x6040) == C.ENABLE_OPERATION  # the RPDO wrote it again at the SYNC


def test_sdo_mode_of_operation_where_an_rpdo_carries_it() -> None:
    """0x6060 in a synchronous RPDO: an SDO write of it takes effect (0x6061) at once."""
    n = Node()
    n.ok(1, 0x1400, 1, 0x201 | PDO_NOT_VALID, "<I")
    n.ok(1, 0x1600, 0, 0, "<B")
    n.ok(1, 0x1600, 1, map_entry(0x6040, 0, 16), "<I")
    n.ok(1, 0x1600, 2, map_entry(0x6060, 0, 8), "<I")
    n.ok(1, 0x1600, 0, 2, "<B")
    n.ok(1, 0x1400, 1, 0x201, "<I")
    n.nmt(NmtCommand.START, 1)
    n.ok(1, 0x6060, 0, 10, "<b")
    assert n.read(1, 0x6061, fmt="<b") == 10


# ---------------------------------------------------------------------------- several RPDOs

def _split_rpdos(n: Node, node: int) -> None:
    """RPDO1 the controlword, RPDO2 the target torque, both synchronous."""
    n.ok(node, 0x1400, 1, (0x200 + node) | PDO_NOT_VALID, "<I")
    n.ok(node, 0x1600, 0, 0, "<B")
    n.ok(node, 0x1600, 1, map_entry(0x6040, 0, 16), "<I")
    n.ok(node, 0x1600, 0, 1, "<B")
    n.ok(node, 0x1400, 1, 0x200 + node, "<I")
    n.ok(node, 0x1601, 0, 0, "<B")
    n.ok(node, 0x1601, 1, map_entry(0x6071, 0, 16), "<I")
    n.ok(node, 0x1601, 0, 1, "<B")
    n.ok(node, 0x1401, 1, 0x300 + node, "<I")


def test_two_synchronous_rpdos_both_apply_at_the_sync() -> None:
    n = Node()
    _split_rpdos(n, 1)
    n.ok(1, 0x6060, 0, 10, "<b")
    n.nmt(NmtCommand.START, 1)
    for cw, torque in ((C.SHUTDOWN, 0), (C.SWITCH_ON, 0), (C.ENABLE_OPERATION, 0), (C.ENABLE_OPERATION, 400)):
        n.sim.handle(0x201, struct.pack("<H", cw), n.t)
        n.sim.handle(0x301, struct.pack("<h", torque), n.t)  # after RPDO1, before the SYNC
        n.sync()
    assert n.state() is PowerState.OPERATION_ENABLED and n.sim.drives[0].active_torque_raw == 400


def _final(*overrides: str) -> tuple[list[float], dict]:
    result = run_lockstep(scenario.load("paper", ["timing.duration_s=10", "output.plots=false", *overrides]))
    rep = build_report(result)
    assert rep["status"] == "completed", rep.get("error")
    return rep["parameters"]["final"], rep["bus"]["frames"]


def test_a_plan_with_controlword_and_torque_in_two_rpdos_tracks_like_the_default() -> None:
    """The master side too: a ``drives:`` plan maps them to RPDO1 and RPDO2, and the paper
    scenario ends with the same estimates (within 0.5 %) as with today's RPDO1."""
    base, _ = _final()
    split, frames = _final("drives.default.rpdo={1: {mapping: [[0x6040, 0, 16]]}, 2: {mapping: [[0x6071, 0, 16]]}}")
    assert frames["RPDO2"] == frames["RPDO1"] > 10_000
    for a, b in zip(base, split):
        assert b == pytest.approx(a, rel=0.005)


def test_an_rpdo_cob_id_consumed_by_two_drives_reaches_both() -> None:
    n = Node()
    n.ok(2, 0x1400, 1, 0x202 | PDO_NOT_VALID, "<I")
    n.ok(2, 0x1400, 1, 0x201, "<I")  # node 2 listens to node 1's RPDO1
    n.nmt(NmtCommand.START)
    for cw in (C.SHUTDOWN, C.SWITCH_ON, C.ENABLE_OPERATION):
        n.rpdo1(cw, nodes=(1,))
        n.sync()
    assert n.sim.states == [PowerState.OPERATION_ENABLED] * 2


def test_a_longer_rpdo_is_used_with_one_emcy_a_shorter_one_is_refused() -> None:
    n = Node()
    n.nmt(NmtCommand.START)
    long = encode_rpdo1(Rpdo1(1, C.SHUTDOWN, 0)) + b"\xAA\xBB"
    for _ in range(3):
        n.sim.handle(0x201, long, n.t)
        n.sync()
    assert n.state() is PowerState.READY_TO_SWITCH_ON  # its first 4 bytes were used
    assert [e.error_code for e in n.emcy(1)] == [ErrorCode.PDO_LENGTH_EXCEEDED]  # once
    n.rpdo1(C.SWITCH_ON, nodes=(1,))
    n.sync()
    assert [e.error_code for e in n.emcy(1)][-1] == ErrorCode.NO_ERROR and n.read(1, 0x1001, fmt="<B") == 0
    n.sim.handle(0x201, struct.pack("<H", C.ENABLE_OPERATION), n.t)  # 2 bytes of 4: not processed
    n.sync()
    assert n.state() is PowerState.SWITCHED_ON
    assert [e.error_code for e in n.emcy(1)][-1] == ErrorCode.PDO_LENGTH


# ---------------------------------------------------------------------------- TPDO timing

def test_tpdo_event_timer_keeps_running_after_an_unrelated_sdo_write() -> None:
    n = Node()
    n.ok(1, 0x1801, 2, 254, "<B")
    n.ok(1, 0x1801, 5, 10)  # a 10 ms event timer
    n.nmt(NmtCommand.START)
    for step in range(60):
        if step == 25:
            n.ok(1, 0x6007, 0, 2, "<h")  # nothing to do with TPDO2
            n.ok(1, 0x1017, 0, 200)
        n.tick(T)
    times = [round(t * 1e3) for _, _, t in n.frames(0x281)]
    assert times == [1, 11, 21, 31, 41, 51], times


def test_sync_start_value() -> None:
    """TPDO1 every 4th SYNC from the SYNC whose counter is 3 (0x1801... 0x1800:06 = 3)."""
    n = Node()
    n.ok(1, 0x1006, 0, 0, "<I")  # 0x1019 changes only while 0x1006 = 0 (CANopenNode OD_write_1019)
    n.ok(1, 0x1019, 0, 10, "<B")
    n.ok(2, 0x1006, 0, 0, "<I")
    n.ok(2, 0x1019, 0, 10, "<B")
    n.ok(1, 0x1800, 1, 0x181 | PDO_NOT_VALID, "<I")
    n.ok(1, 0x1800, 2, 4, "<B")
    n.ok(1, 0x1800, 6, 3, "<B")
    n.ok(1, 0x1800, 1, 0x181, "<I")
    n.nmt(NmtCommand.START)
    counters = []
    for _ in range(20):
        before = len(n.frames(0x181))
        n.sync()
        if len(n.frames(0x181)) > before:
            counters.append(n.counter)
    assert counters == [3, 7, 1, 5, 9], counters


def test_statusword_bit_11_while_the_torque_is_clamped() -> None:
    n = Node()
    n.enable()
    n.ok(1, 0x6072, 0, 100)  # 10 % of 0x6076
    n.rpdo1(C.ENABLE_OPERATION, 500)
    n.sync()
    assert n.sim.drives[0].active_torque_raw == 100 and n.read(1, 0x6041) & 0x0800
    n.rpdo1(C.ENABLE_OPERATION, 50)
    n.sync()
    assert not n.read(1, 0x6041) & 0x0800


# ---------------------------------------------------------------------------- EDS

def test_eds_dummy_usage_is_what_the_mapping_accepts() -> None:
    imported = import_od(str(EDS_PATH), 1)
    od = build_dictionary(1)
    for code, bits in ((1, 8), (2, 8), (3, 16), (4, 32), (5, 8), (6, 16), (7, 32)):
        declared = f"Dummy{code:04d}" in imported
        try:
            compile_pdo(od, [map_entry(code, 0, bits)], receive=True)
            accepted = True
        except PdoMappingError:
            accepted = False
        assert declared == accepted, (code, declared, accepted)
    with pytest.raises(PdoMappingError):  # a dummy only at its type's length
        compile_pdo(od, [map_entry(0x0005, 0, 16)], receive=True)


# ---------------------------------------------------------------------------- EMCY and errors

def test_fault_reset_sends_the_error_reset_emcy_and_clears_0x1001() -> None:
    n = Node()
    n.enable()
    n.sim.fault(n.sim.drives[0], ErrorCode.REFERENCE_LIMIT, 0x20, n.t, "test")
    (e,) = n.emcy(1)
    assert e.error_code == ErrorCode.REFERENCE_LIMIT and e.error_register == 0x21  # generic bit 0 too
    assert n.read(1, 0x1001, fmt="<B") == 0x21
    assert n.read(1, 0x1003, 0, "<B") == 1 and n.read(1, 0x1003, 1, "<I") & 0xFFFF == ErrorCode.REFERENCE_LIMIT
    assert n.sdo(1, sdo.InitiateUpload(0x1003, 2)) == sdo.Abort(0x1003, 2, A.NO_DATA)
    n.sync()
    n.rpdo1(C.FAULT_RESET)
    n.sync()
    assert n.state() is PowerState.SWITCH_ON_DISABLED
    assert n.emcy(1)[-1] == Emcy(1, ErrorCode.NO_ERROR, 0, bytes(5))
    assert n.read(1, 0x1001, fmt="<B") == 0
    n.ok(1, 0x1003, 0, 0, "<B")  # clear the history
    assert n.read(1, 0x1003, 0, "<B") == 0


def test_every_error_sets_the_generic_bit() -> None:
    n = Node()
    n.nmt(NmtCommand.START)
    n.sim.handle(0x080, b"\x01\x02\x03", n.t)  # a malformed SYNC: a communication error
    (e, *_) = n.emcy(1)
    assert e.error_register & 0x01 and e.error_register & 0x10


def test_heartbeat_back_resets_the_error() -> None:
    n = Node()
    n.ok(1, 0x1016, 1, 0x7F << 16 | 50, "<I")
    n.nmt(NmtCommand.START)
    n.sim.handle(0x77F, bytes([NmtState.OPERATIONAL]), n.t)
    n.tick(0.08)
    assert [e.error_code for e in n.emcy(1)] == [ErrorCode.HEARTBEAT]
    n.sim.handle(0x77F, bytes([NmtState.OPERATIONAL]), n.t)
    assert n.emcy(1)[-1].error_code == ErrorCode.NO_ERROR and n.read(1, 0x1001, fmt="<B") == 0


# ---------------------------------------------------------------------------- NMT

@pytest.mark.parametrize("data", [b"\x99\x00", b"\x01", b"\x01\x00\x00", b"\x81\x80", b""])
def test_a_malformed_or_unknown_nmt_command_is_ignored_silently(data: bytes) -> None:
    n = Node()
    n.sent.clear()
    n.sim.handle(0x000, data, n.t)
    assert n.sent == [] and [d.nmt for d in n.sim.drives] == [NmtState.PRE_OPERATIONAL] * 2


def test_stopped_sends_nothing_but_the_heartbeat() -> None:
    n = Node()
    got = n.sdo(1, sdo.InitiateUpload(0x1008, 0))  # the device name: a segmented upload begins
    assert isinstance(got, sdo.UploadResponse) and not got.expedited
    n.nmt(NmtCommand.STOP)
    n.sent.clear()
    n.sim.fault(n.sim.drives[0], ErrorCode.GENERIC, 0x01, n.t, "in stopped")
    n.sim.handle(0x080, b"\x01\x02\x03", n.t)
    for _ in range(30):
        n.tick(0.1)  # well past the SDO server's timeout
    assert n.sent and {cob for cob, _, _ in n.sent} == {0x701, 0x702}
    assert all(data == bytes([NmtState.STOPPED]) for _, data, _ in n.sent)


def test_consumer_heartbeat_is_watched_in_pre_operational() -> None:
    n = Node()
    n.ok(1, 0x1016, 1, 0x7F << 16 | 50, "<I")
    n.sim.handle(0x77F, bytes([NmtState.PRE_OPERATIONAL]), n.t)
    n.tick(0.08)
    assert [e.error_code for e in n.emcy(1)] == [ErrorCode.HEARTBEAT]


def test_a_heartbeat_goes_out_at_once_on_an_nmt_state_change() -> None:
    n = Node()
    n.tick(0.042)
    n.sent.clear()
    n.nmt(NmtCommand.START)
    assert [(cob, data, t) for cob, data, t in n.sent] == [(0x701, b"\x05", 0.042), (0x702, b"\x05", 0.042)]
    hb = n.sim.drives[0].comm.heartbeat_s
    n.tick(hb - 0.001)
    assert len(n.frames(0x701)) == 1  # the timer restarted at the change
    n.tick(0.001)
    assert len(n.frames(0x701)) == 2


# ---------------------------------------------------------------------------- 0x1005, 0x1014, 0x1019

def test_emcy_cob_id_rules_and_valid_bit() -> None:
    n = Node()
    assert n.write(1, 0x1014, 0, 0x0F1, "<I") == sdo.Abort(0x1014, 0, A.VALUE_RANGE)  # valid: no new CAN-ID
    assert n.write(1, 0x1014, 0, 0x081 | 1 << 20, "<I") == sdo.Abort(0x1014, 0, A.VALUE_RANGE)
    assert n.write(1, 0x1014, 0, 0x701, "<I") == sdo.Abort(0x1014, 0, A.VALUE_RANGE)  # restricted
    n.ok(1, 0x1014, 0, 0x081 | PDO_NOT_VALID, "<I")  # bit 31: no EMCY producer
    n.ok(1, 0x1014, 0, 0x0F1 | PDO_NOT_VALID, "<I")
    n.nmt(NmtCommand.START)
    n.sim.fault(n.sim.drives[0], ErrorCode.GENERIC, 0x01, n.t, "test")
    assert not [f for f in n.sent if f[0] in (0x81, 0xF1)]
    n.ok(1, 0x1014, 0, 0x0F1, "<I")
    n.sim.fault(n.sim.drives[1], ErrorCode.GENERIC, 0x01, n.t, "test")
    n.sim.handle(0x080, b"\x01\x02\x03", n.t + 0.02)
    assert [f[0] for f in n.sent if f[0] in (0x81, 0xF1)] == [0xF1]


def test_sync_cob_id_and_counter_overflow_rules() -> None:
    n = Node()
    assert n.write(1, 0x1005, 0, 0x080 | 1 << 30, "<I") == sdo.Abort(0x1005, 0, A.VALUE_RANGE)  # no producer
    assert n.write(1, 0x1005, 0, 0x701, "<I") == sdo.Abort(0x1005, 0, A.VALUE_RANGE)
    n.ok(1, 0x1006, 0, 1000, "<I")
    assert n.write(1, 0x1019, 0, 0, "<B") == sdo.Abort(0x1019, 0, A.DEVICE_STATE)  # 0x1006 != 0
    n.ok(1, 0x1006, 0, 0, "<I")
    assert n.write(1, 0x1019, 0, 1, "<B") == sdo.Abort(0x1019, 0, A.VALUE_RANGE)
    n.ok(1, 0x1019, 0, 16, "<B")
    n.ok(1, 0x1019, 0, 0, "<B")
