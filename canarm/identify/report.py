"""identify.json, the measured-against-predicted torque plot, and the printed summary."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .engine import Result

__all__ = ["build_report", "write_outputs", "print_summary", "summary_lines", "PLOT_FILE"]

PLOT_FILE = "identify_torque.png"


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(float(x)) else None


def _list(a: Any) -> list[float | None]:
    return [_num(x) for x in np.asarray(a, dtype=float).ravel()]


def build_report(r: Result) -> dict[str, Any]:
    fit, prob, smp = r.fit, r.problem, r.samples
    params: dict[str, Any] = {
        "names": list(prob.names),
        "estimate": _list(fit.estimate),
        "std": _list(fit.std),
        "rel_std": _list(fit.rel_std),
        "not_excited": [bool(x) for x in fit.not_excited],
    }
    if r.truth is not None:
        err = fit.estimate - r.truth
        params["true"] = _list(r.truth)
        params["error"] = _list(err)
        with np.errstate(divide="ignore", invalid="ignore"):
            params["error_percent"] = [(_num(100.0 * e / t) if t != 0 else None) for e, t in zip(err, r.truth)]
    if prob.combines is not None:
        params["combines"] = prob.combines
    n = smp.q.shape[1]
    return {
        "canarm_identify": 1,
        "capture": {"path": str(r.capture), "format": smp.capture_kind, "frames": smp.frames, "buses": smp.buses},
        "scenario": r.scenario.name,
        "model": {"parameters": prob.kind, "arm": r.setup.model.name, "what": prob.note},
        "window_s": list(r.window_s) if r.window_s is not None and math.isfinite(r.window_s[1]) else
        ([r.window_s[0], None] if r.window_s is not None else None),
        "span_s": [r.span_s[0], r.span_s[1]],
        "trajectory_start_s": smp.trajectory_start_s,
        "cycles_usable": int(smp.usable.sum()),
        "samples": {"fit": int(r.fit_rows.t_s.size), "validation": int(r.val_rows.t_s.size), "joints": n,
                    "equations_fit": fit.rows},
        "filter": {"kind": "zero-phase FIR low-pass (Blackman-windowed sinc, centred)", "cutoff_hz": r.cutoff_hz,
                   "cutoff_from": r.cutoff_why, "taps": r.taps, "delay_samples": 0, "decimation": r.decimation,
                   "rate_hz": float(r.scenario.timing.rate_hz),
                   "acceleration": "difference of the filtered velocity over one period, at mid-cycle"},
        "torque": [{"joint": x.joint, "bus": x.bus, "node": x.node, "source": x.torque, "object": x.torque_object,
                    "alignment": x.alignment, "scaling": x.scaling, "clipped_cycles": x.clipped_cycles,
                    "check": x.check} for x in smp.sources],
        "parameters": params,
        "condition_number": _num(fit.condition_number),
        "rank": fit.rank,
        "noise_sigma_Nm": _list(fit.sigma_Nm),
        "fit_residual_rms_Nm": _list(fit.residual_rms_Nm),
        "truth_from": r.truth_note,
        "consistency": r.consistency,
        "validation": {
            "on": r.validation_on,
            "samples": int(r.val_rows.t_s.size),
            "torque_rms_Nm": _list(r.val_rms),
            "noise_floor_Nm": _list(r.noise_floor),
            "noise_floor_from": r.noise_floor_from,
            "ratio_to_noise": [(_num(a / b) if b > 0 else None) for a, b in zip(r.val_rms, r.noise_floor)],
            "quantisation_Nm": [x.scaling["rated_torque_Nm"] / 1000.0 / math.sqrt(12.0) for x in smp.sources],
        },
        "warnings": r.warnings,
        "notes": r.notes,
    }


def _plot(path: Path, r: Result) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ..png import png_bytes

    n = r.samples.q.shape[1]
    fig = Figure(figsize=(8.0, 1.9 * n + 0.6), dpi=100)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.09, right=0.98, top=1 - 0.45 / (1.9 * n + 0.6), bottom=0.5 / (1.9 * n + 0.6),
                        hspace=0.55)
    names = getattr(r.setup.model, "joint_names", None) or [f"joint {j + 1}" for j in range(n)]
    for j in range(n):
        ax = fig.add_subplot(n, 1, j + 1)
        for rows, y, pred, label in ((r.fit_rows, r.fit_y, r.fit_pred, "fit"),
                                     (r.val_rows, r.val_y, r.val_pred, "validation")):
            if not rows.t_s.size:
                continue
            o = np.argsort(rows.t_s)
            known = rows.tau[o, j] - y[o, j]  # the arm's known part: the same in both
            ax.plot(rows.t_s[o], rows.tau[o, j], color="0.25" if label == "fit" else "tab:green", lw=0.9,
                    label=f"measured ({label})")
            ax.plot(rows.t_s[o], known + pred[o, j], color="tab:red", lw=0.7, ls="--",
                    label="predicted" if label == "fit" else None)
        if r.val_rows.t_s.size and r.validation_on.startswith("the last"):
            ax.axvspan(float(r.val_rows.t_s.min()), float(r.val_rows.t_s.max()), color="tab:green", alpha=0.08)
        ax.set_title(f"{names[j]}: torque measured (filtered) and predicted; held-out RMS "
                     f"{r.val_rms[j]:.3g} N·m", fontsize=9)
        ax.set_ylabel("N·m", fontsize=8)
        ax.tick_params(labelsize=7)
        if j == 0:
            ax.legend(fontsize=7, loc="upper right", ncol=3)
    ax.set_xlabel("capture time, s", fontsize=8)
    fig.canvas.draw()
    path.write_bytes(png_bytes(np.asarray(fig.canvas.buffer_rgba())))
    return path


def write_outputs(out: Path, r: Result, plots: bool = True) -> list[Path]:
    report = build_report(r)
    path = out / "identify.json"
    path.write_text(json.dumps(report, indent=1) + "\n")
    files = [path]
    if plots:
        files.append(_plot(out / PLOT_FILE, r))
    return files


def _g(x: float, digits: int = 5) -> str:
    return f"{x:.{digits}g}" if math.isfinite(x) else "inf"


def summary_lines(r: Result) -> list[str]:
    fit, prob, smp = r.fit, r.problem, r.samples
    lines = [f"{r.capture}: {smp.frames:,} frames ({smp.capture_kind}), {int(smp.usable.sum()):,} usable cycles, "
             f"window {r.span_s[0]:.3f}-{r.span_s[1]:.3f} s"]
    for x in smp.sources:
        lines.append(f"  joint {x.joint} (node {x.node} on {x.bus}): {x.torque}"
                     + (f"; {x.clipped_cycles} cycle(s) clipped to the torque limit" if x.clipped_cycles else ""))
    lines.append(f"  filter: zero-phase low-pass {r.cutoff_hz:.3g} Hz ({r.cutoff_why}), {r.taps} taps, decimated "
                 f"1:{r.decimation}: {r.fit_rows.t_s.size:,} samples fitted, {r.val_rows.t_s.size:,} held out")
    has_truth = r.truth is not None
    w = max(9, *(len(n) for n in prob.names))
    head = f"{'parameter':<{w}} {'estimate':>11} {'std':>10} {'rel_std':>8}"
    if has_truth:
        head += f" {'true':>10} {'error':>9}"
    lines.append(head)
    for i, name in enumerate(prob.names):
        est, sd, rel = fit.estimate[i], fit.std[i], fit.rel_std[i]
        row = f"{name:<{w}} {_g(est):>11} {_g(sd, 3):>10} {(f'{rel * 100:.2f} %' if math.isfinite(rel) else 'inf'):>8}"
        if has_truth:
            t = r.truth[i]
            err = f"{100 * (est - t) / t:+.2f} %" if t != 0 else f"{est - t:+.2g}"
            row += f" {_g(t):>10} {err:>9}"
        if fit.not_excited[i]:
            row += "  not excited"
        lines.append(row)
    if prob.combines is not None:
        for name, c in zip(prob.names, prob.combines):
            if len(c) > 1:
                lines.append(f"  {name} (base) = " + " ".join(f"{v:+.4g} {k}" for k, v in c.items()))
    lines.append(f"condition number {_g(fit.condition_number, 4)}; torque noise sigma per joint (N·m): "
                 + " ".join(f"{x:.3g}" for x in fit.sigma_Nm))
    ratio = [a / b if b > 0 else math.inf for a, b in zip(r.val_rms, r.noise_floor)]
    lines.append(f"validation on {r.validation_on}: torque RMS (N·m) "
                 + "  ".join(f"j{j + 1} {a:.3g} ({q:.2f}x floor)" for j, (a, q) in enumerate(zip(r.val_rms, ratio))))
    bad = [c for c in r.consistency if c["ok"] is False]
    checked = [c for c in r.consistency if c["ok"] is not None]
    lines.append(f"physical consistency: {len(checked) - len(bad)} of {len(checked)} checks hold"
                 + (": " + "; ".join(c["check"] for c in bad) if bad else ""))
    if r.truth is None and r.truth_note:
        lines.append(f"no true values: {r.truth_note}")
    for note in r.notes:
        lines.append(f"note: {note}")
    return lines


def print_summary(r: Result, files: list[Path]) -> None:
    for line in summary_lines(r):
        print(line)
    print(f"wrote {', '.join(str(f) for f in files)}")
