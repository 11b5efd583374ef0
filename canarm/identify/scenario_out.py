"""``--write-scenario FILE``: the scenario with the identified arm, ready for ``canarm run``.

The plant's parameters become the identified values (the rehearsal runs the arm as it was
measured) and so do the controller's initial estimates (the deployment starts from them).
Plant events that changed an identified parameter are dropped: the identified values are the
arm of the window, from t = 0.  An estimate outside the adaptation's bounds widens the bound
to it (the law's reset (28) would otherwise throw it away at the first cycle).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from dynamics import inertia

from ..usage import UsageError
from .engine import Result

__all__ = ["write_scenario"]


def _two_link(d: dict[str, Any], names: tuple[str, ...], est: np.ndarray) -> list[str]:
    dropped = []
    for name, value in zip(names, est):
        if value < 0 or (name in ("m1", "m2") and not value > 0):
            raise UsageError(f"--write-scenario: the identified {name} = {value:.4g} cannot be a plant's "
                             f"(masses > 0, friction >= 0)")
        d["plant"][name] = float(value)
        d["controller"]["initial"][name] = float(value)
        lo, hi = d["controller"]["bounds"][name]
        d["controller"]["bounds"][name] = [min(lo, float(value)), max(hi, float(value))]
    events = d["plant"].get("events") or []
    d["plant"]["events"] = [e for e in events if e["parameter"] not in names]
    dropped += [e["parameter"] for e in events if e["parameter"] in names]
    return dropped


def _payload(pi: np.ndarray) -> dict[str, Any]:
    m = float(pi[0])
    if not m > 0:
        raise UsageError(f"--write-scenario: the identified payload mass {m:.4g} kg is not positive")
    c = pi[1:4] / m
    ic = inertia.inertia_matrix(pi) - m * (float(c @ c) * np.eye(3) - np.outer(c, c))
    return {"mass_kg": m, "com_m": [float(x) for x in c],
            "inertia": [float(ic[0, 0]), float(ic[0, 1]), float(ic[0, 2]), float(ic[1, 1]), float(ic[1, 2]),
                        float(ic[2, 2])]}


def _urdf(d: dict[str, Any], model: Any, est: np.ndarray) -> list[str]:
    settings = d["controller"].setdefault("adapt_settings", {})
    events = d["plant"].get("events") or []
    dropped: list[str] = []
    for g in model.groups:
        block = [float(x) for x in est[g.start:g.stop]]
        st = settings.setdefault(g.name, {})
        st["initial"] = block
        for key, pick in (("low", min), ("high", max)):
            bound = st.get(key)
            if bound is None:
                continue
            values = [float(bound)] * len(block) if isinstance(bound, (int, float)) else list(bound)
            st[key] = [pick(b, x) for b, x in zip(values, block)]
        kind = g.kind.value
        if g.body == "payload" and kind == "body":
            d["plant"]["payload"] = _payload(np.asarray(block))
            dropped += [e["parameter"] for e in events if e["parameter"] == "payload"]
            events = [e for e in events if e["parameter"] != "payload"]
        elif kind == "friction":
            joints = model.joint_names
            f = d["plant"].get("friction") or {"coulomb_Nm": [0.0] * len(joints), "viscous_Nms": [0.0] * len(joints)}
            for i, j in enumerate(g.joints):
                k, v = block[2 * i], block[2 * i + 1]
                if k < 0 or v < 0:
                    raise UsageError(f"--write-scenario: the identified friction of {joints[j]} ({k:.4g}, {v:.4g}) "
                                     f"is negative; a plant's is not")
                f["coulomb_Nm"][j], f["viscous_Nms"][j] = k, v
            d["plant"]["friction"] = f
            names = set(g.parameter_names)
            dropped += [e["parameter"] for e in events if e["parameter"] in names]
            events = [e for e in events if e["parameter"] not in names]
    d["plant"]["events"] = events
    return dropped


def write_scenario(path: Path, s: Any, source: str, r: Result) -> Path:
    from .. import scenario as scn

    d = s.to_dict()
    est = r.fit.estimate
    if s.arm.model == "urdf":
        dropped = _urdf(d, r.setup.model, est)
    else:
        dropped = _two_link(d, r.problem.names, est)
    d["name"] = f"{s.name}-identified"
    head = [f"# {s.name} with the arm identified by canarm identify from {r.capture}",
            f"# (window {r.span_s[0]:.3f}-{r.span_s[1]:.3f} s): the plant and the controller's initial estimates",
            "# are the identified values" + (f"; plant events of {', '.join(sorted(set(dropped)))} dropped "
                                             "(the identified arm holds from t = 0)" if dropped else ".")]
    text = "\n".join(head) + "\n" + yaml.safe_dump(d, sort_keys=False, default_flow_style=None, width=110)
    try:
        path.write_text(text)
    except OSError as exc:
        raise UsageError(f"--write-scenario {path}: cannot write it ({exc.strerror})") from None
    try:
        scn.load(str(path))
    except scn.ScenarioError as exc:  # the values make no valid scenario: say which
        raise UsageError(f"--write-scenario {path}: the identified values make no valid scenario: {exc}") from None
    if any(not math.isfinite(float(x)) for x in est):
        raise UsageError("--write-scenario: an estimate is not finite")
    return path
