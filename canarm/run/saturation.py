"""How often the drives' torque limits shaped a run: report.json ``saturation``, its summary
lines and the rehearsal verdict, from the run's per-cycle clamp codes (`RunResult.clamped`).

A run whose joints are clamped on more than ``output.max_clamped_percent`` of the cycles, or on
any cycle of the tail window (``output.tail_s``), is not a valid rehearsal: what it measured is
the drives' torque limit, not the controller.  Its status stays what it was.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from controller.node import CLAMP_DRIVE, CLAMP_MASTER

from .records import RunResult

VERDICT = "not a valid rehearsal: the drives' torque limit"


def _longest_run(flags: np.ndarray) -> int:
    """The longest run of consecutive true values."""
    if not flags.any():
        return 0
    padded = np.concatenate(([0], flags.astype(np.int8), [0]))
    edges = np.flatnonzero(np.diff(padded))
    return int((edges[1::2] - edges[::2]).max())


def saturation_section(result: RunResult) -> dict[str, Any]:
    s = result.setup.scenario
    period = result.setup.period_s
    codes = result.clamped
    cycles = len(codes)
    n_tail = min(cycles, max(1, int(round(s.output.tail_s / period)))) if cycles else 0
    share = s.output.max_clamped_percent
    joints = []
    for j, lim in enumerate(result.limits):
        col = codes[:, j] if cycles else np.zeros(0, dtype=np.int8)
        on = col != 0
        count = int(on.sum())
        sent = np.abs(result.torque_Nm[:, j]) if cycles else np.zeros(0)
        free = np.where(on, -1.0, sent)  # |torque| of the cycles not clamped (demanded = sent there)
        k_free = int(np.argmax(free)) if cycles else 0
        peak, peak_t = (float(free[k_free]), float(result.t_s[k_free])) if cycles and free[k_free] >= 0 else (0.0, None)
        if lim["peak_clamped_Nm"] is not None and lim["peak_clamped_Nm"] > peak:
            peak, peak_t = lim["peak_clamped_Nm"], lim["peak_clamped_t_s"] - result.trajectory_start_bus_s
        first = int(np.argmax(on)) if count else None
        joints.append({
            "joint": j + 1, "node": lim["node"],
            "limit_Nm": lim["limit_Nm"], "limit_source": lim["source"], "master_limit_Nm": lim["master_limit_Nm"],
            "cycles_clamped": count,
            "percent": 100.0 * count / cycles if cycles else 0.0,
            "by_master": int((col == CLAMP_MASTER).sum()), "by_drive": int((col == CLAMP_DRIVE).sum()),
            "longest_run_cycles": _longest_run(on),
            "first_t_s": float(result.t_s[first]) if first is not None else None,
            "tail_cycles_clamped": int(on[-n_tail:].sum()) if n_tail else 0,
            # the largest |torque| the law asked for, and when (trajectory time)
            "peak_demand_Nm": peak, "peak_demand_t_s": peak_t,
            # statusword bit 11 "internal limit active", where a TPDO carried the statusword
            "statuswords": lim["statuswords"], "statusword_bit11": lim["statusword_bit11"],
        })
    any_on = (codes != 0).any(axis=1) if cycles else np.zeros(0, dtype=bool)
    reasons = []
    over = [x for x in joints if x["percent"] > share]
    if over:
        reasons.append("joint " + ", ".join(f"{x['joint']} clamped on {x['percent']:.1f} %" for x in over)
                       + f" of the cycles (more than {share:g} %)")
    tail = [x for x in joints if x["tail_cycles_clamped"]]
    if tail:
        reasons.append("joint " + ", ".join(f"{x['joint']} on {x['tail_cycles_clamped']}" for x in tail)
                       + f" of the {n_tail} cycles of the tail window (the last {s.output.tail_s:g} s)")
    return {
        "policy": s.controller.saturation,
        "cycles": cycles,
        "cycles_any_clamped": int(any_on.sum()),
        "percent_any_clamped": 100.0 * float(any_on.sum()) / cycles if cycles else 0.0,
        "frozen_updates": result.frozen_updates,
        "max_clamped_percent": share,
        "tail_s": s.output.tail_s,
        "joints": joints,
        "warnings": list(result.limit_warnings),
        # the torque the desired trajectory needs against each joint's limit in force (feasibility)
        "feasibility": result.feasibility or None,
        "valid_rehearsal": not reasons,
        "verdict": f"{VERDICT} ({'; '.join(reasons)})" if reasons else None,
    }


def summary_lines(section: dict[str, Any]) -> list[str]:
    """One line per joint whose torque was clamped, then the verdict (nothing when none was)."""
    lines = [f"warning: {w}" for w in section.get("warnings", [])]
    feasible = section.get("feasibility") or {}
    for x in feasible.get("joints", []):
        if not x["fits"]:
            lines.append(f"warning: joint {x['joint']} (node {x['node']}): the desired trajectory needs "
                         f"{x['peak_Nm']:.1f} N·m at t = {x['t_s']:.3f} s, above its torque limit of {x['limit_Nm']:g} N·m")
    for x in section.get("joints", []):
        if not x["cycles_clamped"] and not x["statusword_bit11"]:
            continue
        source = "the master's own limit" if x["limit_source"] == "master" else "the drive's 0x6072"
        bit11 = (f"; statusword bit 11 in {x['statusword_bit11']} of {x['statuswords']} statuswords"
                 if x["statuswords"] else "")
        lines.append(f"saturation: joint {x['joint']} (node {x['node']}) clamped on {x['cycles_clamped']} of "
                     f"{section['cycles']} cycles ({x['percent']:.1f} %) at {x['limit_Nm']:g} N·m ({source}), "
                     f"longest {x['longest_run_cycles']} in a row, first at t = {x['first_t_s']:.3f} s, peak demand "
                     f"{x['peak_demand_Nm']:.1f} N·m at t = {x['peak_demand_t_s']:.3f} s{bit11}")
    if section.get("verdict"):
        lines.append(f"verdict: {section['verdict']}")
    return lines
