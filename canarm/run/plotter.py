"""A child process that imports matplotlib while the lockstep loop runs, then draws the run's
PNGs (`canarm.run.plots.write_plots`) when the run is done.

Importing matplotlib costs ~0.3 s, as much as drawing every PNG of the paper run (callgrind:
2.25 G instructions against ~2.6 G). ``canarm run`` forks this child before the loop, so on a
machine with a second core the import is off the run's critical path; the finished result
reaches the child pickled through a pipe (4.6 MB, ~5 ms for 30 s at 1 kHz). The PNGs are the
same bytes as drawn in-process (a test checks).

The child is forked only from a process with no other thread (forking one that has threads
can deadlock the child on a lock some thread held); otherwise, and where there is no ``fork``,
the PNGs are drawn in this process, as `write_plots` always did. A failure in the child comes
back as `PlotError` with the child's traceback; a child that dies says so.
"""

from __future__ import annotations

import multiprocessing
import signal
import sys
import threading
import traceback
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from multiprocessing.connection import Connection

    from .records import RunResult

#: Seconds the child may take to exit once told there is nothing to draw.
_EXIT_WAIT_S = 5.0


class PlotError(RuntimeError):
    """The plotting process failed (its traceback is the message) or died."""


def _child(conn: Connection, parents_end: Connection) -> None:
    parents_end.close()  # forked with it: closed here, so that the parent's death is an EOF on ours
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle; it tells us
    from .plots import write_plots  # matplotlib, while the parent runs the loop

    try:
        job = conn.recv()
    except EOFError:  # the parent is gone (killed): nothing to draw for
        return
    if job is None:
        return
    try:
        conn.send(("ok", write_plots(*job)))
    except BaseException:  # recorded: the parent raises it as PlotError
        conn.send(("error", traceback.format_exc()))


class Plotter:
    """``with Plotter() as p: ... p.write_plots(out, result, baseline)``: the PNGs, drawn by the
    child started on entry (or in this process, see the module's docstring). Leaving the block
    without drawing ends the child."""

    def __init__(self, fork: bool = True) -> None:
        self._fork = fork  # False: no child (a run without plots), `write_plots` draws here
        self._proc: Any = None
        self._conn: Connection | None = None

    def __enter__(self) -> Plotter:
        if self._fork and threading.active_count() == 1 and "fork" in multiprocessing.get_all_start_methods():
            ctx = multiprocessing.get_context("fork")
            for stream in (sys.stdout, sys.stderr):  # else the child would write our buffered text again
                stream.flush()
            self._conn, child_conn = ctx.Pipe()
            self._proc = ctx.Process(target=_child, args=(child_conn, self._conn), name="canarm-plots", daemon=True)
            self._proc.start()
            child_conn.close()
        return self

    @property
    def forked(self) -> bool:
        return self._proc is not None

    def write_plots(self, out_dir: Path, result: RunResult, baseline: RunResult | None = None) -> list[Path]:
        if self._conn is None:
            from .plots import write_plots

            return write_plots(out_dir, result, baseline)
        conn, self._conn = self._conn, None
        try:
            conn.send((out_dir, result, baseline))
            status, value = conn.recv()
        except (EOFError, BrokenPipeError, ConnectionResetError):
            self._proc.join(_EXIT_WAIT_S)
            raise PlotError(f"the plotting process died (exit code {self._proc.exitcode})") from None
        finally:
            conn.close()
        self._proc.join(_EXIT_WAIT_S)
        if status != "ok":
            raise PlotError(f"drawing the plots failed in the plotting process:\n{value}")
        return value

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._conn is not None:  # nothing drawn: tell the child, which then exits
            try:
                self._conn.send(None)
            except (BrokenPipeError, ConnectionResetError):
                pass  # it is gone already; join below reaps it
            self._conn.close()
            self._conn = None
        if self._proc is not None:
            self._proc.join(_EXIT_WAIT_S)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join()
