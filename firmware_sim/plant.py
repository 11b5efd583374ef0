"""The true arm the simulated drives move: eq. (41) integrated with fixed-step RK4.

Coulomb friction.  The paper's ``k sgn(qd)`` is discontinuous at zero velocity: a fixed-step
integrator then chatters around qd = 0 (the sign flips every substep) and the step size, not
the physics, decides the motion.  The plant uses the regularized model
``k tanh(qd / w_s)`` with a small smoothing velocity ``w_s`` (``plant.coulomb_smoothing_radps``,
default 5 mrad/s): the right-hand side is smooth and Lipschitz, so RK4 converges and never
blows up, and above a few w_s it equals the paper's model to within exp(-2 w/w_s).  It is
stiff near zero velocity (time constant about w_s M / k); the default substep count keeps
RK4 well inside its stability region there (checked in tests against a much finer step).
The controller's model keeps the exact ``sgn``, as the paper's does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from dynamics.linalg import solve_spd
from dynamics.models import ArmModel

State = tuple[float, ...]  # (q_1..q_n, qd_1..qd_n)


@dataclass
class ArmPlant:
    """Explicit state plus true parameters; `step` advances by ``dt_s`` under constant torque."""

    model: ArmModel
    parameters: list[float]
    position: Sequence[float]
    velocity: Sequence[float]
    coulomb_smoothing_radps: float = 5e-3
    max_substep_s: float = 2.5e-4
    t_s: float = field(default=0.0)

    def set_parameter(self, name: str, value: Any) -> None:
        """A change of the true arm (payload picked up, friction drift): one parameter by name,
        or what the model itself knows how to change (a URDF arm's ``payload``)."""
        change = getattr(self.model, "changed_parameters", None)
        if change is not None:
            self.parameters = list(change(self.parameters, name, value))
            return
        self.parameters[self.model.parameter_names.index(name)] = float(value)

    def acceleration(self, q: Sequence[float], qd: Sequence[float], tau: Sequence[float]) -> Sequence[float]:
        """Forward dynamics of (41): qdd = M^-1 (tau - Q)."""
        return self.model.forward_dynamics(self.parameters, q, qd, tau, self.coulomb_smoothing_radps)

    def locked_acceleration(self, locked: Sequence[bool]) -> Callable[..., Sequence[float]]:
        """Forward dynamics with some joints held by their brakes: a held joint has zero
        velocity and acceleration, and the free joints obey the reduced equations
        M_ff qdd_f = tau_f - Q_f (the held joints' rows carry the brake's reaction torque)."""
        free = [j for j, held in enumerate(locked) if not held]
        model, params, ws = self.model, self.parameters, self.coulomb_smoothing_radps

        def acc(q: Sequence[float], qd: Sequence[float], tau: Sequence[float]) -> Sequence[float]:
            qd = [v if j in free else 0.0 for j, v in enumerate(qd)]
            m = model.mass_matrix(params, q)
            b = model.bias(params, q, qd, ws)
            sub = [[m[i][j] for j in free] for i in free]
            x = solve_spd(sub, [tau[i] - b[i] for i in free])
            out = [0.0] * len(q)
            for i, xi in zip(free, x):
                out[i] = xi
            return out

        return acc

    def step(self, tau: Sequence[float], dt_s: float, locked: Sequence[bool] | None = None) -> None:
        """Advance by dt_s in equal RK4 substeps no longer than ``max_substep_s``.

        ``locked[j]`` true: joint j is held by its brake (see `locked_acceleration`)."""
        if dt_s <= 0.0:
            return
        # substeps: ceil, but a period that is the bound plus rounding noise (1e-3 from
        # differenced timestamps is 0.0010000000000000009) stays one substep
        if locked is None:
            fused = getattr(self.model, "rk4", None)  # the model's own fused integrator (two-link)
            if fused is not None:
                n = max(1, math.ceil(dt_s / self.max_substep_s - 1e-9))
                self.position, self.velocity = fused(self.parameters, self.position, self.velocity, tau, n,
                                                     dt_s / n, self.coulomb_smoothing_radps)
                self.t_s += dt_s
                return
        acc = self.acceleration
        if locked is not None and any(locked):
            if all(locked):  # everything held: the arm stands still
                self.velocity = np.zeros(len(self.velocity)) if isinstance(self.position, np.ndarray) \
                    else [0.0] * len(self.velocity)
                self.t_s += dt_s
                return
            acc = self.locked_acceleration(locked)
            self.velocity = [0.0 if held else v for v, held in zip(self.velocity, locked)]
            if isinstance(self.position, np.ndarray):  # the vector RK4 below: keep vectors
                locked_acc = acc
                self.velocity = np.array(self.velocity)

                def acc(q: Sequence[float], qd: Sequence[float], tau: Sequence[float]) -> np.ndarray:
                    return np.asarray(locked_acc(q, qd, tau), dtype=float)
        n = max(1, math.ceil(dt_s / self.max_substep_s - 1e-9))
        h = dt_s / n
        rk4 = _rk4_two_joints if len(self.position) == 2 else _rk4
        if rk4 is _rk4 and isinstance(self.position, np.ndarray):
            rk4 = _rk4_arrays
        self.position, self.velocity = rk4(acc, self.position, self.velocity, tau, n, h)
        self.t_s += dt_s


def _rk4(acc: Callable[..., Sequence[float]], q: Sequence[float], qd: Sequence[float],
         tau: Sequence[float], n: int, h: float) -> tuple[list[float], list[float]]:
    """n classical RK4 steps of length h of qdd = acc(q, qd, tau), any number of joints."""
    half = 0.5 * h
    sixth = h / 6.0
    for _ in range(n):
        a1 = acc(q, qd, tau)
        q2 = [x + half * v for x, v in zip(q, qd)]
        v2 = [v + half * a for v, a in zip(qd, a1)]
        a2 = acc(q2, v2, tau)
        q3 = [x + half * v for x, v in zip(q, v2)]
        v3 = [v + half * a for v, a in zip(qd, a2)]
        a3 = acc(q3, v3, tau)
        q4 = [x + h * v for x, v in zip(q, v3)]
        v4 = [v + h * a for v, a in zip(qd, a3)]
        a4 = acc(q4, v4, tau)
        q = [x + sixth * (k1 + 2.0 * (k2 + k3) + k4) for x, k1, k2, k3, k4 in zip(q, qd, v2, v3, v4)]
        qd = [v + sixth * (k1 + 2.0 * (k2 + k3) + k4) for v, k1, k2, k3, k4 in zip(qd, a1, a2, a3, a4)]
    return list(q), list(qd)


def _rk4_arrays(acc: Callable[..., Sequence[float]], q: np.ndarray, qd: np.ndarray,
                tau: Sequence[float], n: int, h: float) -> tuple[np.ndarray, np.ndarray]:
    """`_rk4` on numpy vectors: for a model whose dynamics return arrays (a URDF arm), where
    list comprehensions over n joints would cost more than the vector arithmetic."""
    half = 0.5 * h
    sixth = h / 6.0
    tau = np.asarray(tau, dtype=float)
    for _ in range(n):
        a1 = acc(q, qd, tau)
        v2 = qd + half * a1
        a2 = acc(q + half * qd, v2, tau)
        v3 = qd + half * a2
        a3 = acc(q + half * v2, v3, tau)
        v4 = qd + h * a3
        a4 = acc(q + h * v3, v4, tau)
        q = q + sixth * (qd + 2.0 * (v2 + v3) + v4)
        qd = qd + sixth * (a1 + 2.0 * (a2 + a3) + a4)
    return q, qd


def _rk4_two_joints(acc: Callable[..., Sequence[float]], q: Sequence[float], qd: Sequence[float],
                    tau: Sequence[float], n: int, h: float) -> tuple[list[float], list[float]]:
    """`_rk4` written out for two joints: the same stages on scalars, because building a
    dozen two-element lists per step costs more than the arithmetic itself."""
    x1, x2 = q
    v1, v2 = qd
    half = 0.5 * h
    sixth = h / 6.0
    for _ in range(n):
        a1, b1 = acc((x1, x2), (v1, v2), tau)
        p1, p2, u1, u2 = x1 + half * v1, x2 + half * v2, v1 + half * a1, v2 + half * b1
        a2, b2 = acc((p1, p2), (u1, u2), tau)
        r1, r2, w1, w2 = x1 + half * u1, x2 + half * u2, v1 + half * a2, v2 + half * b2
        a3, b3 = acc((r1, r2), (w1, w2), tau)
        s1, s2, z1, z2 = x1 + h * w1, x2 + h * w2, v1 + h * a3, v2 + h * b3
        a4, b4 = acc((s1, s2), (z1, z2), tau)
        x1 += sixth * (v1 + 2.0 * (u1 + w1) + z1)
        x2 += sixth * (v2 + 2.0 * (u2 + w2) + z2)
        v1 += sixth * (a1 + 2.0 * (a2 + a3) + a4)
        v2 += sixth * (b1 + 2.0 * (b2 + b3) + b4)
    return [x1, x2], [v1, v2]
