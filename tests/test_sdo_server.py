"""The drive's SDO server against python-canopen's own SDO client, and its abort codes.

python-canopen (an independent implementation) is the other side: a ``canopen.Network`` on
a python-can ``virtual`` bus, our server answering from a pump thread on a second ``virtual``
Bus of the same channel.  Then the abort codes exactly, request by request, and a fuzz run:
nothing a client sends raises out of the server.
"""

from __future__ import annotations

import struct
import threading
from collections.abc import Iterator

import can
import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError
from hypothesis import given
from hypothesis import strategies as st

from firmware_sim.objects import DriveObjects
from firmware_sim.sdo_server import SdoServer
from protocol import sdo as ps
from protocol.od import (
    DEVICE_NAME, DEVICE_TYPE, PRODUCT_CODE, REVISION, VENDOR_ID, DriveDefaults, build_dictionary, map_entry,
)
from protocol.sdo import SdoAbortCode as A

NODE = 5


class Pump:
    """Our server on its own virtual Bus, answering every request to node NODE."""

    def __init__(self, channel: str, server: SdoServer) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.server = server
        self.stop = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            while not self.stop.is_set():
                msg = self.bus.recv(0.01)
                if msg is None or msg.arbitration_id != ps.SDO_RX_BASE + NODE:
                    continue
                out = self.server.handle(msg.data, msg.timestamp)
                if out is not None:
                    self.bus.send(can.Message(arbitration_id=ps.SDO_TX_BASE + NODE, data=out,
                                              is_extended_id=False))
        except BaseException as exc:  # stored and re-raised by the test, never swallowed
            self.error = exc

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.bus.shutdown()
        if self.error is not None:
            raise self.error


@pytest.fixture
def objects() -> DriveObjects:
    return DriveObjects(build_dictionary(NODE, DriveDefaults(rated_torque_mNm=42_000, heartbeat_ms=50)))


@pytest.fixture
def remote(objects: DriveObjects, request: pytest.FixtureRequest) -> Iterator[canopen.RemoteNode]:
    channel = f"sdo-{request.node.name}"
    pump = Pump(channel, SdoServer(objects))
    network = canopen.Network()
    network.connect(interface="virtual", channel=channel)
    try:
        node = canopen.RemoteNode(NODE, build_dictionary(NODE))
        network.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = 1.0
        yield node
    finally:
        network.disconnect()
        pump.close()


def test_uploads_with_python_canopen(remote: canopen.RemoteNode) -> None:
    sdo = remote.sdo
    assert sdo[0x1000].raw == DEVICE_TYPE
    assert DEVICE_TYPE & 0xFFFF == 402
    assert [sdo[0x1018][i].raw for i in (1, 2, 3, 4)] == [VENDOR_ID, PRODUCT_CODE, REVISION, NODE]
    assert sdo[0x1008].raw == DEVICE_NAME and len(DEVICE_NAME) > 4  # segmented upload
    assert sdo[0x6076].raw == 42_000  # the deployment's power-on default
    assert sdo[0x1017].raw == 50
    assert sdo[0x1014].raw == 0x80 + NODE
    assert sdo[0x1800][1].raw == 0x180 + NODE
    assert sdo[0x6502].raw & (1 << 9)
    assert sdo[0x60C2][2].raw == -3


def test_downloads_with_python_canopen(remote: canopen.RemoteNode, objects: DriveObjects) -> None:
    sdo = remote.sdo
    sdo[0x1017].raw = 20
    sdo[0x6060].raw = 10
    sdo[0x6076].raw = 12_345
    sdo[0x1016][1].raw = (1 << 16) | 150
    assert objects[(0x1017, 0)] == 20 and objects[(0x6060, 0)] == 10
    assert sdo[0x6076].raw == 12_345 and sdo[0x1016][1].raw == 0x10096
    # segmented download of a 4-byte object (python-canopen's force_segment)
    sdo.download(0x6076, 0, struct.pack("<I", 54_321), force_segment=True)
    assert objects[(0x6076, 0)] == 54_321
    with pytest.raises(SdoAbortedError) as err:  # 6 bytes, segmented, into a 4-byte object
        sdo.download(0x6076, 0, bytes(6))
    assert err.value.code == A.LENGTH_TOO_HIGH
    # block download asked for: refused with the standard abort
    with pytest.raises(SdoAbortedError) as err:
        with sdo.open(0x6076, 0, "wb", size=4, block_transfer=True) as fp:
            fp.write(bytes(4))
    assert err.value.code == A.COMMAND


def test_pdo_reconfiguration_as_dcfgen_orders_it(remote: canopen.RemoteNode, objects: DriveObjects) -> None:
    sdo = remote.sdo
    cob = sdo[0x1400][1]
    with pytest.raises(SdoAbortedError) as err:  # mapping change while the PDO is valid
        sdo[0x1600][0].raw = 0
    assert err.value.code == A.UNSUPPORTED_ACCESS
    with pytest.raises(SdoAbortedError) as err:  # a valid PDO's CAN-ID cannot change
        cob.raw = 0x300 + NODE
    assert err.value.code == A.VALUE_RANGE
    cob.raw = (0x200 + NODE) | 1 << 31
    sdo[0x1600][0].raw = 0
    with pytest.raises(SdoAbortedError) as err:  # statusword is read-only: not in an RPDO
        sdo[0x1600][1].raw = map_entry(0x6041, 0, 16)
    assert err.value.code == A.NOT_MAPPABLE
    sdo[0x1600][1].raw = map_entry(0x6040, 0, 16)
    sdo[0x1600][2].raw = map_entry(0x6060, 0, 8)
    sdo[0x1600][3].raw = map_entry(0x6071, 0, 16)
    sdo[0x1600][0].raw = 3
    cob.raw = 0x200 + NODE
    assert objects.rpdo_maps()[0] == (0x60400010, 0x60600008, 0x60710010)
    assert objects.pdo_valid(0x1400)


def test_aborts_seen_by_python_canopen(remote: canopen.RemoteNode) -> None:
    sdo = remote.sdo
    cases = [
        (lambda: sdo.upload(0x2000, 0), A.NO_OBJECT),
        (lambda: sdo.upload(0x1018, 9), A.NO_SUBINDEX),
        (lambda: sdo.download(0x1000, 0, bytes(4)), A.READ_ONLY),
        (lambda: sdo.download(0x6041, 0, bytes(2)), A.READ_ONLY),
        (lambda: sdo.download(0x1017, 0, bytes(4)), A.LENGTH_TOO_HIGH),
        (lambda: sdo.download(0x6076, 0, bytes(2)), A.LENGTH_TOO_LOW),
        (lambda: sdo.download(0x6060, 0, bytes([3])), A.VALUE_RANGE),
        (lambda: sdo.download(0x6072, 0, struct.pack("<H", 0x8000)), A.VALUE_TOO_HIGH),
        (lambda: sdo.download(0x6076, 0, struct.pack("<I", 0)), A.VALUE_TOO_LOW),
        (lambda: sdo.download(0x1010, 1, b"save"), A.CANNOT_STORE),
        (lambda: sdo.download(0x1A00, 0, bytes([9])), A.UNSUPPORTED_ACCESS),
        (lambda: sdo.download(0x1800, 2, bytes([245])), A.VALUE_RANGE),
    ]
    for call, code in cases:
        with pytest.raises(SdoAbortedError) as err:
            call()
        assert err.value.code == code, (call, hex(err.value.code))


# ---------------------------------------------------------------------------- request by request

def _server(objects: DriveObjects | None = None, **kw: float) -> SdoServer:
    return SdoServer(objects or DriveObjects(build_dictionary(NODE)), **kw)


def _abort_code(response: bytes | None) -> int:
    assert response is not None
    msg = ps.decode_response(response)
    assert isinstance(msg, ps.Abort), msg
    return msg.code


def test_block_transfer_is_refused() -> None:
    s = _server()
    assert _abort_code(s.handle(ps.encode_request(ps.BlockTransfer(5, 0x1008, 0)), 0.0)) == A.COMMAND
    assert _abort_code(s.handle(ps.encode_request(ps.BlockTransfer(6, 0x1017, 0)), 0.0)) == A.COMMAND
    assert _abort_code(s.handle(bytes([0xE0]) + bytes(7), 0.0)) == A.COMMAND  # ccs 7 does not exist


def test_segmented_upload_toggle_and_timeout() -> None:
    s = _server()
    first = ps.decode_response(s.handle(ps.encode_request(ps.InitiateUpload(0x1008, 0)), 0.0))
    assert first == ps.UploadResponse(0x1008, 0, False, len(DEVICE_NAME), b"")
    seg = ps.decode_response(s.handle(ps.encode_request(ps.UploadSegment(0)), 0.1))
    assert seg == ps.UploadSegmentResponse(0, False, DEVICE_NAME[:7].encode())
    # the same toggle again: not alternated
    assert _abort_code(s.handle(ps.encode_request(ps.UploadSegment(0)), 0.2)) == A.TOGGLE_BIT
    assert not s.busy
    # a segment with no transfer in progress
    assert _abort_code(s.handle(ps.encode_request(ps.UploadSegment(0)), 0.3)) == A.COMMAND
    s.handle(ps.encode_request(ps.InitiateUpload(0x1008, 0)), 1.0)
    assert s.check_timeout(1.9) is None  # bus time, 1 s default
    assert _abort_code(s.check_timeout(2.01)) == A.TIMEOUT
    assert not s.busy and s.check_timeout(5.0) is None


def test_segmented_upload_reassembles() -> None:
    s = _server()
    s.handle(ps.encode_request(ps.InitiateUpload(0x1008, 0)), 0.0)
    data, toggle = b"", 0
    while True:
        seg = ps.decode_response(s.handle(ps.encode_request(ps.UploadSegment(toggle)), 0.0))
        assert isinstance(seg, ps.UploadSegmentResponse) and seg.toggle == toggle
        data += seg.data
        toggle ^= 1
        if seg.last:
            break
    assert data.decode() == DEVICE_NAME and not s.busy


def test_segmented_download_checks_length_and_toggle() -> None:
    objects = DriveObjects(build_dictionary(NODE))
    s = _server(objects)
    # 0x6076 is 4 bytes: a segmented download indicating 6 is refused up front
    assert _abort_code(s.handle(ps.encode_request(ps.InitiateDownload(0x6076, 0, False, 6, b"")), 0.0)) \
        == A.LENGTH_TOO_HIGH
    # no size indicated, then 5 bytes: too long once the data is there
    assert ps.decode_response(s.handle(ps.encode_request(ps.InitiateDownload(0x6076, 0, False, None, b"")), 0.0)) \
        == ps.DownloadResponse(0x6076, 0)
    assert _abort_code(s.handle(ps.encode_request(ps.DownloadSegment(0, True, bytes(5))), 0.0)) \
        == A.LENGTH_TOO_HIGH
    # size 4 indicated, 4 bytes in one segment with the wrong toggle
    s.handle(ps.encode_request(ps.InitiateDownload(0x6076, 0, False, 4, b"")), 0.0)
    assert _abort_code(s.handle(ps.encode_request(ps.DownloadSegment(1, True, bytes(4))), 0.0)) == A.TOGGLE_BIT
    # and right
    s.handle(ps.encode_request(ps.InitiateDownload(0x6076, 0, False, 4, b"")), 0.0)
    assert ps.decode_response(s.handle(ps.encode_request(ps.DownloadSegment(0, True, struct.pack("<I", 777))),
                                       0.0)) == ps.DownloadSegmentResponse(0)
    assert objects[(0x6076, 0)] == 777
    # fewer bytes than indicated
    s.handle(ps.encode_request(ps.InitiateDownload(0x6076, 0, False, 4, b"")), 0.0)
    assert _abort_code(s.handle(ps.encode_request(ps.DownloadSegment(0, True, bytes(3))), 0.0)) \
        == A.LENGTH_MISMATCH


def test_device_state_rules() -> None:
    powered = operational = False
    objects = DriveObjects(build_dictionary(NODE), powered=lambda: powered, operational=lambda: operational)
    s = _server(objects)

    def write(index: int, sub: int, data: bytes) -> bytes | None:
        return s.handle(ps.encode_request(ps.InitiateDownload(index, sub, True, len(data), data)), 0.0)

    assert ps.decode_response(write(0x6076, 0, struct.pack("<I", 5000))) == ps.DownloadResponse(0x6076, 0)
    powered = True
    assert _abort_code(write(0x6076, 0, struct.pack("<I", 6000))) == A.DEVICE_STATE
    assert _abort_code(write(0x608F, 1, struct.pack("<I", 4096))) == A.DEVICE_STATE
    operational = True  # RPDO1 carries them: SDO writes them as CANopenNode does, at any time
    assert ps.decode_response(write(0x6040, 0, struct.pack("<H", 15))) == ps.DownloadResponse(0x6040, 0)
    assert ps.decode_response(write(0x6071, 0, struct.pack("<h", 5))) == ps.DownloadResponse(0x6071, 0)
    assert ps.decode_response(write(0x6060, 0, bytes([10]))) == ps.DownloadResponse(0x6060, 0)
    assert objects[(0x6076, 0)] == 5000


def test_write_only_object() -> None:
    od = build_dictionary(NODE)
    od[0x1010][1].access_type = "wo"
    s = _server(DriveObjects(od))
    assert _abort_code(s.handle(ps.encode_request(ps.InitiateUpload(0x1010, 1)), 0.0)) == A.WRITE_ONLY


def test_mapping_rules() -> None:
    objects = DriveObjects(build_dictionary(NODE))
    s = _server(objects)

    def write(index: int, sub: int, value: int, size: int) -> int | None:
        data = value.to_bytes(size, "little")
        out = ps.decode_response(s.handle(ps.encode_request(ps.InitiateDownload(index, sub, True, size, data)), 0.0))
        return out.code if isinstance(out, ps.Abort) else None

    assert write(0x1A01, 1, map_entry(0x6041, 0, 16), 4) == A.UNSUPPORTED_ACCESS  # TPDO2 valid
    assert write(0x1801, 1, (0x280 + NODE) | 1 << 31, 4) is None
    assert write(0x1A01, 1, map_entry(0x6041, 0, 16), 4) == A.UNSUPPORTED_ACCESS  # sub0 still 4
    assert write(0x1801, 3, 10, 2) is None  # inhibit time while disabled
    assert write(0x1A01, 0, 0, 1) is None
    assert write(0x1A01, 1, map_entry(0x2000, 0, 16), 4) == A.NO_OBJECT
    assert write(0x1A01, 1, map_entry(0x6041, 7, 16), 4) == A.NO_SUBINDEX
    assert write(0x1A01, 1, map_entry(0x6076, 0, 32), 4) == A.NOT_MAPPABLE  # not PDO-mappable
    assert write(0x1A01, 1, map_entry(0x6041, 0, 12), 4) == A.NOT_MAPPABLE  # not whole bytes
    assert write(0x1A01, 1, map_entry(0x6064, 0, 32), 4) is None
    assert write(0x1A01, 2, map_entry(0x606C, 0, 32), 4) is None
    assert write(0x1A01, 3, map_entry(0x6041, 0, 16), 4) is None
    assert write(0x1A01, 0, 3, 1) == A.MAP_LENGTH  # 10 bytes
    assert write(0x1A01, 0, 9, 1) == A.MAP_LENGTH  # 9 entries
    assert write(0x1A01, 0, 2, 1) is None
    assert write(0x1801, 1, 0x0001, 4) == A.VALUE_RANGE  # NMT's CAN-ID
    assert write(0x1801, 1, 0x280 + NODE | 1 << 20, 4) == A.VALUE_RANGE  # bits 11..29
    assert write(0x1801, 1, 0x280 + NODE, 4) is None
    assert write(0x1801, 3, 10, 2) == A.VALUE_RANGE  # inhibit time of a valid TPDO
    assert objects.tpdo_maps()[1] == (0x60640020, 0x606C0020)
    # an empty PDO cannot be enabled
    assert write(0x1402, 1, 0x400 + NODE, 4) == A.VALUE_RANGE


@given(st.binary(min_size=0, max_size=12), st.floats(0, 10))
def test_no_request_raises(data: bytes, t_s: float) -> None:
    s = _server()
    out = s.handle(data, t_s)
    if out is not None:
        assert len(out) == 8
        ps.decode_response(out)
    s.check_timeout(t_s + 2.0)
