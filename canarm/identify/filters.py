"""Zero-phase low-pass, the acceleration by differencing, and decimation: samples for the fit.

The filter is a linear-phase FIR, a Blackman-windowed sinc, applied centred, so its delay is
exactly zero samples (no forward-backward pass needed, and no SciPy): the gain is 1 within
a few 1e-4 up to half the cutoff, -6 dB at the cutoff, below -70 dB from 1.5 cutoffs on.
Position, velocity and torque go through the same filter (parallel filtering: what the
filter does to the torque it does to the motion, so the equation tau = W p keeps holding
in the pass band).  Acceleration is the difference of the filtered velocity over one
period, which belongs to the middle of the cycle; the torque of the cycle (constant over
it, a zero-order hold) and the mean of the position and velocity at its two ends belong
there too, so every sample of the fit is taken at mid-cycle, second-order accurate.

The cutoff is chosen from the trajectory: 10 times its highest frequency (the regressor's
products of sines and cosines reach about three times it, all in the flat band), at most a
tenth of the rate.  The filtered samples are then decimated to 2 cutoffs per second (the
cutoff's band), so the residuals are close to independent and the standard errors of the
fit mean what they say.
"""

from __future__ import annotations

import math
from typing import Final, NamedTuple, Sequence

import numpy as np

__all__ = ["Regression", "MidCycle", "cutoff_for", "lowpass_taps", "zero_phase", "mid_cycle", "filter_at",
           "decimation_for",
           "trajectory_period_s", "CUTOFF_FACTOR"]

#: the default cutoff, in multiples of the trajectory's highest frequency
CUTOFF_FACTOR: Final = 10.0
#: at most this share of the rate (then the filter has at least 11 taps per side)
_MAX_CUTOFF_SHARE: Final = 0.1
#: Blackman's transition band is about 5.5 / length of the rate: length ~ 5.5 rate / cutoff
_BLACKMAN_WIDTH: Final = 5.5


def lowpass_taps(cutoff_hz: float, rate_hz: float) -> np.ndarray:
    """The centred FIR (odd length, symmetric, DC gain 1) of the low-pass at ``cutoff_hz``."""
    if not 0.0 < cutoff_hz < rate_hz / 2.0:
        raise ValueError(f"cutoff {cutoff_hz:g} Hz must lie between 0 and half the rate ({rate_hz / 2:g} Hz)")
    half = max(2, math.ceil(_BLACKMAN_WIDTH * rate_hz / cutoff_hz / 2.0))
    k = np.arange(-half, half + 1, dtype=float)
    fc = cutoff_hz / rate_hz
    h = 2.0 * fc * np.sinc(2.0 * fc * k) * np.blackman(2 * half + 1)
    return h / h.sum()


def zero_phase(x: np.ndarray, taps: np.ndarray) -> np.ndarray:
    """``x`` (samples along axis 0) filtered by the centred ``taps``; only the fully covered
    samples are returned: output i is input i + half."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        return np.convolve(x, taps, mode="valid")
    return np.stack([np.convolve(x[:, j], taps, mode="valid") for j in range(x.shape[1])], axis=1)


class Regression(NamedTuple):
    """Filtered, decimated equations: time (capture clock, mid-cycle), the grid index of the
    cycle, the regressor ``a`` (samples, joints, parameters) and ``y`` (samples, joints), the
    measured torque minus the model's known part, and the measured torque itself."""

    t_s: np.ndarray
    cycle: np.ndarray
    a: np.ndarray
    y: np.ndarray
    tau: np.ndarray  # the measured torque, filtered alike (what the plot shows)

    @staticmethod
    def empty(n: int, r: int) -> "Regression":
        return Regression(np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros((0, n, r)), np.zeros((0, n)),
                          np.zeros((0, n)))

    def take(self, sel: np.ndarray) -> "Regression":
        return Regression(*(x[sel] for x in self))

    @staticmethod
    def join(parts: Sequence["Regression"], n: int, r: int) -> "Regression":
        if not parts:
            return Regression.empty(n, r)
        return Regression(*(np.concatenate([p[i] for p in parts]) for i in range(5)))


class MidCycle(NamedTuple):
    """Cycle k's torque with the mean state of SYNC k and k+1 and the acceleration
    (qd[k+1] - qd[k]) / period: all at the middle of the cycle."""

    t_s: np.ndarray
    cycle: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray


def mid_cycle(t_s: np.ndarray, cycle: np.ndarray, q: np.ndarray, qd: np.ndarray, tau: np.ndarray,
              period_s: float) -> MidCycle:
    """One contiguous run of cycles (``cycle`` consecutive integers) as mid-cycle samples.
    ``tau[k]`` is the torque over cycle k; the run's last state closes its last cycle and
    gives no sample of its own."""
    return MidCycle(t_s[:-1] + 0.5 * period_s, cycle[:-1], 0.5 * (q[:-1] + q[1:]), 0.5 * (qd[:-1] + qd[1:]),
                    (qd[1:] - qd[:-1]) / period_s, tau[:-1])


def filter_at(x: np.ndarray, taps: np.ndarray, at: np.ndarray) -> np.ndarray:
    """``x`` (samples along axis 0, any trailing shape) through the centred ``taps``, only at
    the samples ``at`` (each at least half the taps from either end): the parallel filter
    and the decimation in one, so only the kept outputs are computed."""
    half = (taps.size - 1) // 2
    flat = x.reshape(x.shape[0], -1)
    out = np.empty((at.size, flat.shape[1]))
    for c in range(flat.shape[1]):
        win = np.lib.stride_tricks.sliding_window_view(flat[:, c], taps.size)
        out[:, c] = win[at - half] @ taps[::-1]
    return out.reshape((at.size,) + x.shape[1:])


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of every run of True in ``mask``."""
    m = np.concatenate([[False], mask.astype(bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.nonzero(d == 1)[0].tolist(), np.nonzero(d == -1)[0].tolist()))


def frequencies_radps(trajectory: object) -> list[float]:
    """The angular frequencies of a sum-of-sines trajectory's terms with a nonzero amplitude."""
    coeffs = getattr(trajectory, "terms", ())
    return [float(s.omega_radps) for joint in coeffs for s in joint if s.amplitude_rad != 0.0 and s.omega_radps > 0.0]


def cutoff_for(trajectory: object, rate_hz: float) -> tuple[float, str]:
    """The default cutoff and why: `CUTOFF_FACTOR` times the trajectory's highest frequency,
    at most a tenth of the rate."""
    w = frequencies_radps(trajectory)
    top = rate_hz * _MAX_CUTOFF_SHARE
    if not w:
        return top, f"the trajectory has no moving term: a tenth of the rate ({top:g} Hz)"
    f = max(w) / (2.0 * math.pi)
    fc = CUTOFF_FACTOR * f
    if fc > top:
        return top, (f"{CUTOFF_FACTOR:g} x the trajectory's highest frequency ({f:.3g} Hz) is above a tenth of the "
                     f"rate: {top:g} Hz")
    return fc, f"{CUTOFF_FACTOR:g} x the trajectory's highest frequency ({f:.3g} Hz)"


def decimation_for(cutoff_hz: float, rate_hz: float) -> int:
    """Keep every D-th filtered sample: 2 cutoffs per second, so the filtered noise spans the
    decimated band and its samples are close to independent.  What folds back from above the
    cutoff folds into both sides of the equation alike (the filter and the sampling are
    linear), so the equations stay exact."""
    return max(1, int(rate_hz / (2.0 * cutoff_hz)))


def trajectory_period_s(trajectory: object) -> tuple[float, str] | None:
    """The period of the trajectory's slowest term (the shortest window that sees all of it),
    and which term; None for a trajectory that does not move."""
    w = frequencies_radps(trajectory)
    if not w:
        return None
    low = min(w)
    return 2.0 * math.pi / low, f"its slowest term, {low:g} rad/s"
