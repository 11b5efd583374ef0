"""The simulated drive behaves by its dictionary: what an SDO write changes in the cycle."""

from __future__ import annotations

import struct

from canarm.run.setup import build
from canarm.scenario import load
from protocol import sdo
from protocol.cia402 import ControlCommand, ErrorCode, PowerState
from protocol.emcy import decode_emcy
from protocol.nmt import Nmt, NmtCommand, encode_nmt
from protocol.pdo_default import Rpdo1, encode_rpdo1
from protocol.sync import encode_sync
from tests.drive_harness import commission

PERIOD = 0.001


class Drives:
    def __init__(self, *overrides: str) -> None:
        self.sim = build(load("paper", list(overrides))).simulator()
        self.sent: list[tuple[int, bytes, float]] = []
        self.sim.send = lambda cob, data, t: self.sent.append((cob, bytes(data), t))
        self.t = 0.0
        self.sim.start(0.0)
        commission(self.sim, mode=False)  # what canarm's master writes (0x6060 is up to each test)

    def write(self, node: int, index: int, sub: int, data: bytes) -> sdo.SdoResponse:
        self.sent.clear()
        self.sim.handle(0x600 + node, sdo.encode_request(sdo.InitiateDownload(index, sub, True, len(data), data)),
                        self.t)
        (cob, raw, _), = [f for f in self.sent if f[0] == 0x580 + node]
        return sdo.decode_response(raw)

    def cycle(self, cw: int | None = ControlCommand.ENABLE_OPERATION, torque: int = 0, tick_every: int = 1) -> None:
        if cw is not None:
            for d in self.sim.drives:
                self.sim.handle(0x200 + d.node, encode_rpdo1(Rpdo1(d.node, cw, torque)), self.t)
        self.t += PERIOD
        self.sim.handle(0x080, encode_sync(1), self.t)
        self.sim.tick(self.t)

    def enable(self, torque: int = 0) -> None:
        self.sim.handle(0x000, encode_nmt(Nmt(NmtCommand.START, 0)), self.t)
        for cw in (ControlCommand.SHUTDOWN, ControlCommand.ENABLE_OPERATION):  # 2, then 3 + 4 at once
            self.cycle(cw)
        assert self.sim.states == [PowerState.OPERATION_ENABLED] * 2
        self.cycle(ControlCommand.ENABLE_OPERATION, torque)


def test_torque_only_in_cyclic_synchronous_torque() -> None:
    d = Drives()
    d.enable(500)
    assert [x.active_torque_raw for x in d.sim.drives] == [0, 0]  # power-on 0x6060 = 0: no mode
    assert isinstance(d.write(1, 0x6060, 0, bytes([10])), sdo.DownloadResponse)
    assert d.sim.drives[0].mode == 10  # 0x6061 follows at once
    d.cycle(torque=500)
    assert [x.active_torque_raw for x in d.sim.drives] == [500, 0]
    assert d.write(2, 0x6060, 0, bytes([8])) == sdo.Abort(0x6060, 0, sdo.SdoAbortCode.VALUE_RANGE)
    d.write(1, 0x6060, 0, bytes([0]))
    d.cycle(torque=500)
    assert d.sim.drives[0].active_torque_raw == 0 and d.sim.states[0] is PowerState.OPERATION_ENABLED


def test_event_driven_tpdo_by_sdo() -> None:
    d = Drives()
    for sub, data in ((1, struct.pack("<I", 0x80000282)), (2, bytes([254])), (5, struct.pack("<H", 5)),
                      (1, struct.pack("<I", 0x282))):
        assert isinstance(d.write(2, 0x1801, sub, data), sdo.DownloadResponse)
    d.enable()
    d.sent.clear()
    for _ in range(20):
        d.cycle()
    times = [round(t * 1e3) for cob, _, t in d.sent if cob == 0x282]
    tpdo1 = [t for cob, _, t in d.sent if cob == 0x182]
    assert len(tpdo1) == 20  # TPDO1 still every SYNC
    # node 2's TPDO2 on its 5 ms event timer (and on a change of its data: the torque moved)
    assert times and all(b - a <= 5 for a, b in zip(times, times[1:]))
    assert len(times) < 20


def test_rpdo_deadline_from_0x1400_and_sync_loss_from_0x1006() -> None:
    d = Drives()
    d.write(1, 0x1400, 5, struct.pack("<H", 3))  # 3 ms deadline on node 1
    d.write(2, 0x1006, 0, struct.pack("<I", 4000))  # node 2 expects SYNC every 4 ms: loss after 6 ms
    d.write(2, 0x1400, 5, struct.pack("<H", 0))  # ... and watches no RPDO deadline
    for x in d.sim.drives:
        d.write(x.node, 0x6060, 0, bytes([10]))
    d.enable()
    d.sent.clear()
    for _ in range(4):
        d.cycle(None)  # SYNC, no RPDO
    emcy = [decode_emcy(cob - 0x80, data).error_code for cob, data, _ in d.sent if 0x81 <= cob <= 0x82]
    assert emcy == [ErrorCode.RPDO_TIMEOUT] and d.sim.states == [PowerState.FAULT, PowerState.OPERATION_ENABLED]
    d.sent.clear()
    d.t += 0.007  # no SYNC for 7 ms
    d.sim.tick(d.t)
    assert d.sim.states[1] is PowerState.FAULT
    assert [decode_emcy(2, data).error_code for cob, data, _ in d.sent if cob == 0x82] == [ErrorCode.SYNC_CONTROLLER]


def test_master_heartbeat_lost_is_the_0x6007_reaction() -> None:
    d = Drives()
    d.write(1, 0x1016, 1, struct.pack("<I", 127 << 16 | 50))  # node 1 watches node 127, 50 ms
    d.write(1, 0x6007, 0, struct.pack("<h", 3))  # ... and quick-stops when it is lost
    d.write(2, 0x1016, 1, struct.pack("<I", 127 << 16 | 50))  # node 2 faults (0x6007 = 1, default)
    for x in d.sim.drives:
        d.write(x.node, 0x6060, 0, bytes([10]))
    d.enable(300)
    d.sim.handle(0x77F, bytes([0x05]), d.t)  # the master's first heartbeat arms the consumers
    for _ in range(40):
        d.cycle(torque=300)
    assert d.sim.states == [PowerState.OPERATION_ENABLED] * 2  # 40 ms: still inside 50 ms
    d.sent.clear()
    for _ in range(20):
        d.cycle(torque=300)
    assert d.sim.states[0] in (PowerState.QUICK_STOP_ACTIVE, PowerState.SWITCH_ON_DISABLED)
    assert d.sim.states[1] is PowerState.FAULT
    kinds = [e["kind"] for e in d.sim.events if e["kind"] in ("heartbeat_lost", "abort_connection", "drive_fault")]
    assert kinds.count("heartbeat_lost") == 2 and "abort_connection" in kinds and "drive_fault" in kinds
    codes = [decode_emcy(1, data).error_code for cob, data, _ in d.sent if cob == 0x81]
    assert codes == [ErrorCode.HEARTBEAT]


def test_scaling_follows_0x6076_and_0x608f() -> None:
    d = Drives()
    d.write(1, 0x6076, 0, struct.pack("<I", 50_000))
    d.write(1, 0x608F, 1, struct.pack("<I", 4096))
    d.write(1, 0x6072, 0, struct.pack("<H", 1000))
    x = d.sim.drives[0]
    assert x.scaling.rated_torque_Nm == 50.0 and x.scaling.counts_per_rev == 4096
    d.write(1, 0x6060, 0, bytes([10]))
    d.enable(5000)
    assert x.active_torque_raw == 1000 and x.active_torque_Nm == 50.0  # saturated at 0x6072 = 100 %
    assert d.write(1, 0x6076, 0, struct.pack("<I", 1)) == sdo.Abort(0x6076, 0, sdo.SdoAbortCode.DEVICE_STATE)
