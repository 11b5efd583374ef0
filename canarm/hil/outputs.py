"""What the real-time loop does around the command path, so that the path itself stays short:
frames for bus.log are kept as they are during the cycle and formatted after the RPDO1s are
out; bus.log and trace.csv reach their files from a background thread (`BackgroundFile`); and
the command path is timed (``t_cmd``: the last RPDO1 sent; ``update_ns``: the law alone)."""

from __future__ import annotations

import time
from array import array
from typing import Any

from .writer import BackgroundFile


class _Buffer:
    """bus.log's listener during the loop: a frame is only appended."""

    def __init__(self, frames: list[Any]) -> None:
        self.on_message_received = frames.append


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
        mono = time.monotonic_ns
        base_write = self._base_write = master.write
        base_update = self._base_update = loop.ctl.update

        def write(*args: Any, **kwargs: Any) -> list[int]:
            raws = base_write(*args, **kwargs)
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
        self.loop.ctl.update = self._base_update
        for owner, bg in self._background:
            owner.file = bg.file
            bg.close()
