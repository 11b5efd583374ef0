"""canarm wire protocol: the one definition of every CAN frame on the bus.

Controller and simulated drive import from here and never pack bytes
themselves.  One module per CANopen service (:mod:`protocol.nmt`, :mod:`protocol.sync`,
:mod:`protocol.emcy`, :mod:`protocol.heartbeat`, :mod:`protocol.sdo`, :mod:`protocol.pdo`);
:mod:`protocol.frames` has the shared frame type and the COB-ID arithmetic, and its docstring
the table of the rooms.
"""

from __future__ import annotations

import importlib
from typing import Any

from . import busload, cia402, dispatch, echo, emcy, errors, frames, heartbeat, nmt, pdo_default, scaling, sync
from .busload import bus_load_percent, canarm_traffic, cycle_bits, frame_bits, frame_bytes, load_for_cycle
from .cia402 import (
    MODE_CST,
    Command,
    ControlCommand,
    ErrorCode,
    OperationMode,
    PowerState,
    decode_command,
    state_from_statusword,
    statusword_for,
)
from .dispatch import FRAMES, FRAME_BY_NAME, Frame, classify, decode, encode, lookup
from .emcy import Emcy, decode_emcy, encode_emcy
from .errors import FrameLengthError, ProtocolError, UnknownFrameError, ValueRangeError
from .frames import NODE_ID_MAX, NODE_ID_MIN, Buffer, FrameDef, Function, Signal, cob_id
from .heartbeat import Heartbeat, decode_heartbeat, encode_heartbeat
from .nmt import NMT_ALL_NODES, Nmt, NmtCommand, NmtState, decode_nmt, encode_nmt
from .pdo_default import (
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
from .scaling import VELOCITY_UNIT_RADPS, DriveScaling
from .sync import SYNC_COUNTER_MAX, SYNC_COUNTER_MIN, Sync, decode_sync, encode_sync, next_sync_counter

__all__ = [
    # modules
    "busload", "cia402", "dbc", "dispatch", "echo", "emcy", "errors", "frames", "heartbeat", "nmt",
    "pdo_default", "scaling", "sync",
    # errors
    "ProtocolError", "FrameLengthError", "UnknownFrameError", "ValueRangeError",
    # definition
    "Function", "NmtCommand", "NmtState", "Signal", "FrameDef", "FRAMES", "FRAME_BY_NAME",
    "VELOCITY_UNIT_RADPS", "SYNC_COUNTER_MIN", "SYNC_COUNTER_MAX",
    "NODE_ID_MIN", "NODE_ID_MAX", "NMT_ALL_NODES",
    # messages
    "Sync", "Rpdo1", "Tpdo1", "Tpdo2", "Nmt", "Heartbeat", "Emcy", "Frame", "Buffer",
    # codecs
    "encode_sync", "decode_sync", "encode_rpdo1", "decode_rpdo1",
    "encode_tpdo1", "decode_tpdo1", "encode_tpdo2", "decode_tpdo2",
    "encode_nmt", "decode_nmt", "encode_heartbeat", "decode_heartbeat",
    "encode_emcy", "decode_emcy", "encode", "decode",
    "cob_id", "classify", "lookup", "next_sync_counter",
    # scaling
    "DriveScaling",
    # CiA 402
    "ControlCommand", "Command", "decode_command", "PowerState",
    "statusword_for", "state_from_statusword", "OperationMode", "MODE_CST", "ErrorCode",
    # bus load
    "frame_bits", "frame_bytes", "cycle_bits", "bus_load_percent", "canarm_traffic",
    "load_for_cycle",
    # DBC
    "DBC_PATH", "build_database", "dbc_text", "write_dbc",
]

# The DBC helpers pull in cantools (slow to import, unused in the 1 kHz loop),
# so they load on first use; this also keeps `python -m protocol.dbc` clean.
_LAZY_DBC = frozenset({"dbc", "DBC_PATH", "build_database", "dbc_text", "write_dbc"})


def __getattr__(name: str) -> Any:
    if name in _LAZY_DBC:
        # import_module, not "from . import dbc": that would re-enter here
        dbc = importlib.import_module(f"{__name__}.dbc")
        return dbc if name == "dbc" else getattr(dbc, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
