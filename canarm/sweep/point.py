"""One point's run: a `Task` (plain data that pickles to any worker) in, one results row out,
with the convergence times and the results columns of a study."""

from __future__ import annotations

import math
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controller.adaptive import ConfigurationError

from ..interrupt import StopFlag
from ..scenario import ScenarioError
from .expansion import Point, point_scenario
from .study import Convergence, Study

#: Columns that measure the machine, not the run (left out of determinism checks).
TIMING_COLUMNS = ("wall_s", "cpu_s")


def convergence_times(t_s: Any, estimates: Any, true: Any, conv: Convergence, period_s: float) -> list[float]:
    """Per parameter (columns), the first time after which the estimate stays within the band
    around the (possibly changing) true value to the end of the run; NaN if it ends outside,
    or entered less than ``min_hold_s`` before the end."""
    import numpy as np

    t = np.asarray(t_s, dtype=float)
    est, tru = np.atleast_2d(np.asarray(estimates, dtype=float)), np.atleast_2d(np.asarray(true, dtype=float))
    if est.shape[0] != len(t):
        est, tru = est.T, tru.T
    if len(t) == 0:
        return [math.nan] * est.shape[1]
    end_s = t[-1] + period_s
    band = np.maximum(conv.tolerance_abs, conv.tolerance_percent / 100.0 * np.abs(tru))
    inside = np.abs(est - tru) <= band
    out = []
    for j in range(est.shape[1]):
        if not inside[-1, j]:
            out.append(math.nan)
            continue
        outside = np.flatnonzero(~inside[:, j])
        t_in = float(t[outside[-1] + 1]) if len(outside) else float(t[0])
        out.append(t_in if end_s - t_in >= conv.min_hold_s else math.nan)
    return out


def columns(study: Study) -> list[str]:
    cols = ["point", "index", "sample", *study.axes, "seed", "status", "failed", "reason"]
    for p in study.names:
        cols += [f"true_{p}", f"final_{p}", f"error_{p}", f"converge_s_{p}"]
    cols.append("converge_s")
    cols += [f"rms_e{j}_rad" for j in range(1, study.n_joints + 1)]
    cols += [f"max_e{j}_rad" for j in range(1, study.n_joints + 1)]
    # the drives' torque limit: the share of cycles with a joint clamped, the tail window's
    # clamped cycles (any joint) and the rehearsal verdict (report.json saturation)
    cols += ["resets", "clamped_percent", "clamped_tail_cycles", "valid_rehearsal", "simulated_s", *TIMING_COLUMNS]
    return cols


@dataclass(frozen=True)
class Task:
    """What a worker needs for one point (plain data: pickles to any process or cluster)."""

    point: Point
    base: dict
    seed_fixed: bool
    convergence: Convergence


def one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def run_point(task: Task, stop: StopFlag | None = None) -> dict[str, Any]:
    """Run one point in lockstep and return its row. Never raises for a bad point: an invalid
    scenario, a failed run or an unexpected error is a row with ``failed`` and the reason.
    A run that ``stop`` ended early comes back with status ``interrupted`` (not a result)."""
    from ..run.lockstep import run_lockstep
    from ..run.report import build_report

    p = task.point
    row: dict[str, Any] = {"point": p.id, "index": p.index, "sample": p.sample, **p.values,
                           "seed": p.values.get("seed", task.base["seed"]) if task.seed_fixed else p.seed}
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        s = point_scenario(task.base, p.values, None if task.seed_fixed else p.seed)
        result = run_lockstep(s, stop=stop)
    except (ScenarioError, ConfigurationError) as exc:
        return {**row, "status": "invalid", "failed": True, "reason": one_line(exc),
                "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}
    except Exception as exc:  # an engine fault on this point: recorded as its row, with where it happened
        where = traceback.extract_tb(exc.__traceback__)[-1]
        return {**row, "status": "error", "failed": True,
                "reason": f"{type(exc).__name__}: {one_line(exc)} (at {Path(where.filename).name}:{where.lineno})",
                "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}
    row.update(status=result.status, failed=result.status != "completed", reason=result.error or "",
               resets=result.resets, simulated_s=result.cycles_done * result.setup.period_s, wall_s=result.wall_s,
               cpu_s=time.process_time() - c0)
    if result.status != "completed":
        return row
    rep = build_report(result)
    par = rep["parameters"]
    conv = convergence_times(result.t_s, result.estimates, result.true_parameters, task.convergence,
                             result.setup.period_s)
    for name, t, f, e, c in zip(par["names"], par["true"], par["final"], par["error"], conv):
        row.update({f"true_{name}": t, f"final_{name}": f, f"error_{name}": e, f"converge_s_{name}": c})
    row["converge_s"] = math.nan if any(math.isnan(c) for c in conv) else max(conv)
    for j, (rms, mx) in enumerate(zip(rep["tracking"]["rms_error_rad"], rep["tracking"]["max_abs_error_rad"]), 1):
        row[f"rms_e{j}_rad"], row[f"max_e{j}_rad"] = rms, mx
    sat = rep["saturation"]
    row.update(clamped_percent=sat["percent_any_clamped"],
               clamped_tail_cycles=max((x["tail_cycles_clamped"] for x in sat["joints"]), default=0),
               valid_rehearsal=sat["valid_rehearsal"])
    return row
