"""SYNC (CiA 301 7.2.5): the master's cycle start, with the counter of 0x1019.

frame  COB-ID  bytes  layout
-----  ------  -----  ------------------------------------------
SYNC   0x080   1      counter u8, 1..240 wrapping 240 -> 1

0x080 + n (n = 1..127) is not SYNC but the EMCY of node n (:mod:`protocol.emcy`).
"""

from __future__ import annotations

import struct
from typing import Final, NamedTuple

from .errors import ValueRangeError
from .frames import Buffer, FrameDef, Function, Signal, decode_failure, encode_failure

__all__ = ["SYNC_COUNTER_MIN", "SYNC_COUNTER_MAX", "SYNC_FRAME", "Sync", "next_sync_counter", "encode_sync",
           "decode_sync"]

SYNC_COUNTER_MIN: Final = 1
SYNC_COUNTER_MAX: Final = 240  # CiA 301 0x1019 upper limit
_SYNC_COUNTERS: Final = range(SYNC_COUNTER_MIN, SYNC_COUNTER_MAX + 1)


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


class Sync(NamedTuple):
    counter: int


_new: Final = tuple.__new__  # skips NamedTuple.__new__'s Python-level argument handling
_SYNC_PACK: Final = SYNC_FRAME.codec.pack
_SYNC_UNPACK: Final = SYNC_FRAME.codec.unpack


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
    raise encode_failure(SYNC_FRAME, (counter,))


def decode_sync(data: Buffer) -> Sync:
    try:
        (counter,) = _SYNC_UNPACK(data)
        if counter in _SYNC_COUNTERS:
            return _new(Sync, (counter,))
    except Exception:
        pass
    raise decode_failure(SYNC_FRAME, None, data)
