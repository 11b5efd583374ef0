"""`LockstepBus`: a python-can bus for lockstep runs, where one thread owns every node.

python-can's ``virtual`` interface is built for threads: every send deep-copies the frame for
each receiver and puts it through a locked ``queue.Queue``, and every ``recv`` goes through
`BusABC.recv`'s timeout loop, filter check and a debug log call.  In lockstep one thread runs
the master and the drives in a fixed order, so none of that buys anything: here a send appends
the frame to the receiver's deque, and ``recv`` pops it.  Between the two buses of a pair the
receiver gets the sender's frame object itself, as the sender made it (``is_rx`` false, the
sender's ``channel``, ``preserve_timestamps`` implied): no one writes into a frame after
sending it, and a node that logs what it receives marks it received itself (`CanMaster`
does).  With more than two buses on a channel, or ``receive_own_messages``, each receiver
gets a shallow copy with its own ``is_rx``, ``channel`` and ``timestamp`` (the payload shared).

It is a `can.BusABC` (registered as the python-can interface ``canarm_lockstep``), so the
nodes cannot tell it from any other bus.  Real time keeps python-can's own interfaces: this
bus never blocks, so ``recv(timeout)`` on an empty queue returns None at once.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any

import can

from protocol.message import Frame

# Buses opened with the same channel name hear each other (within this process), as on
# python-can's virtual interface.
_CHANNELS: dict[Any, list["LockstepBus"]] = {}


class LockstepBus(can.BusABC):
    def __init__(self, channel: Any = "canarm", receive_own_messages: bool = False,
                 preserve_timestamps: bool = True, **kwargs: Any) -> None:
        super().__init__(channel=channel, **kwargs)
        self.channel_id = channel
        self.channel_info = f"canarm lockstep channel {channel!r}"
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        self.queue: deque[can.Message] = deque()
        self._peers = _CHANNELS.setdefault(channel, [])
        self._peers.append(self)
        self._open = True
        self._pair_queue: deque[can.Message] | None = None
        _pair_up(self._peers)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pair = self._pair_queue
        if pair is not None:  # the usual lockstep pair: the frame itself goes to the other side
            pair.append(msg)
            return
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        for bus in self._peers:
            if bus is self and not self.receive_own_messages:
                continue
            copy = Frame.__copy__(msg)  # works for any can.Message: it copies the slots
            if not self.preserve_timestamps:
                copy.timestamp = time.time()
            copy.channel = self.channel_id
            copy.is_rx = bus is not self
            bus.queue.append(copy)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        q = self.queue
        while q:
            msg = q.popleft()
            if self._filters is None or self._matches_filters(msg):
                return msg
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.queue.popleft() if self.queue else None), False

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            self._pair_queue = None
            self._peers.remove(self)
            _pair_up(self._peers)
            if not self._peers:
                _CHANNELS.pop(self.channel_id, None)
        super().shutdown()


def _pair_up(peers: list[LockstepBus]) -> None:
    """Exactly two open buses on a channel, neither hearing its own frames: each sends straight
    into the other's queue (`send`'s fast path); otherwise every send takes the general path."""
    two = len(peers) == 2 and not any(b.receive_own_messages for b in peers)
    for b in peers:
        b._pair_queue = (peers[1] if b is peers[0] else peers[0]).queue if two else None
