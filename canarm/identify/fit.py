"""Weighted least squares with the statistics a user needs to trust it.

Two passes, as Gautier and Khalil's identification does: ordinary least squares, whose
residual on each joint estimates that joint's torque noise sigma_j; then every joint's rows
divided by its sigma_j and solved again (by SVD, so a parameter the data cannot see shows as
a huge standard error, not as a crash).  With the weighted residual's variance s^2 (close to
1 when the model holds):

    cov(p) = s^2 (A_w^T A_w)^-1,   std_i = sqrt(cov_ii),   rel_std_i = std_i / |p_i|

The condition number is that of the weighted regressor A_w (largest over smallest singular
value).  A parameter with a relative standard deviation over 10 % is flagged "not excited";
one with a share in a direction the data does not see at all (a singular value below 1e-10
of the largest) has an infinite standard deviation.  The standard errors measure the noise's
spread only: a model the plant does not follow (a bias) they cannot show.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

__all__ = ["Fit", "wls", "NOT_EXCITED_REL_STD"]

#: rel_std above this: the data did not excite the parameter
NOT_EXCITED_REL_STD: Final = 0.10


@dataclass
class Fit:
    estimate: np.ndarray
    std: np.ndarray
    rel_std: np.ndarray
    condition_number: float
    sigma_Nm: np.ndarray  # per joint, the torque noise the weights used
    residual_rms_Nm: np.ndarray  # per joint, on the fitted rows
    rows: int
    rank: int

    @property
    def not_excited(self) -> np.ndarray:
        return ~(self.rel_std <= NOT_EXCITED_REL_STD)  # NaN / inf count as not excited


#: singular values below this share of the largest are directions the data cannot see
_RCOND: Final = 1e-10


def _solve(a: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    u, s, vt = np.linalg.svd(a, full_matrices=False)
    keep = s > (s[0] * _RCOND if s.size else 0.0)
    p = vt[keep].T @ ((u[:, keep].T @ y) / s[keep])
    return p, s, vt, keep


def wls(a: np.ndarray, y: np.ndarray) -> Fit:
    """``a`` (samples, joints, r), ``y`` (samples, joints): p minimising the weighted squares."""
    ns, n, r = a.shape
    rows = ns * n
    if rows <= r:
        raise ValueError(f"{rows} equations for {r} parameters")
    a2, y2 = a.reshape(rows, r), y.reshape(rows)
    p0, _s, _vt, _keep = _solve(a2, y2)
    res = (y - a @ p0)  # (samples, joints)
    dof_share = max(1.0, ns - r / n)  # each joint's share of the degrees of freedom
    sigma = np.sqrt((res ** 2).sum(axis=0) / dof_share)
    scale = np.sqrt((y ** 2).mean(axis=0))
    floor = np.maximum(scale, 1.0) * 1e-13  # a noise-free capture: equal weights, no division by zero
    sigma = np.maximum(sigma, floor)
    w = 1.0 / sigma
    aw = (a * w[None, :, None]).reshape(rows, r)
    yw = (y * w[None, :]).reshape(rows)
    p, s, vt, keep = _solve(aw, yw)
    rank = int(keep.sum())
    resw = yw - aw @ p
    s2 = float(resw @ resw) / max(1, rows - rank)
    # the variance over the directions the data sees; a parameter with a share in a direction it
    # does not see (a singular value below _RCOND of the largest) has no finite variance
    var = (vt[keep].T ** 2) @ (1.0 / (s[keep] * s[keep])) * s2
    blind = (vt[~keep] ** 2).sum(axis=0) > 1e-12
    var[blind] = np.inf
    std = np.sqrt(var)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(std == 0, 0.0, std / np.abs(p))
    cond = float(s[0] / s[-1]) if s.size and s[-1] > 0 else float("inf")
    resid = y - a @ p
    return Fit(p, std, rel, cond, sigma, np.sqrt((resid ** 2).mean(axis=0)), rows, rank)
