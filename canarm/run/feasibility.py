"""Does the desired trajectory fit the drives?  The torque it needs, by inverse dynamics of the
plant's true arm along the desired trajectory (the two-link arm's closed form, eq. 41; a URDF
arm's Pinocchio RNEA plus its joint friction), with the scenario's plant events (a payload
picked up) applied at their times, against each joint's torque limit.

`canarm validate`, `canarm plan` and the start of every run say it: one warning line per joint
whose peak need is above its limit (``--strict`` makes it an error).  Before commissioning the
limit is the master's own (drive.max_torque_Nm; a URDF arm's effort limits times
arm.effort_limit_scale); once commissioning has read a drive's 0x6072, the smaller of the two.
Noise, the servo's corrections and the estimates' errors come on top: a trajectory that needs
95 % of a limit is a close call, one that needs more than 100 % cannot be followed.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from .setup import RunSetup

#: Samples per second of the trajectory (at most one per cycle): its highest harmonics turn
#: in seconds, so a peak found on a 2 ms grid is within 1e-4 of the true one.
SAMPLE_HZ = 500.0


class Need(NamedTuple):
    """One joint's largest |torque| along the desired trajectory, and when (trajectory time)."""

    joint: int  # 1-based
    node: int
    peak_Nm: float
    t_s: float
    limit_Nm: float

    @property
    def fits(self) -> bool:
        return self.peak_Nm <= self.limit_Nm

    def line(self) -> str:
        return (f"joint {self.joint} (node {self.node}): the desired trajectory needs {self.peak_Nm:.1f} N·m at "
                f"t = {self.t_s:.3f} s, above its torque limit of {self.limit_Nm:g} N·m "
                f"({100.0 * self.peak_Nm / self.limit_Nm:.0f} %)")


def torque_needed(setup: RunSetup) -> tuple[np.ndarray, np.ndarray]:
    """(t, tau): the sample times and the torque per joint (samples, joints) the true arm needs
    to follow the desired trajectory exactly."""
    s = setup.scenario
    step = max(1, int(round(s.timing.rate_hz / SAMPLE_HZ)))
    t = np.arange(0, setup.cycles, step) * setup.period_s
    model = setup.plant_model or setup.model
    params = list(setup.plant_parameters or setup.true_parameters)
    change = getattr(model, "changed_parameters", None)
    events = list(s.plant.events)
    tau = np.empty((len(t), model.n_joints))
    traj = setup.trajectory
    i = 0
    for k, tk in enumerate(t):
        while i < len(events) and events[i].t_s <= tk + 1e-12:  # the arm from the event on (a payload step)
            e = events[i]
            if change is not None:
                params = list(change(params, e.parameter, e.value))
            else:
                params[model.parameter_names.index(e.parameter)] = float(e.value)
            i += 1
        d = traj(float(tk))
        tau[k] = model.inverse_dynamics(params, d.position, d.velocity, d.acceleration)
    return t, tau


def needs(setup: RunSetup, limits_Nm: Sequence[float] | None = None,
          needed: tuple[np.ndarray, np.ndarray] | None = None) -> list[Need]:
    """Per joint, the peak need against ``limits_Nm`` (default: the master's own limits)."""
    t, tau = needed if needed is not None else torque_needed(setup)
    limits = list(limits_Nm if limits_Nm is not None else setup.master_limits_Nm)
    nodes = [n for ns in setup.bus_nodes for n in ns]
    out = []
    for j in range(tau.shape[1]):
        k = int(np.argmax(np.abs(tau[:, j]))) if len(t) else 0
        peak = float(abs(tau[k, j])) if len(t) else 0.0
        out.append(Need(j + 1, nodes[j], peak, float(t[k]) if len(t) else 0.0, float(limits[j])))
    return out


def section(found: Sequence[Need]) -> dict:
    """report.json ``saturation.feasibility``."""
    return {"joints": [{"joint": x.joint, "node": x.node, "peak_Nm": x.peak_Nm, "t_s": x.t_s,
                        "limit_Nm": x.limit_Nm, "fits": x.fits} for x in found],
            "fits": all(x.fits for x in found)}


__all__ = ["Need", "SAMPLE_HZ", "needs", "section", "torque_needed"]


def warn(setup: RunSetup, file: "object" = None) -> list[Need]:
    """Before a run (the master's own limits): one ``canarm: warning:`` line per joint over its
    limit, on ``file`` (stderr); returns those joints."""
    import sys

    over = [x for x in needs(setup) if not x.fits]
    for x in over:
        print(f"canarm: warning: {x.line()}", file=file or sys.stderr)
    return over
