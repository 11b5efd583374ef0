"""The adaptive law for n joints (controller.adaptive's numpy path) against the closed-form
two-link controller, and the generalised reset: (28) then the consistency projection."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("pinocchio")

from controller.adaptive import (  # noqa: E402
    Adaptation, AdaptiveComputedTorque, BodyProjection, Gains, JointState, NotPositiveDefiniteError,
    consistency_reset, reset,
)
from controller.trajectory import Sine, SumOfSines, paper_trajectory  # noqa: E402
from dynamics import inertia  # noqa: E402
from dynamics.models import TwoLinkArm  # noqa: E402
from dynamics.urdf import UrdfArm  # noqa: E402

ARMS = Path(__file__).resolve().parents[1] / "scenarios" / "arms"  # the source tree (tests run from a checkout)
GROUPS = ("mass:link1", "mass:link2", "friction")


def _controllers(enabled: bool = True, cutoff: float | None = None):
    ad = Adaptation(gamma=(30.0, 20.0, 10.0, 5.0, 8.0, 3.0), low=(0.5, 0.5, 0, 0, 0, 0), high=(10, 10, 5, 5, 5, 5),
                    delta=0.1, enabled=enabled)
    kw = dict(gains=Gains((100.0, 80.0), (20.0, 18.0), (5.0, 4.0)), adaptation=ad,
              trajectory=paper_trajectory((0.1, -0.2), (0.5, 0.25)), initial=(3.0, 2.0, 0.0, 0.0, 0.0, 0.0),
              period_s=1e-3, accel_cutoff_hz=cutoff)
    closed = AdaptiveComputedTorque(model=TwoLinkArm(), **kw)
    generic = AdaptiveComputedTorque(model=UrdfArm(str(ARMS / "two-link.urdf"), groups=GROUPS), **kw)
    return closed, generic


@pytest.mark.parametrize("cutoff", [None, 40.0])
@pytest.mark.parametrize("enabled", [True, False])
def test_two_link_urdf_controller_is_the_closed_form_cycle_by_cycle(enabled, cutoff) -> None:
    closed, generic = _controllers(enabled, cutoff)
    rng = np.random.default_rng(4)
    q = np.array([0.1, -0.2])
    qd = np.zeros(2)
    for k in range(3000):
        q = q + 1e-3 * qd
        qd = qd + rng.normal(0.0, 0.05, 2)
        state = JointState(tuple(q), tuple(qd))
        fresh = k % 97 != 5  # a stale sample now and then: adaptation frozen, gap differenced
        a = closed.update(k * 1e-3, 1e-3, state, fresh=fresh)
        b = generic.update(k * 1e-3, 1e-3, state, fresh=fresh)
        np.testing.assert_allclose(b.effort, a.effort, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(b.estimates, a.estimates, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(b.acceleration, a.acceleration, rtol=1e-12, atol=1e-9)
        assert b.resets == a.resets
    assert generic.resets == closed.resets
    if enabled:
        assert not np.allclose(generic.estimates, generic.initial)  # it did adapt


def test_a_mass_matrix_that_is_not_positive_definite_stops_the_law() -> None:
    _, generic = _controllers()
    generic.estimates = np.array([-20.0, 4.0, 0, 0, 0, 0])  # what the bounds would never allow
    generic.update(0.0, 1e-3, JointState((0.1, 0.2), (0.0, 0.0)))
    with pytest.raises(NotPositiveDefiniteError):
        generic.update(1e-3, 1e-3, JointState((0.1, 0.2), (0.01, 0.0)))


raw = st.lists(st.floats(-5.0, 5.0), min_size=10, max_size=10)


@given(raw, raw)
def test_consistency_reset_moves_only_inconsistent_bodies(a, b) -> None:
    p = np.array([*a, 0.7, -0.3, *b])  # two bodies around two other parameters
    bodies = (BodyProjection("payload", 0, 0.0, 4.0), BodyProjection("forearm", 12, 0.5, 3.0))
    before = p.copy()
    moved = consistency_reset(p, bodies, 1e-6, 1.0)
    assert moved == sum(not inertia.is_consistent(before[x.start:x.start + 10], x.mass_low, x.mass_high, 1e-6, 1.0)
                        for x in bodies)
    for x in bodies:
        assert inertia.is_consistent(p[x.start:x.start + 10], x.mass_low, x.mass_high, 1e-6, 1.0)
        assert inertia.consistency(p[x.start:x.start + 10]).holds(x.mass_low, x.mass_high)
    assert p[10] == 0.7 and p[11] == -0.3  # the box-only parameters are (28)'s alone


@settings(max_examples=100)
@given(st.lists(st.floats(-20.0, 20.0), min_size=12, max_size=12))
def test_the_arrays_reset_is_28(friction) -> None:
    """The vectorised (28) of the n-joint path equals the scalar `reset` of the closed form
    (on the friction parameters: any value there leaves M^ positive definite)."""
    values = [0.0] * 10 + friction
    arm = UrdfArm(str(ARMS / "ur5e.urdf"), tool_frame="tool0", groups=("payload", "friction"))
    r = len(arm.parameter_names)
    low, high = tuple([-1.0] * r), tuple([4.0] * r)
    ad = Adaptation(gamma=(1e-12,) * r, low=low, high=high, delta=0.5)
    traj = SumOfSines((0.0, -1.6, 1.6, -1.6, -1.6, 0.0), tuple((Sine(0.1, 1.0),) for _ in range(6)))
    c = AdaptiveComputedTorque(arm, Gains((100.0,) * 6, (20.0,) * 6, (5.0,) * 6), ad, traj, (0.0,) * r, 1e-3)
    c.estimates = np.array(values)
    s = JointState(tuple(traj(0).position), (0.0,) * 6)
    c.update(0.0, 1e-3, s)
    out = c.update(1e-3, 1e-3, s)  # gamma ~ 0: the update adds nothing measurable
    expect, n = reset(values, low, high, 0.5)
    np.testing.assert_allclose(out.estimates, expect, atol=1e-9)
    assert out.resets == n


def test_ur5e_payload_law_learns_a_picked_up_payload() -> None:
    """Closed loop without a bus: the ur5e plant picks up 2.5 kg at t = 1 s; 6 s later the
    adaptive law has the mass within 10 % and tracks 5x better than the baseline."""
    from firmware_sim.plant import ArmPlant

    urdf = str(ARMS / "ur5e.urdf")
    armature = (0.3, 0.3, 0.2, 0.05, 0.05, 0.05)
    groups = ("payload", "friction")
    plant_arm = UrdfArm(urdf, tool_frame="tool0", groups=groups, armature_kgm2=armature)
    r = len(plant_arm.parameter_names)
    gamma = (2.0, 0.02, 0.02, 0.02) + (2e-3,) * 6 + (40.0,) * 6 + (2.0,) * 6
    low = (0.0, -0.5, -0.5, -0.5) + (-0.1,) * 6 + (0.0,) * 12
    high = (5.0, 0.5, 0.5, 0.5) + (0.1,) * 6 + (10.0,) * 12
    traj = SumOfSines((0.0, -1.6, 1.6, -1.6, -1.6, 0.0), tuple(
        (Sine(a, w), Sine(a / 2, 2.7 * w)) for a, w in zip((0.5, 0.3, 0.4, 0.6, 0.6, 0.8), (0.7, 0.9, 1.1, 1.3, 0.8, 1.5))))

    def run(enabled: bool) -> tuple[float, float]:
        arm = UrdfArm(urdf, tool_frame="tool0", groups=groups, armature_kgm2=armature)
        ad = Adaptation(gamma, low, high, 0.01, enabled, (BodyProjection("payload", 0, 0.0, 5.0),))
        c = AdaptiveComputedTorque(arm, Gains((400.0,) * 6, (40.0,) * 6, (10.0,) * 6), ad, traj, (0.0,) * r, 1e-3)
        d0 = traj(0.0)
        plant = ArmPlant(plant_arm, [0.0] * r, np.array(d0.position), np.array(d0.velocity), max_substep_s=1e-3)
        tau = np.zeros(6)
        err = []
        for k in range(7000):
            if k == 1000:
                plant.set_parameter("payload", {"mass_kg": 2.5, "com_m": (0, 0, 0.05), "inertia": (0.004, 0.004, 0.003)})
            if k:
                plant.step(tau, 1e-3)
            out = c.update(k * 1e-3, 1e-3, JointState(tuple(plant.position), tuple(plant.velocity)))
            tau = out.effort
            err.append(out.error)
        assert c.inconsistent_cycles == 0
        return float(c.estimates[0]), float(np.sqrt(np.mean(np.square(err[-1000:]))))

    m_hat, rms = run(True)
    _, rms_baseline = run(False)
    assert abs(m_hat - 2.5) < 0.25
    assert rms_baseline > 5 * rms
    assert math.isfinite(rms)


def test_the_generalised_reset_alternates_until_box_and_consistency_both_hold() -> None:
    """(28) then one projection can leave a parameter past its bound + delta (the projection
    raises an inertia the triangle inequalities need); the reset alternates the two until both
    hold.  The payload estimate here is one that a single pass leaves 3.5 mkg m^2 outside."""
    from canarm import scenario as scn
    from canarm.run.setup import build

    s = scn.load(str(ARMS.parent / "ur5-payload.yaml"), [])
    ctl = build(s).controller()
    ad = ctl.adaptation
    body = ad.bodies[0]
    sl = slice(body.start, body.start + 10)
    p = np.array(ctl.estimates, dtype=float)
    p[sl] = [1.6041, 0.2362, -0.2539, -0.4903, -0.0399, -0.051, 0.0282, -0.0062, -0.0693, -0.0651]

    once = np.where(p >= ctl._high_reset, ctl._high, np.where(p <= ctl._low_reset, ctl._low, p))
    consistency_reset(once, ad.bodies, ad.consistency_eps, ad.consistency_length_m)
    assert ((once > ctl._high_reset) | (once < ctl._low_reset)).any()  # what one pass left

    out, resets, moved = ctl._reset(p.copy())
    assert not ((out > ctl._high_reset) | (out < ctl._low_reset)).any()
    assert inertia.is_consistent(out[sl], body.mass_low, body.mass_high, ad.consistency_eps, ad.consistency_length_m)
    assert resets > 0 and moved > 1
