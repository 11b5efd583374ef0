"""From a capture and a scenario to the identified parameters and their validation."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..run.setup import RunSetup, build
from ..scenario.drives import drive_settings, power_on_scaling
from .filters import (Regression, cutoff_for, decimation_for, filter_at, lowpass_taps, mid_cycle, runs,
                      trajectory_period_s)
from .fit import NOT_EXCITED_REL_STD, Fit, wls
from .model import Problem, adapted_problem, all_problem
from .samples import IdentifyError, Samples, read_samples

__all__ = ["Result", "run_identification", "regression", "joints_of", "VALIDATION_SHARE"]

#: the share of the window held out for validation
VALIDATION_SHARE = 0.2


@dataclass
class Result:
    capture: str
    scenario: Any
    setup: RunSetup
    samples: Samples
    problem: Problem
    fit: Fit
    window_s: tuple[float, float] | None
    span_s: tuple[float, float]
    cutoff_hz: float
    cutoff_why: str
    taps: int
    decimation: int
    fit_rows: Regression
    fit_y: np.ndarray
    fit_pred: np.ndarray
    val_rows: Regression
    val_y: np.ndarray
    val_pred: np.ndarray
    validation_on: str
    val_rms: np.ndarray
    noise_floor: np.ndarray
    noise_floor_from: str
    truth: np.ndarray | None
    truth_note: str
    consistency: list[dict[str, Any]]
    warnings: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    dropped_runs: int = 0


def joints_of(s: Any) -> list[tuple[str, int]]:
    """(bus channel, node) of each joint, in joint order."""
    b = s.bus
    if b.buses:
        return [(x.channel, n) for x in b.buses for n in x.nodes]
    return [(b.channel, n) for n in b.nodes]


def _samples(path: str, s: Any, setup: RunSetup, eds: Path | None, progress: bool) -> Samples:
    joints = joints_of(s)
    base = [power_on_scaling(s, n) for _c, n in joints]
    limits = list(setup.max_torque_Nm or [s.drive.max_torque_Nm] * len(joints))
    zeros = [drive_settings(s, n).zero_counts for _c, n in joints]
    return read_samples(path, s, eds, joints, base, limits, zeros, progress)


def regression(samples: Samples, problem: Problem, window: tuple[float, float] | None, taps: np.ndarray,
               decimation: int) -> tuple[Regression, int]:
    """The equations of every run of usable cycles inside ``window``: per cycle the regressor
    at mid-cycle and the torque minus the known part, both through the same zero-phase
    low-pass (parallel filtering), kept where the cycle index is divisible by ``decimation``
    (on the grid, so two captures of the same run keep the same cycles); and how many runs
    were too short for the filter."""
    usable = samples.usable
    if window is not None:
        usable &= (samples.t_s >= window[0]) & (samples.t_s + samples.period_s <= window[1])
    n, r = samples.q.shape[1], len(problem.names)
    half = (taps.size - 1) // 2
    parts, dropped = [], 0
    for start, stop in runs(usable):
        idx = np.arange(start, stop + 1)  # the state after the last usable cycle closes it
        m = mid_cycle(samples.t_s[idx], idx, samples.q[idx], samples.qd[idx], samples.tau[idx], samples.period_s)
        k = m.t_s.size
        at = np.nonzero((m.cycle % decimation == 0) & (np.arange(k) >= half) & (np.arange(k) < k - half))[0]
        if not at.size:
            dropped += 1
            continue
        a = problem.columns(m.q, m.qd, m.qdd)
        y = m.tau - problem.known(m.q, m.qd, m.qdd)
        parts.append(Regression(m.t_s[at], m.cycle[at], filter_at(a, taps, at), filter_at(y, taps, at),
                                filter_at(m.tau, taps, at)))
    return Regression.join(parts, n, r), dropped


def _truth(s: Any, setup: RunSetup, all_parameters: bool, problem_names: tuple[str, ...], t0: float,
           t1: float) -> tuple[np.ndarray | None, str]:
    """The scenario's true parameters over trajectory times [t0, t1] (its plant events before
    t0 applied), or None and why."""
    events = list(s.plant.events)
    inside = [e for e in events if t0 < e.t_s < t1]
    if inside:
        e = inside[0]
        return None, (f"the scenario's arm changes inside the window (plant.events: {e.parameter} at t = "
                      f"{e.t_s:g} s of the trajectory): no one true value; --window after it")
    before = [e for e in events if e.t_s <= t0]
    if s.arm.model != "urdf":
        p = {name: float(getattr(s.plant, name)) for name in setup.model.parameter_names}
        for e in before:
            p[e.parameter] = float(e.value)
        return np.array([p[name] for name in setup.model.parameter_names]), "the scenario's plant"
    if not all_parameters:
        p = np.array(setup.true_parameters, dtype=float)
        for e in before:
            try:
                p = setup.model.changed_parameters(p, e.parameter, e.value)
            except ValueError:
                return None, f"plant.events change {e.parameter}, which the law does not adapt"
        return p, "the scenario's plant" + (f" after its event(s) at t = {', '.join(f'{e.t_s:g}' for e in before)} s"
                                             if before else "")
    pm = setup.plant_model
    pp = np.array(setup.plant_parameters, dtype=float)
    for e in before:
        pp = pm.changed_parameters(pp, e.parameter, e.value)
    names = pm.parameter_names
    fr = []
    for j in pm.joint_names:
        fr += [pp[names.index(f"{j}.coulomb")], pp[names.index(f"{j}.viscous")]]
    return np.concatenate([pm.joint_parameters(pp), np.array(fr)]), "the scenario's plant (every joint's body)"


def run_identification(capture: str, s: Any, eds: Path | None, *, window: tuple[float, float] | None = None,
                       all_parameters: bool = False, validate: str | None = None, cutoff_hz: float | None = None,
                       progress: bool = False) -> Result:
    setup = build(s)
    rate = float(s.timing.rate_hz)
    if cutoff_hz is None:
        cutoff_hz, why = cutoff_for(setup.trajectory, rate)
    else:
        why = "--cutoff-hz"
        if not cutoff_hz < rate / 2:
            raise IdentifyError(f"--cutoff-hz {cutoff_hz:g}: must be below half the rate ({rate / 2:g} Hz)")
    taps = lowpass_taps(cutoff_hz, rate)
    dec = decimation_for(cutoff_hz, rate)
    samples = _samples(capture, s, setup, eds, progress)
    usable = samples.usable
    if not usable.any():
        raise IdentifyError(f"{capture}: no cycle with every drive in Operation enabled and its position, "
                            f"velocity and torque known")
    t_use = samples.t_s[usable]
    lo, hi = float(t_use[0]), float(t_use[-1] + samples.period_s)
    if window is not None:
        lo, hi = max(lo, window[0]), min(hi, window[1])
    period = trajectory_period_s(setup.trajectory)
    span = hi - lo
    if period is not None and span < period[0] - 1e-9:
        what = f"--window {window[0]:g}:{window[1]:g}" if window is not None else capture
        extra = (f" (the drives are enabled from {float(t_use[0]):.3f} s to {float(t_use[-1]):.3f} s)"
                 if window is not None else "")
        raise IdentifyError(f"{what}: {max(span, 0.0):.3g} s of usable cycles is shorter than one period of the "
                            f"trajectory ({period[0]:.3g} s, {period[1]}){extra}; give a longer window")
    t_start = samples.trajectory_start_s or 0.0
    truth, truth_note = _truth(s, setup, all_parameters, setup.model.parameter_names, lo - t_start, hi - t_start)
    if all_parameters:
        problem = all_problem(setup.model if s.arm.model != "urdf" else setup.plant_model, truth)
    else:
        problem = adapted_problem(setup.model, truth)
    truth = problem.truth
    r = len(problem.names)
    reg, dropped = regression(samples, problem, (lo, hi), taps, dec)
    if reg.t_s.size * reg.y.shape[1] <= 2 * r:
        raise IdentifyError(f"{capture}: {reg.t_s.size} samples after filtering and decimation, too few for "
                            f"{r} parameters; give a longer window or capture")
    if validate is None:
        order = np.argsort(reg.t_s, kind="stable")
        cut = int(round(order.size * (1.0 - VALIDATION_SHARE)))
        fit_rows, val_rows = reg.take(order[:cut]), reg.take(order[cut:])
        validation_on = f"the last {VALIDATION_SHARE:.0%} of the window (fit on the first {1 - VALIDATION_SHARE:.0%})"
    else:
        fit_rows = reg
        other = _samples(validate, s, setup, eds, progress)
        val_rows, _ = regression(other, problem, None, taps, dec)
        if not val_rows.t_s.size:
            raise IdentifyError(f"--validate {validate}: no usable cycles to predict")
        validation_on = f"{validate} (fit on all of the window)"
    a_fit, y_fit, a_val, y_val = fit_rows.a, fit_rows.y, val_rows.a, val_rows.y
    try:
        fit = wls(a_fit, y_fit)
    except ValueError as exc:
        raise IdentifyError(f"{capture}: {exc}") from None
    pred_fit, pred_val = a_fit @ fit.estimate, a_val @ fit.estimate
    val_rms = np.sqrt(((y_val - pred_val) ** 2).mean(axis=0))
    if truth is not None:
        floor = np.sqrt(((y_val - a_val @ truth) ** 2).mean(axis=0))
        floor_from = "the residual of the scenario's true parameters on the same held-out samples"
    else:
        floor = fit.residual_rms_Nm
        floor_from = "the fit's own residual on the fitted samples (the scenario knows no truth here)"
    warnings = []
    for name, rel in zip(problem.names, fit.rel_std):
        if not rel <= NOT_EXCITED_REL_STD:
            warnings.append(f"{name} not excited: relative standard deviation {rel * 100:.0f} %"
                            if math.isfinite(rel) else f"{name} not excited: the data cannot see it "
                                                       f"(relative standard deviation infinite)")
    checks = problem.checks(fit.estimate)
    for c in checks:
        if c["ok"] is False:
            warnings.append(f"not physically consistent: {c['check']} fails ({c['value']})")
    notes = list(samples.notes)
    if dropped:
        notes.append(f"{dropped} run(s) of usable cycles shorter than the filter ({taps.size} taps) left out")
    return Result(capture, s, setup, samples, problem, fit, window, (lo, hi), cutoff_hz, why, taps.size, dec,
                  fit_rows, y_fit, pred_fit, val_rows, y_val, pred_val, validation_on, val_rms, floor, floor_from,
                  truth, truth_note, checks, warnings, notes, dropped)
