"""The shared frame type and the COB-ID arithmetic of the CANopen predefined connection set.

CiA 301 7.3 (pre-defined connection set): 11-bit identifiers, a function code in the top four
bits and the node id 1..127 in the low seven; all multi-byte fields little endian.  Each
service's frame lives in the module named after it, and is a :class:`FrameDef` of
:class:`Signal` s defined here:

module                  service (CiA 301)                       frames
----------------------  --------------------------------------  -----------------------------------
:mod:`protocol.nmt`     7.2.8.3.1 NMT node control              NMT 0x000
:mod:`protocol.sync`    7.2.5 SYNC                              SYNC 0x080
:mod:`protocol.emcy`    7.2.7 EMCY                              EMCY 0x080 + n
:mod:`protocol.heartbeat`  7.2.8.3.2 NMT error control          HEARTBEAT / boot-up 0x700 + n
:mod:`protocol.sdo`     7.2.4 SDO                               0x600 + n / 0x580 + n
:mod:`protocol.pdo`     7.2.2 PDO, compiled from the mapping    the codecs the master and drives use
:mod:`protocol.pdo_default`  the default mapping as fixed frames  RPDO1 0x200, TPDO1 0x180, TPDO2 0x280
:mod:`protocol.dispatch`  every frame by COB-ID                 ``FRAMES``, ``decode``, ``encode``
:mod:`protocol.echo`    not CANopen: the real-time echo probe   0x7E0 / 0x7E1

Message tuples carry RAW integers; :class:`protocol.scaling.DriveScaling` converts to SI.
Encoders raise :class:`ValueRangeError`; decoders raise only :class:`ProtocolError` subclasses,
whatever the input (:func:`encode_failure` / :func:`decode_failure` say why, on the cold path).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, Final, TypeAlias

from .errors import FrameLengthError, ProtocolError, ValueRangeError
from .scaling import DriveScaling

__all__ = [
    "Function", "Signal", "FrameDef", "Buffer", "NODE_ID_MIN", "NODE_ID_MAX", "NODE_IDS", "MAX_COB_ID",
    "cob_id", "encode_failure", "decode_failure",
]

NODE_ID_MIN: Final = 1
NODE_ID_MAX: Final = 127
MAX_COB_ID: Final = 0x7FF  # 11-bit identifiers only
NODE_IDS: Final = range(NODE_ID_MIN, NODE_ID_MAX + 1)

Buffer: TypeAlias = bytes | bytearray | memoryview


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
            if node not in NODE_IDS:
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


# --------------------------------------------------------------------------
# COB-ID arithmetic
# --------------------------------------------------------------------------

#: What a per-node function's frame is called (0x080 + n is the EMCY of node n).
_PER_NODE_NAME: Final[dict[Function, str]] = {
    Function.SYNC: "EMCY", Function.TPDO1: "TPDO1", Function.RPDO1: "RPDO1",
    Function.TPDO2: "TPDO2", Function.HEARTBEAT: "HEARTBEAT",
}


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
        if node != 0:
            raise ValueRangeError(f"NMT is not per node, got node {node!r}")
        return int(fn)
    if fn is Function.SYNC and node == 0:
        return int(fn)
    if node not in NODE_IDS:
        raise ValueRangeError(f"{_PER_NODE_NAME[fn]}: node {node!r} outside {NODE_ID_MIN}..{NODE_ID_MAX}")
    return int(fn) + node


# --------------------------------------------------------------------------
# Error construction (cold path only)
# --------------------------------------------------------------------------


def encode_failure(defn: FrameDef, values: tuple[Any, ...]) -> ValueRangeError:
    """Why an encoder refused ``values`` (the cold path: the hot path only tries)."""
    node = values[0] if defn.per_node else None
    label = defn.label(node)
    if len(values) != len(defn.fields):
        return ValueRangeError(
            f"{label}: expected {len(defn.fields)} fields {defn.fields}, got {len(values)}"
        )
    if defn.per_node and node not in NODE_IDS:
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


def decode_failure(defn: FrameDef, node: object, data: object) -> ProtocolError:
    """Why a decoder refused ``data`` (the cold path): the frame, the node, expected vs got."""
    label = defn.label(node)
    if defn.per_node and node not in NODE_IDS:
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
