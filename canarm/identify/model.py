"""The model the fit solves: torque = known part + W(q, qd, qdd) p, linear in p.

Two sets of parameters:

- **adapted** (the default): the parameters the scenario's adaptive law adapts, the names of
  report.json ``parameters.names``, and the regressor the law itself uses
  (`ArmModel.regressor`: the paper's closed form (43)-(44) for the two-link arm, Pinocchio's
  joint-torque regressor times the groups' columns for a URDF arm).  The rest of the arm
  (the URDF's links, the armature, friction not adapted) is the known part,
  ``ArmModel.inverse_dynamics`` at p = 0.
- **all** (``--all``): the base parameters of the whole arm.  Standard parameters are the
  10 inertial parameters of every joint's body (Pinocchio's merge of the links it moves, the
  payload included) and the Coulomb and viscous friction of every joint (the two-link closed
  form: its six parameters of (42)); the known part is the armature.  The base parameters
  are the independent combinations: QR with column pivoting of the standard regressor over
  random states finds its rank and which columns are independent; every other column is a
  combination of those, and each base parameter is its independent standard parameter plus
  the dependent ones it absorbs (``combines``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from dynamics import inertia

__all__ = ["Problem", "adapted_problem", "all_problem", "pivoted_qr", "consistency"]


@dataclass
class Problem:
    """What the fit needs: ``names`` of p, ``columns(q, qd, qdd)`` -> W (samples, joints, r)
    and ``known(q, qd, qdd)`` -> (samples, joints); ``truth`` where the scenario knows it."""

    kind: str  # "adapted" | "all"
    names: tuple[str, ...]
    columns: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
    known: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
    truth: np.ndarray | None
    combines: list[dict[str, float]] | None = None
    checks: Callable[[np.ndarray], list[dict[str, Any]]] = field(default=lambda p: [])
    note: str = ""


def _per_sample(fn: Callable[..., Any], q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    return np.array([np.asarray(fn(a, b, c), dtype=float) for a, b, c in zip(q, qd, qdd)])


# ---------------------------------------------------------------- the adapted parameters

def adapted_problem(model: Any, truth: np.ndarray | None) -> Problem:
    """The parameters ``model`` (the controller's arm) adapts, with its own regressor."""
    names = tuple(model.parameter_names)
    zero = np.zeros(len(names))
    urdf = hasattr(model, "joint_regressor")

    def columns(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        return _per_sample(model.regressor, q, qd, qdd)

    def known(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        if not urdf:  # the closed form: every term is a parameter's
            return np.zeros(q.shape)
        return _per_sample(lambda a, b, c: model.inverse_dynamics(zero, a, b, c), q, qd, qdd)

    return Problem("adapted", names, columns, known, truth, checks=lambda p: consistency(model, p),
                   note="the parameters the scenario's law adapts; the rest of the arm is known" if urdf else
                        "the parameters of (42), the paper's closed-form regressor (43)-(44)")


# ---------------------------------------------------------------- the whole arm

def pivoted_qr(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """QR with column pivoting (Businger-Golub, Householder): R and the permutation with
    ``a[:, perm] = Q R``, |R[0,0]| >= |R[1,1]| >= ...  (numpy has no pivoted QR; SciPy is no
    dependency.)  A tall ``a`` is first reduced to its R, which has the same column norms."""
    r = np.linalg.qr(np.asarray(a, dtype=float), mode="r") if a.shape[0] > a.shape[1] else np.array(a, dtype=float)
    m, n = r.shape
    perm = np.arange(n)
    norms = (r * r).sum(axis=0)
    for k in range(min(m, n)):
        j = k + int(np.argmax(norms[k:]))
        if j != k:
            r[:, [k, j]] = r[:, [j, k]]
            perm[[k, j]] = perm[[j, k]]
            norms[[k, j]] = norms[[j, k]]
        x = r[k:, k]
        alpha = -math.copysign(float(np.linalg.norm(x)), float(x[0]) if x[0] != 0 else 1.0)
        v = x.copy()
        v[0] -= alpha
        vv = float(v @ v)
        if vv > 0.0:
            r[k:, k:] -= np.outer(v, (2.0 / vv) * (v @ r[k:, k:]))
        r[k + 1:, k] = 0.0
        norms[k + 1:] = (r[k + 1:, k + 1:] ** 2).sum(axis=0) if k + 1 < m else 0.0
    return np.triu(r), perm


def base_of(w_random: np.ndarray, names: tuple[str, ...], tol: float = 1e-8) -> tuple[np.ndarray, np.ndarray, list[dict[str, float]]]:
    """From the standard regressor over random states (rows, r): the independent columns (in
    pivot order), the matrix K with beta = K pi, and each base parameter's combination."""
    r, perm = pivoted_qr(w_random)
    d = np.abs(np.diag(r))
    rank = int((d > tol * d[0]).sum()) if d.size and d[0] > 0 else 0
    r11, r12 = r[:rank, :rank], r[:rank, rank:]
    coef = np.linalg.solve(r11, r12) if rank else np.zeros((0, len(names) - rank))
    coef[np.abs(coef) < 1e-10] = 0.0
    k = np.zeros((rank, len(names)))
    k[np.arange(rank), perm[:rank]] = 1.0
    k[:, perm[rank:]] = coef
    order = np.argsort(perm[:rank], kind="stable")  # the base parameters in the standard ones' order
    k, cols = k[order], perm[:rank][order]
    combos = [{names[i]: float(k[b, i]) for i in np.nonzero(k[b])[0]} for b in range(rank)]
    return cols, k, combos


def _random_states(n: int, count: int, seed: int, lo: np.ndarray | None = None,
                   hi: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    lo = np.full(n, -math.pi) if lo is None else np.maximum(lo, -math.pi)
    hi = np.full(n, math.pi) if hi is None else np.minimum(hi, math.pi)
    return lo + (hi - lo) * rng.random((count, n)), rng.normal(size=(count, n)), rng.normal(size=(count, n))


def all_problem(model: Any, std_truth: np.ndarray | None, seed: int = 0) -> Problem:
    """The base parameters of the whole arm of ``model`` (any groups: the whole arm's
    standard regressor is built from its joints), truth from the standard ``std_truth``."""
    urdf = hasattr(model, "joint_regressor")
    n = model.n_joints
    if urdf:
        joints = model.joint_names
        std_names = tuple(f"{j}.{s}" for j in joints for s in inertia.PARAM_SUFFIXES) + \
            tuple(f"{j}.{s}" for j in joints for s in ("coulomb", "viscous"))
        armature = np.asarray(model.armature_kgm2, dtype=float)

        def standard(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
            y = _per_sample(model.joint_regressor, q, qd, qdd)  # (s, n, 10 n)
            f = np.zeros((q.shape[0], n, 2 * n))
            idx = np.arange(n)
            f[:, idx, 2 * idx] = np.sign(qd)
            f[:, idx, 2 * idx + 1] = qd
            return np.concatenate([y, f], axis=2)

        def known(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
            return qdd * armature

        desc = model.description
        lo, hi = np.asarray(desc.lowerPositionLimit, dtype=float), np.asarray(desc.upperPositionLimit, dtype=float)
    else:
        std_names = tuple(model.parameter_names)

        def standard(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
            return _per_sample(model.regressor, q, qd, qdd)

        def known(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
            return np.zeros(q.shape)

        lo = hi = None
    qs, vs, as_ = _random_states(n, max(200, 4 * len(std_names)), seed, lo, hi)
    w = standard(qs, vs, as_).reshape(-1, len(std_names))
    _cols, k, combos = base_of(w, std_names)
    names = tuple(std_names[i] for i in _cols)  # each base parameter by its independent standard one

    def columns(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        # W_std pi = W_std K^+ beta holds on the arm's motions: the independent columns alone
        return standard(q, qd, qdd)[:, :, _cols]

    truth = k @ std_truth if std_truth is not None else None

    def checks(p: np.ndarray) -> list[dict[str, Any]]:
        out = []
        for name, value, c in zip(names, p, combos):
            if len(c) != 1:
                continue  # a combination: no sign to expect
            if name.endswith(".m") or name in ("m1", "m2"):
                out.append({"check": f"{name} > 0", "value": float(value), "ok": bool(value > 0.0)})
            elif name.endswith((".coulomb", ".viscous")) or name in ("k1", "v1", "k2", "v2"):
                out.append({"check": f"{name} >= 0", "value": float(value), "ok": bool(value >= 0.0)})
        if urdf:
            out.append({"check": "each body's inertia: not checked (the base parameters combine several bodies)",
                        "value": None, "ok": None})
        return out

    return Problem("all", names, columns, known, truth, combos, checks,
                   note=f"{len(names)} base parameters of {len(std_names)} standard ones (QR with column pivoting "
                        f"of the standard regressor over {qs.shape[0]} random states)")


# ---------------------------------------------------------------- physical consistency

def _body_checks(name: str, pi: np.ndarray) -> list[dict[str, Any]]:
    """Mass > 0; the inertia about the centre of mass positive definite; its principal
    moments satisfy the triangle inequalities (each at most the sum of the other two)."""
    m = float(pi[0])
    out = [{"check": f"{name}: mass > 0", "value": m, "ok": m > 0.0}]
    if not m > 0.0:
        return out
    c = pi[1:4] / m
    ic = inertia.inertia_matrix(pi) - m * (float(c @ c) * np.eye(3) - np.outer(c, c))
    ev = np.linalg.eigvalsh(0.5 * (ic + ic.T))
    out.append({"check": f"{name}: inertia about the centre of mass positive definite",
                "value": [float(x) for x in ev], "ok": bool(ev.min() > 0.0)})
    a, b, d = ev
    slack = min(b + d - a, a + d - b, a + b - d)
    out.append({"check": f"{name}: principal moments satisfy the triangle inequalities", "value": float(slack),
                "ok": bool(slack >= 0.0)})
    return out


def consistency(model: Any, p: np.ndarray) -> list[dict[str, Any]]:
    """What is checked of the adapted parameters: masses positive, each adapted rigid body
    realisable (inertia about its centre of mass positive definite, triangle inequalities),
    friction not negative."""
    out: list[dict[str, Any]] = []
    groups = getattr(model, "groups", None)
    if groups is None:  # the two-link closed form: point masses and friction
        for name, value in zip(model.parameter_names, p):
            positive = name in model.positive_parameters
            out.append({"check": f"{name} {'> 0' if positive else '>= 0'}", "value": float(value),
                        "ok": bool(value > 0.0 if positive else value >= 0.0)})
        return out
    for g in groups:
        block = np.asarray(p[g.start:g.stop], dtype=float)
        kind = g.kind.value
        if kind == "body":
            out += _body_checks(g.body, block)
        elif kind in ("first_moments", "mass"):
            out.append({"check": f"{g.body}: mass > 0", "value": float(block[0]), "ok": bool(block[0] > 0.0)})
        else:
            for name, value in zip(g.parameter_names, block):
                out.append({"check": f"{name} >= 0", "value": float(value), "ok": bool(value >= 0.0)})
    return out
