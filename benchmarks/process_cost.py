"""Whole ``canarm`` processes: CPU seconds (user + sys of the process and its children, so the
plotting process counts) and wall seconds, median of ``--repeats``, for each command given.

With ``--tree DIR`` (repeatable) each command also runs against that checkout (``PYTHONPATH=DIR``,
run from it), alternating, so that two trees are compared in the same minutes; CPU seconds move
less than wall time on a busy machine. ``OUT`` in a command is a fresh temporary directory.

    python benchmarks/process_cost.py --tree . --tree ../main -- "--help" "validate paper" "run paper -q --out OUT"
"""

from __future__ import annotations

import argparse
import os
import resource
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def once(argv: list[str], tree: Path | None) -> tuple[float, float]:
    env = dict(os.environ, PYTHONPATH=str(tree)) if tree else None
    with tempfile.TemporaryDirectory() as d:
        args = [a.replace("OUT", d) for a in argv]
        r0, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
        subprocess.run([sys.executable, "-m", "canarm.cli", *args], env=env, cwd=tree, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wall, r1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
    return r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime, wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="runs of each command; the median is printed (default 5)")
    ap.add_argument("--tree", action="append", type=Path, help="a checkout to run against (repeatable)")
    ap.add_argument("commands", nargs="+", help="canarm arguments, one quoted string per command")
    args = ap.parse_args()
    trees: list[Path | None] = [t.resolve() for t in args.tree] if args.tree else [None]
    runs: dict[tuple[str, Path | None], list[tuple[float, float]]] = {}
    for _ in range(args.repeats):
        for cmd in args.commands:
            for tree in trees:
                runs.setdefault((cmd, tree), []).append(once(shlex.split(cmd), tree))
    for cmd in args.commands:
        for tree in trees:
            r = runs[(cmd, tree)]
            print(f"canarm {cmd.replace(' --out OUT', ''):<36} {str(tree or 'installed'):<28} "
                  f"CPU {statistics.median(x[0] for x in r):6.3f} s   wall {statistics.median(x[1] for x in r):6.3f} s")
    print(f"load average (1, 5 min): {os.getloadavg()[0]:.2f}, {os.getloadavg()[1]:.2f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
