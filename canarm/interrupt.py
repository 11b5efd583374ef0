"""Stopping a run on Ctrl-C or SIGTERM without raising into the middle of it.

A KeyboardInterrupt raised asynchronously can land inside python-can's queue operations or a
file write and leave a lock held or a frame half-sent; a control loop must not stop that way.
The signal handler only records the request; the loop sees it at the start of its next cycle
and shuts the drives down as it would at the end of a run.  A second signal is the user
insisting: that one raises KeyboardInterrupt.
"""

from __future__ import annotations

import signal
from contextlib import contextmanager
from typing import Iterator


class StopFlag:
    """Set by a signal handler (or a test), read by the loop once per cycle."""

    def __init__(self) -> None:
        self.reason: str | None = None

    def request(self, reason: str) -> None:
        if self.reason is None:
            self.reason = reason

    def __bool__(self) -> bool:
        return self.reason is not None


@contextmanager
def stop_on_signals(flag: StopFlag, signums: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)) -> Iterator[StopFlag]:
    """Within the block, the first SIGINT/SIGTERM sets ``flag``; the next one raises
    KeyboardInterrupt.  SIGINT is handled even when the parent started us with it ignored
    (as a non-interactive shell does for background jobs)."""

    def handler(signum: int, _frame: object) -> None:
        if flag:
            raise KeyboardInterrupt(signal.Signals(signum).name)
        flag.request(f"{signal.Signals(signum).name} received")

    previous = {s: signal.signal(s, handler) for s in signums}
    try:
        yield flag
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
