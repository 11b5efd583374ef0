"""``canarm identify`` on 60 s of a 1 kHz two-link capture: the wall and CPU seconds of the
identification (reading the capture, the samples, the parallel filter, the fit, validation;
no plot), against the 5 s budget of issue 26.

The capture is the `paper` scenario's own bus.log, run for ``--seconds`` (60 000 SYNC cycles,
about 309 000 frames); the run is not timed.

    python benchmarks/identify_throughput.py [--seconds 60] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

BUDGET_S = 5.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    from canarm import scenario as scn
    from canarm.cli import main as cli
    from canarm.identify.engine import run_identification

    with tempfile.TemporaryDirectory() as d:
        run = Path(d) / "run"
        import contextlib
        import io

        with contextlib.redirect_stdout(io.StringIO()):  # the run's table: not this benchmark's
            code = cli(["run", "paper", "--duration", str(args.seconds), "--out", str(run), "--quiet", "--no-plots"])
        if code != 0:
            print("the paper run failed", file=sys.stderr)
            return 1
        s = scn.load("paper")
        walls, cpus = [], []
        for _ in range(args.repeats):
            w0, c0 = time.perf_counter(), time.process_time()
            r = run_identification(str(run / "bus.log"), s, None)
            walls.append(time.perf_counter() - w0)
            cpus.append(time.process_time() - c0)
        wall, cpu = statistics.median(walls), statistics.median(cpus)
        print(f"canarm identify, {args.seconds:g} s of the paper run at 1 kHz ({r.samples.frames:,} frames, "
              f"{int(r.samples.usable.sum()):,} cycles): median of {args.repeats}")
        print(f"  wall {wall:.2f} s, CPU {cpu:.2f} s: {wall / BUDGET_S:.2f}x the {BUDGET_S:g} s budget "
              f"({'within' if wall <= BUDGET_S else 'OVER'})")
        print(f"  per frame {wall / r.samples.frames * 1e6:.2f} us wall; max |error| "
              f"{max(abs(e - t) / t for e, t in zip(r.fit.estimate, r.truth)) * 100:.2f} % of the truth")
    return 0


if __name__ == "__main__":
    sys.exit(main())
