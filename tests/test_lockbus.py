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
