"""Typed protocol errors.

Everything the codecs raise derives from :class:`ProtocolError`, which is a
``ValueError`` so generic callers still catch it.  A receive loop can therefore
``except ProtocolError`` around ``decode`` and be sure nothing else escapes for
malformed traffic.  Messages always name the frame, the node (for per-node
frames), what was expected and what was got.
"""

from __future__ import annotations

__all__ = [
    "ProtocolError",
    "FrameLengthError",
    "UnknownFrameError",
    "ValueRangeError",
]


class ProtocolError(ValueError):
    """Root of every error raised by the ``protocol`` package."""


class FrameLengthError(ProtocolError):
    """A frame's data field does not have the length its definition fixes."""


class UnknownFrameError(ProtocolError):
    """A COB-ID that is not part of the canarm protocol."""


class ValueRangeError(ProtocolError):
    """A field value outside its wire type, its allowed range or its enum."""
