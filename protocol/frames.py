"""The canarm wire definition: every COB-ID, field layout, scale and unit.

CANopen predefined connection set, 11-bit identifiers, node ids 1..127, all
multi-byte fields little endian (CiA 301).  The drive runs CiA 402 cyclic
synchronous torque (CST, mode 10):

frame      COB-ID   bytes  layout
---------  -------  -----  --------------------------------------------------------
NMT        0x000    2      command u8, node u8 (0 = all nodes)
SYNC       0x080    1      counter u8, 1..240 wrapping 240 -> 1
EMCY       0x080+n  8      error code u16, error register u8 (0x1001), 5 vendor bytes
TPDO1      0x180+n  8      position actual i32 (0x6064, counts),
                           velocity actual i32 (0x606C, 1e-6 rad/s)
RPDO1      0x200+n  4      controlword u16 (0x6040), target torque i16 (0x6071, permille)
TPDO2      0x280+n  7      statusword u16 (0x6041), torque actual i16 (0x6077, permille),
                           error code u16 (0x603F), modes of operation display i8 (0x6061)
HEARTBEAT  0x700+n  1      NMT state u8

The :data:`FRAMES` table is the single source; the ``struct.Struct`` codecs,
the COB-ID dispatch table and the DBC file are all derived from it.  Message
tuples carry RAW integers; :class:`protocol.scaling.DriveScaling` converts to
SI.  Encoders raise :class:`ValueRangeError`; decoders raise only
:class:`ProtocolError` subclasses, whatever the input.

One module on purpose (about 880 lines): it is the wire table itself.  The explicit per-frame
encoders and decoders stay beside it: they are the independent reference the PDO codecs
compiled from the mapping (`protocol.pdo`) are tested against, and they serve the frames that
no mapping describes (NMT, SYNC, EMCY, heartbeat).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from enum import IntEnum
from functools import partial
from typing import Any, Callable, Final, NamedTuple, TypeAlias

from .cia402 import ErrorCode, OperationMode
from .errors import FrameLengthError, ProtocolError, UnknownFrameError, ValueRangeError
from .scaling import PERMILLE, VELOCITY_UNIT_RADPS, DriveScaling

__all__ = [
    "Function",
    "NmtCommand",
    "NmtState",
    "Signal",
    "FrameDef",
    "FRAMES",
    "FRAME_BY_NAME",
    "NMT_FRAME",
    "SYNC_FRAME",
    "EMCY_FRAME",
    "TPDO1_FRAME",
    "RPDO1_FRAME",
    "TPDO2_FRAME",
    "HEARTBEAT_FRAME",
    "Sync",
    "Rpdo1",
    "Tpdo1",
    "Tpdo2",
    "Nmt",
    "Heartbeat",
    "Emcy",
    "Frame",
    "Buffer",
    "VELOCITY_UNIT_RADPS",
    "PERMILLE",
    "SYNC_COUNTER_MIN",
    "SYNC_COUNTER_MAX",
    "NODE_ID_MIN",
    "NODE_ID_MAX",
    "NMT_ALL_NODES",
    "MAX_COB_ID",
    "next_sync_counter",
    "ECHO_REQUEST_ID",
    "ECHO_REPLY_ID",
    "encode_echo",
    "echo_sequence",
    "cob_id",
    "classify",
    "lookup",
    "decode",
    "encode",
    "encode_sync",
    "decode_sync",
    "encode_rpdo1",
    "decode_rpdo1",
    "encode_tpdo1",
    "decode_tpdo1",
    "encode_tpdo2",
    "decode_tpdo2",
    "encode_nmt",
    "decode_nmt",
    "encode_heartbeat",
    "decode_heartbeat",
    "encode_emcy",
    "decode_emcy",
]

# --------------------------------------------------------------------------
# Protocol constants
# --------------------------------------------------------------------------


SYNC_COUNTER_MIN: Final = 1
SYNC_COUNTER_MAX: Final = 240  # CiA 301 0x1019 upper limit
NODE_ID_MIN: Final = 1
NODE_ID_MAX: Final = 127
NMT_ALL_NODES: Final = 0  # NMT node field 0 addresses every node
MAX_COB_ID: Final = 0x7FF  # 11-bit identifiers only

_NODE_IDS: Final = range(NODE_ID_MIN, NODE_ID_MAX + 1)
_NMT_TARGETS: Final = range(NMT_ALL_NODES, NODE_ID_MAX + 1)
_SYNC_COUNTERS: Final = range(SYNC_COUNTER_MIN, SYNC_COUNTER_MAX + 1)


class Function(IntEnum):
    """COB-ID function bases of the CANopen predefined connection set.

    EMCY shares base 0x080 with SYNC (CiA 301 function code 0001b): 0x080 is
    SYNC, 0x080 + n (n = 1..127) is the EMCY of node n.  ``Function.EMCY`` is
    an alias of the same member, so tell them apart by the node number (or use
    :func:`lookup`, which returns the exact :class:`FrameDef`).
    """

    NMT = 0x000
    SYNC = 0x080
    EMCY = 0x080  # alias of SYNC, see class docstring
    TPDO1 = 0x180
    RPDO1 = 0x200
    TPDO2 = 0x280
    HEARTBEAT = 0x700


class NmtCommand(IntEnum):
    """NMT node-control command specifiers (CiA 301)."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(IntEnum):
    """NMT states as reported in the heartbeat (CiA 301)."""

    BOOTUP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


# --------------------------------------------------------------------------
# The definition
# --------------------------------------------------------------------------

# type code -> (struct code, bits, signed, min, max)
_INT_TYPES: Final[dict[str, tuple[str, int, bool, int, int]]] = {
    "u8": ("B", 8, False, 0, 0xFF),
    "i8": ("b", 8, True, -0x80, 0x7F),
    "u16": ("H", 16, False, 0, 0xFFFF),
    "i16": ("h", 16, True, -0x8000, 0x7FFF),
    "u32": ("I", 32, False, 0, 0xFFFF_FFFF),
    "i32": ("i", 32, True, -0x8000_0000, 0x7FFF_FFFF),
}


@dataclass(frozen=True)
class Signal:
    """One field of a frame.

    ``type`` is an integer code ('u8', 'i8', 'u16', 'i16', 'u32', 'i32') or
    'bytes<N>' for an opaque byte string.  ``scale`` converts raw to ``unit``
    (SI); it is ``None`` when the factor is deployment data, in which case
    ``scaled_by`` names the :class:`DriveScaling` attribute that holds it.
    ``allowed`` narrows the type range (SYNC counter); ``choices`` labels
    values, and with ``strict`` a value must be a member of it.
    """

    name: str
    type: str
    scale: float | None = 1.0
    unit: str = ""
    index: int | None = None
    comment: str = ""
    raw_unit: str = ""
    scaled_by: str | None = None
    choices: type[IntEnum] | None = None
    strict: bool = False
    allowed: range | None = None
    offset_by: str | None = None  # the DriveScaling attribute of an SI offset (the joint's zero)

    def __post_init__(self) -> None:
        if self.type not in _INT_TYPES and not (
            self.type.startswith("bytes") and self.type[5:].isdigit()
        ):
            raise ValueError(f"signal {self.name}: unknown type code {self.type!r}")
        if (self.scale is None) == (self.scaled_by is None):
            raise ValueError(f"signal {self.name}: give exactly one of scale, scaled_by")

    @property
    def is_bytes(self) -> bool:
        return self.type not in _INT_TYPES

    @property
    def struct_code(self) -> str:
        return f"{self.type[5:]}s" if self.is_bytes else _INT_TYPES[self.type][0]

    @property
    def size(self) -> int:
        """Width in bytes."""
        return int(self.type[5:]) if self.is_bytes else _INT_TYPES[self.type][1] // 8

    @property
    def bits(self) -> int:
        return 8 * self.size

    @property
    def is_signed(self) -> bool:
        return not self.is_bytes and _INT_TYPES[self.type][2]

    @property
    def minimum(self) -> int:
        """Smallest raw value of the wire type."""
        return 0 if self.is_bytes else _INT_TYPES[self.type][3]

    @property
    def maximum(self) -> int:
        """Largest raw value of the wire type (bytes: as unsigned integer)."""
        return (1 << self.bits) - 1 if self.is_bytes else _INT_TYPES[self.type][4]

    def si_offset(self, scaling: DriveScaling) -> float:
        """What the SI value adds to raw x scale for this deployment (0: none)."""
        return float(getattr(scaling, self.offset_by)) if self.offset_by is not None else 0.0

    def si_scale(self, scaling: DriveScaling) -> float:
        """SI units per raw count for this deployment."""
        if self.scaled_by is not None:
            return float(getattr(scaling, self.scaled_by))
        assert self.scale is not None
        return self.scale

    def check(self, value: object) -> str | None:
        """Why ``value`` cannot go on the wire in this field, or None if it can."""
        unit = f" {self.raw_unit}" if self.raw_unit else ""
        if self.is_bytes:
            if not isinstance(value, (bytes, bytearray, memoryview)):
                return f"{self.name} must be bytes, got {type(value).__name__}"
            size = memoryview(value).nbytes
            if size != self.size:
                return f"{self.name} expected {self.size} bytes, got {size}"
            return None
        if not hasattr(value, "__index__"):
            return f"{self.name} {value!r} is not an integer"
        raw = value.__index__()  # type: ignore[attr-defined]
        if not self.minimum <= raw <= self.maximum:
            return (
                f"{self.name} {raw}{unit} outside {self.type} "
                f"[{self.minimum}, {self.maximum}]"
            )
        if self.allowed is not None and raw not in self.allowed:
            return (
                f"{self.name} {raw}{unit} outside "
                f"{self.allowed.start}..{self.allowed.stop - 1}"
            )
        if self.strict and self.choices is not None:
            valid = {int(m) for m in self.choices}
            if raw not in valid:
                listed = ", ".join(f"0x{v:02X}" for v in sorted(valid))
                return (
                    f"{self.name} 0x{raw:02X} is not a valid "
                    f"{self.choices.__name__} (valid: {listed})"
                )
        return None


@dataclass(frozen=True)
class FrameDef:
    """One frame: its COB function, its signals in wire order, its length."""

    name: str
    function: Function
    signals: tuple[Signal, ...]
    length: int
    per_node: bool
    comment: str = ""
    #: Precompiled little-endian codec for the signals, derived at creation.
    codec: struct.Struct = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        codec = struct.Struct("<" + "".join(s.struct_code for s in self.signals))
        if codec.size != self.length:
            raise ValueError(
                f"{self.name}: signals take {codec.size} bytes, length says {self.length}"
            )
        object.__setattr__(self, "codec", codec)

    @property
    def fields(self) -> tuple[str, ...]:
        """Field names of the matching message tuple."""
        names = tuple(s.name for s in self.signals)
        return ("node", *names) if self.per_node else names

    @property
    def offsets(self) -> tuple[int, ...]:
        """Byte offset of each signal in the data field."""
        out, pos = [], 0
        for s in self.signals:
            out.append(pos)
            pos += s.size
        return tuple(out)

    def signal(self, name: str) -> Signal:
        for s in self.signals:
            if s.name == name:
                return s
        raise KeyError(f"{self.name} has no signal {name!r}")

    def cob_id(self, node: int = 0) -> int:
        """COB-ID of this frame for ``node`` (0 for the broadcast frames)."""
        if self.per_node:
            if node not in _NODE_IDS:
                raise ValueRangeError(
                    f"{self.name}: node {node!r} outside {NODE_ID_MIN}..{NODE_ID_MAX}"
                )
            return int(self.function) + node
        if node != 0:
            raise ValueRangeError(f"{self.name} is not per node, got node {node!r}")
        return int(self.function)

    def label(self, node: object = None) -> str:
        """How error messages name this frame: 'RPDO1 of node 2' or 'SYNC'."""
        return f"{self.name} of node {node}" if self.per_node else self.name


_TORQUE_COMMENT = "per mille of the drive's rated torque (DriveScaling.rated_torque_Nm)"

NMT_FRAME: Final = FrameDef(
    name="NMT",
    function=Function.NMT,
    signals=(
        Signal("command", "u8", choices=NmtCommand, strict=True,
               comment="NMT command specifier"),
        Signal("node", "u8", allowed=_NMT_TARGETS,
               comment="addressed node id, 0 = all nodes"),
    ),
    length=2,
    per_node=False,
    comment="NMT node control, controller -> drives",
)

SYNC_FRAME: Final = FrameDef(
    name="SYNC",
    function=Function.SYNC,
    signals=(
        Signal("counter", "u8", allowed=_SYNC_COUNTERS,
               comment="SYNC counter 1..240, wraps 240 -> 1 (0x1019 = 240)"),
    ),
    length=1,
    per_node=False,
    comment="SYNC with counter, controller -> drives; starts each control cycle",
)

EMCY_FRAME: Final = FrameDef(
    name="EMCY",
    function=Function.EMCY,
    signals=(
        Signal("error_code", "u16", choices=ErrorCode,
               comment="CiA 301 / CiA 402 emergency error code, 0 = error reset"),
        Signal("error_register", "u8", index=0x1001, comment="error register"),
        Signal("manufacturer", "bytes5", comment="manufacturer-specific error field"),
    ),
    length=8,
    per_node=True,
    comment="Emergency, drive -> controller",
)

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

HEARTBEAT_FRAME: Final = FrameDef(
    name="HEARTBEAT",
    function=Function.HEARTBEAT,
    signals=(
        Signal("state", "u8", choices=NmtState, strict=True, comment="NMT state"),
    ),
    length=1,
    per_node=True,
    comment="Heartbeat / boot-up, drive -> controller",
)

#: Every frame of the protocol, in COB-ID order.
FRAMES: Final[tuple[FrameDef, ...]] = (
    NMT_FRAME,
    SYNC_FRAME,
    EMCY_FRAME,
    TPDO1_FRAME,
    RPDO1_FRAME,
    TPDO2_FRAME,
    HEARTBEAT_FRAME,
)
FRAME_BY_NAME: Final[dict[str, FrameDef]] = {f.name: f for f in FRAMES}

# --------------------------------------------------------------------------
# Message tuples (raw integers; field names == signal names)
# --------------------------------------------------------------------------


class Sync(NamedTuple):
    counter: int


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


class Nmt(NamedTuple):
    command: NmtCommand
    node: int = NMT_ALL_NODES


class Heartbeat(NamedTuple):
    node: int
    state: NmtState


class Emcy(NamedTuple):
    node: int
    error_code: int
    error_register: int
    manufacturer: bytes = bytes(5)


Frame: TypeAlias = Sync | Rpdo1 | Tpdo1 | Tpdo2 | Nmt | Heartbeat | Emcy
Buffer: TypeAlias = bytes | bytearray | memoryview

_TUPLE_OF: Final[dict[str, type[tuple[Any, ...]]]] = {
    "NMT": Nmt, "SYNC": Sync, "EMCY": Emcy, "TPDO1": Tpdo1,
    "RPDO1": Rpdo1, "TPDO2": Tpdo2, "HEARTBEAT": Heartbeat,
}
for _f in FRAMES:  # the tuples must mirror the definition exactly
    if _TUPLE_OF[_f.name]._fields != _f.fields:  # type: ignore[attr-defined]
        raise AssertionError(f"{_f.name}: tuple fields differ from signal names")

# --------------------------------------------------------------------------
# Error construction (cold path only)
# --------------------------------------------------------------------------


def _encode_failure(defn: FrameDef, values: tuple[Any, ...]) -> ValueRangeError:
    node = values[0] if defn.per_node else None
    label = defn.label(node)
    if len(values) != len(defn.fields):
        return ValueRangeError(
            f"{label}: expected {len(defn.fields)} fields {defn.fields}, got {len(values)}"
        )
    if defn.per_node and node not in _NODE_IDS:
        return ValueRangeError(
            f"{defn.name}: node {node!r} outside {NODE_ID_MIN}..{NODE_ID_MAX}"
        )
    for sig, value in zip(defn.signals, values[1:] if defn.per_node else values):
        problem = sig.check(value)
        if problem is not None:
            return ValueRangeError(f"{label}: {problem}")
    return ValueRangeError(f"{label}: cannot encode {values!r}")


def _plural(n: int) -> str:
    return "byte" if n == 1 else "bytes"


def _decode_failure(defn: FrameDef, node: object, data: object) -> ProtocolError:
    label = defn.label(node)
    if defn.per_node and node not in _NODE_IDS:
        return ValueRangeError(
            f"{defn.name}: node {node!r} outside {NODE_ID_MIN}..{NODE_ID_MAX}"
        )
    try:
        view = memoryview(data)  # type: ignore[arg-type]
        raw = view.tobytes()  # also normalises non-byte item formats
    except TypeError:
        return ProtocolError(f"{label}: expected bytes-like data, got {type(data).__name__}")
    except ValueError:  # e.g. a released memoryview
        return ProtocolError(f"{label}: unreadable data buffer")
    if len(raw) != defn.length:
        return FrameLengthError(
            f"{label}: expected {defn.length} data {_plural(defn.length)}, got {len(raw)}"
        )
    for sig, value in zip(defn.signals, defn.codec.unpack(raw)):
        problem = sig.check(value)
        if problem is not None:
            return ValueRangeError(f"{label}: {problem}")
    if not view.c_contiguous:
        return ProtocolError(f"{label}: data buffer is not contiguous")
    return ProtocolError(f"{label}: cannot decode {raw.hex()}")


# --------------------------------------------------------------------------
# Codecs (hot path: one precompiled struct call + a tuple build)
# --------------------------------------------------------------------------

_new: Final = tuple.__new__  # skips NamedTuple.__new__'s Python-level argument handling

_SYNC_PACK: Final = SYNC_FRAME.codec.pack
_SYNC_UNPACK: Final = SYNC_FRAME.codec.unpack
_NMT_PACK: Final = NMT_FRAME.codec.pack
_NMT_UNPACK: Final = NMT_FRAME.codec.unpack
_EMCY_PACK: Final = EMCY_FRAME.codec.pack
_EMCY_UNPACK: Final = EMCY_FRAME.codec.unpack
_TPDO1_PACK: Final = TPDO1_FRAME.codec.pack
_TPDO1_UNPACK: Final = TPDO1_FRAME.codec.unpack
_RPDO1_PACK: Final = RPDO1_FRAME.codec.pack
_RPDO1_UNPACK: Final = RPDO1_FRAME.codec.unpack
_TPDO2_PACK: Final = TPDO2_FRAME.codec.pack
_TPDO2_UNPACK: Final = TPDO2_FRAME.codec.unpack
_HEARTBEAT_PACK: Final = HEARTBEAT_FRAME.codec.pack
_HEARTBEAT_UNPACK: Final = HEARTBEAT_FRAME.codec.unpack

_NMT_COMMAND_OF: Final[dict[int, NmtCommand]] = {int(m): m for m in NmtCommand}
_NMT_STATE_OF: Final[dict[int, NmtState]] = {int(m): m for m in NmtState}


def next_sync_counter(counter: int) -> int:
    """The SYNC counter after ``counter``: 1, 2, ..., 240, 1, ..."""
    if counter in _SYNC_COUNTERS:
        return counter % SYNC_COUNTER_MAX + 1
    raise ValueRangeError(
        f"SYNC: counter {counter!r} outside {SYNC_COUNTER_MIN}..{SYNC_COUNTER_MAX}"
    )


def encode_sync(counter: int) -> bytes:
    if counter in _SYNC_COUNTERS:
        try:
            return _SYNC_PACK(counter)
        except struct.error:
            pass
    raise _encode_failure(SYNC_FRAME, (counter,))


def decode_sync(data: Buffer) -> Sync:
    try:
        (counter,) = _SYNC_UNPACK(data)
        if counter in _SYNC_COUNTERS:
            return _new(Sync, (counter,))
    except Exception:
        pass
    raise _decode_failure(SYNC_FRAME, None, data)


def encode_rpdo1(msg: Rpdo1) -> bytes:
    try:
        node, controlword, target_torque = msg
        if node in _NODE_IDS:
            return _RPDO1_PACK(controlword, target_torque)
    except (struct.error, ValueError, TypeError):
        pass
    raise _encode_failure(RPDO1_FRAME, tuple(msg))


def decode_rpdo1(node: int, data: Buffer) -> Rpdo1:
    try:
        if node in _NODE_IDS:
            controlword, target_torque = _RPDO1_UNPACK(data)
            return _new(Rpdo1, (node, controlword, target_torque))
    except Exception:
        pass
    raise _decode_failure(RPDO1_FRAME, node, data)


def encode_tpdo1(msg: Tpdo1) -> bytes:
    try:
        node, position, velocity = msg
        if node in _NODE_IDS:
            return _TPDO1_PACK(position, velocity)
    except (struct.error, ValueError, TypeError):
        pass
    raise _encode_failure(TPDO1_FRAME, tuple(msg))


def decode_tpdo1(node: int, data: Buffer) -> Tpdo1:
    try:
        if node in _NODE_IDS:
            position, velocity = _TPDO1_UNPACK(data)
            return _new(Tpdo1, (node, position, velocity))
    except Exception:
        pass
    raise _decode_failure(TPDO1_FRAME, node, data)


def encode_tpdo2(msg: Tpdo2) -> bytes:
    try:
        node, statusword, torque_actual, error_code, mode_display = msg
        if node in _NODE_IDS:
            return _TPDO2_PACK(statusword, torque_actual, error_code, mode_display)
    except (struct.error, ValueError, TypeError):
        pass
    raise _encode_failure(TPDO2_FRAME, tuple(msg))


def decode_tpdo2(node: int, data: Buffer) -> Tpdo2:
    try:
        if node in _NODE_IDS:
            sw, torque, error, mode = _TPDO2_UNPACK(data)
            return _new(Tpdo2, (node, sw, torque, error, mode))
    except Exception:
        pass
    raise _decode_failure(TPDO2_FRAME, node, data)


def encode_nmt(msg: Nmt) -> bytes:
    try:
        command, node = msg
        if command in _NMT_COMMAND_OF and node in _NMT_TARGETS:
            return _NMT_PACK(command, node)
    except (struct.error, ValueError, TypeError):
        pass
    raise _encode_failure(NMT_FRAME, tuple(msg))


def decode_nmt(data: Buffer) -> Nmt:
    try:
        raw_command, node = _NMT_UNPACK(data)
        command = _NMT_COMMAND_OF.get(raw_command)
        if command is not None and node <= NODE_ID_MAX:
            return _new(Nmt, (command, node))
    except Exception:
        pass
    raise _decode_failure(NMT_FRAME, None, data)


def encode_heartbeat(msg: Heartbeat) -> bytes:
    try:
        node, state = msg
        if node in _NODE_IDS and state in _NMT_STATE_OF:
            return _HEARTBEAT_PACK(state)
    except (struct.error, ValueError, TypeError):
        pass
    raise _encode_failure(HEARTBEAT_FRAME, tuple(msg))


def decode_heartbeat(node: int, data: Buffer) -> Heartbeat:
    try:
        if node in _NODE_IDS:
            state = _NMT_STATE_OF.get(_HEARTBEAT_UNPACK(data)[0])
            if state is not None:
                return _new(Heartbeat, (node, state))
    except Exception:
        pass
    raise _decode_failure(HEARTBEAT_FRAME, node, data)


def encode_emcy(msg: Emcy) -> bytes:
    try:
        node, error_code, error_register, manufacturer = msg
        # '5s' would silently pad or truncate, so the length is checked here
        if node in _NODE_IDS and len(manufacturer) == 5:
            return _EMCY_PACK(error_code, error_register, manufacturer)
    except (struct.error, ValueError, TypeError):
        pass
    raise _encode_failure(EMCY_FRAME, tuple(msg))


def decode_emcy(node: int, data: Buffer) -> Emcy:
    try:
        if node in _NODE_IDS:
            code, register, manufacturer = _EMCY_UNPACK(data)
            return _new(Emcy, (node, code, register, manufacturer))
    except Exception:
        pass
    raise _decode_failure(EMCY_FRAME, node, data)


# --------------------------------------------------------------------------
# COB-ID helpers and dispatch
# --------------------------------------------------------------------------


def cob_id(function: Function, node: int = 0) -> int:
    """COB-ID for ``function`` and ``node``.

    NMT takes node 0 only; SYNC with node 0 is SYNC and with 1..127 the EMCY
    of that node; every other function needs a node in 1..127.
    """
    try:
        fn = Function(function)
    except ValueError:
        raise ValueRangeError(f"unknown COB function {function!r}") from None
    if fn is Function.NMT:
        return NMT_FRAME.cob_id(node)
    if fn is Function.SYNC and node == 0:
        return SYNC_FRAME.cob_id(0)
    return _PER_NODE_FRAME_OF[fn].cob_id(node)


_PER_NODE_FRAME_OF: Final[dict[Function, FrameDef]] = {
    f.function: f for f in FRAMES if f.per_node
}

# One slot per 11-bit id: (FrameDef, node, decoder taking only the data).
_Entry: TypeAlias = tuple[FrameDef, int, Callable[[Buffer], Frame]]
_DISPATCH: list[_Entry | None] = [None] * (MAX_COB_ID + 1)
_DECODER_OF: Final[dict[str, Callable[..., Frame]]] = {
    "EMCY": decode_emcy, "TPDO1": decode_tpdo1, "RPDO1": decode_rpdo1,
    "TPDO2": decode_tpdo2, "HEARTBEAT": decode_heartbeat,
}
_DISPATCH[NMT_FRAME.cob_id()] = (NMT_FRAME, 0, decode_nmt)
_DISPATCH[SYNC_FRAME.cob_id()] = (SYNC_FRAME, 0, decode_sync)
for _f in FRAMES:
    if _f.per_node:
        for _n in _NODE_IDS:
            _DISPATCH[_f.cob_id(_n)] = (_f, _n, partial(_DECODER_OF[_f.name], _n))
del _f, _n


def _unknown(cob: object) -> UnknownFrameError:
    if not isinstance(cob, int) or isinstance(cob, bool):
        return UnknownFrameError(f"unknown COB-ID {cob!r} (not an integer)")
    if not 0 <= cob <= MAX_COB_ID:
        return UnknownFrameError(f"unknown COB-ID 0x{cob:03X} (not an 11-bit identifier)")
    for base in Function:
        if cob == base and base not in (Function.NMT, Function.SYNC):
            return UnknownFrameError(
                f"unknown COB-ID 0x{cob:03X} ({base.name} base with node 0; "
                f"nodes are {NODE_ID_MIN}..{NODE_ID_MAX})"
            )
    return UnknownFrameError(f"unknown COB-ID 0x{cob:03X}")


def _entry(cob: int) -> _Entry:
    try:
        entry = _DISPATCH[cob] if 0 <= cob <= MAX_COB_ID else None
    except TypeError:
        entry = None
    if entry is None:
        raise _unknown(cob)
    return entry


def lookup(cob: int) -> tuple[FrameDef, int]:
    """The frame definition and node of a COB-ID (node 0 for NMT and SYNC)."""
    defn, node, _ = _entry(cob)
    return defn, node


def classify(cob: int) -> tuple[Function, int]:
    """(function, node) of a COB-ID; UnknownFrameError if not ours.

    0x080 gives (SYNC, 0); 0x081..0x0FF give (EMCY, n) -- the same enum
    member as SYNC, distinguished by n > 0.
    """
    defn, node, _ = _entry(cob)
    return defn.function, node


def decode(cob: int, data: Buffer) -> Frame:
    """Decode any frame of the protocol; raises only ProtocolError subclasses."""
    try:
        entry = _DISPATCH[cob] if 0 <= cob <= MAX_COB_ID else None
    except TypeError:
        entry = None
    if entry is None:
        raise _unknown(cob)
    return entry[2](data)


def _encode_sync_msg(msg: Sync) -> tuple[int, bytes]:
    return 0x080, encode_sync(msg[0])


def _encode_nmt_msg(msg: Nmt) -> tuple[int, bytes]:
    return 0x000, encode_nmt(msg)


def _per_node(base: int, enc: Callable[[Any], bytes]) -> Callable[[Any], tuple[int, bytes]]:
    def encode_with_id(msg: Any) -> tuple[int, bytes]:
        data = enc(msg)  # validates the node first
        return base + msg[0], data

    return encode_with_id


_ENCODE_DISPATCH: Final[dict[type, Callable[[Any], tuple[int, bytes]]]] = {
    Sync: _encode_sync_msg,
    Nmt: _encode_nmt_msg,
    Rpdo1: _per_node(Function.RPDO1, encode_rpdo1),
    Tpdo1: _per_node(Function.TPDO1, encode_tpdo1),
    Tpdo2: _per_node(Function.TPDO2, encode_tpdo2),
    Heartbeat: _per_node(Function.HEARTBEAT, encode_heartbeat),
    Emcy: _per_node(Function.EMCY, encode_emcy),
}


def encode(msg: Frame) -> tuple[int, bytes]:
    """(COB-ID, data) for any message tuple, ready for ``can.Message``."""
    try:
        enc = _ENCODE_DISPATCH[type(msg)]
    except KeyError:
        raise UnknownFrameError(f"not a protocol message: {type(msg).__name__}") from None
    return enc(msg)


# --------------------------------------------------------------------------
# Echo probe (not CANopen): the real-time report's raw round-trip floor
# --------------------------------------------------------------------------

#: ``canarm sim`` answers a frame on ECHO_REQUEST_ID at once on ECHO_REPLY_ID with the same
#: data.  Both lie in the range CiA 301 leaves unused (0x780-0x7FF, apart from LSS 0x7E4/0x7E5).
ECHO_REQUEST_ID: Final = 0x7E0
ECHO_REPLY_ID: Final = 0x7E1


def encode_echo(sequence: int) -> bytes:
    """8 bytes: the sequence number (u32, little endian), then 4 zero bytes."""
    return (sequence & 0xFFFF_FFFF).to_bytes(4, "little") + bytes(4)


def echo_sequence(data: Buffer) -> int:
    """The sequence number an echo request or reply carries."""
    if len(data) != 8:
        raise FrameLengthError(f"ECHO: expected 8 data bytes, got {len(data)}")
    return int.from_bytes(bytes(data[:4]), "little")
