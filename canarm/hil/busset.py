"""Several python-can buses received as one, for the real-time loops of ``bus.buses``.

``BusSet.recv(timeout_s)`` returns ``(index, frame)`` from whichever bus has a frame first,
or None at the timeout.  Three ways, by what the buses offer:

- ``select``: every bus has a file descriptor (socketcan, udp_multicast).  One ``select``
  waits on all of them; their ``recv`` reads one frame per call and buffers nothing, so a
  descriptor that is not readable means no frame.
- ``shared``: python-can ``virtual`` buses (queues inside this process).  Each bus's receive
  queue is replaced by one queue for the whole set (python-can delivers to ``bus.queue``, a
  member of the channel's list of queues; 4.x has kept both since 3.x), and the channel the
  frame carries tells the bus; `close` puts each bus's own queue back.
- ``threads``: anything else, a reader thread per bus handing its frames to one queue, as
  python-can's `can.Notifier` does for buses without a descriptor.

Measured (ur5-payload, 3 virtual buses, 1 kHz, 2 s, both sides in one process, SCHED_FIFO;
twice each): ``threads`` gave a round trip SYNC → last TPDO1 of p50 1053 and 1107 µs with
791 and 906 feedback timeouts; ``shared`` 417 and 437 µs with 0 and 5, about what the same six
drives give on one bus (389 µs).  Every frame through a reader thread takes one more wake-up
and one more turn of the GIL on each side, which the control loop pays twice per cycle.  A
reader thread that fails stores its exception; the next ``recv`` (or ``close``) raises it.
"""

from __future__ import annotations

import queue
import select
import threading
from collections import deque
from collections.abc import Sequence
from typing import Any

#: How long a reader thread blocks per receive: what closing the set waits at most per bus.
READER_SLICE_S = 0.05


def _fileno(bus: Any) -> int:
    try:
        fd = bus.fileno()
    except (NotImplementedError, AttributeError, OSError):
        return -1
    return fd if isinstance(fd, int) else -1


def _shareable(buses: Sequence[Any]) -> bool:
    """python-can virtual buses on distinct channels, each with its queue in its channel's list."""
    import can

    virtual = can.interfaces.virtual.VirtualBus
    ids = [getattr(b, "channel_id", None) for b in buses]
    return (all(type(b) is virtual and isinstance(getattr(b, "channel", None), list)
                and any(q is b.queue for q in b.channel) for b in buses)
            and len(set(map(repr, ids))) == len(ids))


class BusSet:
    """``recv(timeout_s) -> (index, msg) | None`` over ``buses``; ``close()`` undoes what the
    set changed (reader threads, shared queue); the buses belong to whoever opened them.
    Until ``close``, frames of these buses are received only through the set."""

    def __init__(self, buses: Sequence[Any], name: str = "canarm-rx") -> None:
        self.buses = list(buses)
        fds = [_fileno(b) for b in self.buses]
        if len(self.buses) == 1:
            self.mode = "one"
        elif all(fd >= 0 for fd in fds):
            self.mode = "select"
        elif _shareable(self.buses):
            self.mode = "shared"
        else:
            self.mode = "threads"
        self._fds = fds
        self._index = {fd: i for i, fd in enumerate(fds)}
        self._pending: deque[tuple[int, Any]] = deque()
        self._queue: queue.SimpleQueue[tuple[int, Any]] = queue.SimpleQueue()
        self._running = True
        self._error: BaseException | None = None
        self._failed = False
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self._own_queues: list[Any] = []
        self._by_channel: dict[Any, int] = {}
        if self.mode == "shared":
            self._share()
        elif self.mode == "threads":
            for i, b in enumerate(self.buses):
                t = threading.Thread(target=self._reader, args=(i, b), name=f"{name}-{i}", daemon=True)
                t.start()
                self._threads.append(t)

    # ------------------------------------------------------------------ shared (virtual)
    def _share(self) -> None:
        from can.interfaces.virtual import channels_lock

        shared: queue.Queue = queue.Queue()
        with channels_lock:
            for i, b in enumerate(self.buses):
                own = b.queue
                b.channel[b.channel.index(own)] = shared
                b.queue = shared
                self._own_queues.append(own)
                self._by_channel[b.channel_id] = i
        self._first = self.buses[0]

    def _unshare(self) -> None:
        from can.interfaces.virtual import channels_lock

        with channels_lock:
            for b, own in zip(self.buses, self._own_queues):
                shared = b.queue
                if b._open:  # a bus already shut down has left its channel
                    b.channel[b.channel.index(shared)] = own
                b.queue = own
        self._own_queues.clear()

    # ------------------------------------------------------------------ threads
    def _reader(self, i: int, bus: Any) -> None:
        put = self._queue.put
        try:
            while self._running:
                msg = bus.recv(READER_SLICE_S)
                if msg is not None:
                    put((i, msg))
        except BaseException as exc:  # stored; the consumer's next recv raises it (the first failure only)
            with self._lock:
                first = self._running and not self._failed
                self._failed = True
            if first:
                self._error = exc
                put((-1, None))

    # ------------------------------------------------------------------ receiving
    def recv(self, timeout_s: float) -> tuple[int, Any] | None:
        mode = self.mode
        if mode == "one":
            msg = self.buses[0].recv(timeout_s)
            return None if msg is None else (0, msg)
        if mode == "shared":
            msg = self._first.recv(timeout_s)
            return None if msg is None else (self._by_channel[msg.channel], msg)
        if mode == "threads":
            try:
                item = self._queue.get(timeout=timeout_s) if timeout_s > 0 else self._queue.get_nowait()
            except queue.Empty:
                return None
            if item[0] < 0:
                self._raise()
            return item
        if self._pending:
            return self._pending.popleft()
        ready, _, _ = select.select(self._fds, [], [], max(timeout_s, 0.0))
        if not ready:
            return None
        pending = self._pending
        for fd in ready:
            i = self._index[fd]
            msg = self.buses[i].recv(0.0)
            if msg is not None:
                pending.append((i, msg))
        return pending.popleft() if pending else None

    def _raise(self) -> None:
        exc, self._error = self._error, None
        if exc is not None:
            raise exc

    def close(self) -> None:
        self._running = False
        for t in self._threads:
            t.join(READER_SLICE_S * 4)
        self._threads.clear()
        if self._own_queues:
            self._unshare()
        self._raise()  # a reader that failed after the last recv


__all__ = ["BusSet"]
