"""The default PDO mapping (CiA 301 7.2.2, CiA 402 objects) as fixed frames: RPDO1, TPDO1, TPDO2.

frame   COB-ID    bytes  layout
------  --------  -----  --------------------------------------------------------------
TPDO1   0x180+n   8      position actual i32 (0x6064, counts),
                         velocity actual i32 (0x606C, 1e-6 rad/s)
RPDO1   0x200+n   4      controlword u16 (0x6040), target torque i16 (0x6071, permille)
TPDO2   0x280+n   7      statusword u16 (0x6041), torque actual i16 (0x6077, permille),
                         error code u16 (0x603F), modes of operation display i8 (0x6061)

These definitions name what each mapped object means on the wire (units, scale: the DBC's
signals, :func:`protocol.pdo.pdo_frame`) and give the frame lengths of the nominal bus load
(:mod:`protocol.busload`).  The master and the drives pack and unpack PDOs only with the codecs
:mod:`protocol.pdo` compiles from the mapping in force; the hand codecs here are the
independent reference those are tested against (``tests/test_protocol_od.py``), the tests'
way to write a frame by its fields, and the check that a second master's RPDO1 is well formed
(:mod:`controller.bus_integrity`).  ``tests/test_layout.py`` fails if a module outside the
tests calls one of the encoders.
"""

from __future__ import annotations

import struct
from typing import Final, NamedTuple

from .cia402 import ErrorCode, OperationMode
from .frames import NODE_IDS, Buffer, FrameDef, Function, Signal, decode_failure, encode_failure

__all__ = ["TPDO1_FRAME", "RPDO1_FRAME", "TPDO2_FRAME", "Rpdo1", "Tpdo1", "Tpdo2",
           "encode_rpdo1", "decode_rpdo1", "encode_tpdo1", "decode_tpdo1", "encode_tpdo2", "decode_tpdo2"]

_TORQUE_COMMENT = "per mille of the drive's rated torque (DriveScaling.rated_torque_Nm)"

TPDO1_FRAME: Final = FrameDef(
    name="TPDO1",
    function=Function.TPDO1,
    signals=(
        Signal("position", "i32", scale=None, scaled_by="rad_per_count", offset_by="minus_zero_rad",
               unit="rad", index=0x6064, raw_unit="counts",
               comment="position actual value, encoder counts "
                       "(0x608F per motor revolution, 0x6091 gear, 0x607E sign, 0x607C zero)"),
        Signal("velocity", "i32", scale=None, scaled_by="radps_per_raw", unit="rad/s",
               index=0x606C, raw_unit="urad/s",
               comment="velocity actual value in the unit of 0x60A9 (canarm's default: 1e-6 rad/s per count)"),
    ),
    length=8,
    per_node=True,
    comment="Joint feedback, drive -> controller, every SYNC",
)

RPDO1_FRAME: Final = FrameDef(
    name="RPDO1",
    function=Function.RPDO1,
    signals=(
        Signal("controlword", "u16", index=0x6040, comment="CiA 402 controlword"),
        Signal("target_torque", "i16", scale=None, scaled_by="torque_step_Nm",
               unit="Nm", index=0x6071, raw_unit="permille",
               comment=f"target torque, {_TORQUE_COMMENT}"),
    ),
    length=4,
    per_node=True,
    comment="Torque command, controller -> drive, every SYNC",
)

TPDO2_FRAME: Final = FrameDef(
    name="TPDO2",
    function=Function.TPDO2,
    signals=(
        Signal("statusword", "u16", index=0x6041, comment="CiA 402 statusword"),
        Signal("torque_actual", "i16", scale=None, scaled_by="torque_step_Nm",
               unit="Nm", index=0x6077, raw_unit="permille",
               comment=f"torque actual value, {_TORQUE_COMMENT}"),
        Signal("error_code", "u16", index=0x603F, choices=ErrorCode,
               comment="CiA 402 error code"),
        Signal("mode_display", "i8", index=0x6061, choices=OperationMode,
               comment="modes of operation display, 10 = cyclic synchronous torque"),
    ),
    length=7,
    per_node=True,
    comment="Drive status, drive -> controller, every tpdo2_every-th SYNC",
)


class Rpdo1(NamedTuple):
    node: int
    controlword: int
    target_torque: int  # permille of rated torque


class Tpdo1(NamedTuple):
    node: int
    position: int  # encoder counts
    velocity: int  # units of VELOCITY_UNIT_RADPS (1e-6 rad/s)


class Tpdo2(NamedTuple):
    node: int
    statusword: int
    torque_actual: int  # permille of rated torque
    error_code: int
    mode_display: int


_new: Final = tuple.__new__  # skips NamedTuple.__new__'s Python-level argument handling
_TPDO1_PACK: Final = TPDO1_FRAME.codec.pack
_TPDO1_UNPACK: Final = TPDO1_FRAME.codec.unpack
_RPDO1_PACK: Final = RPDO1_FRAME.codec.pack
_RPDO1_UNPACK: Final = RPDO1_FRAME.codec.unpack
_TPDO2_PACK: Final = TPDO2_FRAME.codec.pack
_TPDO2_UNPACK: Final = TPDO2_FRAME.codec.unpack


def encode_rpdo1(msg: Rpdo1) -> bytes:
    try:
        node, controlword, target_torque = msg
        if node in NODE_IDS:
            return _RPDO1_PACK(controlword, target_torque)
    except (struct.error, ValueError, TypeError):
        pass
    raise encode_failure(RPDO1_FRAME, tuple(msg))


def decode_rpdo1(node: int, data: Buffer) -> Rpdo1:
    try:
        if node in NODE_IDS:
            controlword, target_torque = _RPDO1_UNPACK(data)
            return _new(Rpdo1, (node, controlword, target_torque))
    except Exception:
        pass
    raise decode_failure(RPDO1_FRAME, node, data)


def encode_tpdo1(msg: Tpdo1) -> bytes:
    try:
        node, position, velocity = msg
        if node in NODE_IDS:
            return _TPDO1_PACK(position, velocity)
    except (struct.error, ValueError, TypeError):
        pass
    raise encode_failure(TPDO1_FRAME, tuple(msg))


def decode_tpdo1(node: int, data: Buffer) -> Tpdo1:
    try:
        if node in NODE_IDS:
            position, velocity = _TPDO1_UNPACK(data)
            return _new(Tpdo1, (node, position, velocity))
    except Exception:
        pass
    raise decode_failure(TPDO1_FRAME, node, data)


def encode_tpdo2(msg: Tpdo2) -> bytes:
    try:
        node, statusword, torque_actual, error_code, mode_display = msg
        if node in NODE_IDS:
            return _TPDO2_PACK(statusword, torque_actual, error_code, mode_display)
    except (struct.error, ValueError, TypeError):
        pass
    raise encode_failure(TPDO2_FRAME, tuple(msg))


def decode_tpdo2(node: int, data: Buffer) -> Tpdo2:
    try:
        if node in NODE_IDS:
            sw, torque, error, mode = _TPDO2_UNPACK(data)
            return _new(Tpdo2, (node, sw, torque, error, mode))
    except Exception:
        pass
    raise decode_failure(TPDO2_FRAME, node, data)
