"""Every frame of canarm's wire, by COB-ID: the table (:data:`FRAMES`), and decoding or
encoding any frame by its id or its message tuple.

For tools and tests that meet frames of every service (a capture, a round trip on vcan); the
cyclic paths call each service's own codec (:mod:`protocol.sync`, :mod:`protocol.nmt`, ...)
and :mod:`protocol.pdo`'s compiled ones.
"""

from __future__ import annotations

from functools import partial
from typing import Any, Callable, Final, TypeAlias

from .emcy import EMCY_FRAME, Emcy, decode_emcy, encode_emcy
from .errors import UnknownFrameError
from .frames import MAX_COB_ID, NODE_IDS, NODE_ID_MAX, NODE_ID_MIN, Buffer, FrameDef, Function
from .heartbeat import HEARTBEAT_FRAME, Heartbeat, decode_heartbeat, encode_heartbeat
from .nmt import NMT_FRAME, Nmt, decode_nmt, encode_nmt
from .pdo_default import (
    RPDO1_FRAME,
    TPDO1_FRAME,
    TPDO2_FRAME,
    Rpdo1,
    Tpdo1,
    Tpdo2,
    decode_rpdo1,
    decode_tpdo1,
    decode_tpdo2,
    encode_rpdo1,
    encode_tpdo1,
    encode_tpdo2,
)
from .sync import SYNC_FRAME, Sync, decode_sync, encode_sync

__all__ = ["FRAMES", "FRAME_BY_NAME", "Frame", "lookup", "classify", "decode", "encode"]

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

Frame: TypeAlias = Sync | Rpdo1 | Tpdo1 | Tpdo2 | Nmt | Heartbeat | Emcy

_TUPLE_OF: Final[dict[str, type[tuple[Any, ...]]]] = {
    "NMT": Nmt, "SYNC": Sync, "EMCY": Emcy, "TPDO1": Tpdo1,
    "RPDO1": Rpdo1, "TPDO2": Tpdo2, "HEARTBEAT": Heartbeat,
}
for _f in FRAMES:  # the tuples must mirror the definition exactly
    if _TUPLE_OF[_f.name]._fields != _f.fields:  # type: ignore[attr-defined]
        raise AssertionError(f"{_f.name}: tuple fields differ from signal names")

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
        for _n in NODE_IDS:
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


