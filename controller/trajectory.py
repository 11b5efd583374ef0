"""Desired joint trajectories with analytic velocity and acceleration."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

try:
    import cython
except ModuleNotFoundError:  # interpreted, without Cython installed
    from dynamics import _cython as cython  # type: ignore[no-redef]

if cython.compiled:
    from cython.cimports.libc.math import cos, sin
else:
    from math import cos, sin


class Sine(NamedTuple):
    """One term ``amplitude * sin(omega t + phase)``."""

    amplitude_rad: float
    omega_radps: float
    phase_rad: float = 0.0


class Desired(NamedTuple):
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    acceleration: tuple[float, ...]


@dataclass(frozen=True)
class SumOfSines:
    """Per joint: ``offset + sum_i A_i sin(w_i t + phi_i)``; derivatives in closed form."""

    offsets_rad: tuple[float, ...]
    terms: tuple[tuple[Sine, ...], ...]

    def __post_init__(self) -> None:
        if len(self.offsets_rad) != len(self.terms):
            raise ValueError(f"{len(self.offsets_rad)} offsets for {len(self.terms)} joints")
        # per term (A, w, phi, A w, A w^2): evaluated every cycle, so computed once
        object.__setattr__(self, "_coefficients", tuple(
            tuple((a, w, ph, a * w, a * w * w) for a, w, ph in joint) for joint in self.terms))

    @property
    def n_joints(self) -> int:
        return len(self.offsets_rad)

    @cython.locals(p=cython.double, v=cython.double, a=cython.double, amp=cython.double, w=cython.double,
                   phase=cython.double, aw=cython.double, aww=cython.double, arg=cython.double, s=cython.double)
    def __call__(self, t_s: cython.double) -> Desired:
        pos = []
        vel = []
        acc = []
        for offset, terms in zip(self.offsets_rad, self._coefficients):  # type: ignore[attr-defined]
            p = offset
            v = 0.0
            a = 0.0
            for amp, w, phase, aw, aww in terms:
                arg = w * t_s + phase
                s = sin(arg)
                p += amp * s
                v += aw * cos(arg)
                a -= aww * s
            pos.append(p)
            vel.append(v)
            acc.append(a)
        return Desired(tuple(pos), tuple(vel), tuple(acc))


def paper_trajectory(a: Sequence[float], b: Sequence[float]) -> SumOfSines:
    """Eq. (45): theta1d = a1 + b1 (sin t + sin 2t), theta2d = a2 + b2 (cos 4t + cos 6t)."""
    half_pi = 0.5 * math.pi
    return SumOfSines(
        offsets_rad=(float(a[0]), float(a[1])),
        terms=(
            (Sine(b[0], 1.0), Sine(b[0], 2.0)),
            (Sine(b[1], 4.0, half_pi), Sine(b[1], 6.0, half_pi)),
        ),
    )


def fourier_trajectory(offsets_rad: Sequence[float], a: Sequence[Sequence[float]], b: Sequence[Sequence[float]],
                       base_hz: float) -> SumOfSines:
    """The finite Fourier series of Swevers, Ganseman, Tukel, De Schutter & Van Brussel (1997),
    per joint i with the fundamental w_f = 2 pi base_hz::

        q_i(t) = q_i0 + sum_l  a_il / (w_f l) sin(w_f l t) - b_il / (w_f l) cos(w_f l t)

    (``a`` and ``b`` the coefficients of the velocity's series), as a sum of sines: each
    harmonic is one term of amplitude |(a, -b)| / (w_f l) and phase atan2(-b, a)."""
    wf = 2.0 * math.pi * base_hz
    terms = []
    for aj, bj in zip(a, b):
        if len(aj) != len(bj):
            raise ValueError(f"fourier: {len(aj)} sine and {len(bj)} cosine coefficients for one joint")
        terms.append(tuple(Sine(math.hypot(x, y) / (wf * (l + 1)), wf * (l + 1), math.atan2(-y, x))
                           for l, (x, y) in enumerate(zip(aj, bj)) if x or y))
    return SumOfSines(offsets_rad=tuple(float(x) for x in offsets_rad), terms=tuple(terms))
