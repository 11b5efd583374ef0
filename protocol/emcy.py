"""EMCY (CiA 301 7.2.7): a drive's emergency message, an error or its reset.

frame  COB-ID    bytes  layout
-----  --------  -----  ------------------------------------------------------------
EMCY   0x080+n   8      error code u16 (CiA 301 / 402), error register u8 (0x1001),
                        5 manufacturer-specific bytes

EMCY shares function code 0001b with SYNC: 0x080 itself is SYNC (:mod:`protocol.sync`).
"""

from __future__ import annotations

import struct
from typing import Final, NamedTuple

from .cia402 import ErrorCode
from .frames import NODE_IDS, Buffer, FrameDef, Function, Signal, decode_failure, encode_failure

__all__ = ["EMCY_FRAME", "Emcy", "encode_emcy", "decode_emcy"]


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


class Emcy(NamedTuple):
    node: int
    error_code: int
    error_register: int
    manufacturer: bytes = bytes(5)


_new: Final = tuple.__new__  # skips NamedTuple.__new__'s Python-level argument handling
_EMCY_PACK: Final = EMCY_FRAME.codec.pack
_EMCY_UNPACK: Final = EMCY_FRAME.codec.unpack


def encode_emcy(msg: Emcy) -> bytes:
    try:
        node, error_code, error_register, manufacturer = msg
        # '5s' would silently pad or truncate, so the length is checked here
        if node in NODE_IDS and len(manufacturer) == 5:
            return _EMCY_PACK(error_code, error_register, manufacturer)
    except (struct.error, ValueError, TypeError):
        pass
    raise encode_failure(EMCY_FRAME, tuple(msg))


def decode_emcy(node: int, data: Buffer) -> Emcy:
    try:
        if node in NODE_IDS:
            code, register, manufacturer = _EMCY_UNPACK(data)
            return _new(Emcy, (node, code, register, manufacturer))
    except Exception:
        pass
    raise decode_failure(EMCY_FRAME, node, data)
