"""Arm models: the rigid-body equations an adaptive controller is built on.

A model is a frozen object holding the *known* geometry (link lengths, gravity) and pure
functions of an explicit parameter vector ``p`` (the unknown, linearly appearing parameters)
and joint state.  Everything the loop needs from an arm goes through the `ArmModel` protocol,
so another arm is added as another model class, never by editing the loop.

Joint vectors are plain tuples of floats: for two joints, pure Python arithmetic is several
times faster than numpy's per-call overhead, and the loop runs at 1 kHz and up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, Sequence

from .linalg import Matrix, Vector, matvec, solve_spd


class ArmModel(Protocol):
    """What the controller and the simulated plant need from an arm.

    ``tau = M(p, q) qdd + Q(p, q, qd)`` and ``tau = W(q, qd, qdd) p`` must agree (linearity in
    the parameters, the premise of the adaptive law).
    """

    name: str
    n_joints: int
    parameter_names: tuple[str, ...]
    #: Parameters that must stay strictly positive for M(p, q) to be positive definite.
    positive_parameters: tuple[str, ...]

    def mass_matrix(self, p: Sequence[float], q: Sequence[float]) -> Matrix: ...

    def bias(
        self, p: Sequence[float], q: Sequence[float], qd: Sequence[float], coulomb_smoothing_radps: float = 0.0
    ) -> Vector: ...

    def regressor(self, q: Sequence[float], qd: Sequence[float], qdd: Sequence[float]) -> Matrix: ...

    def forward_dynamics(
        self, p: Sequence[float], q: Sequence[float], qd: Sequence[float], tau: Sequence[float],
        coulomb_smoothing_radps: float = 0.0,
    ) -> Vector:
        """qdd = M(p, q)^-1 (tau - Q(p, q, qd)); see `generic_forward_dynamics`."""
        ...

    def inverse_dynamics(self, p: Sequence[float], q: Sequence[float], qd: Sequence[float],
                         qdd: Sequence[float]) -> Vector:
        """tau = M(p, q) qdd + Q(p, q, qd) = W(q, qd, qdd) p (exact sgn friction)."""
        ...


def generic_inverse_dynamics(
    model: ArmModel, p: Sequence[float], q: Sequence[float], qd: Sequence[float], qdd: Sequence[float],
) -> Vector:
    """tau = W(q, qd, qdd) p, for a model without a closed form."""
    return matvec(model.regressor(q, qd, qdd), p)


def generic_forward_dynamics(
    model: ArmModel, p: Sequence[float], q: Sequence[float], qd: Sequence[float], tau: Sequence[float],
    coulomb_smoothing_radps: float = 0.0,
) -> Vector:
    """Forward dynamics from `mass_matrix` and `bias`, for a model without a fused version."""
    b = model.bias(p, q, qd, coulomb_smoothing_radps)
    return solve_spd(model.mass_matrix(p, q), [t - x for t, x in zip(tau, b)])


def sgn(x: float) -> float:
    """The signum of the paper's Coulomb term: -1, 0 or +1."""
    return 1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0


@dataclass(frozen=True)
class TwoLinkArm:
    """The two-link arm of section 8 (eq. 41-44): point masses m1, m2 at the distal ends of
    links l1, l2 in a vertical plane, viscous v_i and Coulomb k_i friction at each joint.

    Angles are measured from the downward vertical: gravity needs ``+m g l sin(theta)`` to hold.
    Parameter vector (42): ``p = (m1, m2, k1, v1, k2, v2)``.
    """

    l1_m: float = 1.0
    l2_m: float = 1.0
    g_mps2: float = 9.81

    name = "two_link"
    n_joints = 2
    parameter_names = ("m1", "m2", "k1", "v1", "k2", "v2")
    positive_parameters = ("m1", "m2")

    def mass_matrix(self, p: Sequence[float], q: Sequence[float]) -> Matrix:
        m1, m2 = p[0], p[1]
        l1, l2 = self.l1_m, self.l2_m
        c2 = math.cos(q[1])
        m22 = m2 * l2 * l2
        m12 = m22 + m2 * l1 * l2 * c2
        m11 = (m1 + m2) * l1 * l1 + m22 + 2.0 * m2 * l1 * l2 * c2
        return ((m11, m12), (m12, m22))

    def bias(
        self, p: Sequence[float], q: Sequence[float], qd: Sequence[float], coulomb_smoothing_radps: float = 0.0
    ) -> Vector:
        """Q(theta, theta_dot) of (41): Coriolis, centripetal, gravity and friction torques.

        With ``coulomb_smoothing_radps`` > 0 the Coulomb term is ``k tanh(qd / w_s)`` instead of
        ``k sgn(qd)`` (what the simulated plant integrates; see firmware_sim.plant).
        """
        m1, m2, k1, v1, k2, v2 = p
        l1, l2, g = self.l1_m, self.l2_m, self.g_mps2
        q1, q2 = q
        qd1, qd2 = qd
        s1 = math.sin(q1)
        s2 = math.sin(q2)
        s12 = math.sin(q1 + q2)
        l1l2s2 = l1 * l2 * s2
        g12 = l2 * g * s12
        if coulomb_smoothing_radps > 0.0:
            f1 = math.tanh(qd1 / coulomb_smoothing_radps)
            f2 = math.tanh(qd2 / coulomb_smoothing_radps)
        else:
            f1 = sgn(qd1)
            f2 = sgn(qd2)
        b1 = (
            m1 * l1 * g * s1
            + m2 * (l1 * g * s1 + g12 - l1l2s2 * qd2 * qd2 - 2.0 * l1l2s2 * qd1 * qd2)
            + k1 * f1
            + v1 * qd1
        )
        b2 = m2 * (l1l2s2 * qd1 * qd1 + g12) + k2 * f2 + v2 * qd2
        return (b1, b2)

    def forward_dynamics(
        self, p: Sequence[float], q: Sequence[float], qd: Sequence[float], tau: Sequence[float],
        coulomb_smoothing_radps: float = 0.0,
    ) -> Vector:
        """qdd = M^-1 (tau - Q) in closed form: the plant calls this four times per RK4 step,
        so M, Q and the 2x2 solve are fused (same algebra as `mass_matrix` and `bias`; a test
        checks them against each other)."""
        m1, m2, k1, v1, k2, v2 = p
        l1, l2, g = self.l1_m, self.l2_m, self.g_mps2
        q1, q2 = q
        qd1, qd2 = qd
        s1 = math.sin(q1)
        s2 = math.sin(q2)
        c2 = math.cos(q2)
        s12 = math.sin(q1 + q2)
        h = m2 * l1 * l2
        m22 = m2 * l2 * l2
        m12 = m22 + h * c2
        m11 = (m1 + m2) * l1 * l1 + m22 + 2.0 * h * c2
        if coulomb_smoothing_radps > 0.0:
            f1 = math.tanh(qd1 / coulomb_smoothing_radps)
            f2 = math.tanh(qd2 / coulomb_smoothing_radps)
        else:
            f1 = sgn(qd1)
            f2 = sgn(qd2)
        g12 = m2 * l2 * g * s12
        r1 = tau[0] - ((m1 + m2) * l1 * g * s1 + g12 - h * s2 * (qd2 * qd2 + 2.0 * qd1 * qd2) + k1 * f1 + v1 * qd1)
        r2 = tau[1] - (h * s2 * qd1 * qd1 + g12 + k2 * f2 + v2 * qd2)
        det = m11 * m22 - m12 * m12
        return ((m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det)

    def rk4(self, p: Sequence[float], q: Sequence[float], qd: Sequence[float], tau: Sequence[float],
            n: int, h: float, coulomb_smoothing_radps: float = 0.0) -> tuple[list[float], list[float]]:
        """``n`` classical RK4 steps of length ``h`` of qdd = `forward_dynamics` under constant
        ``tau``: the plant's integrator with the model fused in.  The stages and the algebra are
        those of ``firmware_sim.plant._rk4`` and `forward_dynamics`, operation for operation (a
        test checks bit equality); only the calls, tuples and attribute reads between them are
        gone, which were most of a lockstep cycle's physics."""
        m1, m2, k1, v1, k2, v2 = p
        l1, l2, g = self.l1_m, self.l2_m, self.g_mps2
        t1, t2 = tau
        ws = coulomb_smoothing_radps
        sin, cos, tanh = math.sin, math.cos, math.tanh
        h_ = m2 * l1 * l2
        m22 = m2 * l2 * l2
        m1m2 = m1 + m2
        # left-to-right prefixes of forward_dynamics' products, computed once: the same floats
        m11_0 = m1m2 * l1 * l1 + m22
        h2 = 2.0 * h_
        m2l2g = m2 * l2 * g
        m1m2l1g = m1m2 * l1 * g

        def acc(q1: float, q2: float, qd1: float, qd2: float) -> tuple[float, float]:
            s2 = sin(q2)
            c2 = cos(q2)
            m12 = m22 + h_ * c2
            m11 = m11_0 + h2 * c2
            if ws > 0.0:
                f1 = tanh(qd1 / ws)
                f2 = tanh(qd2 / ws)
            else:
                f1 = 1.0 if qd1 > 0.0 else -1.0 if qd1 < 0.0 else 0.0
                f2 = 1.0 if qd2 > 0.0 else -1.0 if qd2 < 0.0 else 0.0
            g12 = m2l2g * sin(q1 + q2)
            r1 = t1 - (m1m2l1g * sin(q1) + g12 - h_ * s2 * (qd2 * qd2 + 2.0 * qd1 * qd2) + k1 * f1 + v1 * qd1)
            r2 = t2 - (h_ * s2 * qd1 * qd1 + g12 + k2 * f2 + v2 * qd2)
            det = m11 * m22 - m12 * m12
            return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det

        x1, x2 = q
        u1, u2 = qd
        half = 0.5 * h
        sixth = h / 6.0
        for _ in range(n):
            a1, b1 = acc(x1, x2, u1, u2)
            p1, p2, w1, w2 = x1 + half * u1, x2 + half * u2, u1 + half * a1, u2 + half * b1
            a2, b2 = acc(p1, p2, w1, w2)
            r1, r2, y1, y2 = x1 + half * w1, x2 + half * w2, u1 + half * a2, u2 + half * b2
            a3, b3 = acc(r1, r2, y1, y2)
            s1, s2, z1, z2 = x1 + h * y1, x2 + h * y2, u1 + h * a3, u2 + h * b3
            a4, b4 = acc(s1, s2, z1, z2)
            x1 += sixth * (u1 + 2.0 * (w1 + y1) + z1)
            x2 += sixth * (u2 + 2.0 * (w2 + y2) + z2)
            u1 += sixth * (a1 + 2.0 * (a2 + a3) + a4)
            u2 += sixth * (b1 + 2.0 * (b2 + b3) + b4)
        return [x1, x2], [u1, u2]

    def inverse_dynamics(self, p: Sequence[float], q: Sequence[float], qd: Sequence[float],
                         qdd: Sequence[float]) -> Vector:
        """tau = M qdd + Q = W p in closed form: the control law (3) evaluates it every cycle
        (same algebra as `regressor`; a test checks them against each other)."""
        m1, m2, k1, v1, k2, v2 = p
        l1, l2, g = self.l1_m, self.l2_m, self.g_mps2
        q1, q2 = q
        qd1, qd2 = qd
        a1, a2 = qdd
        s1 = math.sin(q1)
        s2 = math.sin(q2)
        c2 = math.cos(q2)
        s12 = math.sin(q1 + q2)
        l1l2c2 = l1 * l2 * c2
        l1l2s2 = l1 * l2 * s2
        l2sq = l2 * l2
        g12 = l2 * g * s12
        w12 = ((l1 * l1 + l2sq + 2.0 * l1l2c2) * a1 + (l2sq + l1l2c2) * a2 + l1 * g * s1 + g12
               - l1l2s2 * qd2 * qd2 - 2.0 * l1l2s2 * qd1 * qd2)
        w22 = (l2sq + l1l2c2) * a1 + l2sq * a2 + l1l2s2 * qd1 * qd1 + g12
        return [m1 * (l1 * l1 * a1 + l1 * g * s1) + m2 * w12 + k1 * sgn(qd1) + v1 * qd1,
                m2 * w22 + k2 * sgn(qd2) + v2 * qd2]

    def regressor(self, q: Sequence[float], qd: Sequence[float], qdd: Sequence[float]) -> Matrix:
        """W(theta, theta_dot, theta_ddot) of (43)-(44), so that tau = W p."""
        l1, l2, g = self.l1_m, self.l2_m, self.g_mps2
        q1, q2 = q
        qd1, qd2 = qd
        a1, a2 = qdd
        s1 = math.sin(q1)
        s2 = math.sin(q2)
        c2 = math.cos(q2)
        s12 = math.sin(q1 + q2)
        l1l2c2 = l1 * l2 * c2
        l1l2s2 = l1 * l2 * s2
        l2sq = l2 * l2
        w11 = l1 * l1 * a1 + l1 * g * s1
        w12 = (
            (l1 * l1 + l2sq + 2.0 * l1l2c2) * a1
            + (l2sq + l1l2c2) * a2
            + l1 * g * s1
            + l2 * g * s12
            - l1l2s2 * qd2 * qd2
            - 2.0 * l1l2s2 * qd1 * qd2
        )
        w22 = (l2sq + l1l2c2) * a1 + l2sq * a2 + l1l2s2 * qd1 * qd1 + l2 * g * s12
        return (
            (w11, w12, sgn(qd1), qd1, 0.0, 0.0),
            (0.0, w22, 0.0, 0.0, sgn(qd2), qd2),
        )


#: Models selectable by name in a scenario (``arm.model``).
MODELS: dict[str, type] = {"two_link": TwoLinkArm}
