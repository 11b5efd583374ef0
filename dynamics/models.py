"""Arm models: the rigid-body equations an adaptive controller is built on.

A model is a frozen object holding the *known* geometry (link lengths, gravity) and pure
functions of an explicit parameter vector ``p`` (the unknown, linearly appearing parameters)
and joint state.  Everything the loop needs from an arm goes through the `ArmModel` protocol,
so another arm is added as another model class, never by editing the loop.

Joint vectors are plain tuples of floats: for two joints, pure Python arithmetic is several
times faster than numpy's per-call overhead, and the loop runs at 1 kHz and up.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

try:
    import cython
except ModuleNotFoundError:  # interpreted, without Cython installed
    from . import _cython as cython  # type: ignore[no-redef]

from .linalg import Matrix, Vector, matvec, solve_spd

if cython.compiled:
    from cython.cimports.libc.math import cos, sin, tanh
else:
    from math import cos, sin, tanh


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


@cython.ccall
@cython.exceptval(check=False)
def sgn(x: cython.double) -> cython.double:
    """The signum of the paper's Coulomb term: -1, 0 or +1."""
    return 1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0


@cython.cclass
class _Arm2:
    """The constants of one `TwoLinkArm.rk4` call: the true parameters, the geometry's
    products and the torques (C doubles when compiled)."""

    ws: cython.double
    h_: cython.double
    m22: cython.double
    m11_0: cython.double
    h2: cython.double
    m2l2g: cython.double
    m1m2l1g: cython.double
    k1: cython.double
    v1: cython.double
    k2: cython.double
    v2: cython.double
    t1: cython.double
    t2: cython.double

    def __init__(self, ws: cython.double, h_: cython.double, m22: cython.double, m11_0: cython.double,
                 h2: cython.double, m2l2g: cython.double, m1m2l1g: cython.double, k1: cython.double,
                 v1: cython.double, k2: cython.double, v2: cython.double, t1: cython.double,
                 t2: cython.double) -> None:
        self.ws, self.h_, self.m22, self.m11_0, self.h2 = ws, h_, m22, m11_0, h2
        self.m2l2g, self.m1m2l1g, self.k1, self.v1, self.k2, self.v2 = m2l2g, m1m2l1g, k1, v1, k2, v2
        self.t1, self.t2 = t1, t2


@cython.cfunc
@cython.inline
def _acc(c: _Arm2, q1: cython.double, q2: cython.double, qd1: cython.double,
         qd2: cython.double) -> tuple[cython.double, cython.double]:
    """qdd of `TwoLinkArm.forward_dynamics` with the constants of ``c``, operation for operation."""
    s2: cython.double = sin(q2)
    c2: cython.double = cos(q2)
    m22: cython.double = c.m22
    m12: cython.double = m22 + c.h_ * c2
    m11: cython.double = c.m11_0 + c.h2 * c2
    ws: cython.double = c.ws
    f1: cython.double
    f2: cython.double
    if ws > 0.0:
        f1 = tanh(qd1 / ws)
        f2 = tanh(qd2 / ws)
    else:
        f1 = 1.0 if qd1 > 0.0 else -1.0 if qd1 < 0.0 else 0.0
        f2 = 1.0 if qd2 > 0.0 else -1.0 if qd2 < 0.0 else 0.0
    g12: cython.double = c.m2l2g * sin(q1 + q2)
    h_: cython.double = c.h_
    r1: cython.double = c.t1 - (c.m1m2l1g * sin(q1) + g12 - h_ * s2 * (qd2 * qd2 + 2.0 * qd1 * qd2)
                                + c.k1 * f1 + c.v1 * qd1)
    r2: cython.double = c.t2 - (h_ * s2 * qd1 * qd1 + g12 + c.k2 * f2 + c.v2 * qd2)
    det: cython.double = m11 * m22 - m12 * m12
    return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det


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

    @cython.locals(m1=cython.double, m2=cython.double, l1=cython.double, l2=cython.double, c2=cython.double, m22=cython.double, m12=cython.double, m11=cython.double)
    def mass_matrix(self, p: Sequence[float], q: Sequence[float]) -> Matrix:
        m1, m2 = p[0], p[1]
        l1, l2 = self.l1_m, self.l2_m
        c2 = cos(q[1])
        m22 = m2 * l2 * l2
        m12 = m22 + m2 * l1 * l2 * c2
        m11 = (m1 + m2) * l1 * l1 + m22 + 2.0 * m2 * l1 * l2 * c2
        return ((m11, m12), (m12, m22))

    @cython.locals(m1=cython.double, m2=cython.double, k1=cython.double, v1=cython.double, k2=cython.double, v2=cython.double, l1=cython.double, l2=cython.double, g=cython.double, q1=cython.double, q2=cython.double, qd1=cython.double, qd2=cython.double, s1=cython.double, s2=cython.double, s12=cython.double, l1l2s2=cython.double, g12=cython.double, f1=cython.double, f2=cython.double, b1=cython.double, b2=cython.double)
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
        s1 = sin(q1)
        s2 = sin(q2)
        s12 = sin(q1 + q2)
        l1l2s2 = l1 * l2 * s2
        g12 = l2 * g * s12
        if coulomb_smoothing_radps > 0.0:
            f1 = tanh(qd1 / coulomb_smoothing_radps)
            f2 = tanh(qd2 / coulomb_smoothing_radps)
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

    @cython.locals(m1=cython.double, m2=cython.double, k1=cython.double, v1=cython.double, k2=cython.double, v2=cython.double, l1=cython.double, l2=cython.double, g=cython.double, q1=cython.double, q2=cython.double, qd1=cython.double, qd2=cython.double, s1=cython.double, s2=cython.double, c2=cython.double, s12=cython.double, h=cython.double, m22=cython.double, m12=cython.double, m11=cython.double, f1=cython.double, f2=cython.double, g12=cython.double, r1=cython.double, r2=cython.double, det=cython.double)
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
        s1 = sin(q1)
        s2 = sin(q2)
        c2 = cos(q2)
        s12 = sin(q1 + q2)
        h = m2 * l1 * l2
        m22 = m2 * l2 * l2
        m12 = m22 + h * c2
        m11 = (m1 + m2) * l1 * l1 + m22 + 2.0 * h * c2
        if coulomb_smoothing_radps > 0.0:
            f1 = tanh(qd1 / coulomb_smoothing_radps)
            f2 = tanh(qd2 / coulomb_smoothing_radps)
        else:
            f1 = sgn(qd1)
            f2 = sgn(qd2)
        g12 = m2 * l2 * g * s12
        r1 = tau[0] - ((m1 + m2) * l1 * g * s1 + g12 - h * s2 * (qd2 * qd2 + 2.0 * qd1 * qd2) + k1 * f1 + v1 * qd1)
        r2 = tau[1] - (h * s2 * qd1 * qd1 + g12 + k2 * f2 + v2 * qd2)
        det = m11 * m22 - m12 * m12
        return ((m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det)

    def rk4(self, p: Sequence[float], q: Sequence[float], qd: Sequence[float], tau: Sequence[float],
            n: cython.Py_ssize_t, h: cython.double,
            coulomb_smoothing_radps: cython.double = 0.0) -> tuple[list[float], list[float]]:
        """``n`` classical RK4 steps of length ``h`` of qdd = `forward_dynamics` under constant
        ``tau``: the plant's integrator with the model fused in.  The stages and the algebra are
        those of ``firmware_sim.plant._rk4`` and `forward_dynamics`, operation for operation (a
        test checks bit equality); only the calls, tuples and attribute reads between them are
        gone, which were most of a lockstep cycle's physics.  Compiled, it is C arithmetic on
        doubles (`_acc` a C function); interpreted, the same statements."""
        m1: cython.double = p[0]
        m2: cython.double = p[1]
        k1: cython.double = p[2]
        v1: cython.double = p[3]
        k2: cython.double = p[4]
        v2: cython.double = p[5]
        l1: cython.double = self.l1_m
        l2: cython.double = self.l2_m
        g: cython.double = self.g_mps2
        t1: cython.double = tau[0]
        t2: cython.double = tau[1]
        h_: cython.double = m2 * l1 * l2
        m22: cython.double = m2 * l2 * l2
        m1m2: cython.double = m1 + m2
        # left-to-right prefixes of forward_dynamics' products, computed once: the same floats
        m11_0: cython.double = m1m2 * l1 * l1 + m22
        h2: cython.double = 2.0 * h_
        m2l2g: cython.double = m2 * l2 * g
        m1m2l1g: cython.double = m1m2 * l1 * g
        c = _Arm2(coulomb_smoothing_radps, h_, m22, m11_0, h2, m2l2g, m1m2l1g, k1, v1, k2, v2, t1, t2)
        x1: cython.double = q[0]
        x2: cython.double = q[1]
        u1: cython.double = qd[0]
        u2: cython.double = qd[1]
        half: cython.double = 0.5 * h
        sixth: cython.double = h / 6.0
        i: cython.Py_ssize_t
        for i in range(n):
            a1, b1 = _acc(c, x1, x2, u1, u2)
            p1: cython.double = x1 + half * u1
            p2: cython.double = x2 + half * u2
            w1: cython.double = u1 + half * a1
            w2: cython.double = u2 + half * b1
            a2, b2 = _acc(c, p1, p2, w1, w2)
            r1: cython.double = x1 + half * w1
            r2: cython.double = x2 + half * w2
            y1: cython.double = u1 + half * a2
            y2: cython.double = u2 + half * b2
            a3, b3 = _acc(c, r1, r2, y1, y2)
            s1: cython.double = x1 + h * y1
            s2: cython.double = x2 + h * y2
            z1: cython.double = u1 + h * a3
            z2: cython.double = u2 + h * b3
            a4, b4 = _acc(c, s1, s2, z1, z2)
            x1 += sixth * (u1 + 2.0 * (w1 + y1) + z1)
            x2 += sixth * (u2 + 2.0 * (w2 + y2) + z2)
            u1 += sixth * (a1 + 2.0 * (a2 + a3) + a4)
            u2 += sixth * (b1 + 2.0 * (b2 + b3) + b4)
        return [x1, x2], [u1, u2]

    @cython.locals(m1=cython.double, m2=cython.double, k1=cython.double, v1=cython.double, k2=cython.double, v2=cython.double, l1=cython.double, l2=cython.double, g=cython.double, q1=cython.double, q2=cython.double, qd1=cython.double, qd2=cython.double, a1=cython.double, a2=cython.double, s1=cython.double, s2=cython.double, c2=cython.double, s12=cython.double, l1l2c2=cython.double, l1l2s2=cython.double, l2sq=cython.double, g12=cython.double, w12=cython.double, w22=cython.double)
    def inverse_dynamics(self, p: Sequence[float], q: Sequence[float], qd: Sequence[float],
                         qdd: Sequence[float]) -> Vector:
        """tau = M qdd + Q = W p in closed form: the control law (3) evaluates it every cycle
        (same algebra as `regressor`; a test checks them against each other)."""
        m1, m2, k1, v1, k2, v2 = p
        l1, l2, g = self.l1_m, self.l2_m, self.g_mps2
        q1, q2 = q
        qd1, qd2 = qd
        a1, a2 = qdd
        s1 = sin(q1)
        s2 = sin(q2)
        c2 = cos(q2)
        s12 = sin(q1 + q2)
        l1l2c2 = l1 * l2 * c2
        l1l2s2 = l1 * l2 * s2
        l2sq = l2 * l2
        g12 = l2 * g * s12
        w12 = ((l1 * l1 + l2sq + 2.0 * l1l2c2) * a1 + (l2sq + l1l2c2) * a2 + l1 * g * s1 + g12
               - l1l2s2 * qd2 * qd2 - 2.0 * l1l2s2 * qd1 * qd2)
        w22 = (l2sq + l1l2c2) * a1 + l2sq * a2 + l1l2s2 * qd1 * qd1 + g12
        return [m1 * (l1 * l1 * a1 + l1 * g * s1) + m2 * w12 + k1 * sgn(qd1) + v1 * qd1,
                m2 * w22 + k2 * sgn(qd2) + v2 * qd2]

    @cython.locals(l1=cython.double, l2=cython.double, g=cython.double, q1=cython.double, q2=cython.double, qd1=cython.double, qd2=cython.double, a1=cython.double, a2=cython.double, s1=cython.double, s2=cython.double, c2=cython.double, s12=cython.double, l1l2c2=cython.double, l1l2s2=cython.double, l2sq=cython.double, w11=cython.double, w12=cython.double, w22=cython.double)
    def regressor(self, q: Sequence[float], qd: Sequence[float], qdd: Sequence[float]) -> Matrix:
        """W(theta, theta_dot, theta_ddot) of (43)-(44), so that tau = W p."""
        l1, l2, g = self.l1_m, self.l2_m, self.g_mps2
        q1, q2 = q
        qd1, qd2 = qd
        a1, a2 = qdd
        s1 = sin(q1)
        s2 = sin(q2)
        c2 = cos(q2)
        s12 = sin(q1 + q2)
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
