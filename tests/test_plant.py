"""firmware_sim.plant.ArmPlant: accuracy and order of the RK4 integration, energy conservation,
the regularized Coulomb friction at rest, and parameter changes.

Measured when these tests were written (paper arm, l = 1 m, m = 4 kg), state error after 1 s
against a 1e-5 s reference: 2.7e-6 rad at a 1e-3 s substep with the paper's friction
(w_s = 5 mrad/s; below one 2^20 encoder count, 6.0e-6 rad), 3.4e-8 rad at the 2.5e-4 s default,
6e-11 rad at 1e-3 s without friction; energy drift 2e-13 (relative) over 2 s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynamics.models import TwoLinkArm
from firmware_sim.plant import ArmPlant

ARM = TwoLinkArm(l1_m=1.0, l2_m=1.0, g_mps2=9.81)
PAPER = (4.0, 4.0, 2.0, 1.5, 1.0, 1.0)  # m1, m2, k1, v1, k2, v2 of the paper scenario
FRICTIONLESS = (4.0, 4.0, 0.0, 0.0, 0.0, 0.0)
ENCODER_COUNT_RAD = 2 * math.pi / 2**20


def torque_profile(t: float) -> tuple[float, float]:
    """A torque that swings both joints through velocity reversals (held over each chunk)."""
    return (20.0 * math.sin(2 * math.pi * 1.3 * t) + 5.0, 15.0 * math.cos(2 * math.pi * 0.7 * t))


def simulate(params, substep: float, chunk: float, duration: float, ws: float = 5e-3,
             q0=(0.3, -0.4), qd0=(0.5, 0.0)) -> np.ndarray:
    """Final (q, qd) after stepping `duration` in calls of `chunk` with the profile's torque."""
    plant = ArmPlant(ARM, list(params), q0, qd0, coulomb_smoothing_radps=ws, max_substep_s=substep)
    for k in range(round(duration / chunk)):
        plant.step(torque_profile(k * chunk), chunk)
    assert plant.t_s == pytest.approx(duration, rel=1e-12)
    return np.array(list(plant.position) + list(plant.velocity))


def energy(params, q, qd, arm: TwoLinkArm = ARM) -> float:
    """T + V of the two point masses, from their positions and velocities (not from the model)."""
    m1, m2 = params[0], params[1]
    l1, l2, g = arm.l1_m, arm.l2_m, arm.g_mps2
    c1, s1 = math.cos(q[0]), math.sin(q[0])
    c12, s12 = math.cos(q[0] + q[1]), math.sin(q[0] + q[1])
    v1 = np.array([l1 * c1 * qd[0], l1 * s1 * qd[0]])
    v2 = v1 + l2 * (qd[0] + qd[1]) * np.array([c12, s12])
    y1 = -l1 * c1
    y2 = y1 - l2 * c12
    return 0.5 * m1 * v1 @ v1 + 0.5 * m2 * v2 @ v2 + m1 * g * y1 + m2 * g * y2


# ---------------------------------------------------------------- (1) accuracy and order

@pytest.fixture(scope="module")
def friction_reference() -> np.ndarray:
    return simulate(PAPER, 1e-5, 1e-3, 1.0)


def test_error_against_a_fine_reference_with_friction(friction_reference):
    """With the paper's friction (regularized Coulomb), after 1 s of a torque profile with
    velocity reversals: the scenario's 1e-3 s substep is within 5e-6 rad (under one encoder
    count) of a 1e-5 s reference, the plant's 2.5e-4 s default within 1e-7 rad."""
    err = simulate(PAPER, 1e-3, 1e-3, 1.0) - friction_reference
    assert np.abs(err[:2]).max() < 5e-6 < ENCODER_COUNT_RAD
    assert np.abs(err[2:]).max() < 2e-5
    err = simulate(PAPER, 2.5e-4, 1e-3, 1.0) - friction_reference
    assert np.abs(err[:2]).max() < 1e-7
    assert np.abs(err[2:]).max() < 5e-7


def test_fourth_order_convergence_without_friction():
    """Smooth regime (no friction): halving the substep divides the error by ~16 (RK4), and at
    1e-3 s the error after ~1 s is below 1e-9 rad.  The torque is held over 8 ms chunks that the
    substeps divide exactly (8 ms / 2^k), so only the step size changes."""
    chunk, duration = 8e-3, 1.024
    ref = simulate(FRICTIONLESS, chunk / 256, chunk, duration, ws=5e-3)
    errors = [np.abs(simulate(FRICTIONLESS, chunk / k, chunk, duration) - ref).max() for k in (1, 2, 4, 8)]
    ratios = [a / b for a, b in zip(errors, errors[1:])]
    for r in ratios:
        assert 12.0 < r < 20.0, (errors, ratios)
    assert errors[-1] < 1e-9  # substep 1e-3 s


def test_step_is_equal_substeps_no_longer_than_the_bound():
    """step(tau, dt) takes ceil(dt / max_substep) equal RK4 substeps: one 1 ms call with a
    0.25 ms bound is bit-for-bit four 0.25 ms calls; dt <= 0 does nothing."""
    a = ArmPlant(ARM, list(PAPER), (0.3, -0.4), (0.5, 0.1), max_substep_s=2.5e-4)
    b = ArmPlant(ARM, list(PAPER), (0.3, -0.4), (0.5, 0.1), max_substep_s=2.5e-4)
    a.step((3.0, -1.0), 1e-3)
    for _ in range(4):
        b.step((3.0, -1.0), 2.5e-4)
    assert list(a.position) == list(b.position) and list(a.velocity) == list(b.velocity)
    c = ArmPlant(ARM, list(PAPER), (0.3, -0.4), (0.5, 0.1), max_substep_s=3e-4)  # ceil(1/0.3) = 4 substeps
    c.step((3.0, -1.0), 1e-3)
    assert list(c.position) == pytest.approx(list(a.position), abs=1e-15)
    before = (list(a.position), list(a.velocity), a.t_s)
    a.step((3.0, -1.0), 0.0)
    a.step((3.0, -1.0), -1.0)
    assert (list(a.position), list(a.velocity), a.t_s) == before


# ---------------------------------------------------------------- (2) energy

@pytest.mark.parametrize(("substep", "bound"), [(2.5e-4, 1e-10), (1e-3, 1e-8)])
def test_energy_is_conserved_without_friction_and_torque(substep, bound):
    """g > 0, zero torque, zero friction: T + V (computed in the test from the point masses)
    stays at its initial value over 2 s of large swings, to `bound` relative (< 1e-6 asked)."""
    plant = ArmPlant(ARM, list(FRICTIONLESS), (2.0, 0.5), (1.0, -2.0), max_substep_s=substep)
    e0 = energy(FRICTIONLESS, plant.position, plant.velocity)
    assert abs(e0) > 10.0
    worst = 0.0
    for _ in range(2000):
        plant.step((0.0, 0.0), 1e-3)
        worst = max(worst, abs(energy(FRICTIONLESS, plant.position, plant.velocity) - e0))
    assert worst / abs(e0) < bound
    assert max(abs(x) for x in plant.velocity) > 1.0  # it really moved


def test_viscous_friction_dissipates_energy():
    """With viscous friction only and no torque, T + V never increases."""
    p = (4.0, 4.0, 0.0, 1.5, 0.0, 1.0)
    plant = ArmPlant(ARM, list(p), (2.0, 0.5), (1.0, -2.0))
    e = energy(p, plant.position, plant.velocity)
    for _ in range(500):
        plant.step((0.0, 0.0), 1e-3)
        e_next = energy(p, plant.position, plant.velocity)
        assert e_next <= e + 1e-12
        e = e_next


# ---------------------------------------------------------------- (3) Coulomb friction at rest

@pytest.mark.parametrize("substep", [1e-3, 2.5e-4])
@pytest.mark.parametrize("fraction", [0.5, 0.99])
def test_coulomb_at_rest_neither_chatters_nor_blows_up(substep, fraction):
    """At rest hanging straight down (q = 0: no gravity torque) with a constant torque below the
    Coulomb level (fraction * k_i), 2000 steps of 1 ms: the velocity stays finite and below
    1.5 w_s (the regularized model's creep, w_s atanh(fraction) at most), never flips sign
    after the first 0.1 s (no chatter), and the motion does not depend on the substep."""
    ws = 5e-3
    tau = (fraction * PAPER[2], fraction * PAPER[4])
    plant = ArmPlant(ARM, list(PAPER), (0.0, 0.0), (0.0, 0.0), coulomb_smoothing_radps=ws, max_substep_s=substep)
    fine = ArmPlant(ARM, list(PAPER), (0.0, 0.0), (0.0, 0.0), coulomb_smoothing_radps=ws, max_substep_s=1e-4)
    velocities = []
    for k in range(2000):
        plant.step(tau, 1e-3)
        if k < 200:
            fine.step(tau, 1e-3)
        velocities.append(list(plant.velocity))
        if k == 199:
            np.testing.assert_allclose(plant.position, fine.position, rtol=0, atol=1e-10)
    v = np.array(velocities)
    assert np.all(np.isfinite(v))
    assert np.abs(v).max() < 1.5 * ws
    assert np.abs(v).max() <= ws * math.atanh(fraction) * 1.01
    flips = np.count_nonzero(np.diff(np.sign(v[100:]), axis=0), axis=0)
    assert list(flips) == [0, 0]
    assert max(abs(x) for x in plant.position) < 0.01  # creeps, does not slide away


def test_exact_sgn_lets_the_step_size_decide_the_motion():
    """Why the plant regularizes: with the exact sgn (w_s = 0) the same rest-state experiment
    chatters (joint 1's velocity changes sign many times) and the distance crept in 0.2 s is an
    artefact proportional to the substep (10x smaller step, ~10x less motion), whereas the
    regularized model above gives the same motion for any substep."""
    def run(substep):
        plant = ArmPlant(ARM, list(PAPER), (0.0, 0.0), (0.0, 0.0), coulomb_smoothing_radps=0.0, max_substep_s=substep)
        signs = []
        for _ in range(200):
            plant.step((0.5 * PAPER[2], 0.5 * PAPER[4]), 1e-3)
            signs.append(np.sign(plant.velocity[0]))
        return np.abs(plant.position).max(), np.count_nonzero(np.diff(signs))
    (coarse, flips), (fine, _) = run(1e-3), run(1e-4)
    assert flips > 10
    assert 5.0 < coarse / fine < 20.0


# ---------------------------------------------------------------- (4) parameter changes

def test_set_parameter_changes_the_dynamics():
    """A heavier m2 (payload) changes the acceleration under the same torque and state, to the
    forward dynamics of the new parameter vector; an unknown name is refused."""
    plant = ArmPlant(ARM, list(PAPER), (0.4, 0.7), (0.2, -0.3))
    state, tau = ((0.4, 0.7), (0.2, -0.3)), (10.0, 5.0)
    before = plant.acceleration(*state, tau)
    plant.set_parameter("m2", 6.0)
    assert plant.parameters == [4.0, 6.0, 2.0, 1.5, 1.0, 1.0]
    after = plant.acceleration(*state, tau)
    assert np.abs(np.subtract(after, before)).max() > 0.1
    expected = ARM.forward_dynamics((4.0, 6.0, 2.0, 1.5, 1.0, 1.0), *state, tau, plant.coulomb_smoothing_radps)
    assert list(after) == list(expected)
    with pytest.raises(ValueError):
        plant.set_parameter("m3", 1.0)


def test_set_parameter_changes_the_motion():
    """Stepping after the change follows the new arm: same start, different end state."""
    a = ArmPlant(ARM, list(PAPER), (0.4, 0.7), (0.2, -0.3))
    b = ArmPlant(ARM, list(PAPER), (0.4, 0.7), (0.2, -0.3))
    b.set_parameter("m2", 6.0)
    for _ in range(50):
        a.step((10.0, 5.0), 1e-3)
        b.step((10.0, 5.0), 1e-3)
    assert abs(a.position[1] - b.position[1]) > 1e-4


# ---------------------------------------------------------------- brakes (locked joints)

def test_locked_joint_reduced_dynamics():
    """With joint 1 held, the free joint obeys M22 qdd2 = tau2 - Q2(q, (0, qd2)) and the held
    joint has zero acceleration; with joint 2 held, M11 qdd1 = tau1 - Q1(q, (qd1, 0))."""
    plant = ArmPlant(ARM, list(PAPER), (0.4, 0.7), (0.0, 0.0))
    q, qd, tau = (0.4, 0.7), (0.9, -1.3), (12.0, -4.0)
    m = np.array(ARM.mass_matrix(PAPER, q))
    b = ARM.bias(PAPER, q, (0.0, qd[1]), plant.coulomb_smoothing_radps)
    got = plant.locked_acceleration([True, False])(q, qd, tau)
    assert got[0] == 0.0 and got[1] == pytest.approx((tau[1] - b[1]) / m[1, 1], rel=1e-12)
    b = ARM.bias(PAPER, q, (qd[0], 0.0), plant.coulomb_smoothing_radps)
    got = plant.locked_acceleration([False, True])(q, qd, tau)
    assert got[1] == 0.0 and got[0] == pytest.approx((tau[0] - b[0]) / m[0, 0], rel=1e-12)


def test_locked_joint_stays_put_and_energy_is_conserved():
    """Joint 1 held by its brake, frictionless arm, zero torque: q1 and qd1 stay exactly as
    held, joint 2 swings, and T + V is conserved (the brake does no work)."""
    plant = ArmPlant(ARM, list(FRICTIONLESS), (0.8, 0.5), (1.0, -2.0))
    plant.step((0.0, 0.0), 1e-3, locked=[True, False])
    e0 = energy(FRICTIONLESS, plant.position, plant.velocity)
    for _ in range(1000):
        plant.step((0.0, 0.0), 1e-3, locked=[True, False])
        assert plant.position[0] == 0.8 and plant.velocity[0] == 0.0
        assert abs(energy(FRICTIONLESS, plant.position, plant.velocity) - e0) < 1e-9 * abs(e0)
    assert abs(plant.position[1] - 0.5) > 0.1


def test_all_joints_locked_stand_still_while_time_runs():
    plant = ArmPlant(ARM, list(PAPER), (0.8, 0.5), (1.0, -2.0))
    plant.step((50.0, 50.0), 0.25, locked=[True, True])
    assert list(plant.position) == [0.8, 0.5] and list(plant.velocity) == [0.0, 0.0]
    assert plant.t_s == 0.25


# ---------------------------------------------------------------- stiffness vs substep

def test_a_scenario_accepted_smoothing_does_not_chatter():
    """Any (coulomb_smoothing_radps, max_substep_s) the scenario accepts integrates the rest state
    without chatter (refusing the combination in the scenario would be a fix as well)."""
    from canarm.scenario import ScenarioError, load
    from canarm.run.setup import build

    try:  # (0.0001: YAML 1.1 reads "1e-4", without a dot, as a string)
        scenario = load("paper", overrides=["plant.coulomb_smoothing_radps=0.0001"])
    except ScenarioError as exc:
        assert "substep" in str(exc)  # refused for the right reason
        return
    plant = build(scenario).simulator().plant
    plant.position, plant.velocity = [0.0, 0.0], [0.0, 0.0]
    v = []
    for _ in range(300):
        plant.step((0.25 * PAPER[2], 0.25 * PAPER[4]), 1e-3)
        v.append(plant.velocity[0])
    assert np.count_nonzero(np.diff(np.sign(v[50:]))) == 0


def test_the_two_joint_rk4_is_the_general_rk4_written_out():
    """The unrolled two-joint integrator and the n-joint one take the same steps."""
    from firmware_sim.plant import _rk4, _rk4_two_joints

    plant = ArmPlant(TwoLinkArm(), list(PAPER), [0.3, -0.7], [1.1, -0.4], 5e-3, 1e-3)
    for tau in ([10.0, -3.0], [0.0, 0.0], [-250.0, 120.0]):
        a = _rk4(plant.acceleration, plant.position, plant.velocity, tau, 3, 4e-4)
        b = _rk4_two_joints(plant.acceleration, plant.position, plant.velocity, tau, 3, 4e-4)
        assert np.allclose(a, b, rtol=1e-13, atol=1e-15)


def test_a_urdf_arm_with_some_joints_braked_integrates_on_vectors():
    """A URDF arm (numpy state, the vector RK4) with some drives powered and others still
    braked, as when the drives of several buses enable at their own bus's SYNC in real time:
    the held joints stay put and the others move, and the state stays vectors (the braked
    dynamics returned lists, which the vector RK4 could not scale, and all-braked set a list)."""
    pytest.importorskip("pinocchio")
    from canarm.run.setup import build
    from canarm.scenario import load

    plant = build(load("ur5-payload")).simulator().plant
    q0 = np.array(plant.position, dtype=float)
    locked = [True, True, False, False, True, True]
    for _ in range(20):
        plant.step([0.0] * 6, 1e-3, locked=locked)
    q = np.asarray(plant.position)
    assert isinstance(plant.position, np.ndarray) and isinstance(plant.velocity, np.ndarray)
    assert np.array_equal(q[[0, 1, 4, 5]], q0[[0, 1, 4, 5]])
    assert np.all(np.abs(q[[2, 3]] - q0[[2, 3]]) > 1e-6)  # gravity swings the free elbow and wrist
    plant.step([0.0] * 6, 1e-3, locked=[True] * 6)  # every drive off again (a quick stop)
    assert isinstance(plant.velocity, np.ndarray) and not plant.velocity.any()


def test_the_two_link_models_fused_rk4_takes_the_plants_steps_bit_for_bit():
    """TwoLinkArm.rk4 (what the plant calls for an unbraked two-link arm) is `_rk4_two_joints`
    on `forward_dynamics`, operation for operation: the same floats, not merely close ones."""
    from firmware_sim.plant import _rk4_two_joints

    arm = TwoLinkArm()
    plant = ArmPlant(arm, list(PAPER), [0.3, -0.7], [1.1, -0.4], 5e-3, 1e-3)
    for ws in (5e-3, 0.0):
        plant.coulomb_smoothing_radps = ws
        for tau, qd in (([10.0, -3.0], [1.1, -0.4]), ([0.0, 0.0], [0.0, 0.0]), ([-250.0, 120.0], [-2e-3, 3e-3])):
            a = _rk4_two_joints(plant.acceleration, plant.position, qd, tau, 3, 4e-4)
            b = arm.rk4(plant.parameters, plant.position, qd, tau, 3, 4e-4, ws)
            assert a == (b[0], b[1]) or (list(a[0]), list(a[1])) == b
