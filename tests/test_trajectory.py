"""controller.trajectory: eq. (45) and the closed-form derivatives of any sum of sines."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.trajectory import Desired, Sine, SumOfSines, paper_trajectory

amp = st.floats(-2.0, 2.0)
times = st.floats(0.0, 60.0)


@given(st.tuples(amp, amp), st.tuples(amp, amp), times)
def test_paper_trajectory_is_eq_45(a, b, t):
    """theta1d = a1 + b1 (sin t + sin 2t), theta2d = a2 + b2 (cos 4t + cos 6t), and the
    derivatives of those expressions written out by hand."""
    d = paper_trajectory(a, b)(t)
    assert isinstance(d, Desired)
    tol = 1e-12 * (1.0 + abs(b[0]) + abs(b[1])) * (1.0 + t)
    assert d.position[0] == pytest.approx(a[0] + b[0] * (math.sin(t) + math.sin(2 * t)), abs=tol)
    assert d.position[1] == pytest.approx(a[1] + b[1] * (math.cos(4 * t) + math.cos(6 * t)), abs=tol)
    assert d.velocity[0] == pytest.approx(b[0] * (math.cos(t) + 2 * math.cos(2 * t)), abs=10 * tol)
    assert d.velocity[1] == pytest.approx(-b[1] * (4 * math.sin(4 * t) + 6 * math.sin(6 * t)), abs=10 * tol)
    assert d.acceleration[0] == pytest.approx(-b[0] * (math.sin(t) + 4 * math.sin(2 * t)), abs=40 * tol)
    assert d.acceleration[1] == pytest.approx(-b[1] * (16 * math.cos(4 * t) + 36 * math.cos(6 * t)), abs=40 * tol)


def test_paper_trajectory_at_zero():
    """At t = 0 the paper scenario's trajectory (a = 0, b = (0.5, 0.25)) starts at (0, 0.5) rad,
    moving at (1.5, 0) rad/s: where the plant's initial_state 'trajectory' puts the arm."""
    d = paper_trajectory((0.0, 0.0), (0.5, 0.25))(0.0)
    assert d.position == pytest.approx((0.0, 0.5), abs=1e-15)
    assert d.velocity == pytest.approx((1.5, 0.0), abs=1e-15)
    assert d.acceleration == pytest.approx((0.0, -0.25 * 52), abs=1e-12)


sines = st.builds(Sine, amp, st.floats(0.0, 10.0), st.floats(-math.pi, math.pi))


@st.composite
def sums_of_sines(draw):
    n = draw(st.integers(1, 3))
    offsets = tuple(draw(st.floats(-3.0, 3.0)) for _ in range(n))
    terms = tuple(tuple(draw(st.lists(sines, max_size=4))) for _ in range(n))
    return SumOfSines(offsets, terms)


def _bound(traj: SumOfSines, power: int) -> float:
    """sum |A| w^power over the terms of the busiest joint (a size for tolerances)."""
    return max(sum(abs(s.amplitude_rad) * s.omega_radps**power for s in joint) for joint in traj.terms)


@given(sums_of_sines(), st.floats(0.0, 20.0))
def test_velocity_and_acceleration_agree_with_central_differences(traj, t):
    """velocity = d position / dt and acceleration = d velocity / dt, by central differences
    (h = 1e-5; truncation error h^2/6 sum |A| w^3, resp. w^4)."""
    h = 1e-5
    d, plus, minus = traj(t), traj(t + h), traj(t - h)
    assert len(d.position) == len(d.velocity) == len(d.acceleration) == traj.n_joints
    fd_vel = (np.array(plus.position) - np.array(minus.position)) / (2 * h)
    fd_acc = (np.array(plus.velocity) - np.array(minus.velocity)) / (2 * h)
    eps = 1e-15  # round-off of one evaluation, relative to the size of what is differenced
    pos_size = 1.0 + max(abs(x) for x in traj.offsets_rad) + _bound(traj, 0)
    np.testing.assert_allclose(d.velocity, fd_vel, rtol=0,
                               atol=h * h * _bound(traj, 3) + 10 * eps * pos_size / h)
    np.testing.assert_allclose(d.acceleration, fd_acc, rtol=0,
                               atol=h * h * _bound(traj, 4) + 10 * eps * (1.0 + _bound(traj, 1)) / h)
    # and the second difference of the position (a larger step against round-off)
    h2 = 1e-3
    fd2_acc = (np.array(traj(t + h2).position) - 2 * np.array(d.position) + np.array(traj(t - h2).position)) / (h2 * h2)
    np.testing.assert_allclose(d.acceleration, fd2_acc, rtol=0,
                               atol=h2 * h2 * _bound(traj, 4) / 6 + 40 * eps * pos_size / (h2 * h2))


@given(sums_of_sines(), times)
def test_sum_of_sines_position_by_definition(traj, t):
    """position = offset + sum A sin(w t + phi), per joint."""
    d = traj(t)
    for j, (offset, terms) in enumerate(zip(traj.offsets_rad, traj.terms)):
        ref = offset + math.fsum(s.amplitude_rad * math.sin(s.omega_radps * t + s.phase_rad) for s in terms)
        assert d.position[j] == pytest.approx(ref, abs=1e-13 * (1.0 + abs(offset) + _bound(traj, 0)))


def test_joint_without_terms_stays_at_its_offset():
    traj = SumOfSines((0.7, -0.2), ((), (Sine(1.0, 2.0),)))
    d = traj(3.0)
    assert (d.position[0], d.velocity[0], d.acceleration[0]) == (0.7, 0.0, 0.0)


def test_mismatched_offsets_and_terms_are_refused():
    with pytest.raises(ValueError, match="2 offsets for 1 joints"):
        SumOfSines((0.0, 0.0), ((Sine(1.0, 1.0),),))
