"""The adaptation policies under the drives' torque limit (controller.saturation, issue 28), in
one table: the three studies studies/saturation-{paper,payload,ur5}.yaml run by ``canarm sweep``
in lockstep, from this checkout, one after the other (so every row comes from the same code
and the same hour), then one Markdown row per run.

    python benchmarks/saturation_policies.py [--out DIR] [--workers N] [--only paper,payload,ur5]

Columns: the limit (paper, payload: drive.max_torque_Nm; ur5: arm.effort_limit_scale), the
policy, the share of cycles with a joint clamped, the most clamped cycles of one joint in the
5 s tail window, the resets (28), the final estimate errors, the tail RMS servo error and the
rehearsal verdict.  A study's directory is reused: a rerun into the same --out only runs what
is missing (delete it to measure afresh).
"""

from __future__ import annotations

import argparse
import csv
import datetime
import math
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
STUDIES = {"paper": "drive.max_torque_Nm", "payload": "drive.max_torque_Nm", "ur5": "arm.effort_limit_scale"}


def _f(x: str, spec: str) -> str:
    try:
        v = float(x)
    except ValueError:
        return "-"
    return "-" if not math.isfinite(v) else format(v, spec)


def rows(path: Path, axis: str) -> list[str]:
    out = []
    with open(path, newline="") as f:
        data = list(csv.DictReader(f))
    for r in data:
        names = [c[len("error_"):] for c in r if c.startswith("error_")]
        pct = {}
        for n in names:
            try:
                pct[n] = 100.0 * float(r[f"error_{n}"]) / float(r[f"true_{n}"])
            except (ValueError, ZeroDivisionError):
                pct[n] = math.nan
        if len(names) <= 6:
            est = ", ".join(f"{n} {pct[n]:+.1f}" for n in names)
        else:  # a URDF arm: the payload's mass, and the worst friction estimate
            mass = next((n for n in names if n.endswith("mass") or n.endswith(".m") or n == "payload_m"), names[0])
            fr = [abs(v) for n, v in pct.items() if n != mass and "payload" not in n and math.isfinite(v)]
            est = f"{mass} {pct[mass]:+.1f}, friction max {max(fr, default=math.nan):.0f}"
        rms = [float(r[c]) * 1e3 for c in r if c.startswith("rms_e") and r[c] not in ("", "nan")]
        rms_text = " / ".join(f"{x:.3g}" for x in rms) if len(rms) <= 2 else f"max {max(rms):.3g}"
        verdict = "valid" if r["valid_rehearsal"] == "true" else "**not valid**" if r["valid_rehearsal"] == "false" \
            else r["status"]
        out.append(f"| {r[axis]} | {r['controller.saturation']} | {_f(r['clamped_percent'], '.2f')} | "
                   f"{r['clamped_tail_cycles'] or '-'} | {r['resets'] or '-'} | {est} | {rms_text} | {verdict} |")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "sweeps" / "saturation-policies")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", default=",".join(STUDIES))
    args = ap.parse_args()
    started = datetime.datetime.now(datetime.timezone.utc)
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout.strip()
    lines = []
    for name in args.only.split(","):
        out = args.out / name
        cmd = [sys.executable, "-c", "import sys; from canarm.cli import main; sys.exit(main())", "sweep",
               str(ROOT / "studies" / f"saturation-{name}.yaml"), "--out", str(out), "--workers", str(args.workers),
               "--no-plots", "--quiet"]
        print("$", " ".join(cmd[3:]), file=sys.stderr, flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        axis = STUDIES[name]
        lines += ["", f"**{name}** ({axis})", "",
                  f"| {axis.split('.')[-1]} | policy | clamped % | tail clamped | resets | final estimate error % | "
                  "tail RMS error mrad | verdict |", "|---|---|---|---|---|---|---|---|", *rows(out / "results.csv", axis)]
    ended = datetime.datetime.now(datetime.timezone.utc)
    print(f"commit {commit}{' (with uncommitted changes)' if dirty else ''}; runs from {started:%Y-%m-%d %H:%M} to "
          f"{ended:%H:%M} UTC")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
