"""``canarm bench`` (lockstep half): every figure of issues 10 and 29's acceptance is printed and in the
JSON. The figures themselves are timing and are never asserted; a short run checks their shape."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from canarm.cli import main

ROWS = ("lockstep speed, all outputs (canarm run)", "canarm run, whole process", "lockstep speed, no outputs",
        "lockstep cycle", "python-can virtual-bus floor", "controller compute per cycle",
        "canarm analyze of the run's bus.log", "canarm identify of the run's bus.log",
        "ur5-payload lockstep, all outputs", "lockstep cycle by joints")


def test_bench_prints_and_writes_every_acceptance_figure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bench.json"
    assert main(["bench", "paper", "--set", "timing.duration_s=0.3", "--repeats", "1", "--no-realtime",
                 "--arms-seconds", "0.3", "--json", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert [line.split("  ")[0].strip() for line in printed] == list(ROWS)
    text = "\n".join(printed)
    for target in ("target >= 25x", "target <= 2.5 s", "target <= 1.25x", "(target <= 1.0x)", "(target <= 10 s)",
                   "target >= 8x"):
        assert target in text
    r = json.loads(out.read_text())
    full, bare = r["lockstep"], r["lockstep_no_outputs"]
    for section in (full, bare):
        assert section["simulated_s"] == 0.3
        # the whole run (set-up to the last output) holds the loop
        assert 0 < section["wall_s_median"] <= section["whole_s_median"]
        assert section["speed_factor"] == pytest.approx(0.3 / section["wall_s_median"])
    assert r["outputs_cost"] == pytest.approx(full["whole_s_median"] / bare["whole_s_median"])
    assert r["canarm_run_process"]["wall_s_median"] > 0
    assert r["canarm_run_process"]["command"].startswith("-m canarm.cli run paper --set=timing.duration_s=0.3")
    compute = r["controller_compute_us"]
    assert 0 < compute["median_us"] <= compute["p99_us"] <= compute["max_us"]
    # one repeat: the ratio is that repeat's cycle over its update median
    assert r["cycle_over_update"] == pytest.approx(full["cycle_us"] / compute["median_us"])
    assert math.isfinite(r["python_can_floor_us_per_cycle"]) and r["python_can_floor_us_per_cycle"] > 0
    assert math.isfinite(r["analyze_us_per_frame"]) and r["analyze_us_per_frame"] > 0
    assert r["identify_cpu_s_per_60s"] is None  # 0.3 s: shorter than the trajectory's period
    scaling = r["joints_scaling"]
    assert [(x["joints"], x["scenario"]) for x in scaling] == [(2, "paper"), (6, "ur5-payload")]
    assert all(x["simulated_s"] == 0.3 and x["cycle_us"] > 0 for x in scaling)


def test_bench_reports_a_failing_process_run(monkeypatch: pytest.MonkeyPatch) -> None:
    from canarm import bench

    with pytest.raises(RuntimeError, match=r"benchmark process failed \(exit 2\): canarm: error: .*no-such-key"):
        bench.process_wall("paper", ["no-such-key=1"], 1)
