"""canarm.hil.busset.BusSet: several buses received as one, in each of its ways (a shared
queue for python-can virtual buses, select over descriptors, reader threads otherwise): every
frame comes once, from the bus it was sent on, and closing the set gives each bus back."""

from __future__ import annotations

import socket
import struct

import can
import pytest

from canarm.hil.busset import BusSet
from canarm.run.faults import FaultInjector


def _pairs(n: int, tag: str) -> tuple[list[can.BusABC], list[can.BusABC]]:
    a = [can.Bus(interface="virtual", channel=f"busset-{tag}-{i}") for i in range(n)]
    b = [can.Bus(interface="virtual", channel=f"busset-{tag}-{i}") for i in range(n)]
    return a, b


def _frame(cid: int, i: int) -> can.Message:
    return can.Message(arbitration_id=cid, data=bytes([i]), is_extended_id=False)


def _collect(rx: BusSet, count: int) -> list[tuple[int, int, int]]:
    got = []
    while len(got) < count:
        item = rx.recv(1.0)
        assert item is not None, f"only {len(got)} of {count} frames came"
        i, msg = item
        got.append((i, msg.arbitration_id, msg.data[0]))
    assert rx.recv(0.0) is None
    return got


def _exchange(senders: list[can.BusABC], rx: BusSet) -> None:
    # the same id on every bus (as SYNC is): only the bus index tells them apart
    for k in range(3):
        for i, b in enumerate(senders):
            b.send(_frame(0x80, i))
            b.send(_frame(0x181 + i, k))
    got = _collect(rx, 6 * len(senders))
    assert sorted((i, cid, v) for i, cid, v in got if cid == 0x80) == sorted([(i, 0x80, i) for i in range(len(senders))] * 3)
    assert all(cid == 0x181 + i for i, cid, _ in got if cid != 0x80)
    for i in range(len(senders)):  # each bus's frames in the order sent
        assert [v for j, cid, v in got if j == i and cid != 0x80] == [0, 1, 2]


def test_virtual_buses_share_one_queue_and_get_their_own_back() -> None:
    a, b = _pairs(3, "shared")
    try:
        rx = BusSet(b)
        assert rx.mode == "shared"
        _exchange(a, rx)
        rx.close()
        a[1].send(_frame(0x123, 7))  # after close, each bus receives its own frames again
        msg = b[1].recv(1.0)
        assert msg is not None and msg.arbitration_id == 0x123
        assert b[0].recv(0.0) is None and b[2].recv(0.0) is None
    finally:
        for x in a + b:
            x.shutdown()


def test_buses_without_a_descriptor_get_reader_threads() -> None:
    a, b = _pairs(2, "threads")
    wrapped = [FaultInjector(x, [], "drive", 0, lambda: 0.0, []) for x in b]
    try:
        rx = BusSet(wrapped)
        assert rx.mode == "threads"
        _exchange(a, rx)
        rx.close()
    finally:
        for x in wrapped + a + b:
            x.shutdown()


class _SocketBus(can.BusABC):
    """A bus on one end of a datagram socket pair: a descriptor, and one frame per recv."""

    def __init__(self, sock: socket.socket, **kwargs: object) -> None:
        super().__init__(channel=sock.fileno(), **kwargs)
        self.sock = sock

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sock.send(struct.pack("<H", msg.arbitration_id) + bytes(msg.data))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        import select

        if not select.select([self.sock], [], [], timeout)[0]:
            return None, False
        raw = self.sock.recv(64)
        return can.Message(arbitration_id=struct.unpack("<H", raw[:2])[0], data=raw[2:], is_extended_id=False), False

    def fileno(self) -> int:
        return self.sock.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self.sock.close()


def test_buses_with_descriptors_are_selected_together() -> None:
    pairs = [socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM) for _ in range(3)]
    a = [_SocketBus(p[0]) for p in pairs]
    b = [_SocketBus(p[1]) for p in pairs]
    try:
        rx = BusSet(b)
        assert rx.mode == "select"
        _exchange(a, rx)
        rx.close()
    finally:
        for x in a + b:
            x.shutdown()


def test_a_failing_reader_is_raised_by_the_next_recv() -> None:
    class Broken(can.BusABC):
        def __init__(self) -> None:
            super().__init__(channel="broken")

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            pass

        def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
            raise can.CanOperationError("the adapter went away")

    buses = [Broken(), Broken()]
    rx = BusSet(buses)
    with pytest.raises(can.CanOperationError, match="went away"):
        rx.recv(1.0)
    rx.close()
    for x in buses:
        x.shutdown()
