"""What the real-time loop does around the command path, so that the path itself stays short:
frames for bus.log are kept as they are during the cycle and formatted after the RPDO1s are
out; bus.log and trace.csv reach their files from a background thread (`BackgroundFile`); and
the command path is timed (``t_cmd``: the last RPDO1 sent; ``update_ns``: the law alone;
``send_ns``: the time inside the interface's ``send`` calls, ``command_send_ns`` the part of it
inside the command path, i.e. the RPDOs' sends)."""

from __future__ import annotations

import time
from array import array
from typing import Any

from .writer import BackgroundFile


class _Buffer:
    """bus.log's listener during the loop: a frame is only appended."""

    def __init__(self, frames: list[Any]) -> None:
        self.on_message_received = frames.append


class _TimedSend:
    """A master's bus whose ``send`` is timed into the `LoopOutputs`; everything else is the bus's."""

    def __init__(self, bus: Any, out: "LoopOutputs") -> None:
        self._bus = bus
        self._base_send = bus.send
        self._out = out

    def send(self, msg: Any, timeout: float | None = None) -> None:
        mono = time.monotonic_ns
        t = mono()
        try:
            self._base_send(msg, timeout)
        finally:
            dt = mono() - t
            out = self._out
            out.send_ns += dt
            if out.in_command:
                out.command_send_ns += dt

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)


class LoopOutputs:
    """Installed on a `ControllerLoop` for the loop's duration; `close` restores it."""

    def __init__(self, loop: Any, update_ns: array) -> None:
        self.loop = loop
        master = loop.master
        self.log = master.listener
        self._frames: list[Any] = []
        if self.log is not None:
            master.listener = _Buffer(self._frames)
        self._log_frame = self.log.on_message_received if self.log is not None else None
        self._background: list[tuple[Any, BackgroundFile]] = []
        for owner in (self.log, getattr(loop.records, "trace", None)):
            if owner is not None and hasattr(owner, "file"):
                bg = BackgroundFile(owner.file)
                self._background.append((owner, bg))
                owner.file = bg
        self.t_cmd = 0
        self.law_ns = 0  # update() this cycle (the loop resets it)
        self.send_ns = 0  # inside the interface's send this cycle (the loop resets it)
        self.command_send_ns = 0  # ... of which in the command path (the RPDOs)
        self.in_command = False
        mono = time.monotonic_ns
        base_write = self._base_write = master.write
        base_update = self._base_update = loop.ctl.update
        self._masters = list(getattr(master, "masters", [master]))
        for m in self._masters:
            m.bus = _TimedSend(m.bus, self)

        def write(*args: Any, **kwargs: Any) -> list[int]:
            self.in_command = True
            try:
                raws = base_write(*args, **kwargs)
            finally:
                self.in_command = False
            self.t_cmd = mono()
            return raws

        def update(*args: Any, **kwargs: Any) -> Any:
            t = mono()
            out = base_update(*args, **kwargs)
            dt = mono() - t
            update_ns.append(dt)
            self.law_ns += dt
            return out

        master.write = write
        loop.ctl.update = update

    def flush(self) -> None:
        """Format the frames of this cycle into bus.log (after its RPDO1s are on the bus)."""
        frames = self._frames
        if frames:
            log_frame = self._log_frame
            for m in frames:
                log_frame(m)  # type: ignore[misc]
            frames.clear()
            flush = getattr(self.log, "flush", None)
            if flush is not None:  # BusLog buffers: format this cycle's frames now, not all at the end
                flush()

    def close(self) -> None:
        self.flush()
        master = self.loop.master
        master.listener = self.log
        master.write = self._base_write
        for m in self._masters:
            if isinstance(m.bus, _TimedSend):
                m.bus = m.bus._bus
        self.loop.ctl.update = self._base_update
        for owner, bg in self._background:
            owner.file = bg.file
            bg.close()
