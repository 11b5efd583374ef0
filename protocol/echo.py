"""The echo probe (not CANopen): the real-time report's raw round-trip floor.

``canarm sim`` answers a frame on :data:`ECHO_REQUEST_ID` at once on :data:`ECHO_REPLY_ID` with
the same data.
"""

from __future__ import annotations

from typing import Final

from .errors import FrameLengthError
from .frames import Buffer

__all__ = ["ECHO_REQUEST_ID", "ECHO_REPLY_ID", "encode_echo", "echo_sequence"]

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
