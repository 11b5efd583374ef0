"""NMT error control (CiA 301 7.2.8.3.2): the heartbeat and boot-up message of a node.

frame      COB-ID    bytes  layout
---------  --------  -----  ------------------------------------------
HEARTBEAT  0x700+n   1      NMT state u8 (:class:`protocol.nmt.NmtState`; 0x00 = boot-up)

canarm does not use node guarding (the RTR form of error control); heartbeat only.
"""

from __future__ import annotations

import struct
from typing import Final, NamedTuple

from .frames import NODE_IDS, Buffer, FrameDef, Function, Signal, decode_failure, encode_failure
from .nmt import NmtState

__all__ = ["HEARTBEAT_FRAME", "Heartbeat", "encode_heartbeat", "decode_heartbeat"]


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


class Heartbeat(NamedTuple):
    node: int
    state: NmtState


_new: Final = tuple.__new__  # skips NamedTuple.__new__'s Python-level argument handling
_HEARTBEAT_PACK: Final = HEARTBEAT_FRAME.codec.pack
_HEARTBEAT_UNPACK: Final = HEARTBEAT_FRAME.codec.unpack
_NMT_STATE_OF: Final[dict[int, NmtState]] = {int(m): m for m in NmtState}


def encode_heartbeat(msg: Heartbeat) -> bytes:
    try:
        node, state = msg
        if node in NODE_IDS and state in _NMT_STATE_OF:
            return _HEARTBEAT_PACK(state)
    except (struct.error, ValueError, TypeError):
        pass
    raise encode_failure(HEARTBEAT_FRAME, tuple(msg))


def decode_heartbeat(node: int, data: Buffer) -> Heartbeat:
    try:
        if node in NODE_IDS:
            state = _NMT_STATE_OF.get(_HEARTBEAT_UNPACK(data)[0])
            if state is not None:
                return _new(Heartbeat, (node, state))
    except Exception:
        pass
    raise decode_failure(HEARTBEAT_FRAME, node, data)
