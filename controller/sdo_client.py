"""The master's SDO client: one transfer at a time, as a pure state machine on bus time.

:class:`SdoTransfer` is one upload or download (expedited when the value fits in 4 bytes,
segmented otherwise): ``first()`` gives the initiating request, ``on_response(data)`` the
next request or None once the transfer is complete.  Nothing here sends, waits or reads a
clock; the commissioning step machine (:mod:`controller.commissioning`) owns timeouts and
retries, so lockstep runs stay deterministic and real-time runs never block.

A refusal by the server is :class:`SdoTransferError` with its abort code; a response that
breaks the transfer (wrong toggle, unknown specifier, too many bytes) ends it with an abort
that the client sends (``abort_request``), as CiA 301 asks.  A response that answers another
request -- another object, or another step of a transfer, as a late answer to an attempt the
client gave up on is -- is not this transfer's: ``on_response`` leaves the transfer as it was
and counts it in ``strays`` (SDO has no transaction id, so the object and the step are all a
client can match on; the commissioning step machine waits out such late answers before it
retries).
"""

from __future__ import annotations

from protocol import sdo as ps
from protocol.sdo import SdoAbortCode, abort_meaning

from .adaptive import ControllerError

__all__ = ["SdoTransferError", "SdoTransfer"]


class SdoTransferError(ControllerError):
    """An SDO transfer that failed: aborted by the server, by the client, or timed out."""

    def __init__(self, index: int, sub: int, code: int, by_server: bool) -> None:
        who = "server" if by_server else "client"
        super().__init__(f"0x{index:04X}:{sub}: {who} abort 0x{code:08X} ({abort_meaning(code)})")
        self.index = index
        self.sub = sub
        self.code = code
        self.by_server = by_server


class SdoTransfer:
    """One upload (``data is None``) or download of ``index:sub``."""

    def __init__(self, index: int, sub: int, data: bytes | None = None) -> None:
        self.index = index
        self.sub = sub
        self.data = data
        self.value: bytes | None = None  # the uploaded bytes, once done
        self.done = False
        self.abort_request: bytes | None = None  # what the client must send when it gives up
        self._toggle = 0
        self._buffer = bytearray()
        self._size: int | None = None
        self._offset = 0
        self._segmented = False  # an upload's initiate response has announced segments
        self.size: int | None = None  # the size the server indicated (None: not indicated)
        self.strays = 0  # responses that answered another request, left alone

    @property
    def upload(self) -> bool:
        return self.data is None

    def first(self) -> bytes:
        """The initiating request (also what a retry sends)."""
        self.done = False
        self._toggle, self._buffer, self._size, self._offset = 0, bytearray(), None, 0
        self._segmented = False
        self.abort_request = None
        self.size = None
        if self.data is None:
            return ps.encode_request(ps.InitiateUpload(self.index, self.sub))
        if 0 < len(self.data) <= ps.EXPEDITED_DATA_MAX:
            return ps.encode_request(ps.InitiateDownload(self.index, self.sub, True, len(self.data), self.data))
        return ps.encode_request(ps.InitiateDownload(self.index, self.sub, False, len(self.data), b""))

    def abort(self, code: SdoAbortCode) -> SdoTransferError:
        """Give up with ``code``: the abort frame to send is left in ``abort_request``."""
        self.abort_request = ps.encode_request(ps.Abort(self.index, self.sub, int(code)))
        return SdoTransferError(self.index, self.sub, int(code), by_server=False)

    def on_response(self, raw: bytes | bytearray) -> bytes | None:
        """The next request, or None when the transfer is complete (``done``) or the response
        answered another request (``strays`` counts it); SdoTransferError if it failed."""
        try:
            msg = ps.decode_response(raw)
        except ps.SdoFrameError:
            raise self.abort(SdoAbortCode.COMMAND) from None
        if isinstance(msg, ps.Abort):
            if (msg.index, msg.sub) != (self.index, self.sub):
                return self._stray()  # a refusal of another object: a late answer
            raise SdoTransferError(self.index, self.sub, msg.code, by_server=True)
        if self.upload:
            return self._upload(msg)
        return self._download(msg)

    def _mux_ok(self, msg: ps.UploadResponse | ps.DownloadResponse) -> bool:
        return msg.index == self.index and msg.sub == self.sub

    def _stray(self) -> None:
        """A response that answers another request: counted, the transfer unchanged."""
        self.strays += 1
        return None

    def _upload(self, msg: ps.SdoResponse) -> bytes | None:
        if isinstance(msg, (ps.DownloadResponse, ps.DownloadSegmentResponse)):
            return self._stray()  # the answer to a download: not this upload's
        if isinstance(msg, ps.UploadResponse) and (self._segmented or not self._mux_ok(msg)):
            return self._stray()  # another object's, or this one's initiate answered twice
        if isinstance(msg, ps.UploadResponse):
            self.size = msg.size
            if msg.expedited:
                self.value, self.done = bytes(msg.data), True
                return None
            self._size, self._segmented = msg.size, True
            if msg.size == 0:
                self.value, self.done = b"", True
                return None
            return ps.encode_request(ps.UploadSegment(self._toggle))
        if isinstance(msg, ps.UploadSegmentResponse) and self._segmented:
            if msg.toggle != self._toggle:
                raise self.abort(SdoAbortCode.TOGGLE_BIT)
            self._buffer += msg.data
            self._toggle ^= 1
            if self._size is not None and len(self._buffer) > self._size:
                raise self.abort(SdoAbortCode.LENGTH_TOO_HIGH)
            if msg.last:
                if self._size is not None and len(self._buffer) != self._size:
                    raise self.abort(SdoAbortCode.LENGTH_MISMATCH)
                self.value, self.done = bytes(self._buffer), True
                return None
            return ps.encode_request(ps.UploadSegment(self._toggle))
        if isinstance(msg, ps.UploadSegmentResponse):
            return self._stray()  # a segment before this upload has any: an earlier attempt's
        raise self.abort(SdoAbortCode.COMMAND)

    def _download(self, msg: ps.SdoResponse) -> bytes | None:
        data = self.data
        assert data is not None
        if isinstance(msg, (ps.UploadResponse, ps.UploadSegmentResponse)):
            return self._stray()  # the answer to an upload: not this download's
        if isinstance(msg, ps.DownloadResponse) and not (self._offset == 0 and self._toggle == 0 and self._mux_ok(msg)):
            return self._stray()  # another object's, or this one's initiate answered twice
        if isinstance(msg, ps.DownloadResponse):
            if 0 < len(data) <= ps.EXPEDITED_DATA_MAX:
                self.done = True
                return None
            return self._next_segment()
        if isinstance(msg, ps.DownloadSegmentResponse) and (self._offset > 0 or len(data) == 0):
            if msg.toggle != self._toggle:
                raise self.abort(SdoAbortCode.TOGGLE_BIT)
            self._toggle ^= 1
            if self._offset >= len(data):
                self.done = True
                return None
            return self._next_segment()
        if isinstance(msg, ps.DownloadSegmentResponse):
            return self._stray()  # a segment acknowledged before any was sent: an earlier attempt's
        raise self.abort(SdoAbortCode.COMMAND)

    def _next_segment(self) -> bytes:
        data = self.data
        assert data is not None
        chunk = data[self._offset:self._offset + ps.SEGMENT_DATA_MAX]
        self._offset += len(chunk)
        if not chunk:  # an empty value still needs its one (empty, last) segment
            self._offset = 1
        return ps.encode_request(ps.DownloadSegment(self._toggle, self._offset >= len(data), chunk))
