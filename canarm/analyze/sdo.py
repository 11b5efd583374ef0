"""SDO transfers as a capture shows them: each request and response pair followed, per
node, into one record (index, sub, value, expedited or segmented, abort with its CiA 301
text).  Frames are decoded by `protocol.sdo`; this only follows the conversation."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Final

from protocol.errors import ProtocolError
from protocol.sdo import (Abort, BlockTransfer, DownloadResponse, DownloadSegment, DownloadSegmentResponse,
                          InitiateDownload, InitiateUpload, UploadResponse, UploadSegment, UploadSegmentResponse,
                          abort_meaning, decode_request, decode_response)

__all__ = ["SdoFollower", "KEEP_TRANSFERS"]

KEEP_TRANSFERS: Final = 5000  # records kept in the report (all are counted)


def _value(data: bytes) -> int | None:
    return int.from_bytes(data, "little") if 0 < len(data) <= 8 else None


class SdoFollower:
    """Feed it `request` / `response` frames in capture order; completed transfers go to
    ``transfers`` and their values to ``on_value(bus, node, index, sub, value)``: a download
    sets the value, and an upload shows what the node holds (a master that reads a drive's
    PDO configuration tells the capture its mapping)."""

    def __init__(self, on_value: Callable[[int, int, int, int, int], None]) -> None:
        self.on_value = on_value
        self.open: dict[tuple[int, int], dict[str, Any]] = {}
        self.transfers: list[dict[str, Any]] = []
        self.count = 0
        self.aborts = 0
        self.undecodable = 0
        self.unmatched = 0

    def _finish(self, key: tuple[int, int], t: float, abort: int | None = None) -> None:
        x = self.open.pop(key)
        self.count += 1
        data = bytes(x["data"])
        rec = {"t_s": x["t_s"], "bus": key[0], "node": key[1], "direction": x["direction"],
               "index": f"0x{x['index']:04X}", "sub": x["sub"], "mode": x["mode"],
               "size": len(data) if abort is None else None,
               "value": _value(data) if abort is None else None,
               "hex": data.hex() if abort is None else None,
               "abort": None if abort is None else {"code": f"0x{abort:08X}", "text": abort_meaning(abort)},
               "duration_ms": (t - x["t_s"]) * 1e3}
        if abort is not None:
            self.aborts += 1
        if len(self.transfers) < KEEP_TRANSFERS:
            self.transfers.append(rec)
        if abort is None and x["mode"] != "block":
            v = _value(data)
            if v is not None:
                self.on_value(key[0], key[1], x["index"], x["sub"], v)

    def _start(self, key: tuple[int, int], t: float, direction: str, index: int, sub: int) -> dict[str, Any]:
        if key in self.open:  # a new request before the last one ended: that one never finished
            self.unmatched += 1
        x = self.open[key] = {"t_s": t, "direction": direction, "index": index, "sub": sub, "mode": "expedited",
                              "data": bytearray(), "pending": None}
        return x

    def request(self, t: float, bus: int, node: int, data: bytes) -> None:
        key = (bus, node)
        try:
            m = decode_request(data)
        except ProtocolError:
            self.undecodable += 1
            return
        x = self.open.get(key)
        if isinstance(m, InitiateDownload):
            x = self._start(key, t, "download", m.index, m.sub)
            if m.expedited:
                x["pending"] = bytes(m.data)
            else:
                x["mode"] = "segmented"
        elif isinstance(m, InitiateUpload):
            self._start(key, t, "upload", m.index, m.sub)
        elif isinstance(m, DownloadSegment):
            if x is None:
                self.unmatched += 1
                return
            x["data"] += m.data
            x["last"] = m.last
        elif isinstance(m, UploadSegment):
            if x is None:
                self.unmatched += 1
        elif isinstance(m, Abort):
            if x is None:
                self._start(key, t, "download", m.index, m.sub)
            self._finish(key, t, m.code)
        elif isinstance(m, BlockTransfer):
            x = self._start(key, t, "download" if m.ccs == 6 else "upload", m.index, m.sub)
            x["mode"] = "block"

    def response(self, t: float, bus: int, node: int, data: bytes) -> None:
        key = (bus, node)
        try:
            m = decode_response(data)
        except ProtocolError:
            self.undecodable += 1
            return
        x = self.open.get(key)
        if x is None:
            self.unmatched += 1
            return
        if isinstance(m, Abort):
            self._finish(key, t, m.code)
        elif isinstance(m, DownloadResponse):
            if x["pending"] is not None:  # expedited: done
                x["data"] += x["pending"]
                self._finish(key, t)
        elif isinstance(m, DownloadSegmentResponse):
            if x.get("last"):
                self._finish(key, t)
        elif isinstance(m, UploadResponse):
            if m.expedited:
                x["data"] += m.data
                self._finish(key, t)
            else:
                x["mode"] = "segmented"
        elif isinstance(m, UploadSegmentResponse):
            x["mode"] = "segmented"
            x["data"] += m.data
            if m.last:
                self._finish(key, t)

    def summary(self) -> dict[str, Any]:
        return {"transfers": self.count, "aborts": self.aborts, "undecodable_frames": self.undecodable,
                "unmatched_frames": self.unmatched, "unfinished": len(self.open),
                "kept": len(self.transfers)}
