"""report.json and the terminal summary, built from a `RunResult`.

Everything in the report is a pure function of the run's records, so two lockstep runs of
one scenario and seed give the same report except the machine-timing fields listed in
`MACHINE_FIELDS`.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from protocol.busload import bus_load_percent

from ..scenario.schema import to_plain
from .records import RunResult
from .saturation import saturation_section
from .saturation import summary_lines as saturation_lines

#: Report fields that measure the machine, not the run (excluded from determinism checks).
MACHINE_FIELDS = ("timing.wall_s", "timing.speed_factor")

REPORT_VERSION = 1


def _floats(a: Any) -> list[float]:
    return [float(x) for x in np.asarray(a).ravel()]


def tracking(result: RunResult) -> dict[str, Any]:
    tail_s = result.setup.scenario.output.tail_s
    e = result.error_rad
    n_tail = min(len(e), max(1, int(round(tail_s / result.setup.period_s))))
    if len(e) == 0:
        nan = [math.nan] * result.setup.model.n_joints
        return {"tail_s": tail_s, "rms_error_rad": nan, "max_abs_error_rad": nan, "rms_error_all_rad": nan}
    tail = e[-n_tail:]
    return {
        "tail_s": tail_s,
        "rms_error_rad": _floats(np.sqrt(np.mean(tail**2, axis=0))),
        "max_abs_error_rad": _floats(np.max(np.abs(e), axis=0)),
        "rms_error_all_rad": _floats(np.sqrt(np.mean(e**2, axis=0))),
    }


def _load(frame_lengths: dict, seconds: float, bitrate: float) -> float:
    traffic: dict[int, float] = {}
    for (_kind, dlc), count in frame_lengths.items():
        traffic[dlc] = traffic.get(dlc, 0.0) + count / seconds if seconds > 0 else 0.0
    # Worst-case bit stuffing, kernel frame-length formula (include/linux/can/length.h).
    return bus_load_percent(traffic, bitrate) if traffic else 0.0


def bus_section(result: RunResult) -> dict[str, Any]:
    bitrate = result.setup.scenario.bus.bitrate
    seconds = result.bus_time_s
    if result.buses:  # several buses: each its own section; the totals below are over all of them
        rates = {b.channel: b.bitrate or bitrate for b in result.setup.scenario.bus.buses}
        per_bus = [{"channel": b["channel"], "nodes": b["nodes"], "bitrate": rates.get(b["channel"], bitrate),
                    "frames": dict(sorted(b["frames"].items())), "frames_total": int(sum(b["frames"].values())),
                    "load_percent": _load(b["frame_lengths"], b["seconds"], rates.get(b["channel"], bitrate))}
                   for b in result.buses]
        return {"buses": per_bus, "frames": dict(sorted(result.bus_frames.items())),
                "frames_total": int(sum(result.bus_frames.values())), "seconds": seconds,
                "lost_frames": result.lost_frames, "rx_errors": result.rx_errors}
    return {
        "bitrate": bitrate,
        "frames": dict(sorted(result.bus_frames.items())),
        "frames_total": int(sum(result.bus_frames.values())),
        "seconds": seconds,
        "load_percent": _load(result.bus_frame_lengths, seconds, bitrate),
        # Frames a node sent that never reached the bus: the fault injector's drops and cuts
        # (the virtual bus itself delivers every frame).
        "lost_frames": result.lost_frames,
        "rx_errors": result.rx_errors,
    }


def build_report(result: RunResult, baseline: RunResult | None = None) -> dict[str, Any]:
    """The report of a run, as report.json holds it: parameters, tracking, adaptation, bus,
    timing, drives, events and the resolved scenario (and the baseline's tracking, compared,
    when ``baseline`` is given)."""
    setup = result.setup
    s = setup.scenario
    names = list(setup.names)
    r = len(names)
    est = result.estimates
    c = s.controller
    true_end = _floats(result.true_parameters[-1]) if len(result.true_parameters) else list(setup.true_parameters)
    final = _floats(est[-1]) if len(est) else list(setup.initial_estimates)
    low = np.array(setup.low) - c.delta
    high = np.array(setup.high) + c.delta
    within = bool(len(est) == 0 or (np.all(est > low) and np.all(est < high)))
    simulated_s = result.cycles_done * setup.period_s
    report: dict[str, Any] = {
        "canarm_report": REPORT_VERSION,
        "status": result.status,
        "error": result.error,
        "parameters": {
            "names": names,
            "true": true_end,
            "initial": list(setup.initial_estimates),
            "final": final,
            "error": [f - t for f, t in zip(final, true_end)],
            "error_percent": [100.0 * (f - t) / t if t else None for f, t in zip(final, true_end)],
        },
        "tracking": tracking(result),
        "adaptation": {
            "enabled": result.adaptive,
            "resets": result.resets,
            "estimate_min": _floats(est.min(axis=0)) if len(est) else final,
            "estimate_max": _floats(est.max(axis=0)) if len(est) else final,
            "within_bounds_delta": within,
            # Every cycle's update solves with M^ by Cholesky/closed form, which refuses a
            # matrix that is not positive definite; a completed adaptive run proves it held.
            "mass_matrix_positive_definite": not result.mass_matrix_not_pd,
            **({"bodies": [b.name for b in setup.bodies],
                "consistency_projections": result.projections,
                # after every update each adapted body passed J_L - eps 1 > 0 (dynamics.inertia)
                "bodies_consistent_every_cycle": result.inconsistent_cycles == 0} if setup.bodies else {}),
        },
        "bus": bus_section(result),
        # how often the drives' torque limits clamped the torque, and the rehearsal verdict
        "saturation": saturation_section(result),
        "timing": {
            "mode": "lockstep",
            "rate_hz": s.timing.rate_hz,
            "cycles": result.cycles_done,
            "bringup_cycles": result.bringup_cycles,
            "trajectory_start_bus_s": result.trajectory_start_bus_s,
            "simulated_s": simulated_s,
            "wall_s": result.wall_s,
            "speed_factor": simulated_s / result.wall_s if result.wall_s > 0 else None,
        },
        "drives": {"nodes": list(s.bus.nodes), "final_state": result.drive_states,
                   # bus time each drive's SDO commissioning took (before NMT start)
                   "commissioning_s": {str(n): t for n, t in result.commissioning_s.items()},
                   # what the master read from each drive (0x6076, 0x608F, 0x6072) and converts with
                   "scaling": {str(n): v for n, v in result.drive_scaling.items()},
                   # how bring-up found each drive (boot-up, heartbeat, SDO probe, after reset) and when
                   "found": {str(n): v for n, v in result.drives_found.items()},
                   # what each drive's SDO commissioning read and wrote (kept when bring-up stopped)
                   "commissioned": {str(n): v for n, v in result.commissioned.items()}},
        "plant_events": [{**e, "value": to_plain(e["value"])} for e in result.plant_events],  # a payload: its fields
        "events": result.events,
        "scenario": s.to_dict(),
    }
    if r == 0:
        report["parameters"]["error_percent"] = []
    if baseline is not None:
        base_track = tracking(baseline)
        report["baseline"] = {
            "status": baseline.status,
            "tracking": base_track,
            "rms_ratio_baseline_over_adaptive": [
                b / a if a > 0 else None for a, b in zip(report["tracking"]["rms_error_rad"], base_track["rms_error_rad"])
            ],
        }
    return report


def write_json(path: Path, data: Any) -> None:
    """Write atomically (temp file + rename), so a report on disk is always complete."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2, allow_nan=True)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def summary_table(report: dict[str, Any]) -> str:
    """The terminal summary: estimates against the truth, servo error, speed."""
    p = report["parameters"]
    lines = [f"{'parameter':<10}{'true':>10}{'initial':>10}{'final':>12}{'error':>12}"]
    for name, t, i, f, ep in zip(p["names"], p["true"], p["initial"], p["final"], p["error_percent"]):
        err = f"{ep:+.2f} %" if ep is not None else f"{f - t:+.4f}"
        lines.append(f"{name:<10}{t:>10.4g}{i:>10.4g}{f:>12.5g}{err:>12}")
    tr = report["tracking"]
    rms = "  ".join(f"e{j + 1} {x * 1e3:.4f}" for j, x in enumerate(tr["rms_error_rad"]))
    lines.append(f"RMS servo error over the last {tr['tail_s']:g} s (mrad): {rms}")
    mx = "  ".join(f"e{j + 1} {x * 1e3:.3f}" for j, x in enumerate(tr["max_abs_error_rad"]))
    lines.append(f"max |servo error| (mrad): {mx}")
    if "baseline" in report:
        ratio = "  ".join(f"e{j + 1} {x:.1f}x" if x else "n/a" for j, x in enumerate(report["baseline"]["rms_ratio_baseline_over_adaptive"]))
        brms = "  ".join(f"e{j + 1} {x * 1e3:.4f}" for j, x in enumerate(report["baseline"]["tracking"]["rms_error_rad"]))
        lines.append(f"non-adaptive baseline RMS (mrad): {brms}   (baseline / adaptive: {ratio})")
    ad = report["adaptation"]
    lines.append(f"resets: {ad['resets']}   estimates within bounds ± delta at every cycle: {'yes' if ad['within_bounds_delta'] else 'NO'}")
    if "bodies" in ad:
        lines.append(f"adapted bodies ({', '.join(ad['bodies'])}) physically consistent at every cycle: "
                     f"{'yes' if ad['bodies_consistent_every_cycle'] else 'NO'} ({ad['consistency_projections']} projections)"
                     f";  M^ positive definite at every cycle: {'yes' if ad['mass_matrix_positive_definite'] else 'NO'}")
    lines += saturation_lines(report.get("saturation", {}))
    b = report["bus"]
    for x in b.get("buses") or [dict(b, channel="")]:
        name = f"bus {x['channel']}" if x["channel"] else "bus"
        lines.append(f"{name}: {x['frames_total']} frames, {x['load_percent']:.1f} % of {x['bitrate'] / 1e6:g} Mbit/s "
                     "(worst-case stuffing)")
    t = report["timing"]
    speed = f"{t['speed_factor']:.1f}x real time" if t.get("speed_factor") else "n/a"
    lines.append(f"{t['cycles']} cycles at {t['rate_hz']:g} Hz, {t['simulated_s']:g} s simulated in {t['wall_s']:.2f} s wall ({speed})")
    if report["status"] != "completed":
        lines.append(f"status: {report['status']}: {report['error']}")
    return "\n".join(lines)
