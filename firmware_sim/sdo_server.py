"""The drive's SDO server: request bytes and bus time in, response bytes (or None) out.

Pure and synchronous, so it runs inside the drive's receive path without blocking the
cyclic exchange: one request gives at most one response.  The protocol follows CiA 301 and
CANopenNode ``301/CO_SDOserver.c``:

- expedited (<= 4 bytes) and segmented upload and download, with the toggle bit checked
  on every segment (0x05030000);
- block upload and download are refused with 0x05040001 (as python-canopen's LocalNode
  refuses block download), as is any unknown command specifier, and a segment request
  outside a segmented transfer;
- a segmented transfer idle for longer than ``timeout_s`` on bus time is aborted with
  0x05040000 (:meth:`SdoServer.check_timeout`, called from the drive's clock);
- an abort from the client ends the transfer without a response;
- frames whose length is not 8 are ignored, as CANopenNode ignores them (``CO_SDO_receive``
  accepts DLC 8 only); nothing a client sends raises out of :meth:`SdoServer.handle`.

What may be read or written, and with which abort a request is refused, is decided by
:class:`firmware_sim.objects.DriveObjects`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from protocol import sdo as ps
from protocol.sdo import SdoAbortCode

from .objects import DriveObjects, SdoAbort

__all__ = ["SdoServer", "DEFAULT_SDO_TIMEOUT_S"]

#: CANopenNode's default server timeout (``SDO_SRV_TIMEOUT_TIME`` 1000 ms).
DEFAULT_SDO_TIMEOUT_S: Final = 1.0


@dataclass
class _Transfer:
    upload: bool
    index: int
    sub: int
    toggle: int
    last_s: float
    data: bytearray
    size: int | None = None  # download: the size the client indicated
    offset: int = 0  # upload: bytes already sent


class SdoServer:
    """One SDO server channel (0x600 + n in, 0x580 + n out) of a drive."""

    def __init__(self, objects: DriveObjects, timeout_s: float = DEFAULT_SDO_TIMEOUT_S) -> None:
        self.objects = objects
        self.timeout_s = timeout_s
        self._transfer: _Transfer | None = None
        self.requests = 0
        self.aborts_sent = 0

    @property
    def busy(self) -> bool:
        """A segmented transfer is in progress."""
        return self._transfer is not None

    def reset(self) -> None:
        """Drop the transfer in progress without an answer (NMT stopped: CANopenNode's
        ``CO_SDOserver_process`` resets its state machine outside pre-operational and
        operational, and sends nothing)."""
        self._transfer = None

    def _abort(self, index: int, sub: int, code: SdoAbortCode) -> bytes:
        self._transfer = None
        self.aborts_sent += 1
        return ps.encode_response(ps.Abort(index & 0xFFFF, sub & 0xFF, int(code)))

    def handle(self, data: bytes | bytearray | memoryview, t_s: float) -> bytes | None:
        """The response to one request received at bus time ``t_s`` (None: no response)."""
        self.requests += 1
        if len(data) != ps.SDO_FRAME_LENGTH:
            return None
        raw = bytes(data)
        try:
            req = ps.decode_request(raw)
        except ps.SdoFrameError:  # unknown command specifier
            index, sub = int.from_bytes(raw[1:3], "little"), raw[3]
            if self._transfer is not None:
                index, sub = self._transfer.index, self._transfer.sub
            return self._abort(index, sub, SdoAbortCode.COMMAND)
        try:
            return self._dispatch(req, t_s)
        except SdoAbort as exc:
            return self._abort(exc.index, exc.sub, exc.code)

    def check_timeout(self, t_s: float) -> bytes | None:
        """Abort 0x05040000 if the transfer in progress has waited longer than ``timeout_s``."""
        tr = self._transfer
        if tr is not None and t_s - tr.last_s > self.timeout_s:
            return self._abort(tr.index, tr.sub, SdoAbortCode.TIMEOUT)
        return None

    # ------------------------------------------------------------------ the protocol
    def _dispatch(self, req: ps.SdoRequest, t_s: float) -> bytes | None:
        tr = self._transfer
        if isinstance(req, ps.Abort):
            self._transfer = None  # the client gave up: no response (CiA 301)
            return None
        if isinstance(req, ps.BlockTransfer):
            return self._abort(req.index, req.sub, SdoAbortCode.COMMAND)
        if isinstance(req, ps.InitiateUpload):
            self._transfer = None  # a new initiate replaces whatever was going on
            return self._initiate_upload(req, t_s)
        if isinstance(req, ps.InitiateDownload):
            self._transfer = None
            return self._initiate_download(req, t_s)
        # a segment: only inside a segmented transfer of the same direction
        if tr is None or tr.upload != isinstance(req, ps.UploadSegment):
            index, sub = (tr.index, tr.sub) if tr is not None else (0, 0)
            return self._abort(index, sub, SdoAbortCode.COMMAND)
        if req.toggle != tr.toggle:
            return self._abort(tr.index, tr.sub, SdoAbortCode.TOGGLE_BIT)
        tr.last_s = t_s
        if isinstance(req, ps.UploadSegment):
            return self._upload_segment(tr)
        return self._download_segment(tr, req)

    def _initiate_upload(self, req: ps.InitiateUpload, t_s: float) -> bytes:
        value = self.objects.read(req.index, req.sub)
        if 0 < len(value) <= ps.EXPEDITED_DATA_MAX:
            return ps.encode_response(ps.UploadResponse(req.index, req.sub, True, len(value), value))
        self._transfer = _Transfer(True, req.index, req.sub, 0, t_s, bytearray(value))
        return ps.encode_response(ps.UploadResponse(req.index, req.sub, False, len(value), b""))

    def _upload_segment(self, tr: _Transfer) -> bytes:
        chunk = bytes(tr.data[tr.offset:tr.offset + ps.SEGMENT_DATA_MAX])
        tr.offset += len(chunk)
        last = tr.offset >= len(tr.data)
        response = ps.encode_response(ps.UploadSegmentResponse(tr.toggle, last, chunk))
        tr.toggle ^= 1
        if last:
            self._transfer = None
        return response

    def _initiate_download(self, req: ps.InitiateDownload, t_s: float) -> bytes:
        index, sub = req.index, req.sub
        if req.expedited:
            var = self.objects.check_download(index, sub, req.size)
            data = req.data
            if req.size is None:  # size not indicated: the object's own size, if it fits
                size = self.objects.size(var)
                if size is None or size > ps.EXPEDITED_DATA_MAX:
                    raise SdoAbort(SdoAbortCode.LENGTH_MISMATCH, index, sub, "expedited download without a size")
                data = data[:size]
            self.objects.write(index, sub, data)
            return ps.encode_response(ps.DownloadResponse(index, sub))
        self.objects.check_download(index, sub, req.size)
        self._transfer = _Transfer(False, index, sub, 0, t_s, bytearray(), size=req.size)
        return ps.encode_response(ps.DownloadResponse(index, sub))

    def _download_segment(self, tr: _Transfer, req: ps.DownloadSegment) -> bytes:
        tr.data += req.data
        var = self.objects.variable(tr.index, tr.sub)
        limit = self.objects.size(var)
        if (limit is not None and len(tr.data) > limit) or (tr.size is not None and len(tr.data) > tr.size):
            raise SdoAbort(SdoAbortCode.LENGTH_TOO_HIGH, tr.index, tr.sub, f"{len(tr.data)} bytes so far")
        response = ps.encode_response(ps.DownloadSegmentResponse(tr.toggle))
        tr.toggle ^= 1
        if req.last:
            if tr.size is not None and len(tr.data) != tr.size:
                raise SdoAbort(SdoAbortCode.LENGTH_MISMATCH, tr.index, tr.sub,
                               f"{len(tr.data)} bytes, {tr.size} indicated")
            self._transfer = None
            self.objects.write(tr.index, tr.sub, bytes(tr.data))
        return response
