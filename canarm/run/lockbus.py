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

Below python-can's API, the nodes of a pair need no frame object at all: ``send_raw(id, data,
time)`` puts the frame as (time, id, bytes) into the receiver's `Inbox`, preallocated parallel
storage that the receiving node reads in place (`Inbox` says how) and clears; no `can.Message`
is built, copied or handed over.  `controller.node.CanMaster` and `firmware_sim.node.SimBusNode`
take this path on any bus that has ``send_raw`` and ``inbox``; frames sent through ``send``
(python-can's API) wait in the same inbox, in order, as the frames themselves.
"""

from __future__ import annotations

import time
from typing import Any

import can

try:
    import cython
except ModuleNotFoundError:  # interpreted, without Cython installed
    from dynamics import _cython as cython  # type: ignore[no-redef]

from protocol.message import Frame

# Buses opened with the same channel name hear each other (within this process), as on
# python-can's virtual interface.
_CHANNELS: dict[Any, list["LockstepBus"]] = {}


@cython.cclass
class Inbox:
    """The frames waiting at one bus, in order: entry ``i`` of ``head <= i < tail`` is
    (``t[i]``, ``ids[i]``, ``data[i]``) sent by a node of channel ``channels[i]``, or, where
    ``frames[i]`` is not None, that python-can message itself.  The lists are preallocated and
    only grow (doubling); a reader handles ``head .. tail`` and calls `clear` (or advances
    ``head`` past what it read), so nothing is allocated per frame."""

    # public: the nodes (other modules, compiled or not) read the storage in place
    head = cython.declare(cython.Py_ssize_t, visibility="public")
    tail = cython.declare(cython.Py_ssize_t, visibility="public")
    size = cython.declare(cython.Py_ssize_t, visibility="public")
    t = cython.declare(list, visibility="public")
    ids = cython.declare(list, visibility="public")
    data = cython.declare(list, visibility="public")
    channels = cython.declare(list, visibility="public")
    frames = cython.declare(list, visibility="public")

    def __init__(self, size: cython.Py_ssize_t = 64) -> None:
        self.head = self.tail = 0
        self.size = size
        self.t = [0.0] * size
        self.ids = [0] * size
        self.data = [b""] * size
        self.channels = [None] * size
        self.frames = [None] * size

    @cython.ccall
    def put(self, t: object, arbitration_id: object, data: object, channel: object, frame: object) -> None:
        i: cython.Py_ssize_t = self.tail
        if i == self.size:
            self._grow()
            i = self.tail
        self.t[i] = t
        self.ids[i] = arbitration_id
        self.data[i] = data
        self.channels[i] = channel
        self.frames[i] = frame
        self.tail = i + 1

    @cython.cfunc
    def _grow(self) -> cython.int:
        """Room at the tail: the waiting frames moved to the front, the storage doubled when
        they fill more than half of it (rare: a cycle's frames fit the first size)."""
        head: cython.Py_ssize_t = self.head
        tail: cython.Py_ssize_t = self.tail
        n: cython.Py_ssize_t = tail - head
        if 2 * n > self.size:
            self.size *= 2
        more: cython.Py_ssize_t = self.size - n
        self.t = self.t[head:tail] + [0.0] * more
        self.ids = self.ids[head:tail] + [0] * more
        self.data = self.data[head:tail] + [b""] * more
        self.channels = self.channels[head:tail] + [None] * more
        self.frames = self.frames[head:tail] + [None] * more
        self.head, self.tail = 0, n
        return 0

    @cython.ccall
    def clear(self) -> None:
        """Everything read; the frame objects let go."""
        frames: list = self.frames
        i: cython.Py_ssize_t
        for i in range(self.head, self.tail):
            if frames[i] is not None:
                frames[i] = None
        self.head = self.tail = 0

    def __len__(self) -> int:
        return self.tail - self.head

    def pop(self) -> "can.Message | None":
        """The next frame as a python-can message (the one sent, or one built from the raw
        entry), or None."""
        if self.head == self.tail:
            return None
        i: cython.Py_ssize_t = self.head
        msg = self.frames[i]
        if msg is None:
            msg = Frame.standard(self.ids[i], self.data[i], self.t[i], self.channels[i])
        else:
            self.frames[i] = None
        self.head = i + 1
        if self.head == self.tail:
            self.head = self.tail = 0
        return msg


class LockstepBus(can.BusABC):
    def __init__(self, channel: Any = "canarm", receive_own_messages: bool = False,
                 preserve_timestamps: bool = True, **kwargs: Any) -> None:
        super().__init__(channel=channel, **kwargs)
        self.channel_id = channel
        self.channel_info = f"canarm lockstep channel {channel!r}"
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        self.inbox = Inbox()
        self._peers = _CHANNELS.setdefault(channel, [])
        self._peers.append(self)
        self._open = True
        self._pair_queue: Inbox | None = None
        _pair_up(self._peers)

    def send_raw(self, arbitration_id: int, data: "bytes | bytearray", timestamp: float, channel: Any = None) -> None:
        """A classical 11-bit frame without a message object: (time, id, bytes) into the other
        side's inbox; ``channel`` is the sender's (what a message built from it carries)."""
        pair = self._pair_queue
        if pair is not None:
            pair.put(timestamp, arbitration_id, data, channel, None)
        else:
            self.send(Frame.standard(arbitration_id, data, timestamp, channel))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pair = self._pair_queue
        if pair is not None:  # the usual lockstep pair: the frame itself goes to the other side
            pair.put(msg.timestamp, msg.arbitration_id, msg.data, msg.channel, msg)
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
            bus.inbox.put(copy.timestamp, copy.arbitration_id, copy.data, copy.channel, copy)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        q = self.inbox
        while len(q):
            msg = q.pop()
            if self._filters is None or self._matches_filters(msg):
                return msg
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inbox.pop(), False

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
        b._pair_queue = (peers[1] if b is peers[0] else peers[0]).inbox if two else None
