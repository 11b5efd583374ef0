"""Inside one private network namespace: python-canopen LocalNode drives (local_drive.py
--cycle), each already running before ``canarm control`` starts, or booting a given time after
it, and ``canarm control SCENARIO`` against them over udp_multicast with no bring-up flag.
Prints one JSON object: canarm's exit status and output, its report.json (if written), and
every value of each drive's dictionary afterwards.

    usage: bringup_local.py GROUP SCENARIO OUT_DIR DRIVES_JSON

DRIVES_JSON: a list of {"eds": path, "nodes": [ids], "after_s": null | seconds}; every drive
process starts (and says "ready") before canarm; null: it has booted already, a number: it
boots that long after canarm's first SYNC (the start of its bring-up).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _drive(group: str, spec: dict, values: Path) -> subprocess.Popen:
    after = spec.get("after_s")
    return subprocess.Popen([sys.executable, str(HERE / "local_drive.py"), group, spec["eds"],
                             ",".join(map(str, spec["nodes"])), str(values), "--cycle",
                             *(["--boot-after-sync", str(after)] if after is not None else [])],
                            stdout=subprocess.PIPE, text=True)


def main(group: str, scenario: str, out_dir: str, drives_json: str) -> dict:
    out = Path(out_dir)
    specs = json.loads(drives_json)
    procs: list[tuple[subprocess.Popen, Path]] = []
    try:
        for i, spec in enumerate(specs):
            values = out / f"drive-values-{i}.json"
            p = _drive(group, spec, values)
            procs.append((p, values))
            assert p.stdout is not None and p.stdout.readline().strip() == "ready"
        time.sleep(0.5)  # the boot-up of those already up is long gone when canarm starts
        canarm = subprocess.Popen([sys.executable, "-m", "canarm.cli", "control", scenario, "--interface",
                                   "udp_multicast", "--channel", group, "--out", str(out / "run"), "--floor-cycles", "0",
                                   "--no-rt", "--no-cpu", "--quiet"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        stdout, stderr = canarm.communicate(timeout=120)
    finally:
        for p, _ in procs:
            p.terminate()
        for p, _ in procs:
            p.wait(10)
    report = out / "run" / "report.json"
    return {"returncode": canarm.returncode, "stdout": stdout, "stderr": stderr,
            "report": json.loads(report.read_text()) if report.exists() else None,
            "values": [json.loads(v.read_text()) if v.exists() else None for _, v in procs]}


if __name__ == "__main__":
    print(json.dumps(main(*sys.argv[1:5])))
