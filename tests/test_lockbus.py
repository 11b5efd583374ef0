"""canarm.run.lockbus.LockstepBus behaves as python-can's virtual bus does, for what the nodes use."""

from __future__ import annotations

import can
import pytest

from canarm.run.lockbus import LockstepBus
from protocol.message import Frame


def _pair(channel: str) -> tuple[LockstepBus, LockstepBus]:
    return LockstepBus(channel=channel), LockstepBus(channel=channel)


def test_frames_reach_the_other_bus_of_a_pair_in_order_as_sent() -> None:
    a, b = _pair("t-order")
    try:
        sent = [Frame.standard(0x180 + i, bytes([i, i]), 0.001 * i, "ctrl") for i in range(5)]
        for f in sent:
            a.send(f)
        assert a.recv(0.0) is None  # no own messages by default
        got = [b.recv(0.0) for _ in sent]
        assert b.recv(0.0) is None
        # a pair hands over the sender's frames themselves, unchanged (no copy)
        assert all(m is f for m, f in zip(got, sent))
        assert not any(f.is_rx for f in sent) and all(f.channel == "ctrl" for f in sent)
    finally:
        a.shutdown()
        b.shutdown()


def test_more_than_two_buses_on_a_channel_get_received_copies() -> None:
    a, b, c = (LockstepBus(channel="t-three") for _ in range(3))
    try:
        sent = [Frame.standard(0x180 + i, bytes([i, i]), 0.001 * i) for i in range(3)]
        for f in sent:
            a.send(f)
        for bus in (b, c):
            got = [bus.recv(0.0) for _ in sent]
            assert bus.recv(0.0) is None
            assert [(m.arbitration_id, bytes(m.data), m.timestamp) for m in got] == \
                [(f.arbitration_id, bytes(f.data), f.timestamp) for f in sent]
            assert all(m.is_rx and m.channel == "t-three" and m is not f for m, f in zip(got, sent))
        assert not any(f.is_rx for f in sent)  # the sender's frame is not changed
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_channels_are_private_and_own_messages_optional() -> None:
    a, b = _pair("t-one")
    c = LockstepBus(channel="t-two", receive_own_messages=True)
    try:
        a.send(can.Message(arbitration_id=0x80, data=b"\x01", is_extended_id=False))
        assert c.recv(0.0) is None
        c.send(can.Message(arbitration_id=0x81, data=b"", is_extended_id=False))
        own = c.recv(0.0)
        assert own is not None and own.arbitration_id == 0x81 and not own.is_rx
        assert b.recv(0.0).arbitration_id == 0x80
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_filters_and_closed_bus() -> None:
    a, b = _pair("t-filter")
    b.set_filters([{"can_id": 0x180, "can_mask": 0x7F0}])
    for cid in (0x701, 0x181, 0x080, 0x182):
        a.send(Frame.standard(cid, b"", 0.0))
    assert [b.recv(0.0).arbitration_id, b.recv(0.0).arbitration_id, b.recv(0.0)] == [0x181, 0x182, None]
    a.shutdown()
    b.shutdown()
    with pytest.raises(can.CanOperationError):
        a.send(Frame.standard(0x80, b"", 0.0))


def test_python_can_finds_it_as_an_interface_plugin() -> None:
    pytest.importorskip("importlib.metadata")
    from importlib.metadata import entry_points

    names = {ep.name for ep in entry_points(group="can.interface")}
    if "canarm_lockstep" not in names:
        pytest.skip("canarm is not installed (the entry point comes from the installed metadata)")
    a = can.Bus(interface="canarm_lockstep", channel="t-plugin")
    b = can.Bus(interface="canarm_lockstep", channel="t-plugin")
    try:
        assert isinstance(a, LockstepBus)
        a.send(Frame.standard(0x80, b"\x05", 0.0))
        assert bytes(b.recv(0.0).data) == b"\x05"
    finally:
        a.shutdown()
        b.shutdown()


def test_the_leak_guard_fails_a_leaked_lockstep_bus(pytester: pytest.Pytester) -> None:
    """The autouse guard of tests/conftest.py also catches a LockstepBus left open, and shuts it."""
    from pathlib import Path

    from canarm.run import lockbus

    pytester.makeconftest((Path(__file__).parent / "conftest.py").read_text().replace(
        'pytest_plugins = ("pytester",)', ""))
    pytester.makepyfile(test_leaks="""
from canarm.run.lockbus import LockstepBus

def test_leaks():
    LockstepBus(channel="t-leak")

def test_closes():
    LockstepBus(channel="t-leak-2").shutdown()
""")
    result = pytester.runpytest_inprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=2, errors=1)
    result.stdout.fnmatch_lines(["*left 1 canarm LockstepBus(es) open*"])
    assert "t-leak" not in lockbus._CHANNELS


def test_raw_frames_and_messages_reach_the_other_side_in_the_order_sent() -> None:
    """send_raw puts (time, id, bytes) into the receiver's inbox, send a message: both wait
    there in order, and recv builds a message for a raw entry with the sender's channel."""
    a, b = _pair("t-raw")
    try:
        msg = Frame.standard(0x181, b"\x01\x02", 0.002, "ctrl")
        a.send_raw(0x080, b"\x07", 0.001, "ctrl")
        a.send(msg)
        a.send_raw(0x201, b"\x0f\x00\x10\x00", 0.003, "ctrl")
        inbox = b.inbox
        assert len(inbox) == 3 and inbox.frames[inbox.head + 1] is msg
        got = [b.recv(0.0) for _ in range(3)]
        assert b.recv(0.0) is None and len(inbox) == 0
        assert [(m.arbitration_id, bytes(m.data), m.timestamp, m.channel) for m in got] == [
            (0x080, b"\x07", 0.001, "ctrl"), (0x181, b"\x01\x02", 0.002, "ctrl"), (0x201, b"\x0f\x00\x10\x00", 0.003, "ctrl")]
        assert got[1] is msg and not any(m.is_rx for m in got)
    finally:
        a.shutdown()
        b.shutdown()


def test_an_inbox_grows_and_keeps_its_order() -> None:
    """More frames than the preallocated storage, read partly in between: none lost, none reordered."""
    a, b = _pair("t-grow")
    try:
        sent = []
        for i in range(300):
            a.send_raw(0x100 + i % 0x80, bytes([i % 256]), i * 1e-3)
            sent.append((0x100 + i % 0x80, bytes([i % 256])))
            if i % 97 == 0:
                b.recv(0.0)
                sent.pop(0)
        got = []
        while (m := b.recv(0.0)) is not None:
            got.append((m.arbitration_id, bytes(m.data)))
        assert got == sent
    finally:
        a.shutdown()
        b.shutdown()


def test_raw_frames_to_more_than_two_buses_take_the_general_path() -> None:
    a, b, c = (LockstepBus(channel="t-raw3") for _ in range(3))
    try:
        a.send_raw(0x080, b"\x01", 0.5, "x")
        for bus in (b, c):
            m = bus.recv(0.0)
            assert (m.arbitration_id, bytes(m.data), m.timestamp, m.is_rx) == (0x080, b"\x01", 0.5, True)
    finally:
        for bus in (a, b, c):
            bus.shutdown()
