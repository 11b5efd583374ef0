"""NMT node control (CiA 301 7.2.8.3.1): the master's two-byte command on COB-ID 0x000.

frame  COB-ID  bytes  layout
-----  ------  -----  ------------------------------------------
NMT    0x000   2      command u8 (:class:`NmtCommand`), node u8 (0 = all nodes)

:class:`NmtState` is the state a node reports in its heartbeat (:mod:`protocol.heartbeat`).
"""

from __future__ import annotations

import struct
from enum import IntEnum
from typing import Final, NamedTuple

from .frames import NODE_ID_MAX, Buffer, FrameDef, Function, Signal, decode_failure, encode_failure

__all__ = ["NMT_ALL_NODES", "NmtCommand", "NmtState", "NMT_FRAME", "Nmt", "encode_nmt", "decode_nmt"]

NMT_ALL_NODES: Final = 0  # NMT node field 0 addresses every node
_NMT_TARGETS: Final = range(NMT_ALL_NODES, NODE_ID_MAX + 1)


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


class Nmt(NamedTuple):
    command: NmtCommand
    node: int = NMT_ALL_NODES


_new: Final = tuple.__new__  # skips NamedTuple.__new__'s Python-level argument handling
_NMT_PACK: Final = NMT_FRAME.codec.pack
_NMT_UNPACK: Final = NMT_FRAME.codec.unpack
_NMT_COMMAND_OF: Final[dict[int, NmtCommand]] = {int(m): m for m in NmtCommand}


def encode_nmt(msg: Nmt) -> bytes:
    try:
        command, node = msg
        if command in _NMT_COMMAND_OF and node in _NMT_TARGETS:
            return _NMT_PACK(command, node)
    except (struct.error, ValueError, TypeError):
        pass
    raise encode_failure(NMT_FRAME, tuple(msg))


def decode_nmt(data: Buffer) -> Nmt:
    try:
        raw_command, node = _NMT_UNPACK(data)
        command = _NMT_COMMAND_OF.get(raw_command)
        if command is not None and node <= NODE_ID_MAX:
            return _new(Nmt, (command, node))
    except Exception:
        pass
    raise decode_failure(NMT_FRAME, None, data)
