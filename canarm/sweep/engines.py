"""Engines: the same points run in this process, on local worker processes, or on a Dask
cluster; each yields the points' rows as they finish.

``--workers 1`` runs in this process; more workers (default: every core this process may use)
is a `concurrent.futures.ProcessPoolExecutor` whose workers are forked from a forkserver (so a
script calling `run_sweep` needs the usual ``if __name__ == "__main__":`` guard, as with any
spawn/forkserver pool); ``--cluster ADDRESS`` (or ``engine: {cluster: ADDRESS}``) submits the
same points to a running Dask distributed scheduler (``pip install canarm[cluster]``).  The
engine changes how fast, never what: rows are the same bits whichever ran them.
"""

from __future__ import annotations

import concurrent.futures as cf
import itertools
import multiprocessing
import multiprocessing.context
import multiprocessing.forkserver
import os
import signal
from pathlib import Path
from typing import Any, Iterator, Sequence

from ..interrupt import StopFlag
from ..scenario import ScenarioError
from .point import Task, one_line, run_point

#: How long ``--cluster`` waits for the scheduler before it gives up.
CLUSTER_CONNECT_TIMEOUT_S = 10


def default_workers() -> int:
    """Every core this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def run_serial(tasks: Sequence[Task], stop: StopFlag | None = None) -> Iterator[dict]:
    """In this process; ``stop`` also ends the running point early (it is then not a row)."""
    for t in tasks:
        if stop:
            return
        yield run_point(t, stop)


#: In a worker process: set by its first SIGINT (Ctrl-C reaches the whole process group), read
#: by the running lockstep loop, which then shuts its drives down and ends the run early.
_WORKER_STOP: StopFlag | None = None


def _worker_init() -> None:
    global _WORKER_STOP
    flag = _WORKER_STOP = StopFlag()

    def handler(signum: int, _frame: object) -> None:
        if flag:  # a second Ctrl-C: stop now
            raise KeyboardInterrupt(signal.Signals(signum).name)
        flag.request(f"{signal.Signals(signum).name} received")

    signal.signal(signal.SIGINT, handler)


def _run_in_worker(task: Task) -> dict[str, Any]:
    return run_point(task, _WORKER_STOP)


def _process_context() -> multiprocessing.context.BaseContext:
    """Workers forked from a clean server process that has imported canarm once (fast to
    start, and safe when this process runs threads, e.g. a Dask client); spawn where there
    is no forkserver."""
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["canarm.sweep.engines", "canarm.run.lockstep", "canarm.run.report"])
        _start_forkserver_importing_this_canarm()
        return ctx
    return multiprocessing.get_context("spawn")


def _start_forkserver_importing_this_canarm() -> None:
    """The forkserver is ``python -c ...`` in this process's working directory, so it puts that
    directory first on its path (Python 3.11 ignores the parent's path there): started from a
    checkout, it would import the checkout's pure-Python canarm while this process runs an
    installed, compiled one (`canarm.compiled`), and every point would run at the slower speed.
    When canarm does not come from the working directory, the server starts with
    PYTHONSAFEPATH (no working directory on its path), so it imports what this process did."""
    if Path(__file__).resolve().parents[2] == Path.cwd().resolve():
        return  # canarm is the working directory's own (a checkout's tests, an editable install)
    old = os.environ.get("PYTHONSAFEPATH")
    os.environ["PYTHONSAFEPATH"] = "1"
    try:
        multiprocessing.forkserver.ensure_running()
    finally:
        if old is None:
            os.environ.pop("PYTHONSAFEPATH", None)
        else:
            os.environ["PYTHONSAFEPATH"] = old


def run_processes(tasks: Sequence[Task], workers: int, stop: StopFlag | None = None) -> Iterator[dict]:
    """A process pool with a bounded window of submitted points, so an interruption cancels
    few queued ones and memory does not grow with the study. Once ``stop`` is set nothing more
    is submitted, and what the pool has already taken (at most the window) is waited for: a
    point that completes is a row, one the workers' own Ctrl-C ended is not."""
    window = 2 * workers
    todo = iter(tasks)
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=_process_context(),
                                initializer=_worker_init) as pool:
        pending: set[cf.Future] = set()
        try:
            for t in itertools.islice(todo, window):
                pending.add(pool.submit(_run_in_worker, t))
            while pending:
                done, pending = cf.wait(pending, timeout=0.25, return_when=cf.FIRST_COMPLETED)
                if stop:
                    todo = iter(())
                    for f in pending:
                        f.cancel()  # the queued ones; a running one cannot be, and is waited for
                for f in done:
                    if f.cancelled():
                        continue
                    if not stop:  # a row yielded earlier in this batch may have set it
                        for t in itertools.islice(todo, 1):
                            pending.add(pool.submit(_run_in_worker, t))
                    yield f.result()
        finally:
            for f in pending:
                f.cancel()


def _dask_client(address: str) -> Any:
    try:
        from distributed import Client
    except ImportError:
        raise ScenarioError("--cluster needs Dask distributed: pip install 'canarm[cluster]'") from None
    try:
        return Client(address, timeout=f"{CLUSTER_CONNECT_TIMEOUT_S}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ScenarioError(f"--cluster {address}: cannot connect to a Dask scheduler ({one_line(exc)})") from None


def run_dask(tasks: Sequence[Task], address: str, fingerprint: str, stop: StopFlag | None = None) -> Iterator[dict]:
    """The same points on a running Dask distributed scheduler, a bounded window at a time.
    Connects before it returns (a bad address is a `ScenarioError` now, not at the first row).
    Once ``stop`` is set, the points not finished yet are cancelled on the cluster."""
    client = _dask_client(address)
    return _dask_rows(client, tasks, fingerprint, stop)


def _dask_rows(client: Any, tasks: Sequence[Task], fingerprint: str, stop: StopFlag | None) -> Iterator[dict]:
    """A task lost by the engine itself (e.g. a worker that died on it: ``KilledWorker``) is a row."""
    from distributed import as_completed

    try:
        window = max(4, 2 * sum(client.nthreads().values()))
        todo = iter(tasks)
        by_future: dict[Any, Task] = {}

        def submit(t: Task) -> Any:
            f = client.submit(run_point, t, key=f"canarm-sweep-{fingerprint[:12]}-{t.point.id}", pure=False)
            by_future[f] = t
            return f

        ac = as_completed([submit(t) for t in itertools.islice(todo, window)], loop=client.loop)
        try:
            for f in ac:
                if stop:
                    break
                t = by_future.pop(f)
                for nxt in itertools.islice(todo, 1):
                    ac.add(submit(nxt))
                try:
                    row = f.result()
                except Exception as exc:  # the engine lost this point; the others go on
                    p = t.point
                    row = {"point": p.id, "index": p.index, "sample": p.sample, **p.values, "status": "error",
                           "failed": True, "reason": f"engine: {type(exc).__name__}: {one_line(exc)}"}
                yield row
        finally:
            if by_future:
                client.cancel(list(by_future))
    finally:
        client.close()
