"""SDO (service data object, CiA 301 7.2.4) frames: pure encode/decode, and the abort-code table.

Every SDO frame has 8 data bytes; byte 0 is the command specifier.  A client sends on
0x600 + n, the server of node n answers on 0x580 + n.

request (client -> server)     byte 0                 bytes 1..3     bytes 4..7
-----------------------------  ---------------------  -------------  ------------------------
initiate download (ccs 1)      001x nnes              index, sub     data (e=1) or size (s=1)
download segment  (ccs 0)      000t nnnc              7 data bytes, c = last segment
initiate upload   (ccs 2)      0100 0000              index, sub     reserved
upload segment    (ccs 3)      011t 0000              reserved
block upload / download        101x xxxx / 110x xxxx  (refused here: abort 0x05040001)
abort             (cs 4)       1000 0000              index, sub     abort code u32

response (server -> client)
-----------------------------  ---------------------  -------------  ------------------------
initiate upload   (scs 2)      010x nnes              index, sub     data (e=1) or size (s=1)
upload segment    (scs 0)      000t nnnc              7 data bytes
initiate download (scs 3)      0110 0000              index, sub     reserved
download segment  (scs 1)      001t 0000              reserved
abort             (cs 4)       1000 0000              index, sub     abort code u32

``n`` counts the bytes of the data field that carry *no* data (expedited: 4 - size; segment:
7 - size); ``t`` is the toggle bit, alternating from 0 with each segment.  Decoders raise only
:class:`SdoFrameError` (a :class:`ProtocolError`), whatever the input.
"""

from __future__ import annotations

import struct
from enum import IntEnum
from typing import Final, NamedTuple, TypeAlias

from .errors import ProtocolError

__all__ = [
    "SDO_TX_BASE", "SDO_RX_BASE", "SDO_FRAME_LENGTH", "SEGMENT_DATA_MAX", "EXPEDITED_DATA_MAX",
    "SdoAbortCode", "ABORT_MEANING", "abort_meaning", "SdoFrameError",
    "InitiateDownload", "DownloadSegment", "InitiateUpload", "UploadSegment", "BlockTransfer",
    "Abort", "UploadResponse", "UploadSegmentResponse", "DownloadResponse",
    "DownloadSegmentResponse", "SdoRequest", "SdoResponse",
    "encode_request", "decode_request", "encode_response", "decode_response",
]

#: Client -> server COB-ID base (the server of node n listens on 0x600 + n).
SDO_RX_BASE: Final = 0x600
#: Server -> client COB-ID base (node n answers on 0x580 + n).
SDO_TX_BASE: Final = 0x580
SDO_FRAME_LENGTH: Final = 8
EXPEDITED_DATA_MAX: Final = 4
SEGMENT_DATA_MAX: Final = 7


class SdoAbortCode(IntEnum):
    """CiA 301 SDO abort codes (table 22)."""

    TOGGLE_BIT = 0x0503_0000
    TIMEOUT = 0x0504_0000
    COMMAND = 0x0504_0001
    BLOCK_SIZE = 0x0504_0002
    SEQUENCE = 0x0504_0003
    CRC = 0x0504_0004
    OUT_OF_MEMORY = 0x0504_0005
    UNSUPPORTED_ACCESS = 0x0601_0000
    WRITE_ONLY = 0x0601_0001
    READ_ONLY = 0x0601_0002
    NO_OBJECT = 0x0602_0000
    NOT_MAPPABLE = 0x0604_0041
    MAP_LENGTH = 0x0604_0042
    PARAMETER_INCOMPATIBLE = 0x0604_0043
    DEVICE_INCOMPATIBLE = 0x0604_0047
    HARDWARE = 0x0606_0000
    LENGTH_MISMATCH = 0x0607_0010
    LENGTH_TOO_HIGH = 0x0607_0012
    LENGTH_TOO_LOW = 0x0607_0013
    NO_SUBINDEX = 0x0609_0011
    VALUE_RANGE = 0x0609_0030
    VALUE_TOO_HIGH = 0x0609_0031
    VALUE_TOO_LOW = 0x0609_0032
    MAX_BELOW_MIN = 0x0609_0036
    RESOURCE = 0x060A_0023
    GENERAL = 0x0800_0000
    CANNOT_STORE = 0x0800_0020
    LOCAL_CONTROL = 0x0800_0021
    DEVICE_STATE = 0x0800_0022
    NO_DICTIONARY = 0x0800_0023
    NO_DATA = 0x0800_0024


#: What each abort code means, in the words of CiA 301.
ABORT_MEANING: Final[dict[int, str]] = {
    SdoAbortCode.TOGGLE_BIT: "toggle bit not alternated",
    SdoAbortCode.TIMEOUT: "SDO protocol timed out",
    SdoAbortCode.COMMAND: "client/server command specifier not valid or unknown",
    SdoAbortCode.BLOCK_SIZE: "invalid block size",
    SdoAbortCode.SEQUENCE: "invalid sequence number",
    SdoAbortCode.CRC: "CRC error",
    SdoAbortCode.OUT_OF_MEMORY: "out of memory",
    SdoAbortCode.UNSUPPORTED_ACCESS: "unsupported access to an object",
    SdoAbortCode.WRITE_ONLY: "attempt to read a write only object",
    SdoAbortCode.READ_ONLY: "attempt to write a read only object",
    SdoAbortCode.NO_OBJECT: "object does not exist in the object dictionary",
    SdoAbortCode.NOT_MAPPABLE: "object cannot be mapped to the PDO",
    SdoAbortCode.MAP_LENGTH: "the number and length of the objects to be mapped would exceed PDO length",
    SdoAbortCode.PARAMETER_INCOMPATIBLE: "general parameter incompatibility",
    SdoAbortCode.DEVICE_INCOMPATIBLE: "general internal incompatibility in the device",
    SdoAbortCode.HARDWARE: "access failed due to a hardware error",
    SdoAbortCode.LENGTH_MISMATCH: "data type does not match, length of service parameter does not match",
    SdoAbortCode.LENGTH_TOO_HIGH: "data type does not match, length of service parameter too high",
    SdoAbortCode.LENGTH_TOO_LOW: "data type does not match, length of service parameter too low",
    SdoAbortCode.NO_SUBINDEX: "sub-index does not exist",
    SdoAbortCode.VALUE_RANGE: "invalid value for parameter (value range exceeded)",
    SdoAbortCode.VALUE_TOO_HIGH: "value of parameter written too high",
    SdoAbortCode.VALUE_TOO_LOW: "value of parameter written too low",
    SdoAbortCode.MAX_BELOW_MIN: "maximum value is less than minimum value",
    SdoAbortCode.RESOURCE: "resource not available: SDO connection",
    SdoAbortCode.GENERAL: "general error",
    SdoAbortCode.CANNOT_STORE: "data cannot be transferred or stored to the application",
    SdoAbortCode.LOCAL_CONTROL: "data cannot be transferred or stored to the application because of local control",
    SdoAbortCode.DEVICE_STATE: "data cannot be transferred or stored to the application because of the present "
                               "device state",
    SdoAbortCode.NO_DICTIONARY: "object dictionary dynamic generation fails or no object dictionary is present",
    SdoAbortCode.NO_DATA: "no data available",
}
if set(ABORT_MEANING) != set(SdoAbortCode):  # the table must name every code
    raise AssertionError("ABORT_MEANING does not cover SdoAbortCode")


def abort_meaning(code: int) -> str:
    """The CiA 301 meaning of an abort code, or 'unknown abort code' for a vendor's own."""
    return ABORT_MEANING.get(code, "unknown abort code")


class SdoFrameError(ProtocolError):
    """An SDO frame that is not one: wrong length or an unknown command specifier."""


# ---------------------------------------------------------------------------- requests

class InitiateDownload(NamedTuple):
    """Write ``index:sub``.  Expedited: ``data`` is the value (``size`` bytes, or 4 if the
    size is not indicated).  Segmented: ``data`` is empty, ``size`` the total (or None)."""

    index: int
    sub: int
    expedited: bool
    size: int | None
    data: bytes


class DownloadSegment(NamedTuple):
    toggle: int
    last: bool
    data: bytes


class InitiateUpload(NamedTuple):
    index: int
    sub: int


class UploadSegment(NamedTuple):
    toggle: int


class BlockTransfer(NamedTuple):
    """A block upload or download request (ccs 5 or 6): recognised, to be refused."""

    ccs: int
    index: int
    sub: int


class Abort(NamedTuple):
    index: int
    sub: int
    code: int


# ---------------------------------------------------------------------------- responses

class UploadResponse(NamedTuple):
    """Initiate-upload response: the value itself (expedited) or the size of what follows."""

    index: int
    sub: int
    expedited: bool
    size: int | None
    data: bytes


class UploadSegmentResponse(NamedTuple):
    toggle: int
    last: bool
    data: bytes


class DownloadResponse(NamedTuple):
    index: int
    sub: int


class DownloadSegmentResponse(NamedTuple):
    toggle: int


SdoRequest: TypeAlias = InitiateDownload | DownloadSegment | InitiateUpload | UploadSegment | BlockTransfer | Abort
SdoResponse: TypeAlias = UploadResponse | UploadSegmentResponse | DownloadResponse | DownloadSegmentResponse | Abort

_MUX: Final = struct.Struct("<BHB")  # command, index, sub
_ABORT: Final = struct.Struct("<BHBI")
_ZERO4: Final = bytes(4)
_ZERO7: Final = bytes(7)


def _check_mux(index: int, sub: int) -> None:
    if not (0 <= index <= 0xFFFF and 0 <= sub <= 0xFF):
        raise SdoFrameError(f"SDO: index 0x{index:X} / sub {sub} outside u16 / u8")


def _initiate(cs: int, index: int, sub: int, expedited: bool, size: int | None, data: bytes) -> bytes:
    _check_mux(index, sub)
    if expedited:
        if not 1 <= len(data) <= EXPEDITED_DATA_MAX:
            raise SdoFrameError(f"SDO 0x{index:04X}:{sub}: expedited data is 1..4 bytes, got {len(data)}")
        if size is not None and size != len(data):
            raise SdoFrameError(f"SDO 0x{index:04X}:{sub}: size {size} but {len(data)} data bytes")
        flags = 0x02 | ((0x01 | (EXPEDITED_DATA_MAX - len(data)) << 2) if size is not None else 0)
        return _MUX.pack(cs << 5 | flags, index, sub) + data + bytes(EXPEDITED_DATA_MAX - len(data))
    if data:
        raise SdoFrameError(f"SDO 0x{index:04X}:{sub}: a segmented initiate carries no data")
    if size is None:
        return _MUX.pack(cs << 5, index, sub) + _ZERO4
    if not 0 <= size <= 0xFFFF_FFFF:
        raise SdoFrameError(f"SDO 0x{index:04X}:{sub}: size {size} outside u32")
    return _MUX.pack(cs << 5 | 0x01, index, sub) + size.to_bytes(4, "little")


def _segment(cs: int, toggle: int, last: bool, data: bytes) -> bytes:
    if toggle not in (0, 1):
        raise SdoFrameError(f"SDO segment: toggle must be 0 or 1, got {toggle!r}")
    if not 0 <= len(data) <= SEGMENT_DATA_MAX:
        raise SdoFrameError(f"SDO segment: 0..7 data bytes, got {len(data)}")
    empty = SEGMENT_DATA_MAX - len(data)
    return bytes((cs << 5 | toggle << 4 | empty << 1 | int(last),)) + bytes(data) + bytes(empty)


def _abort(msg: Abort) -> bytes:
    _check_mux(msg.index, msg.sub)
    if not 0 <= msg.code <= 0xFFFF_FFFF:
        raise SdoFrameError(f"SDO abort: code {msg.code!r} outside u32")
    return _ABORT.pack(0x80, msg.index, msg.sub, msg.code)


def encode_request(msg: SdoRequest) -> bytes:
    """The 8 data bytes of a client request."""
    if isinstance(msg, InitiateDownload):
        return _initiate(1, msg.index, msg.sub, msg.expedited, msg.size, bytes(msg.data))
    if isinstance(msg, DownloadSegment):
        return _segment(0, msg.toggle, msg.last, bytes(msg.data))
    if isinstance(msg, InitiateUpload):
        _check_mux(msg.index, msg.sub)
        return _MUX.pack(0x40, msg.index, msg.sub) + _ZERO4
    if isinstance(msg, UploadSegment):
        return _segment(3, msg.toggle, False, b"")[:1] + _ZERO7
    if isinstance(msg, Abort):
        return _abort(msg)
    if isinstance(msg, BlockTransfer):
        _check_mux(msg.index, msg.sub)
        return _MUX.pack(msg.ccs << 5, msg.index, msg.sub) + _ZERO4
    raise SdoFrameError(f"not an SDO request: {type(msg).__name__}")


def encode_response(msg: SdoResponse) -> bytes:
    """The 8 data bytes of a server response."""
    if isinstance(msg, UploadResponse):
        return _initiate(2, msg.index, msg.sub, msg.expedited, msg.size, bytes(msg.data))
    if isinstance(msg, UploadSegmentResponse):
        return _segment(0, msg.toggle, msg.last, bytes(msg.data))
    if isinstance(msg, DownloadResponse):
        _check_mux(msg.index, msg.sub)
        return _MUX.pack(0x60, msg.index, msg.sub) + _ZERO4
    if isinstance(msg, DownloadSegmentResponse):
        return _segment(1, msg.toggle, False, b"")[:1] + _ZERO7
    if isinstance(msg, Abort):
        return _abort(msg)
    raise SdoFrameError(f"not an SDO response: {type(msg).__name__}")


def _bytes8(data: object, who: str) -> bytes:
    try:
        raw = bytes(data)  # type: ignore[call-overload]
    except (TypeError, ValueError):
        raise SdoFrameError(f"SDO {who}: expected bytes-like data, got {type(data).__name__}") from None
    if len(raw) != SDO_FRAME_LENGTH:
        raise SdoFrameError(f"SDO {who}: expected 8 data bytes, got {len(raw)}")
    return raw


def _decode_initiate(raw: bytes, cls: type[InitiateDownload] | type[UploadResponse]) -> InitiateDownload | UploadResponse:
    cmd, index, sub = _MUX.unpack_from(raw)
    expedited, sized = bool(cmd & 0x02), bool(cmd & 0x01)
    if expedited:
        n = EXPEDITED_DATA_MAX - ((cmd >> 2) & 0x03) if sized else EXPEDITED_DATA_MAX
        return cls(index, sub, True, n if sized else None, raw[4:4 + n])
    size = int.from_bytes(raw[4:8], "little") if sized else None
    return cls(index, sub, False, size, b"")


def _decode_segment(raw: bytes) -> tuple[int, bool, bytes]:
    cmd = raw[0]
    return (cmd >> 4) & 1, bool(cmd & 1), raw[1:1 + SEGMENT_DATA_MAX - ((cmd >> 1) & 0x07)]


def decode_request(data: object) -> SdoRequest:
    """A client request from its 8 data bytes; SdoFrameError if it is none."""
    raw = _bytes8(data, "request")
    ccs = raw[0] >> 5
    if ccs == 1:
        return _decode_initiate(raw, InitiateDownload)  # type: ignore[return-value]
    if ccs == 0:
        return DownloadSegment(*_decode_segment(raw))
    if ccs == 2:
        _, index, sub = _MUX.unpack_from(raw)
        return InitiateUpload(index, sub)
    if ccs == 3:
        return UploadSegment((raw[0] >> 4) & 1)
    if ccs == 4:
        _, index, sub, code = _ABORT.unpack(raw)
        return Abort(index, sub, code)
    if ccs in (5, 6):
        _, index, sub = _MUX.unpack_from(raw)
        return BlockTransfer(ccs, index, sub)
    raise SdoFrameError(f"SDO request: unknown client command specifier {ccs} (byte 0 = 0x{raw[0]:02X})")


def decode_response(data: object) -> SdoResponse:
    """A server response from its 8 data bytes; SdoFrameError if it is none."""
    raw = _bytes8(data, "response")
    scs = raw[0] >> 5
    if scs == 2:
        return _decode_initiate(raw, UploadResponse)  # type: ignore[return-value]
    if scs == 0:
        return UploadSegmentResponse(*_decode_segment(raw))
    if scs == 3:
        _, index, sub = _MUX.unpack_from(raw)
        return DownloadResponse(index, sub)
    if scs == 1:
        return DownloadSegmentResponse((raw[0] >> 4) & 1)
    if scs == 4:
        _, index, sub, code = _ABORT.unpack(raw)
        return Abort(index, sub, code)
    raise SdoFrameError(f"SDO response: unknown server command specifier {scs} (byte 0 = 0x{raw[0]:02X})")
