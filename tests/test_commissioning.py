"""The master's commissioning step machine, against our SDO server (in-process, bus time)
and against python-canopen's LocalNode (a drive canarm did not write)."""

from __future__ import annotations

import struct
import threading
import time
from pathlib import Path

import can
import canopen
import pytest

from controller.commissioning import Commissioner, CommissioningError, DrivePlan, Expect, PdoConfig
from controller.sdo_client import SdoTransfer, SdoTransferError
from firmware_sim.objects import DriveObjects
from firmware_sim.sdo_server import SdoServer
from protocol import sdo as ps
from protocol.eds import EDS_PATH
from protocol.od import DEVICE_TYPE, PRODUCT_CODE, VENDOR_ID, DriveDefaults, build_dictionary
from protocol.sdo import SdoAbortCode

NODE = 3
DATA = Path(__file__).with_name("data")

RPDO1 = PdoConfig(1, ((0x6040, 0, 16), (0x6060, 0, 8), (0x6071, 0, 16)), transmission=1, event_timer_ms=8)
TPDO1 = PdoConfig(1, ((0x6041, 0, 16), (0x6064, 0, 32)), transmission=1)
TPDO2 = PdoConfig(2, ((0x606C, 0, 32), (0x6077, 0, 16)), transmission=10)


def _plan(od=None, **kw) -> DrivePlan:
    args = dict(node=NODE, od=od or build_dictionary(NODE), eds_name="canarm-drive.eds",
                expect=Expect(DEVICE_TYPE, VENDOR_ID, PRODUCT_CODE), rpdo=(RPDO1,), tpdo=(TPDO1, TPDO2),
                heartbeat_producer_ms=20, heartbeat_consumer=(127, 150), sync_period_us=2000,
                sdo=((0x6072, 0, 2500),))
    args.update(kw)
    return DrivePlan(**args)  # type: ignore[arg-type]


def _drive(defaults: DriveDefaults = DriveDefaults(), od=None) -> tuple[DriveObjects, SdoServer]:
    objects = DriveObjects(od or build_dictionary(NODE, defaults))

    def follow(index: int, sub: int) -> None:  # what the drive does within a cycle
        if index == 0x6060:
            objects.values[(0x6061, 0)] = objects.values[(0x6060, 0)]

    objects.on_write = follow
    return objects, SdoServer(objects)


def _run(c: Commissioner, server: SdoServer | None, period_s: float = 0.001, cycles: int = 2000) -> None:
    """Lockstep: each cycle the drive answers what was sent in the previous one."""
    t = 0.0
    out = c.start(t)
    for _ in range(cycles):
        if c.done:
            return
        t += period_s
        answers = [server.handle(req, t) for req in out] if server is not None else []
        out = []
        for a in answers:
            if a is not None:
                out += c.on_response(a, t)
        out += c.step(t)
    raise AssertionError("commissioning did not finish")


def test_commissions_our_drive_and_reads_back() -> None:
    objects, server = _drive(DriveDefaults(rated_torque_mNm=40_000, encoder_increments=4096))
    c = Commissioner(_plan())
    _run(c, server)
    assert c.found is not None and c.found.identity[:2] == (VENDOR_ID, PRODUCT_CODE)
    assert c.found.scaling.rated_torque_Nm == 40.0 and c.found.scaling.counts_per_rev == 4096
    assert objects.rpdo_maps()[0] == (0x60400010, 0x60600008, 0x60710010)
    assert objects.tpdo_maps()[:2] == [(0x60410010, 0x60640020), (0x606C0020, 0x60770010)]
    assert [objects.pdo_valid(0x1400 + k) for k in range(4)] == [True, False, False, False]
    assert [objects.pdo_valid(0x1800 + k) for k in range(4)] == [True, True, False, False]
    assert objects[(0x1801, 2)] == 10 and objects[(0x1400, 5)] == 8
    assert objects[(0x1016, 1)] == 127 << 16 | 150 and objects[(0x1017, 0)] == 20
    assert objects[(0x1006, 0)] == 2000 and objects[(0x6072, 0)] == 2500
    assert objects[(0x6060, 0)] == 10 and objects[(0x6061, 0)] == 10
    assert c.seconds is not None and c.seconds == pytest.approx(c.transfers * 0.001, abs=0.0015)
    names = {(i, s): n for i, s, n, _ in c.written}
    assert names[(0x1600, 1)] == "RPDO mapping parameter 1: Mapped object 1"


def test_is_deterministic() -> None:
    runs = []
    for _ in range(2):
        _, server = _drive()
        c = Commissioner(_plan())
        _run(c, server)
        runs.append((c.transfers, c.seconds, c.written))
    assert runs[0] == runs[1]


@pytest.mark.parametrize("expect, fragment", [
    (Expect(vendor_id=0x1234), "0x1018:01 Identity object: Vendor-ID (canarm-drive.eds) is 0x00000CA4, "
                               "expected 0x00001234"),
    (Expect(device_type=0x00020191), "0x1000:00 Device type"),
    (Expect(product_code=7), "0x1018:02"),
])
def test_wrong_drive_is_refused_in_one_line(expect: Expect, fragment: str) -> None:
    _, server = _drive()
    c = Commissioner(_plan(expect=expect))
    with pytest.raises(CommissioningError) as err:
        _run(c, server)
    assert str(err.value).startswith(f"node {NODE}: ") and fragment in str(err.value)
    assert "\n" not in str(err.value)


def test_drive_without_cst_is_refused() -> None:
    od = build_dictionary(NODE)
    od[0x6502].default = 1 << 7  # cyclic synchronous position only
    _, server = _drive(od=od)
    with pytest.raises(CommissioningError, match=r"0x6502:00 Supported drive modes .* no cyclic synchronous torque"):
        _run(Commissioner(_plan()), server)


def test_abort_names_object_code_and_meaning() -> None:
    _, server = _drive()
    c = Commissioner(_plan(sdo=((0x6072, 0, 0x7FFF), (0x1000, 0, 1))))
    with pytest.raises(CommissioningError) as err:
        _run(c, server)
    assert str(err.value) == ("node 3: 0x1000:00 Device type (canarm-drive.eds): abort 0x06010002 "
                              "(attempt to write a read only object)")


def test_timeout_retries_then_fails() -> None:
    c = Commissioner(_plan(), timeout_s=0.01, retries=2)
    sent: list[bytes] = []
    t = 0.0
    sent += c.start(t)
    with pytest.raises(CommissioningError) as err:
        for _ in range(100):
            t += 0.001
            sent += c.step(t)
    sent += c.flush()  # the client's own abort of the last attempt
    assert "0x1000:00 Device type" in str(err.value) and "3 attempts" in str(err.value)
    assert "0x05040000" in str(err.value)
    initiates = [s for s in sent if s[0] == 0x40]
    aborts = [ps.decode_request(s) for s in sent if s[0] == 0x80]
    assert len(initiates) == 3 and all(a.code == SdoAbortCode.TIMEOUT for a in aborts) and len(aborts) == 3


def test_mode_that_does_not_follow_times_out() -> None:
    objects, server = _drive()
    objects.on_write = None  # 0x6061 never follows
    with pytest.raises(CommissioningError, match=r"0x6061:00 .* is 0, not 10, 0.5 s after 0x6060 = 10"):
        _run(Commissioner(_plan()), server)


def test_client_transfers_against_server() -> None:
    _, server = _drive()
    tr = SdoTransfer(0x1008, 0)
    req: bytes | None = tr.first()
    while req is not None:
        req = tr.on_response(server.handle(req, 0.0))
    assert tr.value == b"canarm simulated CiA 402 drive"
    tr = SdoTransfer(0x6076, 0, struct.pack("<I", 1))
    assert tr.on_response(server.handle(tr.first(), 0.0)) is None and tr.done
    tr = SdoTransfer(0x6076, 0, bytes(9))  # segmented download, refused at the initiate
    with pytest.raises(SdoTransferError) as err:
        tr.on_response(server.handle(tr.first(), 0.0))
    assert err.value.code == SdoAbortCode.LENGTH_TOO_HIGH and err.value.by_server
    tr = SdoTransfer(0x1008, 0)
    tr.first()
    # an upload answered by a download response: the answer to another request, left alone
    assert tr.on_response(ps.encode_response(ps.DownloadResponse(0x1008, 0))) is None
    assert not tr.done and tr.strays == 1 and tr.abort_request is None
    with pytest.raises(SdoTransferError) as err:  # an unknown specifier breaks the transfer
        tr.on_response(bytes([0xE0]) + bytes(7))
    assert err.value.code == SdoAbortCode.COMMAND and tr.abort_request is not None


# ---------------------------------------------------------------------------- a drive canarm did not write

class LocalDrive:
    """python-canopen's LocalNode as a drive: its SDO server and dictionary, from a vendor EDS;
    0x6061 follows 0x6060 as the vendor's firmware would do it."""

    def __init__(self, channel: str, eds: Path, node: int = NODE) -> None:
        self.network = canopen.Network()
        self.network.connect(interface="virtual", channel=channel, receive_own_messages=False)
        self.node = canopen.LocalNode(node, str(eds))
        self.network.add_node(self.node)
        self.node.add_write_callback(self._on_write)

    def _on_write(self, index: int, subindex: int, od: object, data: bytes) -> None:
        if index == 0x6060:
            self.node.sdo[0x6061].raw = struct.unpack("<b", data)[0]

    def close(self) -> None:
        self.network.disconnect()


def _run_on_bus(c: Commissioner, channel: str) -> None:
    """Commissioning over a virtual bus with wall time, as `canarm control` runs it."""
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        t0 = time.monotonic()
        for req in c.start(0.0):
            bus.send(can.Message(arbitration_id=0x600 + NODE, data=req, is_extended_id=False))
        while not c.done:
            msg = bus.recv(0.005)
            t = time.monotonic() - t0
            out = []
            if msg is not None and msg.arbitration_id == 0x580 + NODE:
                out += c.on_response(msg.data, t)
            out += c.step(t)
            for req in out:
                bus.send(can.Message(arbitration_id=0x600 + NODE, data=req, is_extended_id=False))
            assert t < 30, "commissioning hangs"
    finally:
        bus.shutdown()


def test_commissions_python_canopen_local_node() -> None:
    eds = DATA / "acme-cst-drive.eds"
    drive = LocalDrive("commission-local", eds)
    try:
        od = canopen.import_od(str(eds), NODE)
        c = Commissioner(_plan(od=od, eds_name=eds.name, expect=Expect(0x00020192, 0x000A0C3E, 0x00000042),
                               rpdo=(PdoConfig(1, ((0x6040, 0, 16), (0x6071, 0, 16))),),
                               tpdo=(PdoConfig(1, ((0x6064, 0, 32), (0x606C, 0, 32))),
                                     PdoConfig(2, ((0x6041, 0, 16), (0x6077, 0, 16)), transmission=5)),
                               sdo=()), timeout_s=0.5)
        _run_on_bus(c, "commission-local")
        assert c.found is not None and c.found.rated_torque_mNm == 2_390
        final = {(index, sub): value for index, sub, _, value in c.written}  # the last write of each object
        assert len(final) > 15
        for (index, sub), value in final.items():
            var = drive.node.sdo[index] if isinstance(od[index], canopen.objectdictionary.ODVariable) \
                else drive.node.sdo[index][sub]
            assert var.raw == value, (hex(index), sub)
        assert final[(0x1A01, 0)] == 2 and final[(0x1801, 2)] == 5 and final[(0x1401, 1)] == 0x80000303
        assert drive.node.sdo[0x6061].raw == 10
    finally:
        drive.close()


def test_local_node_with_wrong_vendor_is_refused() -> None:
    eds = DATA / "acme-cst-drive.eds"
    drive = LocalDrive("commission-local-vendor", eds)
    try:
        od = canopen.import_od(str(eds), NODE)
        c = Commissioner(_plan(od=od, eds_name=eds.name, expect=Expect(vendor_id=VENDOR_ID)), timeout_s=0.5)
        with pytest.raises(CommissioningError) as err:
            _run_on_bus(c, "commission-local-vendor")
        assert str(err.value) == ("node 3: 0x1018:01 Identity: Vendor ID (acme-cst-drive.eds) is 0x000A0C3E, "
                                  "expected 0x00000CA4")
    finally:
        drive.close()


def test_canarm_eds_is_what_the_master_reads() -> None:
    od = canopen.import_od(str(EDS_PATH), NODE)
    _, server = _drive()
    c = Commissioner(_plan(od=od))
    _run(c, server)
    assert c.done


# ---------------------------------------------------------------------------- from a scenario

def _scenario(drives: dict, nodes: list[int], max_torque_Nm: float | None = None):
    from canarm import scenario as scn

    return scn.load({"bus": {"nodes": nodes}, "drives": drives, "master": {"node_id": 127, "heartbeat_ms": 20},
                     **({"drive": {"max_torque_Nm": max_torque_Nm}} if max_torque_Nm is not None else {})})


def test_configure_only_commissions_a_local_node() -> None:
    from canarm.commission.plans import configure_only, table

    eds = DATA / "acme-cst-drive.eds"
    drives = [LocalDrive("configure-only-local", eds, node) for node in (NODE, NODE + 1)]
    for d in drives:
        d.node.nmt.send_command(0x80)  # pre-operational, heartbeat every 0x1017 = 1000 ms
    bus = can.Bus(interface="virtual", channel="configure-only-local")
    heard = []
    drives[0].network.subscribe(0x77F, lambda cob, data, ts: heard.append(bytes(data)))
    try:
        s = _scenario({"default": {"eds": str(eds), "expect": {"vendor_id": 0x000A0C3E, "product_code": 0x42},
                                   "heartbeat_consumer_ms": 100,
                                   "tpdo": {1: {"mapping": [[0x6064, 0, 32], [0x606C, 0, 32]]},
                                            2: {"mapping": [[0x6041, 0, 16], [0x6077, 0, 16]],
                                                "transmission": 20}}}}, [NODE, NODE + 1])
        cs = configure_only(s, bus, boot_timeout_s=5.0)
        text = table(cs)
    finally:
        bus.shutdown()
        for d in drives:
            d.close()
    drive = drives[0]
    assert cs[0].found is not None and cs[0].found.rated_torque_mNm == 2390
    assert drive.node.sdo[0x1016][1].raw == 127 << 16 | 100
    assert drive.node.sdo[0x1400][1].raw == 0x200 + NODE and drive.node.sdo[0x1801][2].raw == 20
    assert drives[1].node.sdo[0x1400][1].raw == 0x200 + NODE + 1
    assert drive.node.sdo[0x1600][0].raw == 2 and drive.node.sdo[0x1006].raw == 1000
    assert drive.node.sdo[0x6061].raw == 10
    assert heard and heard[0] == bytes([0x7F])  # the master's own heartbeat, pre-operational
    assert f"node {NODE} (acme-cst-drive.eds)" in text and "rated torque 2390 mNm" in text
    assert "0x1A01:00 Transmit PDO 2 Mapping: Number of mapped objects" in text


def test_default_plan_is_todays_wire() -> None:
    from canarm.commission.plans import plans

    p = plans(_scenario({}, [1, 2]))
    assert [x.node for x in p] == [1, 2] and p[0].eds_name == "canarm-drive.eds"
    assert p[0].rpdo == (PdoConfig(1, ((0x6040, 0, 16), (0x6071, 0, 16)), 1, 10),)
    assert [(t.number, t.transmission) for t in p[0].tpdo] == [(1, 1), (2, 20)]
    assert p[0].tpdo[1].mapping == ((0x6041, 0, 16), (0x6077, 0, 16), (0x603F, 0, 16), (0x6061, 0, 8))
    assert p[0].heartbeat_producer_ms == 100 and p[0].sync_period_us == 1000 and p[0].heartbeat_consumer is None
    p = plans(_scenario({"default": {"heartbeat_consumer_ms": 200, "expect": {"product_code": 7}},
                         2: {"expect": {"vendor_id": 5}}}, [1, 2]))
    assert p[0].heartbeat_consumer == (127, 200) and p[1].heartbeat_consumer == (127, 200)  # merged key by key
    assert p[0].expect == Expect(product_code=7) and p[1].expect == Expect(vendor_id=5, product_code=7)


@pytest.mark.parametrize("drives, message", [
    ({3: {}}, "drives key: expected 'default' or a node id of bus.nodes [1, 2], got '3'"),
    ({"default": {"tpdo": {1: {"mapping": [[0x6041, 0, 16]]}}}},
     "drives.default.tpdo: expected a mapping that carries 0x6064 position actual value for node 1"),
    ({"default": {"rpdo": {1: {"mapping": [[0x6041, 0, 16], [0x6071, 0, 16]]}}}},
     "drives.default.rpdo.1.mapping: 0x6041:0 (Statusword) is not writable in canarm-drive.eds "
     "(abort 0x06040041 on a drive)"),
    ({"default": {"tpdo": {2: {"mapping": [[0x6041, 0, 16]], "transmission": 250}}}},
     "drives.default.tpdo.2.transmission: expected 0..240 (synchronous) or 254/255 (event-driven), got 250"),
    ({"default": {"eds": "/no/such.eds"}}, "drives.eds: cannot read '/no/such.eds'"),
    ({"default": {"mode": 8}}, "drives.default.mode"),
    ({"default": {"expect": {"vendor": 1}}}, "drives.default.expect.vendor"),
])
def test_bad_drives_section_is_one_line(drives: dict, message: str) -> None:
    from canarm import scenario as scn

    with pytest.raises(scn.ScenarioError) as err:
        _scenario(drives, [1, 2])
    assert message in str(err.value) and "\n" not in str(err.value)


def test_master_node_id_must_be_free() -> None:
    from canarm import scenario as scn

    with pytest.raises(scn.ScenarioError, match=r"master.node_id: expected a node id no drive uses"):
        scn.load({"master": {"node_id": 2}})


# ---------------------------------------------------------------------------- sparse vendor EDS files

MINIMAL = DATA / "minimal-cst-drive.eds"  # no 0x6072, 0x1006, 0x1016, 0x1019, RPDO deadline, 0x1018:2-4
GEARED = DATA / "geared-rpm-drive.eds"  # gear 101:1, rpm, polarity 0xC0, home offset; no 0x6502, no 0x6072
IO_MODULE = DATA / "io-module.eds"  # CiA 401: not a drive
MINIMAL_TPDOS = {1: {"mapping": [[0x6064, 0, 32], [0x606C, 0, 32]]},
                 2: {"mapping": [[0x6041, 0, 16], [0x6061, 0, 8]], "transmission": 20}}


def _configure_local(channel: str, eds: Path, drives: dict, nodes: tuple[int, ...] = (NODE, NODE + 1),
                     max_torque_Nm: float | None = None) -> tuple[list, list, str]:
    from canarm.commission.plans import configure_only, table

    local = [LocalDrive(channel, eds, node) for node in nodes]
    for d in local:
        d.node.nmt.send_command(0x80)
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        # a generous SDO timeout: python-canopen's server answers from a thread of a busy host
        cs = configure_only(_scenario({"default": {"eds": str(eds), "sdo_timeout_ms": 2000, **drives}}, list(nodes),
                                      max_torque_Nm), bus, boot_timeout_s=5.0)
        return cs, local, table(cs)
    finally:
        bus.shutdown()
        for d in local:
            d.close()


def _reads_back(c: Commissioner, drive: LocalDrive) -> dict:
    final = {(index, sub): value for index, sub, _, value in c.written}
    od = drive.node.object_dictionary
    for (index, sub), value in final.items():
        var = drive.node.sdo[index] if isinstance(od[index], canopen.objectdictionary.ODVariable) \
            else drive.node.sdo[index][sub]
        assert var.raw == value, (hex(index), sub, var.raw, value)
    return final


def test_minimal_vendor_eds_commissions_and_names_what_it_skips() -> None:
    # 0x6076 = 1.27 Nm and no 0x6072: the master's limit must fit the i16 per mille (41.6 Nm at most)
    cs, local, text = _configure_local("minimal-local", MINIMAL, {"tpdo": MINIMAL_TPDOS}, max_torque_Nm=40.0)
    c = cs[0]
    assert c.done and c.found is not None
    final = _reads_back(c, local[0])
    assert final[(0x1400, 1)] == 0x200 + NODE and final[(0x1A01, 0)] == 2 and final[(0x1801, 2)] == 20
    assert not {0x1006, 0x1016, 0x1019, 0x6072} & {index for index, _ in final}
    assert (0x1400, 5) not in final
    assert local[0].node.sdo[0x6061].raw == 10
    assert c.found.identity == (0x00000B0B, None, None, None) and c.found.max_torque_permille is None
    assert c.found.max_torque_Nm == 40.0 and c.found.scaling.counts_per_rev == 0x20000
    assert c.found.velocity_unit == 0x00B50300  # no 0x60A9: increments per second
    for line in ("absent: 0x6072, the torque limit is the scenario's drive.max_torque_Nm (40 Nm)",
                 "torque limit in force 40 Nm (the master's drive.max_torque_Nm)",
                 "absent: 0x1006, SYNC monitoring is not configured",
                 "absent: 0x1016, the drive does not watch the master's heartbeat",
                 "absent: 0x1400:05, the RPDO1 deadline (event timer) is not configured",
                 "absent: 0x1019, the drive cannot be told what SYNC carries (canarm's has a counter; "
                 "master.sync_counter: false sends none)",
                 "absent: 0x1018:02, the product code is not checked",
                 "absent: 0x6091, gear 1:1", "absent: 0x60A9, velocity taken in increments/s"):
        assert line in text, line
    assert "vendor 0x00000B0B, product absent" in text


def test_factor_group_drive_commissions_and_its_units_are_read() -> None:
    cs, local, text = _configure_local("geared-local", GEARED, {"tpdo": {
        1: {"mapping": [[0x6064, 0, 32], [0x606C, 0, 32]]},
        2: {"mapping": [[0x6041, 0, 16], [0x6077, 0, 16]], "transmission": 20}},
        "heartbeat_consumer_ms": 300}, max_torque_Nm=20.0)  # 0x6076 = 0.64 Nm: 20.97 Nm fit the wire
    c = cs[0]
    final = _reads_back(c, local[0])
    assert final[(0x1019, 0)] == 240 and final[(0x1006, 0)] == 1000 and final[(0x1400, 5)] == 10
    assert [w[:2] for w in c.written].index((0x1019, 0)) < [w[:2] for w in c.written].index((0x1006, 0)) + 2
    assert final[(0x1016, 1)] == 127 << 16 | 300
    f = c.found
    assert f is not None and f.supported_modes is None and local[0].node.sdo[0x6061].raw == 10
    assert (f.gear, f.polarity, f.zero_counts, f.velocity_unit) == ((101, 1), 0xC0, -52000, 0x00B44700)
    sc = f.scaling
    # 4096 increments per motor revolution, 101 motor revolutions per joint revolution, negated
    assert sc.counts_to_rad(-52000 - 4096 * 101) == pytest.approx(2 * 3.141592653589793, rel=1e-12)
    assert sc.velocity_to_radps(-60) == pytest.approx(2 * 3.141592653589793 / 101, rel=1e-12)  # 60 rpm, negated
    assert "absent: 0x6502, CST is checked by writing 0x6060 = 10 and reading 0x6061" in text
    assert "gear 101:1, polarity 0xC0, zero -52000 inc, velocity unit 0x00B44700 (rpm)" in text


def test_a_drive_that_does_not_take_cst_without_0x6502_is_refused() -> None:
    eds = GEARED
    drive = LocalDrive("geared-no-cst", eds)
    drive._on_write = lambda *a: None  # type: ignore[method-assign]  # 0x6061 stays 0: no CST
    drive.node._write_callbacks.clear()
    od = canopen.import_od(str(eds), NODE)
    try:
        c = Commissioner(_plan(od=od, eds_name=eds.name, expect=Expect(), rpdo=(), tpdo=(), heartbeat_consumer=None,
                               sdo=(), mode_timeout_s=0.2), timeout_s=0.5)
        with pytest.raises(CommissioningError, match=r"^node 3: 0x6061:00 Modes of Operation Display \(geared-rpm-drive"
                                                     r"\.eds\) is 0, not 10, 0.2 s after 0x6060 = 10$"):
            _run_on_bus(c, "geared-no-cst")
    finally:
        drive.close()


def test_explicit_ask_the_drive_cannot_do_is_one_line_exit_2(capsys: pytest.CaptureFixture[str],
                                                             tmp_path: Path) -> None:
    import yaml

    from canarm import scenario as scn
    from canarm.cli import main

    with pytest.raises(scn.ScenarioError) as err:
        _scenario({"default": {"eds": str(MINIMAL), "tpdo": MINIMAL_TPDOS, "heartbeat_consumer_ms": 300}}, [NODE, NODE + 1])
    assert str(err.value) == ("drives.default.heartbeat_consumer_ms: minimal-cst-drive.eds has no 0x1016:01 "
                              "(consumer heartbeat): this drive cannot watch the master's heartbeat")
    with pytest.raises(scn.ScenarioError, match=r"drives.default.rpdo_deadline_ms: minimal-cst-drive.eds has no "
                                                r"0x1400:05"):
        _scenario({"default": {"eds": str(MINIMAL), "tpdo": MINIMAL_TPDOS, "rpdo_deadline_ms": 20}}, [NODE, NODE + 1])
    with pytest.raises(scn.ScenarioError, match=r"drives.default.sync_period_us: minimal-cst-drive.eds has no 0x1006"):
        _scenario({"default": {"eds": str(MINIMAL), "tpdo": MINIMAL_TPDOS, "sync_period_us": 1000}}, [NODE, NODE + 1])
    path = tmp_path / "minimal.yaml"
    path.write_text(yaml.safe_dump({"name": "minimal", "bus": {"nodes": [NODE, NODE + 1]}, "drives": {"default": {
        "eds": str(MINIMAL), "tpdo": MINIMAL_TPDOS, "heartbeat_consumer_ms": 300}}}))
    code = main(["dbc", str(path)])
    err_text = capsys.readouterr().err
    assert code == 2 and err_text.count("\n") == 1 and "0x1016" in err_text


def test_a_device_that_is_not_a_drive_is_refused_naming_0x1000() -> None:
    from canarm import scenario as scn

    with pytest.raises(scn.ScenarioError) as err:
        _scenario({"default": {"eds": str(IO_MODULE)}}, [NODE, NODE + 1])
    assert str(err.value) == ("drives.default.eds: io-module.eds describes no drive: 0x1000 Device type is "
                              "0x000F0191, device profile 401, not CiA 402")
    # the device itself says so too, whatever EDS the master was given
    drive = LocalDrive("io-module", IO_MODULE)
    try:
        c = Commissioner(_plan(od=canopen.import_od(str(MINIMAL), NODE), eds_name="minimal-cst-drive.eds",
                               expect=Expect(), sdo=()), timeout_s=0.5)
        with pytest.raises(CommissioningError) as err2:
            _run_on_bus(c, "io-module")
        assert str(err2.value) == ("node 3: 0x1000:00 Device Type (minimal-cst-drive.eds) is 0x000F0191: device "
                                   "profile 401, not CiA 402; canarm drives CiA 402 drives only")
    finally:
        drive.close()


class _Server:
    """Our SDO server, with the answer to one object replaced."""

    def __init__(self, index: int, sub: int, answer: bytes) -> None:
        self.server = _drive()[1]
        self.index, self.sub, self.answer = index, sub, answer

    def handle(self, req: bytes, t: float) -> bytes | None:
        if req[0] == 0x40 and struct.unpack_from("<HB", req, 1) == (self.index, self.sub):
            return self.answer
        return self.server.handle(req, t)


def test_optional_identity_and_scaling_objects_the_drive_lacks_are_skipped() -> None:
    for index, sub in ((0x1018, 2), (0x1018, 4), (0x608F, 1), (0x6072, 0)):
        server = _Server(index, sub, ps.encode_response(ps.Abort(index, sub, SdoAbortCode.NO_SUBINDEX if sub
                                                                 else SdoAbortCode.NO_OBJECT)))
        c = Commissioner(_plan(expect=Expect(DEVICE_TYPE, VENDOR_ID), sdo=()))
        _run(c, server)  # type: ignore[arg-type]
        assert c.done, (hex(index), sub)
        assert any(line.startswith(f"absent: 0x{index:04X}") and "the drive answered: no such object" in line
                   for line in c.skipped)
    assert c.found is not None and c.found.max_torque_Nm == 300.0  # the scenario's, without 0x6072


@pytest.mark.parametrize("answer, fragment", [
    (bytes([0x4F, 0x18, 0x10, 0x02, 0x07, 0, 0, 0]), "0x1018:02 Identity object: Product code (canarm-drive.eds): "
                                                     "1 bytes do not fit its type"),
    (bytes([0x43, 0x8F, 0x60, 0x01, 0, 0, 0, 0]), "0x608F:01"),  # 0 increments
    (bytes([0x80, 0x18, 0x10, 0x03, 0x00, 0x00, 0x00, 0x08]), "0x1018:03 Identity object: Revision number "
                                                              "(canarm-drive.eds): abort 0x08000000"),
])
def test_an_unexpected_answer_is_one_line_naming_the_object(answer: bytes, fragment: str) -> None:
    index, sub = struct.unpack_from("<HB", answer, 1)
    c = Commissioner(_plan(expect=Expect(), sdo=()))
    with pytest.raises(CommissioningError) as err:
        _run(c, _Server(index, sub, answer))  # type: ignore[arg-type]
    assert fragment in str(err.value) and "\n" not in str(err.value)


def test_an_unknown_velocity_unit_is_one_line(tmp_path: Path) -> None:
    from canarm import scenario as scn

    eds = tmp_path / "mm-per-s.eds"  # a linear axis: mm/s, which canarm cannot turn into a joint velocity
    eds.write_text(GEARED.read_text().replace("DefaultValue=0x00B44700", "DefaultValue=0xFD010300"))
    with pytest.raises(scn.ScenarioError) as err:
        _scenario({"default": {"eds": str(eds), "tpdo": {1: {"mapping": [[0x6064, 0, 32], [0x606C, 0, 32]]},
                                                         2: {"mapping": [[0x6041, 0, 16]], "transmission": 20}}}},
                  [NODE, NODE + 1])
    assert str(err.value) == ("drives.default.eds: mm-per-s.eds's 0x60A9 SI unit velocity 0xFD010300 is a unit canarm "
                              "cannot convert (it knows 0xFA100300 1e-6 rad/s, 0x00B50300 increments/s, 0x00B44700 rpm)")
    # the drive itself answering such a unit (whatever its EDS says) stops commissioning in one line
    objects, server = _drive()
    objects.values[(0x60A9, 0)] = 0xFD010300
    with pytest.raises(CommissioningError) as err2:
        _run(Commissioner(_plan(sdo=())), server)
    assert str(err2.value).startswith("node 3: 0x60A9:00 SI unit velocity (canarm-drive.eds) is 0xFD010300: a velocity "
                                      "unit canarm cannot convert")
