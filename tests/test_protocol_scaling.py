"""DriveScaling: raw <-> SI conversions and their range checks."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocol import VELOCITY_UNIT_RADPS, DriveScaling, ProtocolError, ValueRangeError

DEFAULT = DriveScaling()


def test_defaults_and_steps() -> None:
    assert DEFAULT.rated_torque_Nm == 100.0
    assert DEFAULT.counts_per_rev == 2**20
    assert DEFAULT.torque_step_Nm == pytest.approx(0.1)
    assert DEFAULT.position_step_rad == pytest.approx(2 * math.pi / 2**20)
    assert DEFAULT.velocity_step_radps == VELOCITY_UNIT_RADPS == 1e-6
    assert DriveScaling(40.0).torque_step_Nm == pytest.approx(0.04)


def test_known_conversions() -> None:
    assert DEFAULT.torque_to_permille(100.0) == 1000
    assert DEFAULT.torque_to_permille(-12.34) == -123
    assert DEFAULT.torque_to_permille(0.04) == 0
    assert DEFAULT.torque_to_permille(0.06) == 1
    assert DEFAULT.permille_to_torque(1000) == pytest.approx(100.0)
    assert DEFAULT.rad_to_counts(2 * math.pi) == 2**20
    assert DEFAULT.rad_to_counts(-math.pi / 2) == -(2**18)
    assert DEFAULT.counts_to_rad(2**19) == pytest.approx(math.pi)
    assert DEFAULT.radps_to_velocity(1.0) == 1_000_000
    assert DEFAULT.radps_to_velocity(-0.0000014) == -1
    assert DEFAULT.velocity_to_radps(-2_500_000) == pytest.approx(-2.5)


def test_range_limits() -> None:
    assert DEFAULT.torque_to_permille(3276.7) == 32767
    assert DEFAULT.torque_to_permille(-3276.8) == -32768
    for bad in (3276.8, -3276.9, math.inf, -math.inf, math.nan):
        with pytest.raises(ValueRangeError, match="outside i16"):
            DEFAULT.torque_to_permille(bad)
    turns_max = (2**31) / 2**20  # 2048 revolutions of i32 position
    with pytest.raises(ValueRangeError, match="position .* outside i32"):
        DEFAULT.rad_to_counts(turns_max * 2 * math.pi)
    with pytest.raises(ValueRangeError, match="velocity .* outside i32"):
        DEFAULT.radps_to_velocity(2147.5)
    with pytest.raises(ProtocolError):
        DEFAULT.radps_to_velocity(math.nan)


def test_rejects_bad_deployment_data() -> None:
    for kwargs in ({"rated_torque_Nm": 0.0}, {"rated_torque_Nm": -1.0},
                   {"counts_per_rev": 0}, {"counts_per_rev": 1.5}):
        with pytest.raises(ValueError):
            DriveScaling(**kwargs)  # type: ignore[arg-type]


def test_frozen_and_hashable() -> None:
    with pytest.raises(AttributeError):
        DEFAULT.rated_torque_Nm = 5.0  # type: ignore[misc]
    assert DriveScaling() == DEFAULT and hash(DriveScaling()) == hash(DEFAULT)
    assert DriveScaling(50.0) != DEFAULT


@given(st.integers(-0x8000, 0x7FFF), st.floats(1.0, 10_000.0))
def test_torque_raw_round_trip(raw: int, rated: float) -> None:
    s = DriveScaling(rated)
    assert s.torque_to_permille(s.permille_to_torque(raw)) == raw


@given(st.integers(-0x8000_0000, 0x7FFF_FFFF), st.sampled_from([4096, 2**17, 2**20, 10_000, 2**24]))
def test_position_raw_round_trip(counts: int, cpr: int) -> None:
    s = DriveScaling(counts_per_rev=cpr)
    assert s.rad_to_counts(s.counts_to_rad(counts)) == counts


@given(st.integers(-0x8000_0000, 0x7FFF_FFFF))
def test_velocity_raw_round_trip(raw: int) -> None:
    assert DEFAULT.radps_to_velocity(DEFAULT.velocity_to_radps(raw)) == raw


@given(st.floats(-3000.0, 3000.0))
def test_torque_quantization_error_is_half_a_step(torque_Nm: float) -> None:
    raw = DEFAULT.torque_to_permille(torque_Nm)
    assert abs(DEFAULT.permille_to_torque(raw) - torque_Nm) <= DEFAULT.torque_step_Nm / 2 + 1e-9
