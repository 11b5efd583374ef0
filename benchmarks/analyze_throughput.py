"""``canarm analyze`` throughput and memory on a synthetic capture, and python-can's
LogReader on the same file for comparison.

The capture is what a 1 kHz bus with two CiA 402 drives carries: per SYNC the SYNC, two
TPDO1 (+ jittered latency), two RPDO1, a TPDO2 every 20th SYNC, heartbeats every 100 ms,
written as candump -L text.  Prints frames per second of the analysis (reading, statistics,
report; no plots), the peak resident memory, and LogReader's frames per second alone.

    python benchmarks/analyze_throughput.py [--frames 1000000] [--logreader-frames 200000]
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def synthesise(path: Path, frames: int, seed: int = 1) -> int:
    rng = np.random.default_rng(seed)
    lines: list[str] = []
    t0 = 1_700_000_000.0
    k = 0
    n = 0
    with open(path, "w") as fh:
        while n < frames:
            ts = t0 + k * 1e-3 + rng.normal(0, 5e-6)
            cyc = [(ts, "080", f"{k % 240 + 1:02X}")]
            for node in (1, 2):
                lat = 60e-6 + 40e-6 * node + abs(rng.normal(0, 10e-6))
                cyc.append((ts + lat, f"18{node}", f"{(k * 37) & 0xFFFFFFFF:08X}{k & 0xFFFF:08X}"))
                cyc.append((ts + 400e-6 + lat, f"20{node}", f"0F00{k & 0xFF:02X}00"))
                if k % 20 == 0:
                    cyc.append((ts + lat + 5e-6, f"28{node}", "3702000000000A"))
                if k % 100 == 0:
                    cyc.append((ts + 700e-6, f"70{node}", "05"))
            for t, ident, data in sorted(cyc):
                lines.append(f"({t:.6f}) can0 {ident}#{data}\n")
            n += len(cyc)
            k += 1
            if len(lines) > 100_000:
                fh.write("".join(lines))
                lines.clear()
        fh.write("".join(lines))
    return n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--logreader-frames", type=int, default=200_000)
    args = ap.parse_args(argv)
    from canarm.analyze.engine import Analysis
    from canarm.analyze.mapping import Mapping
    from canarm.analyze.reader import open_capture
    from canarm.analyze.report import build_report

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "capture.log"
        n = synthesise(path, args.frames)
        print(f"capture: {n:,} frames, {path.stat().st_size / 1e6:.1f} MB candump -L text")
        cpu0, wall0 = time.process_time(), time.perf_counter()
        a = Analysis(open_capture(path, progress=True), Mapping())
        a.run()
        report = build_report(a, 1e6, "benchmark", None, None)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        b = report["buses"][0]
        print(f"canarm analyze: {n:,} frames in {cpu:.2f} s CPU ({wall:.2f} s wall): "
              f"{n / cpu / 1e6:.2f} M frames/s CPU; {1e6 * cpu / n:.2f} us a frame")
        print(f"  found nodes {b['nodes']}, {b['syncs']:,} SYNCs, jitter p99 {b['sync_jitter_us']['p99']:.2f} us, "
              f"node 1 first TPDO p50 {b['per_node']['1']['tpdo_latency_first_us']['p50']:.1f} us")
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"  peak resident memory of this process: {peak_mb:.0f} MB")
        if args.logreader_frames:
            import can

            small = Path(d) / "small.log"
            with open(path) as src, open(small, "w") as dst:
                for i, line in enumerate(src):
                    if i >= args.logreader_frames:
                        break
                    dst.write(line)
            cpu0 = time.process_time()
            m = sum(1 for _ in can.LogReader(str(small)))
            lr = time.process_time() - cpu0
            print(f"python-can LogReader (reading alone): {m:,} frames in {lr:.2f} s CPU: "
                  f"{1e6 * lr / m:.2f} us a frame, {lr / m * 1e6:.1f} s per million "
                  f"(canarm analyze, all of it: {cpu / n * 1e6:.1f} s per million)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
