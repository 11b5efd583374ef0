"""``canarm excite SCENARIO --out FILE``: a Fourier excitation that identifies the arm.

The trajectory is the finite Fourier series of Swevers et al. (1997) per joint
(`controller.trajectory.fourier_trajectory`), with ``harmonics`` terms of the fundamental
``base_hz``; its coefficients are chosen for the condition number of the regressor the
identification will solve (the adapted parameters' columns, or with ``--all`` the whole
arm's base parameters) stacked over one period of the desired motion.

Every candidate is made feasible before it is judged: scaled until the first of the joints'
position, velocity or torque limits is reached (torque from the scenario's true arm through
its inverse dynamics; 80 % of the limit, the rest left to the servo's corrections).  The
search is a (1+1) evolution strategy with the one-fifth success rule (Rechenberg), from the
best of a few random starts: no SciPy, and enough for a criterion this smooth.  The same
seed gives the same coefficients.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..usage import EXIT_OK, UsageError

__all__ = ["excite", "Design", "design"]

#: the share of each torque limit the excitation may use (the servo needs the rest)
TORQUE_SHARE = 0.8
#: points per period the condition number is evaluated on
POINTS = 256


@dataclass
class Design:
    offsets_rad: np.ndarray
    a: np.ndarray  # (joints, harmonics)
    b: np.ndarray
    base_hz: float
    condition_number: float
    condition_before: float | None
    limits: dict[str, list[float]]
    evaluations: int


class _Evaluator:
    def __init__(self, setup: Any, problem: Any, q0: np.ndarray, base_hz: float, harmonics: int,
                 amp: np.ndarray, vmax: np.ndarray, tmax: np.ndarray) -> None:
        self.setup, self.problem = setup, problem
        self.q0, self.amp, self.vmax, self.tmax = q0, amp, vmax, tmax
        wf = 2.0 * math.pi * base_hz
        self.l = np.arange(1, harmonics + 1) * wf  # (N,)
        t = np.arange(POINTS) / (POINTS * base_hz)
        self.s, self.c = np.sin(np.outer(t, self.l)), np.cos(np.outer(t, self.l))  # (M, N)
        self.model = setup.plant_model or setup.model
        self.truth = np.asarray(setup.plant_parameters or setup.true_parameters, dtype=float)
        self.evaluations = 0

    def motion(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q = self.q0 + (self.s @ (a / self.l).T) - (self.c @ (b / self.l).T)
        qd = self.c @ a.T + self.s @ b.T
        qdd = -(self.s @ (a * self.l).T) + self.c @ (b * self.l).T
        return q, qd, qdd

    def torque(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        return np.array([np.asarray(self.model.inverse_dynamics(self.truth, x, y, z), dtype=float)
                         for x, y, z in zip(q, qd, qdd)])

    def feasible(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(a, b) scaled to touch the first position, velocity or torque limit."""
        q, qd, _ = self.motion(a, b)
        pos = np.abs(q - self.q0).max(axis=0) / self.amp
        vel = np.abs(qd).max(axis=0) / self.vmax
        worst = max(float(pos.max()), float(vel.max()), 1e-12)
        k = 1.0 / worst
        for _ in range(8):  # torque is not linear in the scale (gravity): shrink until it fits
            q, qd, qdd = self.motion(k * a, k * b)
            over = float((np.abs(self.torque(q, qd, qdd)).max(axis=0) / (TORQUE_SHARE * self.tmax)).max())
            if over <= 1.0:
                break
            k *= 0.9 / over if over < 2.0 else 0.5
        return k * a, k * b

    def cond(self, a: np.ndarray, b: np.ndarray) -> float:
        self.evaluations += 1
        q, qd, qdd = self.motion(a, b)
        w = self.problem.columns(q, qd, qdd).reshape(-1, len(self.problem.names))
        s = np.linalg.svd(w, compute_uv=False)
        return float(s[0] / s[-1]) if s[-1] > 0 else math.inf


def _limits(s: Any, setup: Any, q0: np.ndarray, amplitude: float, vmax_default: float) -> tuple[np.ndarray, ...]:
    n = len(q0)
    amp = np.full(n, float(amplitude))
    for j, lim in enumerate(s.drive.position_limits_rad[:n]):
        if lim is not None:  # the drive faults outside: stay 10 % inside
            amp[j] = min(amp[j], 0.9 * min(lim[1] - q0[j], q0[j] - lim[0]))
    desc = getattr(setup.model, "description", None)
    vmax = np.full(n, float(vmax_default))
    if s.drive.max_velocity_radps is not None:
        vmax = np.minimum(vmax, 0.9 * s.drive.max_velocity_radps)
    if desc is not None:
        lo, hi = np.asarray(desc.lowerPositionLimit), np.asarray(desc.upperPositionLimit)
        room = np.minimum(hi - q0, q0 - lo)
        amp = np.minimum(amp, np.where(np.isfinite(room) & (room > 0), 0.9 * room, amp))
        v = np.asarray(desc.velocityLimit)
        vmax = np.minimum(vmax, np.where(v > 0, 0.9 * v, vmax))
    if not (amp > 0).all():
        raise UsageError(f"excite: the trajectory's offsets {list(q0)} leave no room inside the position limits")
    tmax = np.asarray(setup.max_torque_Nm or [s.drive.max_torque_Nm] * n, dtype=float)
    return amp, vmax, tmax


def design(s: Any, *, harmonics: int = 5, base_hz: float = 0.1, amplitude_rad: float = 1.0,
           max_velocity_radps: float = 3.0, all_parameters: bool = False, iterations: int = 400,
           seed: int = 0) -> Design:
    from ..run.setup import build
    from .model import adapted_problem, all_problem

    setup = build(s)
    t = s.trajectory
    q0 = np.asarray(t.a if t.kind == "paper" else t.offsets_rad, dtype=float)
    if all_parameters:
        problem = all_problem(setup.plant_model or setup.model, None)
    else:
        problem = adapted_problem(setup.model, None)
    amp, vmax, tmax = _limits(s, setup, q0, amplitude_rad, max_velocity_radps)
    ev = _Evaluator(setup, problem, q0, base_hz, harmonics, amp, vmax, tmax)
    n = len(q0)
    rng = np.random.default_rng(seed)
    best = None
    for _ in range(8):  # random starts: coefficients falling with the harmonic, as a smooth motion's do
        a = rng.normal(size=(n, harmonics)) / np.arange(1, harmonics + 1)
        b = rng.normal(size=(n, harmonics)) / np.arange(1, harmonics + 1)
        a, b = ev.feasible(a, b)
        c = ev.cond(a, b)
        if best is None or c < best[0]:
            best = (c, a, b)
    assert best is not None
    c, a, b = best
    sigma = 0.3
    scale = np.abs(np.concatenate([a, b])).mean() or 1.0
    for _ in range(iterations):
        a2 = a + sigma * scale * rng.normal(size=a.shape)
        b2 = b + sigma * scale * rng.normal(size=b.shape)
        a2, b2 = ev.feasible(a2, b2)
        c2 = ev.cond(a2, b2)
        if c2 < c:
            c, a, b = c2, a2, b2
            sigma *= 1.5
        else:
            sigma *= 1.5 ** -0.25  # the one-fifth rule: steady when one step in five succeeds
        sigma = min(max(sigma, 1e-4), 2.0)
    before = None
    traj = setup.trajectory
    w = []
    if hasattr(traj, "terms") and traj.terms:
        period = max(2 * math.pi / x.omega_radps for joint in traj.terms for x in joint if x.omega_radps > 0)
        d = [traj(x) for x in np.linspace(0.0, period, POINTS, endpoint=False)]
        q, qd, qdd = (np.array([getattr(x, k) for x in d]) for k in ("position", "velocity", "acceleration"))
        w = problem.columns(q, qd, qdd).reshape(-1, len(problem.names))
        sv = np.linalg.svd(w, compute_uv=False)
        before = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    return Design(q0, a, b, base_hz, c, before,
                  {"amplitude_rad": amp.tolist(), "velocity_radps": vmax.tolist(),
                   "torque_Nm": (TORQUE_SHARE * tmax).tolist()}, ev.evaluations)


def excite(args: argparse.Namespace) -> int:
    import yaml

    from .. import scenario as scn

    for flag, value, ok in (("--harmonics", args.harmonics, args.harmonics >= 1),
                            ("--base-hz", args.base_hz, args.base_hz > 0),
                            ("--periods", args.periods, args.periods > 0),
                            ("--amplitude-rad", args.amplitude_rad, args.amplitude_rad > 0),
                            ("--max-velocity-radps", args.max_velocity_radps, args.max_velocity_radps > 0),
                            ("--iterations", args.iterations, args.iterations >= 0)):
        if not ok:
            raise UsageError(f"{flag} {value}: must be > 0" + (" or 0" if flag == "--iterations" else ""))
    s = scn.load(args.scenario, list(args.set or []))
    top = args.harmonics * args.base_hz
    if top > s.timing.rate_hz / 20:
        raise UsageError(f"--harmonics {args.harmonics} x --base-hz {args.base_hz:g} reach {top:g} Hz, more than "
                         f"a twentieth of the rate ({s.timing.rate_hz:g} Hz): the identification's filter needs room")
    d = design(s, harmonics=args.harmonics, base_hz=args.base_hz, amplitude_rad=args.amplitude_rad,
               max_velocity_radps=args.max_velocity_radps, all_parameters=args.all, iterations=args.iterations,
               seed=args.seed)
    out = s.to_dict()
    out["name"] = f"{s.name}-fourier"
    out["trajectory"].update({"kind": "fourier", "sines": [[] for _ in d.offsets_rad],
                              "offsets_rad": [float(x) for x in d.offsets_rad],
                              "base_hz": float(d.base_hz),
                              "fourier": [{"a": [round(float(x), 6) for x in aj], "b": [round(float(x), 6) for x in bj]}
                                          for aj, bj in zip(d.a, d.b)]})
    out["timing"]["duration_s"] = float(args.periods / d.base_hz)
    head = [f"# {s.name} with a Fourier excitation written by canarm excite (Swevers et al. 1997):",
            f"# {args.harmonics} harmonics of {d.base_hz:g} Hz per joint, coefficients (of the velocity, rad/s) chosen "
            f"for the condition",
            f"# number of the {'base-parameter' if args.all else 'adapted-parameter'} regressor over one period: "
            f"{d.condition_number:.4g}" + (f" (the scenario's own trajectory: {d.condition_before:.4g})"
                                           if d.condition_before is not None else ""),
            f"# within per joint |q - q0| <= {[round(x, 3) for x in d.limits['amplitude_rad']]} rad, "
            f"|qd| <= {[round(x, 3) for x in d.limits['velocity_radps']]} rad/s,",
            f"# |tau| <= {[round(x, 1) for x in d.limits['torque_Nm']]} N·m (80 % of the limits); seed {args.seed}.",
            f"# {args.periods:g} periods: canarm run this file, then canarm identify its bus.log with this file."]
    text = "\n".join(head) + "\n" + yaml.safe_dump(out, sort_keys=False, default_flow_style=None, width=110)
    path = Path(args.out)
    try:
        path.write_text(text)
    except OSError as exc:
        raise UsageError(f"--out {path}: cannot write it ({exc.strerror})") from None
    scn.load(str(path))  # it loads, or the error names the key
    if not args.quiet:
        print(f"condition number {d.condition_number:.4g}" + (f" (the scenario's trajectory: {d.condition_before:.4g})"
                                                              if d.condition_before is not None else "")
              + f" after {d.evaluations} evaluations; wrote {path}")
    return EXIT_OK
