"""The simulated drives on a python-can bus: frames in → `DriveSimulator.handle`, its frames out."""

from __future__ import annotations

import can

from protocol.message import Frame

from .drive import DriveSimulator


class SimBusNode:
    """Wires a `DriveSimulator` to a python-can bus (the simulator's hardware side)."""

    def __init__(self, bus: can.BusABC, sim: DriveSimulator, channel_name: str | None = None,
                 index: int | None = None) -> None:
        """``index``: which of the simulator's buses this is (several buses); None: its only one."""
        self.bus = bus
        self.sim = sim
        self.channel_name = channel_name
        self.index = index or 0
        self.tx = 0
        self.rx = 0
        # a bus that takes (id, bytes, time) and keeps an inbox (canarm.run.lockbus): no
        # message object per frame
        self._send_raw = getattr(bus, "send_raw", None)
        self._inbox = getattr(bus, "inbox", None) if self._send_raw is not None else None
        send = self._send if self._send_raw is None else self._send_without_message
        if index is None:
            sim.send = send
        else:
            sim.attach(index, send)

    def _send(self, arbitration_id: int, data: bytes, timestamp: float) -> None:
        self.bus.send(Frame.standard(arbitration_id, data, timestamp, self.channel_name))
        self.tx += 1

    def _send_without_message(self, arbitration_id: int, data: bytes, timestamp: float) -> None:
        self._send_raw(arbitration_id, data, timestamp, self.channel_name)
        self.tx += 1

    def poll(self, timeout_s: float = 0.0, count: int | None = None) -> int:
        """Handle every frame already received (waiting up to ``timeout_s`` for the first), or
        exactly ``count`` frames when the caller knows how many are waiting (lockstep)."""
        n = 0
        handle = self.sim.handle
        b = self.index
        inbox = self._inbox
        if inbox is not None:  # read in place (canarm.run.lockbus.Inbox)
            head, tail = inbox.head, inbox.tail
            if count is not None and count < tail - head:
                tail = head + count
            ts, ids, datas, frames = inbox.t, inbox.ids, inbox.data, inbox.frames
            for i in range(head, tail):
                msg = frames[i]
                if msg is None:
                    handle(ids[i], datas[i], ts[i], None, False, b)
                else:
                    frames[i] = None
                    handle(msg.arbitration_id, msg.data, msg.timestamp, None, msg.is_error_frame, b)
            if tail == inbox.tail:
                inbox.clear()
            else:
                inbox.head = tail
            n = tail - head
            self.rx += n
            return n
        recv = self.bus.recv
        if count is not None:
            while n < count and (msg := recv(0.0)) is not None:
                handle(msg.arbitration_id, msg.data, msg.timestamp, None, msg.is_error_frame, b)
                n += 1
            self.rx += n
            return n
        msg = recv(timeout_s)
        while msg is not None:
            handle(msg.arbitration_id, msg.data, msg.timestamp, None, msg.is_error_frame, b)
            n += 1
            msg = recv(0.0)
        self.rx += n
        return n
