"""Capture files as a stream of frame chunks (numpy arrays), with bad lines counted.

candump ``-L`` text (which canarm's own bus.log is) is the common case, and python-can's
`can.LogReader` builds a `can.Message` per frame through a regular expression: 4.5 µs a
frame just to read (benchmarks/analyze_throughput.py measures it on the same file), nearly
half the 10 s budget for a million frames before any statistics.  The text parser here
splits each line once and collects plain lists that become arrays per chunk; the whole
analysis, reading included, is about 2 µs a frame.  Every other format (.asc, .blf, .trc, .csv, .mf4, gzip of any)
goes through `can.LogReader` itself: those formats have many dialects, python-can knows them.

A garbled line is counted with its line number and skipped; a file that ends mid-stream
(truncated gzip, a BLF cut short) stops the reading where it broke and is reported, and
what came before is analysed.
"""

from __future__ import annotations

import gzip
import io
import struct
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Final, NamedTuple

import numpy as np

from ..usage import UsageError

__all__ = ["Chunk", "Problems", "open_capture", "CHUNK_FRAMES", "FORMATS"]

CHUNK_FRAMES: Final = 200_000
#: What `can.LogReader` reads, by suffix (before a .gz).
FORMATS: Final = (".asc", ".blf", ".csv", ".log", ".trc", ".mf4", ".db")
_KEEP_BAD: Final = 20  # bad lines kept verbatim (all are counted)
# flags of a frame
ERROR: Final = 1
EXTENDED: Final = 2
REMOTE: Final = 4
FD: Final = 8
_CAN_ERR_FLAG: Final = 0x2000_0000
_CAN_EFF_FLAG: Final = 0x8000_0000


class Chunk(NamedTuple):
    """Frames in capture order: time (s, float64, from the capture's first frame), bus index,
    arbitration id, data length, flags (`ERROR` | `EXTENDED` | `REMOTE` | `FD`) and the first
    8 data bytes (zero padded; FD bytes beyond 8 are counted in ``dlc`` but not kept)."""

    t: np.ndarray
    bus: np.ndarray
    cob: np.ndarray
    dlc: np.ndarray
    flags: np.ndarray
    data: np.ndarray  # (n, 8) uint8


@dataclass
class Problems:
    """What could not be read: garbled lines (counted, the first few kept) and where the
    reading stopped early."""

    bad_lines: int = 0
    examples: list[tuple[int, str]] = field(default_factory=list)
    stopped: str | None = None

    def bad(self, line_no: int, text: str) -> None:
        self.bad_lines += 1
        if len(self.examples) < _KEEP_BAD:
            self.examples.append((line_no, text.rstrip("\n")[:120]))

    def as_dict(self) -> dict[str, Any]:
        return {"bad_lines": self.bad_lines,
                "examples": [{"line": n, "text": t} for n, t in self.examples],
                "stopped": self.stopped}


class _Builder:
    """Per-chunk lists, turned into arrays by `take`."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.bus: list[int] = []
        self.cob: list[int] = []
        self.dlc: list[int] = []
        self.flags: list[int] = []
        self.data = bytearray()

    def __len__(self) -> int:
        return len(self.t)

    def add(self, t: float, bus: int, cob: int, payload: bytes, flags: int, dlc: int | None = None) -> None:
        self.t.append(t)
        self.bus.append(bus)
        self.cob.append(cob)
        n = len(payload)
        self.dlc.append(n if dlc is None else dlc)
        self.flags.append(flags)
        self.data += payload[:8] if n >= 8 else payload + bytes(8 - n)

    def take(self, t0: float, resolution_s: float | None) -> Chunk:
        t = np.asarray(self.t, dtype=np.float64) - t0
        if resolution_s:  # the text's own resolution: undo float parsing error of epoch times
            t = np.rint(t / resolution_s) * resolution_s
        c = Chunk(t, np.asarray(self.bus, dtype=np.int16), np.asarray(self.cob, dtype=np.int64),
                  np.asarray(self.dlc, dtype=np.int16), np.asarray(self.flags, dtype=np.uint8),
                  np.frombuffer(bytes(self.data), dtype=np.uint8).reshape(-1, 8))
        self.__init__()  # type: ignore[misc]
        return c


class Capture:
    """One capture file, read once as a stream of `Chunk`s (`chunks`).  ``buses`` names the
    interfaces in order of first appearance; ``problems`` fills in as it is read."""

    def __init__(self, path: Path, chunk_frames: int = CHUNK_FRAMES, progress: bool = False,
                 label: str = "canarm analyze") -> None:
        self.path = path
        self.label = label  # the command named on the progress lines
        self.chunk_frames = chunk_frames
        self.buses: list[str] = []
        self._bus_index: dict[str, int] = {}
        self.problems = Problems()
        self.frames = 0
        self.size = path.stat().st_size
        self.kind = _sniff(path)
        self.t0: float | None = None
        self.progress = progress
        self._last_progress = time.monotonic()

    def _bus(self, name: str) -> int:
        i = self._bus_index.get(name)
        if i is None:
            i = self._bus_index[name] = len(self.buses)
            self.buses.append(name)
        return i

    def _report_progress(self, pos: int) -> None:
        if not self.progress:
            return
        now = time.monotonic()
        if now - self._last_progress >= 1.0:
            self._last_progress = now
            pct = f"{100.0 * pos / self.size:.0f} %" if self.size and pos >= 0 else "?"
            print(f"{self.label}: {self.path.name}: {self.frames:,} frames read ({pct})",
                  file=sys.stderr, flush=True)

    def chunks(self) -> Iterator[Chunk]:
        if self.kind == "candump":
            yield from self._candump()
        else:
            yield from self._logreader()

    # ------------------------------------------------------------------ candump -L text
    def _candump(self) -> Iterator[Chunk]:
        b = _Builder()
        resolution: float | None = None
        fh = _open_text(self.path)
        raw = fh.buffer if hasattr(fh, "buffer") else None
        bus_of = self._bus_index
        bad = self.problems.bad
        add_t, add_bus, add_cob, add_dlc, add_flags = b.t.append, b.bus.append, b.cob.append, b.dlc.append, b.flags.append
        data = b.data
        pad = [bytes(8 - n) for n in range(9)]
        line_no = 0
        try:
            for line_no, line in enumerate(fh, 1):
                parts = line.split()
                try:
                    stamp, chan, frame = parts[0], parts[1], parts[2]
                    if stamp[0] != "(" or stamp[-1] != ")" or len(parts) > 4:
                        raise ValueError
                    t = float(stamp[1:-1])
                    ident, sep, payload = frame.partition("#")
                    if not sep:
                        raise ValueError
                    if len(ident) == 3 and payload[:1] not in ("R", "r", "#"):
                        cob = int(ident, 16)
                        body = bytes.fromhex(payload)
                        n = len(body)
                        if n > 8:
                            raise ValueError
                        bus = bus_of.get(chan)
                        if bus is None:
                            bus = self._bus(chan)
                        add_t(t)
                        add_bus(bus)
                        add_cob(cob)
                        add_dlc(n)
                        add_flags(0)
                        data += body + pad[n]
                    else:
                        self._rare(b, t, chan, ident, payload)
                except (ValueError, IndexError):
                    if line.strip():
                        bad(line_no, line)
                    continue
                if resolution is None:
                    whole, dot, frac = stamp[1:-1].partition(".")
                    resolution = 10.0 ** -len(frac) if dot and frac.isdigit() else 0.0
                    self.t0 = t
                if len(b.t) >= self.chunk_frames:
                    self.frames += len(b)
                    self._report_progress(raw.tell() if raw is not None and hasattr(raw, "tell") else -1)
                    yield b.take(self.t0, resolution)
                    add_t, add_bus, add_cob, add_dlc, add_flags = b.t.append, b.bus.append, b.cob.append, b.dlc.append, b.flags.append
                    data = b.data
        except (EOFError, OSError, UnicodeDecodeError) as exc:  # truncated gzip, unreadable bytes
            self.problems.stopped = f"line {line_no + 1}: {type(exc).__name__}: {exc}"
        finally:
            fh.close()
        if len(b):
            self.frames += len(b)
            yield b.take(self.t0 or 0.0, resolution)

    def _rare(self, b: _Builder, t: float, chan: str, ident: str, payload: str) -> None:
        """Extended ids, error frames, remote frames and CAN FD, as python-can writes them."""
        value = int(ident, 16)
        flags = 0
        if len(ident) == 8:
            if value & _CAN_ERR_FLAG:
                flags |= ERROR
                value &= 0x1FFF_FFFF & ~_CAN_ERR_FLAG
            else:
                flags |= EXTENDED
                value &= 0x1FFF_FFFF
        elif len(ident) != 3:
            raise ValueError
        dlc = None
        if payload[:1] in ("R", "r"):
            flags |= REMOTE
            body = b""
            dlc = int(payload[1:], 16) if len(payload) > 1 else 0
        elif payload[:1] == "#":  # CAN FD: "##<flags><data>"
            flags |= FD
            body = bytes.fromhex(payload[2:])
            if len(body) > 64:
                raise ValueError
        else:
            body = bytes.fromhex(payload)
            if len(body) > 8:
                raise ValueError
        b.add(t, self._bus(chan), value, body, flags, dlc)

    # ------------------------------------------------------------------ python-can readers
    def _logreader(self) -> Iterator[Chunk]:
        import can

        b = _Builder()
        errors: tuple[type[BaseException], ...] = (ValueError, IndexError, KeyError, struct.error, EOFError,
                                                   OSError, UnicodeDecodeError)
        blf = getattr(can.io.blf, "BLFParseError", None)
        if blf is not None:
            errors += (blf,)
        try:
            reader = can.LogReader(str(self.path))
        except errors as exc:
            raise UsageError(f"{self.path}: cannot be read as {self.kind}: {exc}") from None
        n = 0
        it = iter(reader)
        try:
            while True:
                try:
                    msg = next(it)
                except StopIteration:
                    break
                except errors as exc:
                    self.problems.stopped = f"frame {n + 1}: {type(exc).__name__}: {exc}"
                    break
                n += 1
                flags = (ERROR if msg.is_error_frame else 0) | (EXTENDED if msg.is_extended_id else 0) \
                    | (REMOTE if msg.is_remote_frame else 0) | (FD if msg.is_fd else 0)
                ch = msg.channel
                name = str(ch) if ch is not None else "can0"
                if self.t0 is None:
                    self.t0 = float(msg.timestamp)
                b.add(float(msg.timestamp), self._bus(name), int(msg.arbitration_id), bytes(msg.data), flags,
                      msg.dlc if msg.is_remote_frame else len(msg.data))
                if len(b) >= self.chunk_frames:
                    self.frames += len(b)
                    self._report_progress(-1)
                    yield b.take(self.t0, None)
        finally:
            stop = getattr(reader, "stop", None)
            if stop is not None:
                stop()
        if len(b):
            self.frames += len(b)
            yield b.take(self.t0 or 0.0, None)


def _opener(path: Path) -> Any:
    with open(path, "rb") as fh:
        magic = fh.read(2)
    return gzip.open if magic == b"\x1f\x8b" else open


def _open_text(path: Path) -> IO[str]:
    opener = _opener(path)
    return io.TextIOWrapper(opener(path, "rb"), encoding="utf-8", errors="strict", newline=None)


def _sniff(path: Path) -> str:
    """"candump" for candump -L text (by its first line, whatever the name), else the
    python-can format by suffix; an unknown one is a usage error."""
    try:
        fh = _open_text(path)
        try:
            first = ""
            for _ in range(50):
                first = fh.readline()
                if not first or first.strip():
                    break
        finally:
            fh.close()
    except UnicodeDecodeError:
        first = ""
    except (EOFError, OSError) as exc:
        raise UsageError(f"{path}: cannot read: {exc}") from None
    if first.lstrip().startswith("("):
        return "candump"
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes and suffixes[-1] == ".gz":
        suffixes.pop()
    suffix = suffixes[-1] if suffixes else ""
    if suffix in FORMATS and suffix != ".log":
        return suffix[1:]
    if not first and path.stat().st_size == 0:
        return "candump"  # empty: nothing to read either way
    raise UsageError(f"{path}: unknown capture format (not candump -L text; suffix {suffix or 'none'!r}); "
                     f"canarm analyze reads candump -L .log, .asc, .blf, .trc, .csv, .mf4 and their .gz")


def open_capture(path: str | Path, progress: bool = False, chunk_frames: int = CHUNK_FRAMES,
                 label: str = "canarm analyze") -> Capture:
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"{p}: no such capture file")
    return Capture(p, chunk_frames, progress, label)
