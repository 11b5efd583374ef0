"""canarm wire protocol: the one definition of every CAN frame on the bus.

Controller and simulated drive import from here and never pack bytes
themselves.  See :mod:`protocol.frames` for the table of frames.
"""

from __future__ import annotations

import importlib
from typing import Any

from . import busload, cia402, errors, frames, scaling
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
from .errors import FrameLengthError, ProtocolError, UnknownFrameError, ValueRangeError
from .frames import (
    FRAME_BY_NAME,
    FRAMES,
    NMT_ALL_NODES,
    NODE_ID_MAX,
    NODE_ID_MIN,
    SYNC_COUNTER_MAX,
    SYNC_COUNTER_MIN,
    VELOCITY_UNIT_RADPS,
    Buffer,
    Emcy,
    Frame,
    FrameDef,
    Function,
    Heartbeat,
    Nmt,
    NmtCommand,
    NmtState,
    Rpdo1,
    Signal,
    Sync,
    Tpdo1,
    Tpdo2,
    classify,
    cob_id,
    decode,
    decode_emcy,
    decode_heartbeat,
    decode_nmt,
    decode_rpdo1,
    decode_sync,
    decode_tpdo1,
    decode_tpdo2,
    encode,
    encode_emcy,
    encode_heartbeat,
    encode_nmt,
    encode_rpdo1,
    encode_sync,
    encode_tpdo1,
    encode_tpdo2,
    lookup,
    next_sync_counter,
)
from .scaling import DriveScaling

__all__ = [
    # modules
    "busload", "cia402", "dbc", "errors", "frames", "scaling",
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
