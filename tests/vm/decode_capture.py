"""Decode a candump -L capture with the project DBC, through cantools' own command line.

    python tests/vm/decode_capture.py CAPTURE [--dbc protocol/canarm.dbc] [--out DECODED]

Runs ``python -m cantools decode --single-line DBC < CAPTURE``, writes its output to DECODED
(default CAPTURE with the suffix ``.decoded``), prints for each interface of the capture
(candump -L names it in every line: vcan0, vcan1, ...) one line per message name with its
count, and exits 1 if the capture is empty or any line did not decode (an unknown frame id,
a wrong length, or a line that is not a frame), listing the first few.  The echo frames of
canarm's real-time floor probe (protocol.echo.ECHO_REQUEST_ID / ECHO_REPLY_ID) are a
measurement, not the protocol, and not in the DBC: they are counted apart (--ignore-ids
overrides the list; "" ignores nothing).

scripts/vcan-vm runs it on the host over the whole capture of the vcan tier; the tier's HIL
test (tests/test_vcan.py) uses ``decode`` below on the frames of its own run.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

#: A line cantools decoded: "<the candump line> :: MESSAGE_NAME(signal: value, ...)".
DECODED = re.compile(r" :: (?P<name>[A-Za-z_][A-Za-z0-9_]*)\(.*\)$")


def decode(lines: list[str], dbc: Path, python: str = sys.executable) -> list[tuple[str, str | None]]:
    """(decoded line, message name or None if it did not decode), one per input line."""
    if not lines:
        return []
    out = subprocess.run(
        [python, "-m", "cantools", "decode", "--single-line", str(dbc)],
        input="".join(line if line.endswith("\n") else line + "\n" for line in lines),
        capture_output=True, text=True, timeout=600, check=True,
    ).stdout.splitlines()
    if len(out) != len(lines):
        raise RuntimeError(f"cantools decode gave {len(out)} lines for {len(lines)} input lines")
    result = []
    for line in out:
        m = DECODED.search(line)
        result.append((line, m.group("name") if m else None))
    return result


_FRAME_ID = re.compile(r"^\(\d+\.\d+\) (?P<iface>\S+) (?P<id>[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#")


def echo_ids() -> set[int]:
    """The ids of canarm's echo probe (protocol.echo, earlier protocol.frames or canarm.hil.floors;
    empty if none)."""
    for module in ("protocol.echo", "protocol.frames", "canarm.hil.floors"):
        try:
            mod = __import__(module, fromlist=["_"])
        except ImportError:
            continue
        ids = {getattr(mod, n, None) for n in ("ECHO_REQUEST_ID", "ECHO_REPLY_ID")} - {None}
        if ids:
            return ids
    return set()


def frame_id(line: str) -> int | None:
    m = _FRAME_ID.match(line)
    return int(m["id"], 16) if m else None


def interface(line: str) -> str | None:
    """The interface column of a candump -L line (None: not a frame line)."""
    m = _FRAME_ID.match(line)
    return m["iface"] if m else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("capture", type=Path)
    ap.add_argument("--dbc", type=Path, default=Path(__file__).resolve().parents[2] / "protocol" / "canarm.dbc")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--ignore-ids", metavar="HEX,HEX", help="frame ids to count apart (default: canarm's echo probe)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # this repo's protocol/, as python -m would
    if args.ignore_ids is None:
        ignore = echo_ids()
    else:
        ignore = {int(x, 16) for x in args.ignore_ids.split(",") if x.strip()}
    if not args.capture.is_file():
        print(f"decode_capture: no capture at {args.capture}", file=sys.stderr)
        return 1
    lines = [line for line in args.capture.read_text().splitlines() if line.strip()]
    ignored = [line for line in lines if frame_id(line) in ignore]
    lines = [line for line in lines if frame_id(line) not in ignore]
    decoded = decode(lines, args.dbc)
    out = args.out or args.capture.with_suffix(".decoded")
    out.write_text("".join(line + "\n" for line, _ in decoded))
    bad = [line for line, name in decoded if name is None]
    print(f"capture: {len(lines)} frames, {len(lines) - len(bad)} decoded with {args.dbc.name} ({out})")
    by_iface: dict[str, Counter] = {}
    for line, (_, name) in zip(lines, decoded):
        by_iface.setdefault(interface(line) or "?", Counter())[name or "(not decoded)"] += 1
    for iface, names in sorted(by_iface.items()):
        print(f"  {iface}: {sum(names.values())} frames")
        for name, n in sorted(names.items()):
            print(f"    {name:<18} {n}")
    if ignored:
        ids = ", ".join(f"0x{i:03X}" for i in sorted({frame_id(line) for line in ignored}))
        print(f"  (and {len(ignored)} frames with ids {ids}, canarm's echo probe, not the protocol)")
    if not lines:
        print("decode_capture: the capture is empty", file=sys.stderr)
        return 1
    if bad:
        print(f"decode_capture: {len(bad)} line(s) did not decode, e.g.:", file=sys.stderr)
        for line in bad[:5]:
            print(f"  {line}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
