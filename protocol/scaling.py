"""Deployment scaling between raw wire integers and SI units.

Which drive is fitted is data, not code: the same wire carries per-mille torque,
encoder counts and a velocity for any drive, and the CiA 402 factor group says how
they map to the joint (:class:`DriveScaling`):

- position 0x6064: 0x608F encoder increments per motor revolution, 0x6091 gear (motor
  revolutions per joint revolution), 0x607E bit 7 (negated), the joint's zero (0x607C
  home offset or the scenario's ``drives.<n>.zero_counts``: 0x6064 at joint angle 0);
- velocity 0x606C in the unit 0x60A9 states: canarm's 1e-6 rad/s at the joint
  (:data:`VELOCITY_UNIT_RADPS`, the default), increments per second, or motor rpm;
  0x607E bit 6 negates it.

Every factor is precomputed with its sign, so each conversion stays one multiply (and
one add for the zero) whatever the units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Final

from .errors import ValueRangeError
__all__ = ["DriveScaling", "PERMILLE", "VELOCITY_UNIT_RADPS", "VELOCITY_UNITS", "VELOCITY_UNIT_NAMES",
           "VELOCITY_UNIT_URAD_PER_S", "VELOCITY_UNIT_INC_PER_S", "VELOCITY_UNIT_RPM", "POLARITY_POSITION",
           "POLARITY_VELOCITY", "gear_fraction", "UnknownUnitError"]

#: Unit of velocity actual value (0x606C) on our wire: 1 raw = 1e-6 rad/s.
#: A fixed protocol choice (not deployment data): i32 then spans +-2147 rad/s
#: with 1 urad/s resolution, ample for an arm joint at 1 kHz.
VELOCITY_UNIT_RADPS: Final = 1e-6
#: Torques (0x6071, 0x6077) are in per mille of the drive's rated torque.
PERMILLE: Final = 1000

#: 0x60A9 SI unit velocity (CiA 402-2: byte 3 prefix as a signed power of ten, byte 2 the
#: numerator's unit, byte 1 the denominator's, byte 0 zero).
VELOCITY_UNIT_URAD_PER_S: Final = 0xFA10_0300  # 10^-6, radian (0x10), second (0x03)
VELOCITY_UNIT_INC_PER_S: Final = 0x00B5_0300  # increments (0xB5), second
VELOCITY_UNIT_RPM: Final = 0x00B4_4700  # revolution (0xB4) of the motor, minute (0x47)
#: Scenario key ``drive.velocity_unit`` -> 0x60A9.
VELOCITY_UNITS: Final = {"urad_per_s": VELOCITY_UNIT_URAD_PER_S, "inc_per_s": VELOCITY_UNIT_INC_PER_S,
                         "rpm": VELOCITY_UNIT_RPM}
VELOCITY_UNIT_NAMES: Final = {v: k for k, v in VELOCITY_UNITS.items()}
#: 0x607E bits: position (and position demand) negated, velocity negated.
POLARITY_POSITION: Final = 0x80
POLARITY_VELOCITY: Final = 0x40

_I16_MIN: Final = -0x8000
_I16_MAX: Final = 0x7FFF
_I32_MIN: Final = -0x8000_0000
_I32_MAX: Final = 0x7FFF_FFFF


class UnknownUnitError(ValueError):
    """A 0x60A9 velocity unit canarm cannot convert."""


def gear_fraction(ratio: float) -> tuple[int, int]:
    """0x6091 (motor revolutions, shaft revolutions) for a gear ratio: the smallest whole pair
    within 1e-9 (100 -> (100, 1), 2.5 -> (5, 2))."""
    if not (math.isfinite(ratio) and ratio > 0):
        raise ValueError(f"drive.gear_ratio: {ratio!r} must be a positive number")
    from fractions import Fraction

    f = Fraction(ratio).limit_denominator(1_000_000)
    if abs(float(f) - ratio) > 1e-9 * ratio or f.numerator > 0xFFFF_FFFF:
        raise ValueError(f"drive.gear_ratio: {ratio!r} has no 0x6091 representation (u32 / u32)")
    return f.numerator, f.denominator


@dataclass(frozen=True)
class DriveScaling:
    """Raw <-> SI conversions for one drive type, at the joint.

    ``counts_per_rev`` is per motor revolution (0x608F), ``gear_ratio`` motor revolutions
    per joint revolution (0x6091), ``polarity`` 0x607E, ``zero_counts`` the 0x6064 reading at
    joint angle 0, ``velocity_unit`` 0x60A9.  Conversions to raw round to nearest (ties to
    even, Python ``round``) and raise :class:`ValueRangeError` when the result leaves the
    wire type; NaN and infinities are out of range too.  Factors are precomputed with their
    sign so each conversion is one multiply and one compare.
    """

    rated_torque_Nm: float = 100.0
    counts_per_rev: int = 2**20
    gear_ratio: float = 1.0
    polarity: int = 0
    zero_counts: int = 0
    velocity_unit: int = VELOCITY_UNIT_URAD_PER_S

    _permille_per_Nm: float = field(init=False, repr=False, compare=False)
    _Nm_per_permille: float = field(init=False, repr=False, compare=False)
    _counts_per_rad: float = field(init=False, repr=False, compare=False)
    _rad_per_count: float = field(init=False, repr=False, compare=False)
    _raw_per_radps: float = field(init=False, repr=False, compare=False)
    _radps_per_raw: float = field(init=False, repr=False, compare=False)
    _zero_rad: float = field(init=False, repr=False, compare=False)
    _wrap_offset: int = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (self.rated_torque_Nm > 0 and math.isfinite(self.rated_torque_Nm)):
            raise ValueError(f"rated_torque_Nm must be positive, got {self.rated_torque_Nm!r}")
        if int(self.counts_per_rev) != self.counts_per_rev or self.counts_per_rev <= 0:
            raise ValueError(f"counts_per_rev must be a positive integer, got {self.counts_per_rev!r}")
        if not (self.gear_ratio > 0 and math.isfinite(self.gear_ratio)):
            raise ValueError(f"gear_ratio must be positive, got {self.gear_ratio!r}")
        if self.velocity_unit not in VELOCITY_UNIT_NAMES:
            raise UnknownUnitError(f"0x60A9 velocity unit 0x{self.velocity_unit:08X} is none canarm converts "
                                   f"(0x{VELOCITY_UNIT_URAD_PER_S:08X} 1e-6 rad/s, 0x{VELOCITY_UNIT_INC_PER_S:08X} "
                                   f"increments/s, 0x{VELOCITY_UNIT_RPM:08X} rpm)")
        put = object.__setattr__
        put(self, "_permille_per_Nm", PERMILLE / self.rated_torque_Nm)
        put(self, "_Nm_per_permille", self.rated_torque_Nm / PERMILLE)
        p_sign = -1.0 if self.polarity & POLARITY_POSITION else 1.0
        v_sign = -1.0 if self.polarity & POLARITY_VELOCITY else 1.0
        if self.gear_ratio == 1.0 and p_sign == 1.0:  # canarm's default drive: today's factors exactly
            put(self, "_counts_per_rad", self.counts_per_rev / (2.0 * math.pi))
            put(self, "_rad_per_count", 2.0 * math.pi / self.counts_per_rev)
        else:
            joint_counts = self.counts_per_rev * self.gear_ratio  # increments per joint revolution
            put(self, "_counts_per_rad", p_sign * joint_counts / (2.0 * math.pi))
            put(self, "_rad_per_count", p_sign * 2.0 * math.pi / joint_counts)
        if self.velocity_unit == VELOCITY_UNIT_URAD_PER_S:
            raw_per_radps = 1.0 / VELOCITY_UNIT_RADPS
            radps_per_raw = VELOCITY_UNIT_RADPS
        elif self.velocity_unit == VELOCITY_UNIT_INC_PER_S:
            raw_per_radps = self.counts_per_rev * self.gear_ratio / (2.0 * math.pi)
            radps_per_raw = 2.0 * math.pi / (self.counts_per_rev * self.gear_ratio)
        else:  # motor rpm
            raw_per_radps = self.gear_ratio * 60.0 / (2.0 * math.pi)
            radps_per_raw = 2.0 * math.pi / (60.0 * self.gear_ratio)
        put(self, "_raw_per_radps", v_sign * raw_per_radps)
        put(self, "_radps_per_raw", v_sign * radps_per_raw)
        put(self, "_zero_rad", self.zero_counts * self._rad_per_count)
        put(self, "_wrap_offset", int(self.zero_counts) - _I32_MIN)

    # -- one quantization step -------------------------------------------

    @property
    def torque_step_Nm(self) -> float:
        """Torque of one per-mille count."""
        return self._Nm_per_permille

    @property
    def position_step_rad(self) -> float:
        """Joint angle of one encoder count."""
        return abs(self._rad_per_count)

    @property
    def velocity_step_radps(self) -> float:
        """Joint velocity of one raw count of 0x606C in the unit in force."""
        return abs(self._radps_per_raw)

    @property
    def velocity_unit_name(self) -> str:
        """``urad_per_s``, ``inc_per_s`` or ``rpm``."""
        return VELOCITY_UNIT_NAMES[self.velocity_unit]

    @property
    def max_torque_Nm(self) -> float:
        """Largest torque representable on the wire (i16 per mille)."""
        return _I16_MAX * self._Nm_per_permille

    # -- torque (0x6071 / 0x6077) ------------------------------------------

    def torque_to_permille(self, torque_Nm: float) -> int:
        scaled = torque_Nm * self._permille_per_Nm
        # half-open bounds so round() (ties to even) stays inside i16; NaN fails
        if _I16_MIN - 0.5 <= scaled < _I16_MAX + 0.5:
            return round(scaled)
        raise ValueRangeError(
            f"torque {torque_Nm!r} Nm is {scaled!r} permille of {self.rated_torque_Nm} Nm, "
            f"outside i16 [{_I16_MIN}, {_I16_MAX}]"
        )

    def permille_to_torque(self, raw: int) -> float:
        return raw * self._Nm_per_permille

    # -- position (0x6064) -------------------------------------------------

    def rad_to_counts(self, rad: float) -> int:
        scaled = rad * self._counts_per_rad + self.zero_counts
        if _I32_MIN - 0.5 <= scaled < _I32_MAX + 0.5:
            return round(scaled)
        raise ValueRangeError(
            f"position {rad!r} rad is {scaled!r} counts, outside i32 [{_I32_MIN}, {_I32_MAX}]"
        )

    def rad_to_counts_wrapping(self, rad: float) -> int:
        """Encoder counts as a multi-turn counter reports them: wrapping at the i32 range
        (±2^31 counts) instead of raising, as a drive's position actual value does."""
        return (round(rad * self._counts_per_rad) + self._wrap_offset) % 2**32 + _I32_MIN

    def counts_to_rad(self, counts: int) -> float:
        return counts * self._rad_per_count - self._zero_rad

    # -- velocity (0x606C) -------------------------------------------------

    def radps_to_velocity(self, radps: float) -> int:
        scaled = radps * self._raw_per_radps
        if _I32_MIN - 0.5 <= scaled < _I32_MAX + 0.5:
            return round(scaled)
        raise ValueRangeError(
            f"velocity {radps!r} rad/s is {scaled!r} x {self.velocity_step_radps:g} rad/s, "
            f"outside i32 [{_I32_MIN}, {_I32_MAX}]"
        )

    def radps_to_velocity_saturating(self, radps: float) -> int:
        """Velocity actual value clamped to the i32 range instead of raising."""
        raw = round(radps * self._raw_per_radps)
        return _I32_MIN if raw < _I32_MIN else _I32_MAX if raw > _I32_MAX else raw

    def velocity_to_radps(self, raw: int) -> float:
        return raw * self._radps_per_raw

    @property
    def zero_rad(self) -> float:
        """What ``counts_to_rad`` subtracts: the zero offset at the joint, rad."""
        return self._zero_rad

    @property
    def minus_zero_rad(self) -> float:
        """The joint angle at 0x6064 = 0 (a DBC signal's offset)."""
        return -self._zero_rad

    @property
    def rad_per_count(self) -> float:
        """Signed joint angle of one 0x6064 increment."""
        return self._rad_per_count

    @property
    def radps_per_raw(self) -> float:
        """Signed joint velocity of one 0x606C count."""
        return self._radps_per_raw
