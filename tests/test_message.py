"""protocol.message.Frame: a can.Message whose copies are cheap but still copies."""

from __future__ import annotations

import copy

import can

from protocol.message import Frame


def test_frame_equals_the_message_it_stands_for() -> None:
    f = Frame.standard(0x201, b"\x0f\x00\xe8\x03", 1.5, "canarm")
    m = can.Message(arbitration_id=0x201, data=b"\x0f\x00\xe8\x03", is_extended_id=False, timestamp=1.5,
                    channel="canarm", is_rx=False)
    assert f.equals(m, timestamp_delta=0.0) and f.dlc == 4 and not f.is_rx


def test_deepcopy_is_independent_and_copy_shares_data() -> None:
    f = Frame.standard(0x181, bytearray(range(8)), 0.0)  # a mutable payload, as python-can's frames have
    deep, shallow = copy.deepcopy(f), copy.copy(f)
    assert type(deep) is Frame and deep.equals(f) and shallow.equals(f)
    deep.data[0] = 99
    assert f.data[0] == 0
    shallow.data[0] = 7
    assert f.data[0] == 7


def test_a_standard_frame_keeps_the_encoders_immutable_bytes() -> None:
    data = bytes(range(8))
    f = Frame.standard(0x181, data, 0.0)
    assert f.data is data and f.dlc == 8
    assert f.equals(can.Message(arbitration_id=0x181, data=data, is_extended_id=False, timestamp=0.0, is_rx=False))


def test_a_frame_crosses_a_virtual_bus_intact() -> None:
    a = can.Bus(interface="virtual", channel="canarm-test-frame", preserve_timestamps=True)
    b = can.Bus(interface="virtual", channel="canarm-test-frame", preserve_timestamps=True)
    try:
        sent = Frame.standard(0x080, b"\x05", 0.25)
        a.send(sent)
        got = b.recv(1.0)
        assert got is not None and got.arbitration_id == 0x080 and bytes(got.data) == b"\x05"
        assert got.timestamp == 0.25 and got.is_rx and got is not sent
    finally:
        a.shutdown()
        b.shutdown()
