"""``canarm sweep``: run a study's missing points on an engine into ``results.csv``, then the
summary and the plots. The one module that uses both the engines and the plots.

Resume: each finished row is appended to ``results.csv`` as one write, flushed and fsynced, by
this process only.  A re-run into the same ``--out`` reads the point ids already there and
runs only the others; ``study.json`` holds the study's fingerprint, and a different study in
the same directory is refused.  When every point has a row the file is rewritten (atomically)
in point order, so a finished ``results.csv`` does not depend on the engine or on
interruptions, except its timing columns ``wall_s`` and ``cpu_s``.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, TextIO

from ..interrupt import StopFlag
from ..scenario import ScenarioError
from .engines import default_workers, run_dask, run_processes, run_serial
from .expansion import expand
from .point import Task, columns, one_line
from .progress import SweepProgress
from .store import ResultStore
from .study import Study, load_study

STUDY_VERSION = 1
EXIT_OK = 0
EXIT_ENGINE_FAILED = 1
EXIT_INTERRUPTED = 130


@dataclass
class SweepOutcome:
    study: Study
    out_dir: Path
    total: int
    skipped: int                      # points that had a row before this run
    ran: list[str] = field(default_factory=list)  # ids of the points run now
    status: str = "completed"         # completed | limited | interrupted | engine failed
    error: str | None = None          # why the engine failed (not a point: those are rows)
    wall_s: float = 0.0
    rows: list[dict[str, str]] = field(default_factory=list)  # every row on disk, point order

    @property
    def failed(self) -> int:
        return sum(r["failed"] == "true" for r in self.rows)


def prepare_out(study: Study, out_dir: Path) -> None:
    """Create ``out_dir`` with ``study.json``, or check that the one there is this study."""
    from ..run.report import write_json

    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScenarioError(f"--out {out_dir}: cannot create the directory ({exc.strerror})") from None
    meta = out_dir / "study.json"
    if meta.exists():
        try:
            old = json.loads(meta.read_text())
        except ValueError:
            raise ScenarioError(f"{meta}: not valid JSON; use another --out") from None
        if old.get("fingerprint") != study.fingerprint:
            raise ScenarioError(f"--out {out_dir}: holds results of another study ({old.get('name')!r}, or this one "
                                "changed since); use another --out")
        return
    if (out_dir / "results.csv").exists():
        raise ScenarioError(f"--out {out_dir}: has a results.csv but no study.json; use another --out")
    from importlib.metadata import PackageNotFoundError, version

    try:
        canarm_version = version("canarm")
    except PackageNotFoundError:  # running from a checkout that is not installed
        canarm_version = None
    write_json(meta, {"canarm_sweep": STUDY_VERSION, "name": study.name, "source": study.source,
                      "fingerprint": study.fingerprint, "canarm_version": canarm_version,
                      "points": study.size, "study": study.normalized()})


def run_sweep(study: Study, out_dir: Path, *, workers: int | None = None, cluster: str | None = None,
              limit: int | None = None, progress: TextIO | None = None,
              on_row: Callable[[dict], None] | None = None, stop: StopFlag | None = None) -> SweepOutcome:
    """Run the points of ``study`` that have no row in ``out_dir/results.csv`` yet. Setting
    ``stop`` (the CLI does on Ctrl-C or SIGTERM) ends the sweep after the running points."""
    out_dir = Path(out_dir)
    prepare_out(study, out_dir)
    store = ResultStore(out_dir / "results.csv", columns(study))
    existing = store.read()
    points = expand(study)
    missing = [p for p in points if p.id not in existing]
    if limit is not None:
        missing = missing[:limit]
    tasks = [Task(p, study.base, study.seed_fixed, study.convergence) for p in missing]
    outcome = SweepOutcome(study, out_dir, total=len(points), skipped=len(existing))
    workers = max(1, min(workers or default_workers(), len(tasks) or 1))
    if cluster:
        rows = run_dask(tasks, cluster, study.fingerprint, stop)
        engine = f"Dask cluster {cluster}"
    elif workers == 1:
        rows = run_serial(tasks, stop)
        engine = "1 worker (this process)"
    else:
        rows = run_processes(tasks, workers, stop)
        engine = f"{workers} local worker processes"
    if progress is not None:
        progress.write(f"sweep {study.name}: {len(points)} points, {len(existing)} with results already, "
                       f"running {len(tasks)} on {engine}, into {out_dir}/results.csv\n")
    prog = SweepProgress(f"sweep {study.name}", len(points), len(existing), len(tasks), progress)
    t0 = time.perf_counter()
    store.open()
    try:
        for row in rows:
            if row.get("status") == "interrupted":  # a worker got the Ctrl-C: this point is not done
                raise KeyboardInterrupt
            existing[row["point"]] = store.append(row)
            outcome.ran.append(row["point"])
            prog.update(bool(row.get("failed")))
            if on_row is not None:
                on_row(row)
    except KeyboardInterrupt:
        outcome.status = "interrupted"
    except cf.process.BrokenProcessPool as exc:  # a worker process died (OOM killer, a signal): no row to blame
        outcome.status = "engine failed"
        outcome.error = f"a local worker process died ({one_line(exc)})"
    finally:
        close = getattr(rows, "close", None)
        if close is not None:
            close()  # cancels what is queued, waits for what is running
        store.close()
        prog.finish()
        outcome.wall_s = time.perf_counter() - t0
    if outcome.status == "completed" and len(existing) < len(points):
        outcome.status = "interrupted" if stop else "limited"
    if len(existing) == len(points):
        store.rewrite_sorted(existing.values())
    outcome.rows = sorted(existing.values(), key=lambda r: int(r["index"]))
    return outcome


# ---------------------------------------------------------------- command line

def cmd_sweep(args: argparse.Namespace) -> int:
    from .plots import summary_table, write_plots

    study = load_study(args.study)
    for flag, v in (("--workers", args.workers), ("--limit", getattr(args, "limit", None))):
        if v is not None and v < 1:
            raise ScenarioError(f"{flag}: expected an integer >= 1, got {v}")
    out = Path(args.out) if args.out else Path("sweeps") / study.name
    cluster = args.cluster or study.cluster
    outcome = run_sweep(study, out, workers=args.workers or study.workers, cluster=cluster,
                        limit=getattr(args, "limit", None), progress=None if args.quiet else sys.stderr,
                        stop=getattr(args, "stop", None))  # cli.main sets it on Ctrl-C / SIGTERM
    done = len(outcome.rows)
    if outcome.status == "interrupted":
        print(f"sweep {study.name}: interrupted; {done} of {outcome.total} points have results in "
              f"{out}/results.csv; run the same command again to finish the other {outcome.total - done}",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    if outcome.status == "engine failed":
        print(f"sweep {study.name}: {outcome.error}; {done} of {outcome.total} points have results in "
              f"{out}/results.csv; run the same command again to resume", file=sys.stderr)
        return EXIT_ENGINE_FAILED
    text = summary_table(study, outcome.rows)
    (out / "summary.txt").write_text(text + "\n")
    print(text)
    plots = [] if getattr(args, "no_plots", False) or not outcome.rows else write_plots(out, study, outcome.rows)
    rate = len(outcome.ran) / outcome.wall_s * 60 if outcome.wall_s > 0 else 0.0
    print(f"ran {len(outcome.ran)} points in {outcome.wall_s:.1f} s ({rate:.1f} runs/min), "
          f"{outcome.skipped} had results already; {outcome.failed} of {done} failed")
    if outcome.status == "limited":
        print(f"stopped at --limit: {outcome.total - done} points remain; run again to continue")
    print(f"outputs: {out}/ (results.csv, study.json, summary.txt{''.join(', ' + p.name for p in plots)})")
    return EXIT_OK
