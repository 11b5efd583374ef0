"""Inside one private network namespace: ``canarm sim`` stays up while ``canarm control`` runs
twice against it.  The first run ends with NMT stop, so the second finds drives that are
powered, stopped (no SDO answer) and heard only by their heartbeat.  Prints one JSON object:
each run's exit status, stderr and report.json.

    usage: twice_control.py GROUP SCENARIO OUT_DIR
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def main(group: str, scenario: str, out_dir: str) -> dict:
    out = Path(out_dir)
    bus = ["--interface", "udp_multicast", "--channel", group]
    sim = subprocess.Popen([sys.executable, "-m", "canarm.cli", "sim", scenario, *bus, "--json", str(out / "sim.json"),
                            "--idle-timeout", "30", "--no-rt", "--no-cpu", "--quiet"], stdout=subprocess.PIPE, text=True)
    runs = []
    try:
        assert sim.stdout is not None and sim.stdout.readline().startswith("canarm sim: ready")
        for i in range(2):
            p = subprocess.run([sys.executable, "-m", "canarm.cli", "control", scenario, *bus, "--out", str(out / f"run{i}"),
                                "--floor-cycles", "0", "--no-rt", "--no-cpu", "--quiet"],
                               capture_output=True, text=True, timeout=120)
            report = out / f"run{i}" / "report.json"
            runs.append({"returncode": p.returncode, "stderr": p.stderr,
                         "report": json.loads(report.read_text()) if report.exists() else None})
    finally:
        sim.terminate()
        sim.wait(10)
    return {"runs": runs}


if __name__ == "__main__":
    print(json.dumps(main(*sys.argv[1:4])))
