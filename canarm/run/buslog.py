"""``bus.log``: python-can's candump-format writer, buffered, with a fast path for the frames
canarm sends.

`CanutilsLogWriter` formats each frame as it arrives: a method call, a string of ``+=``
pieces, a check of every flag and one ``write`` per frame.  At five frames a lockstep cycle
that was about a tenth of the run.  `BusLog` is the same writer (a subclass, so its output,
its ``file`` and its ``stop`` are python-can's), changed in two ways:

* ``on_message_received`` only appends the frame to a list (it is the list's own ``append``,
  so the node's call costs no Python frame); `flush` formats the list into the file in one
  ``write``.  The lockstep loop flushes every few hundred cycles, and ``stop`` flushes the
  rest, so an interrupted run loses nothing.  Frames are immutable once sent (lockstep's
  buses share their payload), so a frame formatted later is the frame that was sent.
* a classical frame with an 11-bit id and no error, remote or FD flag is one f-string, and a
  run of frames with the same timestamp (a cycle's SYNC and PDOs) formats that time once;
  every other frame goes through python-can's own code.

* `log` takes a frame without a message object, as (time, id, data, is_rx, channel) of a
  classical 11-bit frame (what a node on a lockstep bus hands it, `canarm.run.lockbus`): kept
  in the same buffer, in order, and formatted as the fast path formats such a message.

A test checks that the output is byte for byte python-can's for any frames.
"""

from __future__ import annotations

from typing import Any

import can


_UNSET = object()  # no channel seen yet (None is a channel: the writer's default)


class BusLog(can.CanutilsLogWriter):
    def __init__(self, file: Any, channel: str = "vcan0", append: bool = False, **kwargs: Any) -> None:
        super().__init__(file, channel=channel, append=append, **kwargs)
        self._names: dict[Any, str] = {}  # msg.channel -> the name candump shows
        self._prefixes: dict[Any, dict[int, str]] = {}  # msg.channel -> id -> "<channel> <id>#"
        self._frames: list = []  # messages, and (time, id, data, is_rx, channel) of `log`
        self.on_message_received = self._frames.append  # type: ignore[method-assign]

    def log(self, timestamp: float, arbitration_id: int, data: bytes, is_rx: bool, channel: Any) -> None:
        """A classical frame with an 11-bit id, without a message object."""
        self._frames.append((timestamp, arbitration_id, data, is_rx, channel))

    def _name(self, channel: Any) -> str:
        name = self._names.get(channel)
        if name is None:
            c = channel if channel is not None else self.channel
            if isinstance(c, int) or (isinstance(c, str) and c.isdigit()):
                c = f"can{c}"
            name = self._names[channel] = str(c)
        return name

    def flush(self) -> None:
        """Format every frame received since the last flush into the file."""
        frames = self._frames
        if not frames:
            return
        lines: list[str] = []
        add = lines.append
        prefixes = self._prefixes
        last = self.last_timestamp
        if last is None:  # as python-can: the first frame's time is the floor for every later one
            first = frames[0]
            last = self.last_timestamp = (first[0] if type(first) is tuple else first.timestamp) or 0.0
        prev_ts = stamp = None
        channel: Any = _UNSET
        by_id: dict[int, str] = {}
        for msg in frames:
            if type(msg) is tuple:  # `log`: a classical 11-bit frame
                t, cid, data, is_rx, msg_channel = msg
            elif msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame or msg.is_fd:
                self.file.write("".join(lines))
                lines.clear()
                can.CanutilsLogWriter.on_message_received(self, msg)
                continue
            else:
                t, cid, data, is_rx, msg_channel = msg.timestamp, msg.arbitration_id, msg.data, msg.is_rx, msg.channel
            ts = t
            if ts != prev_ts or not ts:  # a cycle's frames share one time: formatted once
                if ts is None or ts < last:
                    ts = last
                prev_ts, stamp = t, f"({ts:f}) "
            # "<channel> <id>#", made once per channel and id
            if msg_channel is not channel:
                channel = msg_channel
                by_id = prefixes.get(channel)
                if by_id is None:
                    by_id = prefixes[channel] = {}
            prefix = by_id.get(cid)
            if prefix is None:
                prefix = by_id[cid] = f"{self._name(channel)} {cid:03X}#"
            add(f"{stamp}{prefix}{data.hex().upper()}{' R' if is_rx else ' T'}\n")
        frames.clear()
        self.file.write("".join(lines))

    def stop(self) -> None:
        self.flush()
        super().stop()
