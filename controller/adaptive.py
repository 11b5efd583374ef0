"""The adaptive computed-torque controller of Craig, Hsu & Sastry (1986).

Control law (3)-(4):   tau = M^(q) qdd* + Q^(q, qd),   qdd* = qdd_d + Kv E' + Kp E
Error                  E = theta_d - theta (5),  E1 = E' + alpha E (17)
Update law (27):       dp^/dt = Gamma W(q, qd, qdd)^T M^(q)^-1 E1
Reset (28):            p^_i <= l_i - delta -> l_i;  p^_i >= h_i + delta -> h_i

For n joints (a URDF arm, `dynamics.urdf`), p^ holds only the adapted groups and the same law
runs on numpy arrays: W is the adapted columns, M^-1 E1 comes from the model's sparse LDL^T
(its pivots are the positive-definiteness check), and the reset (28) is followed by the
physical-consistency projection of every adapted rigid body (`consistency_reset`).  The
two-link closed form keeps its scalar fast path.

The update law is integrated by forward Euler at the *nominal* period (a fixed step, whatever
the loop's measured period), and W uses the actual acceleration, which no sensor gives: it is
estimated by backward differencing the measured velocity, optionally low-passed.

Numerics are plain functions; `AdaptiveComputedTorque` only holds the explicit state between
cycles and does no I/O (the ros2_control split: ``update(t, period, state) -> command``).

Saturation.  The error equation (11) assumes the computed torque is the torque applied; a drive's
torque limit breaks that.  With the applied torque tau_a = tau_c - D (D: what the clamp and the
wire's quantisation took off) it reads  E'' + Kv E' + Kp E = M^-1 (W Phi + D).  ``saturation``:

- ``through`` adapts as if D were 0 (the paper's law as written);
- ``freeze`` skips the updates that measure a clamped period: a command acts one period after
  the cycle that computed it (a SYNC-driven drive latches it at the next SYNC), so the update of
  cycle k, whose acceleration is differenced over [t(k-1), t(k)], measures the command of cycle
  k - 2; it and the update after it are skipped;
- ``correct`` restores the error equation: E1 minus the response of the error filter
  (s + alpha) / (s^2 + kv s + kp), per joint, to M^-1 D, that input held over the period in
  which the command acted (an exact zero-order-hold discretisation, `error_filter`).  D is
  the clamp's part (the wire's quantisation, at most half a per-mille step, is left out: it
  changes nothing measurable, and a run that is never clamped stays the plain law bit for bit).

The runner tells the law what it sent (`applied`) when the policy uses it (``uses_applied``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple, Sequence

import numpy as np

from dynamics.inertia import is_consistent, project_consistent
from dynamics.linalg import NotPositiveDefiniteError, mat_t_vec, solve_spd
from dynamics.models import ArmModel, Vector
from .trajectory import Desired, SumOfSines


#: The error filter's state (rad, rad/s) below which, with no input to come, it is at rest.
FILTER_REST = 1e-12


class ControllerError(Exception):
    """Root of the controller package's errors."""


@dataclass(frozen=True)
class Violation:
    """A configuration rule that fails, with what it concerns, so that a caller (the scenario
    layer) can name it by its own key.  ``index`` is the 0-based joint (``kp``, ``alpha``) or
    parameter index; ``values`` are the offending numbers, in the order the message gives them."""

    rule: str  # kp | alpha | lengths | delta | gamma | bounds_order | initial | low_delta
    message: str
    index: int | None = None
    parameter: str | None = None
    values: tuple[float, ...] = ()


class ConfigurationError(ControllerError, ValueError):
    """A controller configuration that must be refused before the loop starts."""

    def __init__(self, message: str, violation: Violation | None = None) -> None:
        super().__init__(message)
        self.violation = violation


def _refuse(v: Violation | None) -> None:
    if v is not None:
        raise ConfigurationError(v.message, v)


@dataclass(frozen=True)
class Gains:
    """Per-joint servo gains. (18) requires kp > 0 and 0 < alpha < kv on every joint."""

    kp: tuple[float, ...]
    kv: tuple[float, ...]
    alpha: tuple[float, ...]

    def spr_violation(self) -> Violation | None:
        """The first joint for which (s + alpha) / (s^2 + kv s + kp) is not strictly positive
        real (SPR condition (18)), or None."""
        if not len(self.kp) == len(self.kv) == len(self.alpha):
            return Violation("lengths", f"kp, kv, alpha need one value per joint, got {len(self.kp)}, "
                                        f"{len(self.kv)}, {len(self.alpha)}")
        for j, (kp, kv, alpha) in enumerate(zip(self.kp, self.kv, self.alpha)):
            if not kp > 0.0:
                return Violation("kp", f"joint {j + 1}: SPR condition (18) needs kp > 0, got kp = {kp}", j,
                                 values=(kp,))
            if not 0.0 < alpha < kv:
                return Violation("alpha", f"joint {j + 1}: SPR condition (18) needs 0 < alpha < kv, "
                                          f"got alpha = {alpha}, kv = {kv}", j, values=(alpha, kv))
        return None

    def check_spr(self) -> None:
        """Refuse gains for which (s + alpha) / (s^2 + kv s + kp) is not strictly positive real."""
        _refuse(self.spr_violation())


class BodyProjection(NamedTuple):
    """An adapted rigid body whose 10 inertial parameters sit at ``p[start:start + 10]`` (mass
    first, `dynamics.inertia`'s order): kept physically consistent, its mass in [low, high]."""

    name: str
    start: int
    mass_low: float
    mass_high: float


@dataclass(frozen=True)
class Adaptation:
    """The adaptive element: gains Gamma, known bounds [low, high] and the reset margin delta;
    for n joints also the adapted rigid bodies kept physically consistent (``bodies``), with the
    margin ``consistency_eps`` (kg) at the length scale ``consistency_length_m``."""

    gamma: tuple[float, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]
    delta: float
    enabled: bool = True
    bodies: tuple[BodyProjection, ...] = ()
    consistency_eps: float = 1e-6
    consistency_length_m: float = 1.0

    def violation(self, model: ArmModel, initial: Sequence[float]) -> Violation | None:
        """The first rule the adaptation breaks for ``model`` and ``initial``, or None: one value
        per parameter, delta > 0, gamma > 0, low < high, initial inside its bounds, and
        low - delta > 0 for the parameters that keep M^ positive definite."""
        r = len(model.parameter_names)
        for label, values in (("gamma", self.gamma), ("bounds low", self.low), ("bounds high", self.high), ("initial", initial)):
            if len(values) != r:
                return Violation("lengths", f"{label}: expected {r} values ({', '.join(model.parameter_names)}), "
                                            f"got {len(values)}")
        if not self.delta > 0.0:
            return Violation("delta", f"delta must be > 0, got {self.delta}", values=(self.delta,))
        for i, (name, g, lo, hi, p0) in enumerate(zip(model.parameter_names, self.gamma, self.low, self.high, initial)):
            if not g > 0.0:
                return Violation("gamma", f"gamma of {name} must be > 0, got {g}", i, name, (g,))
            if not lo < hi:
                return Violation("bounds_order", f"bounds of {name}: need low < high, got [{lo}, {hi}]", i, name,
                                 (lo, hi))
            if not lo <= p0 <= hi:
                return Violation("initial", f"initial estimate of {name} = {p0} lies outside its bounds [{lo}, {hi}]",
                                 i, name, (p0, lo, hi))
            if name in model.positive_parameters and not lo - self.delta > 0.0:
                return Violation("low_delta", f"bounds of {name}: low - delta must be > 0 to keep M^ invertible, "
                                              f"got {lo} - {self.delta}", i, name, (lo, self.delta))
        return None

    def check(self, model: ArmModel, initial: Sequence[float]) -> None:
        _refuse(self.violation(model, initial))


def servo_errors(desired: Desired, q: Sequence[float], qd: Sequence[float]) -> tuple[Vector, Vector]:
    """E = theta_d - theta and its derivative (5)."""
    e = [d - x for d, x in zip(desired.position, q)]
    ed = [d - x for d, x in zip(desired.velocity, qd)]
    return e, ed


def computed_torque(
    model: ArmModel, p: Sequence[float], q: Sequence[float], qd: Sequence[float],
    desired: Desired, e: Sequence[float], ed: Sequence[float], gains: Gains,
) -> Vector:
    """Control law (3)-(4) with the estimates p: tau = M^ qdd* + Q^, the model's inverse
    dynamics at qdd* = qdd_d + Kv E' + Kp E under the estimated parameters."""
    qdd_star = [
        a + kv * edj + kp * ej
        for a, kv, edj, kp, ej in zip(desired.acceleration, gains.kv, ed, gains.kp, e)
    ]
    return model.inverse_dynamics(p, q, qd, qdd_star)


def update_law(
    w: Sequence[Sequence[float]], m_hat: Sequence[Sequence[float]], e1: Sequence[float],
    gamma: Sequence[float], dt_s: float,
) -> Vector:
    """One forward-Euler step of (27): the increment dt Gamma W^T M^-1 E1."""
    y = solve_spd(m_hat, e1)
    g = mat_t_vec(w, y)
    return [dt_s * gi * x for gi, x in zip(gamma, g)]


def reset(p: Sequence[float], low: Sequence[float], high: Sequence[float], delta: float) -> tuple[Vector, int]:
    """Reset law (28); returns the new estimates and how many were reset."""
    out = []
    n = 0
    for x, lo, hi in zip(p, low, high):
        if x <= lo - delta:
            x = lo
            n += 1
        elif x >= hi + delta:
            x = hi
            n += 1
        out.append(x)
    return out, n


def error_filter(kp: float, kv: float, period_s: float) -> tuple[tuple[tuple[float, float], tuple[float, float]],
                                                                    tuple[float, float]]:
    """The error dynamics z'' + kv z' + kp z = u of one joint, discretised exactly for an input
    held over each period (zero-order hold): ``x(k+1) = Ad x(k) + Bd u(k)``, x = (z, z').  The
    exponential of the augmented matrix [[A, B], [0, 0]] T by scaling and squaring of its Taylor
    series (3x3: no SciPy needed)."""
    m = np.array([[0.0, 1.0, 0.0], [-kp, -kv, 1.0], [0.0, 0.0, 0.0]]) * period_s
    squarings = max(0, int(math.ceil(math.log2(max(np.abs(m).sum(axis=1).max(), 1e-300)))) + 1)
    m = m / 2.0**squarings
    e = term = np.eye(3)
    for i in range(1, 20):
        term = term @ m / i
        e = e + term
    for _ in range(squarings):
        e = e @ e
    return ((float(e[0, 0]), float(e[0, 1])), (float(e[1, 0]), float(e[1, 1]))), (float(e[0, 2]), float(e[1, 2]))


def consistency_reset(p: np.ndarray, bodies: Sequence[BodyProjection], eps: float, length_m: float) -> int:
    """The generalised reset's second step: every adapted body whose parameters left the
    physically consistent set is projected back onto it, in place (the nearest consistent
    point, which is never farther from any consistent body than the estimate was: the
    property that makes (28) safe, see `dynamics.inertia`).  Returns how many were moved."""
    moved = 0
    for b in bodies:
        pi = p[b.start:b.start + 10]
        if not is_consistent(pi, b.mass_low, b.mass_high, eps, length_m):
            p[b.start:b.start + 10] = project_consistent(pi, b.mass_low, b.mass_high, eps, length_m)[0]
            moved += 1
    return moved


class JointState(NamedTuple):
    """Measured joint state handed to the controller (ros2_control's position/velocity)."""

    position: tuple[float, ...]
    velocity: tuple[float, ...]


class CycleOutput(NamedTuple):
    """What one cycle of `AdaptiveComputedTorque.update` returns: the torque to send, and the
    error, estimates and acceleration it was computed with."""

    effort: Vector  # commanded joint torque, Nm
    error: Vector  # E = theta_d - theta, rad
    estimates: Vector  # p^ after this cycle's update
    acceleration: Vector  # the differenced-velocity estimate used in W
    resets: int  # resets applied this cycle


@dataclass
class AdaptiveComputedTorque:
    """The controller's state between cycles; `update` is the whole per-cycle computation.

    ``adaptation.enabled = False`` is the non-adaptive computed-torque baseline: the same law
    with the estimates frozen at their initial values.
    """

    model: ArmModel
    gains: Gains
    adaptation: Adaptation
    trajectory: SumOfSines
    initial: tuple[float, ...]
    period_s: float
    accel_cutoff_hz: float | None = None
    saturation: str = "through"  # through | freeze | correct (see the module's docstring); scenarios default to correct

    estimates: Vector = field(init=False, default=())
    resets: int = field(init=False, default=0)
    projections: int = field(init=False, default=0)  # consistency projections (n-joint path)
    inconsistent_cycles: int = field(init=False, default=0)  # cycles ending with a body inconsistent
    _prev_velocity: Vector | None = field(init=False, default=None)
    _accel: Vector = field(init=False, default=())
    _lp_gain: float = field(init=False, default=1.0)
    _gap: int = field(init=False, default=0)  # stale samples since the last fresh one
    frozen_updates: int = field(init=False, default=0)  # updates skipped by saturation = freeze
    clamp_history: int = field(init=False, default=0)  # bit i: the command of cycle k - 1 - i was clamped (4 bits)

    def __post_init__(self) -> None:
        self.gains.check_spr()
        self.adaptation.check(self.model, self.initial)
        n = self.model.n_joints
        if len(self.gains.kp) != n:
            raise ConfigurationError(f"gains given for {len(self.gains.kp)} joints, the {self.model.name} arm has {n}")
        if self.trajectory.n_joints != n:
            raise ConfigurationError(f"trajectory has {self.trajectory.n_joints} joints, the {self.model.name} arm has {n}")
        if not self.period_s > 0.0:
            raise ConfigurationError(f"period must be > 0 s, got {self.period_s}")
        if self.accel_cutoff_hz is not None:
            if not self.accel_cutoff_hz > 0.0:
                raise ConfigurationError(f"acceleration filter cutoff must be > 0 Hz, got {self.accel_cutoff_hz}")
            # Exact discretization of a first-order low-pass at the nominal period.
            self._lp_gain = 1.0 - math.exp(-2.0 * math.pi * self.accel_cutoff_hz * self.period_s)
        if self.saturation not in ("through", "freeze", "correct"):
            raise ConfigurationError(f"saturation policy must be through, freeze or correct, got {self.saturation!r}")
        self.uses_applied = self.saturation != "through"
        self._filters = [error_filter(kp, kv, self.period_s) for kp, kv in zip(self.gains.kp, self.gains.kv)]
        self._z = [0.0] * n  # the error filter's state, per joint (correct)
        self._zd = [0.0] * n
        self._u_next = [0.0] * n  # M^-1 D of the command that acts next period, and of the one after
        self._u_later = [0.0] * n
        self._q_last: Sequence[float] = (0.0,) * n
        self.correction = [0.0] * n  # the filter's output this cycle, subtracted from E1
        # the filter runs from the first clamp until its response has died out (FILTER_REST):
        # a run that is never clamped pays nothing for it
        self.filter_active = False
        self.estimates = tuple(float(x) for x in self.initial)
        self._accel = (0.0,) * n
        # n joints through numpy (a model with the sparse M^-1 solve): the arrays of the law
        self._arrays = hasattr(self.model, "solve_mass_matrix")
        if self._arrays:
            ad, g = self.adaptation, self.gains
            self.estimates = np.array(self.estimates, dtype=float)
            self._accel = np.zeros(n)
            self._dt_gamma = self.period_s * np.asarray(ad.gamma, dtype=float)
            self._low, self._high = np.asarray(ad.low, dtype=float), np.asarray(ad.high, dtype=float)
            self._low_reset, self._high_reset = self._low - ad.delta, self._high + ad.delta
            self._alpha, self._kp, self._kv = (np.asarray(x, dtype=float) for x in (g.alpha, g.kp, g.kv))

    def estimate_acceleration(self, velocity: Vector, fresh: bool = True) -> Vector:
        """Backward difference of the measured velocity, then the optional low-pass.

        A stale sample (``fresh`` false: the feedback did not arrive) leaves the estimate as it
        was; the next fresh sample is differenced over the whole gap."""
        if not fresh:
            self._gap += 1
            return self._accel
        prev = self._prev_velocity
        self._prev_velocity = velocity
        periods = self._gap + 1
        self._gap = 0
        if prev is None:
            return self._accel
        inv_t = 1.0 / (self.period_s * periods)
        k = self._lp_gain
        self._accel = [a + k * ((v - pv) * inv_t - a) for a, v, pv in zip(self._accel, velocity, prev)]
        return self._accel

    def skip(self, periods: int) -> None:
        """Periods that passed without a cycle (a real-time loop skipped its deadlines): the
        next velocity sample is differenced over them, and does not move the estimates."""
        self._gap += periods
        if self.filter_active:
            for _ in range(periods):
                self._step_filter()

    # ------------------------------------------------------------------ saturation policies
    def applied(self, computed: Sequence[float], sent: Sequence[float], clamped: Sequence[int]) -> None:
        """What the master sent for this cycle's command: ``sent`` (clamped and quantised) for
        ``computed``, and per joint whether a limit clamped it.  A runner may leave it out on
        cycles that clamped nothing while ``clamp_history`` is 0 (it would change nothing)."""
        hit = any(clamped)
        self.clamp_history = ((self.clamp_history << 1) | (1 if hit else 0)) & 0xF
        if hit and self.saturation == "correct":
            # D on the clamped joints (sent there is the limit, which the wire holds exactly); the
            # quantisation of the others (half a per-mille step at most, far below the noise) is
            # left alone, so that a run the limit never clamps is the plain law, bit for bit
            d = [c - a if k else 0.0 for c, a, k in zip(computed, sent, clamped)]
            # M^ of the control law that computed the command: this cycle's estimates and position
            if self._arrays:
                self._u_next = self.model.solve_mass_matrix(self.estimates, self._q_last, d)
            else:
                self._u_next = solve_spd(self.model.mass_matrix(self.estimates, self._q_last), d)
            self.filter_active = True

    def _step_filter(self) -> None:
        """One period of the error filter: the input is M^-1 D of the command that acted over it
        (computed two cycles ago: it was latched at the last SYNC but one)."""
        u, self._u_later, self._u_next = self._u_later, self._u_next, [0.0] * len(self._z)
        z, zd, out = self._z, self._zd, self.correction
        for j, (((a00, a01), (a10, a11)), (b0, b1)) in enumerate(self._filters):
            zj, zdj = z[j], zd[j]
            z[j] = a00 * zj + a01 * zdj + b0 * u[j]
            zd[j] = a10 * zj + a11 * zdj + b1 * u[j]
            out[j] = zd[j] + self.gains.alpha[j] * z[j]
        if not any(self._u_later) and all(abs(x) < FILTER_REST for x in (*z, *zd)):
            # at rest, nothing more to come: exactly zero, and off until the next clamp
            self._z, self._zd, self.correction = [0.0] * len(z), [0.0] * len(z), [0.0] * len(z)
            self.filter_active = False

    def _saturation_step(self, q, adapt: bool) -> bool:
        """The clamp policies' part of a cycle, the same for both arm paths: keep q for the
        correction's M̂, step the correction filter while it runs, and under ``freeze`` say
        whether this update adapts."""
        self._q_last = q
        if self.filter_active:
            self._step_filter()
        elif self.saturation == "freeze" and adapt and self._frozen():
            return False
        return adapt

    def _frozen(self) -> bool:
        """``freeze``: this update measures the period of a clamped command (cycle k - 2), or
        is the one after it (k - 3)."""
        if self.clamp_history & 0b110:
            self.frozen_updates += 1
            return True
        return False

    def update(self, t_s: float, period_s: float, state: JointState, *, adapt: bool = True,
               fresh: bool = True) -> CycleOutput:
        """One control cycle at trajectory time ``t_s``.

        ``period_s`` is the measured period (recorded by the runner); the update law always
        steps by the nominal period.  ``fresh = False`` says ``state`` is not this cycle's
        measurement (held from an earlier one).  The estimates move only when this sample and
        the one before it were fresh (the differenced acceleration is then a one-period
        estimate) and ``adapt`` is true (the runner clears it when a drive is not enabled).
        """
        if self._arrays:
            return self._update_arrays(t_s, state, adapt, fresh)
        q, qd = state.position, state.velocity
        adapt = adapt and fresh and self._gap == 0 and self._prev_velocity is not None
        qdd = self.estimate_acceleration(qd, fresh)
        desired = self.trajectory(t_s)
        e, ed = servo_errors(desired, q, qd)
        p = self.estimates
        n_reset = 0
        ad = self.adaptation
        if self.saturation != "through":
            adapt = self._saturation_step(q, adapt)
        if ad.enabled and adapt:
            e1 = [edj + a * ej for edj, a, ej in zip(ed, self.gains.alpha, e)]
            if self.filter_active:
                e1 = [x - c for x, c in zip(e1, self.correction)]
            w = self.model.regressor(q, qd, qdd)
            m_hat = self.model.mass_matrix(p, q)
            dp = update_law(w, m_hat, e1, ad.gamma, self.period_s)
            p, n_reset = reset([x + d for x, d in zip(p, dp)], ad.low, ad.high, ad.delta)
            self.estimates = p
            self.resets += n_reset
        tau = computed_torque(self.model, p, q, qd, desired, e, ed, self.gains)
        return CycleOutput(tau, e, p, qdd, n_reset)

    def _reset(self, p: np.ndarray, rounds: int = 50) -> tuple[np.ndarray, int, int]:
        """The generalised reset: (28) on the box, then every adapted body projected back onto
        the consistent set.  The projection can move a parameter past its bound + delta (an
        inertia the triangle inequalities push up), so the two alternate until both hold.  Each
        step is a move towards a convex set that holds the true parameters (the box by (28)'s
        premise, the consistent set by physics), so no step moves the estimate farther from
        them; alternating projections onto two such sets converge to a point of both.  Returns
        (p, parameters reset, bodies projected)."""
        ad = self.adaptation
        n_reset = moved = 0
        for _ in range(rounds):
            low, high = p <= self._low_reset, p >= self._high_reset  # (28)
            if low.any() or high.any():
                n_reset += int(low.sum() + high.sum())
                p = np.where(low, self._low, np.where(high, self._high, p))
            if not ad.bodies:
                break
            step = consistency_reset(p, ad.bodies, ad.consistency_eps, ad.consistency_length_m)
            moved += step
            if not step or not ((p <= self._low_reset) | (p >= self._high_reset)).any():
                break
        return p, n_reset, moved

    def _update_arrays(self, t_s: float, state: JointState, adapt: bool, fresh: bool) -> CycleOutput:
        """`update` for n joints on numpy arrays: the same law, step by step."""
        q = np.asarray(state.position, dtype=float)
        qd = np.asarray(state.velocity, dtype=float)
        adapt = adapt and fresh and self._gap == 0 and self._prev_velocity is not None
        if fresh:
            prev = self._prev_velocity
            periods = self._gap + 1
            self._prev_velocity, self._gap = qd, 0
            if prev is not None:
                self._accel = self._accel + self._lp_gain * ((qd - prev) / (self.period_s * periods) - self._accel)
        else:
            self._gap += 1
        qdd = self._accel
        desired = self.trajectory(t_s)
        e = np.asarray(desired.position, dtype=float) - q
        ed = np.asarray(desired.velocity, dtype=float) - qd
        p = self.estimates
        n_reset = 0
        ad = self.adaptation
        model = self.model
        if self.saturation != "through":
            adapt = self._saturation_step(q, adapt)
        if ad.enabled and adapt:
            w = model.regressor(q, qd, qdd)
            e1 = ed + self._alpha * e
            if self.filter_active:
                e1 = e1 - np.asarray(self.correction)
            y = model.solve_mass_matrix(p, q, e1)  # (27); raises unless M^ > 0
            p = p + self._dt_gamma * (w.T @ y)
            p, n_reset, moved = self._reset(p)
            if ad.bodies:
                self.projections += moved
                if not all(is_consistent(p[b.start:b.start + 10], b.mass_low, b.mass_high, ad.consistency_eps,
                                         ad.consistency_length_m) for b in ad.bodies):
                    self.inconsistent_cycles += 1
            self.estimates = p
            self.resets += n_reset
        qdd_star = np.asarray(desired.acceleration, dtype=float) + self._kv * ed + self._kp * e
        # torques and errors as Python floats: the master clamps and quantizes them one by one,
        # and float arithmetic on numpy scalars costs several times more
        return CycleOutput(model.inverse_dynamics(p, q, qd, qdd_star).tolist(), e.tolist(), p, qdd, n_reset)


__all__ = [
    "Adaptation",
    "AdaptiveComputedTorque",
    "BodyProjection",
    "ConfigurationError",
    "ControllerError",
    "CycleOutput",
    "Gains",
    "JointState",
    "NotPositiveDefiniteError",
    "computed_torque",
    "consistency_reset",
    "error_filter",
    "reset",
    "servo_errors",
    "update_law",
    "Violation",
]
