"""``canarm sweep``: study validation, deterministic points and seeds, convergence time, the same
``results.csv`` on every engine (1 worker, 2 worker processes, a Dask LocalCluster), resume
after an interruption or a kill, invalid points as failed rows, and the plots."""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import canarm.sweep as sweep
from canarm.interrupt import StopFlag
from canarm.scenario import ScenarioError
from canarm.sweep import Convergence, convergence_times, engines, expand, load_study

#: Short runs: 0.5 s simulated is ~0.06 s of wall time.
SHORT = {"timing.duration_s": 0.5, "output.tail_s": 0.2}


def _study(**over) -> dict:
    d = {"name": "t", "base": "paper", "seed": 7, "set": dict(SHORT),
         "grid": {"controller.gamma": [10, 100], "plant.torque_noise_Nm": [0.0, 1.0]},
         "samples": 2, "convergence": {"tolerance_percent": 20, "min_hold_s": 0.05}}
    d.update(over)
    return d


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _table(path: Path) -> list[dict[str, str]]:
    """results.csv without its timing columns."""
    rows = _rows(path)
    for r in rows:
        for c in sweep.TIMING_COLUMNS:
            r.pop(c)
    return rows


def _without_timing(path: Path) -> str:
    rows = _table(path)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def _args(study: Path | str, out: Path, *extra: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    sweep.add_parser(parser.add_subparsers())
    return parser.parse_args(["sweep", str(study), "--out", str(out), "--quiet", *extra])


def _write(tmp: Path, data: dict, name: str = "study.yaml") -> Path:
    import yaml

    p = tmp / name
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


# ---------------------------------------------------------------- study validation

@pytest.mark.parametrize("over, fragment", [
    ({"grids": {}}, "unknown key 'grids'"),
    ({"grid": {"controller.gama": [1, 2]}}, "unknown scenario key 'controller.gama'"),
    ({"grid": {"plant.m2.x": [1]}}, "plant.m2 is a value, not a section"),
    ({"grid": {"controller.gamma": []}}, "grid.controller.gamma: expected a non-empty list"),
    ({"grid": {"controller.gamma": [1, 1.0]}}, "appears twice"),
    ({"grid": {"controller.gamma": {"start": 1, "stop": 10}}}, "missing num"),
    ({"grid": {"controller.gamma": {"start": 0, "stop": 10, "num": 3, "log": True}}}, "log range needs start > 0"),
    ({"grid": {"controller.gamma": {"start": 1, "stop": 10, "step": -1}}}, "non-zero step towards stop"),
    ({"random": {"plant.m2": {"distribution": "gauss", "mean": 1}}, "samples": 3}, "expected one of uniform"),
    ({"random": {"plant.m2": {"distribution": "uniform", "low": 3, "high": 1}}, "samples": 3}, "low < high"),
    ({"random": {"plant.m2": {"distribution": "normal", "mean": 1}}, "samples": 3}, "missing std"),
    ({"random": {"plant.m2": {"distribution": "uniform", "low": 1, "high": 3}}, "samples": None}, "needs samples"),
    ({"samples": 0}, "samples: expected an integer >= 1"),
    ({"set": {**SHORT, "controller.gamma": 5}}, "given in both set and grid"),
    ({"set": {**SHORT, "timing.duration_s": -1}}, "base scenario with `set` applied is not valid"),
    ({"base": "no-such-scenario"}, "no such file"),
    ({"engine": {"cluster": 5}}, "engine.cluster"),
    ({"convergence": {"tolerance_pct": 5}}, "unknown tolerance_pct"),
    ({"grid": {"arm.model": ["two_link"]}}, "arm.model cannot be swept"),
])
def test_study_mistakes_are_one_line_scenario_errors(tmp_path: Path, over: dict, fragment: str) -> None:
    data = _study(**over)
    data = {k: v for k, v in data.items() if v is not None}
    with pytest.raises(ScenarioError) as info:
        load_study(_write(tmp_path, data))
    message = str(info.value)
    assert fragment in message
    assert "\n" not in message


def test_a_study_file_that_is_not_yaml_is_one_line(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("grid: [unclosed\n")
    with pytest.raises(ScenarioError, match=r"not valid YAML at line \d+$"):
        load_study(p)


def test_cli_turns_a_bad_study_into_a_scenario_error(tmp_path: Path) -> None:
    p = _write(tmp_path, _study(random={"plant.m2": {"distribution": "poisson"}}, samples=2))
    with pytest.raises(ScenarioError, match="random.plant.m2.distribution"):
        sweep.cmd_sweep(_args(p, tmp_path / "out"))


def test_another_study_in_the_same_out_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "out"
    sweep.run_sweep(load_study(_write(tmp_path, _study(grid={"controller.gamma": [10]}, samples=1))), out)
    other = load_study(_write(tmp_path, _study(grid={"controller.gamma": [20]}, samples=1), "other.yaml"))
    with pytest.raises(ScenarioError, match="holds results of another study"):
        sweep.run_sweep(other, out)


# ---------------------------------------------------------------- points and seeds

@pytest.mark.parametrize("name, size, grid, random", [
    ("gamma-tuning", 108, ["controller.gamma", "plant.torque_noise_Nm"], []),
    ("payload-range", 48, ["plant.m2"], []),
    ("robustness-mc", 240, [], ["plant.m1", "plant.m2", "plant.k1", "plant.v1", "plant.k2", "plant.v2",
                                "controller.initial.m1", "controller.initial.m2", "plant.torque_noise_Nm"]),
])
def test_the_shipped_studies_load(name: str, size: int, grid: list, random: list) -> None:
    study = load_study(Path(__file__).resolve().parent.parent / "studies" / f"{name}.yaml")
    assert (study.size, list(study.grid), list(study.random)) == (size, grid, random)
    gamma = study.grid.get("controller.gamma")
    if gamma:
        assert gamma[-1] / gamma[0] == pytest.approx(100.0)  # two decades
    if "plant.m2" in study.grid:
        assert (study.grid["plant.m2"][0], study.grid["plant.m2"][-1]) == (0.5, 8.0)
    # Every point is a valid scenario (no failed rows by construction).
    for p in expand(study)[:: max(1, size // 12)]:
        sweep.point_scenario(study.base, p.values, p.seed)


def test_ranges_expand_to_the_stated_values() -> None:
    assert sweep.grid_values("k", {"start": 0.5, "stop": 2, "step": 0.5}) == [0.5, 1.0, 1.5, 2.0]
    assert sweep.grid_values("k", {"start": 1, "stop": 4, "step": 1}) == [1, 2, 3, 4]
    assert sweep.grid_values("k", {"start": 0, "stop": 1, "num": 3}) == [0.0, 0.5, 1.0]
    assert sweep.grid_values("k", {"start": 1, "stop": 100, "num": 3, "log": True}) == [1.0, 10.0, 100.0]


def test_points_ids_and_seeds_are_deterministic_and_distinct(tmp_path: Path) -> None:
    study = load_study(_write(tmp_path, _study()))
    a, b = expand(study), expand(load_study(_write(tmp_path, _study(), "again.yaml")))
    assert [(p.id, p.seed, p.values) for p in a] == [(p.id, p.seed, p.values) for p in b]
    assert len(a) == study.size == 2 * 2 * 2
    assert len({p.id for p in a}) == len({p.seed for p in a}) == len(a)
    assert [p.index for p in a] == list(range(len(a)))
    # Last grid key fastest, samples innermost.
    assert [(p.values["controller.gamma"], p.values["plant.torque_noise_Nm"], p.sample) for p in a[:3]] == [
        (10, 0.0, 0), (10, 0.0, 1), (10, 1.0, 0)]
    # A different study seed gives different run seeds at the same points.
    other = expand(load_study(_write(tmp_path, _study(seed=8), "seed8.yaml")))
    assert [p.id for p in other] == [p.id for p in a]
    assert not {p.seed for p in other} & {p.seed for p in a}


def test_seeds_do_not_depend_on_python_hash_randomization(tmp_path: Path) -> None:
    path = _write(tmp_path, _study(random={"plant.m1": {"distribution": "uniform", "low": 2, "high": 6}}))
    code = ("import json, sys; from canarm.sweep import expand, load_study; "
            f"print(json.dumps([[p.id, p.seed, p.values] for p in expand(load_study({str(path)!r}))]))")
    outs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                           env={**os.environ, "PYTHONHASHSEED": h}).stdout for h in ("1", "2")]
    assert outs[0] == outs[1]
    here = [[p.id, p.seed, p.values] for p in expand(load_study(path))]
    assert json.loads(outs[0]) == here


def test_random_draws_are_shared_across_grid_points_and_stable_when_axes_are_added(tmp_path: Path) -> None:
    rnd = {"plant.m1": {"distribution": "uniform", "low": 2, "high": 6}}
    pts = expand(load_study(_write(tmp_path, _study(random=rnd, samples=5))))
    per_grid_point = [[p.values["plant.m1"] for p in pts[i:i + 5]] for i in range(0, len(pts), 5)]
    assert all(row == per_grid_point[0] for row in per_grid_point)
    assert len(set(per_grid_point[0])) == 5 and all(2 <= x < 6 for x in per_grid_point[0])
    more = {**rnd, "plant.torque_noise_Nm": {"distribution": "loguniform", "low": 0.1, "high": 2}}
    pts2 = expand(load_study(_write(tmp_path, _study(random=more, samples=5, grid={"controller.gamma": [10]}),
                                    "more.yaml")))
    assert [p.values["plant.m1"] for p in pts2] == per_grid_point[0]


def test_distributions_map_uniform_numbers_by_their_inverse_cdf() -> None:
    d = sweep.distribution("k", {"distribution": "normal", "mean": 1.0, "std": 2.0, "low": 0.0})
    xs = [d.draw(u) for u in np.linspace(0.001, 0.999, 200)]
    assert min(xs) >= 0.0 and xs == sorted(xs)
    assert d.draw(0.5) == pytest.approx(statistics_median_truncated(1.0, 2.0, 0.0), rel=1e-12)
    c = sweep.distribution("k", {"distribution": "choice", "values": ["a", "b", "c"]})
    assert [c.draw(u) for u in (0.01, 0.5, 0.99)] == ["a", "b", "c"]
    i = sweep.distribution("k", {"distribution": "integers", "low": 1, "high": 3})
    assert [i.draw(u) for u in (0.0, 0.34, 0.999999)] == [1, 2, 3]
    lu = sweep.distribution("k", {"distribution": "loguniform", "low": 1.0, "high": 100.0})
    assert lu.draw(0.5) == pytest.approx(10.0)


def statistics_median_truncated(mu: float, sigma: float, low: float) -> float:
    """Median of a normal truncated below at ``low``, by bisection on the CDF (independent of
    the inverse-CDF code under test)."""
    cdf = lambda x: 0.5 * (1 + math.erf((x - mu) / (sigma * math.sqrt(2))))
    target = cdf(low) + 0.5 * (1 - cdf(low))
    a, b = low, mu + 10 * sigma
    for _ in range(200):
        m = (a + b) / 2
        a, b = (m, b) if cdf(m) < target else (a, m)
    return (a + b) / 2


# ---------------------------------------------------------------- convergence time

def test_convergence_time_on_a_hand_made_series() -> None:
    period = 0.01
    t = np.arange(1000) * period  # 10 s
    true = np.full(1000, 4.0)
    est = np.empty((1000, 5))
    # 0: enters the ±5 % band (3.8 .. 4.2) at t = 3.00 and stays.
    est[:, 0] = np.where(t < 3.0, 2.0, 4.1)
    # 1: inside from t = 2, one excursion at t = 5.00 .. 5.09, then inside again from 5.10.
    est[:, 1] = np.where((t < 2.0) | ((t >= 5.0) & (t < 5.095)), 3.0, 3.9)
    # 2: inside, then outside at the end: not converged.
    est[:, 2] = np.where(t < 9.0, 4.0, 5.0)
    # 3: inside only for the last 0.5 s, less than min_hold_s = 1: not converged.
    est[:, 3] = np.where(t < 9.5, 0.0, 4.0)
    # 4: always inside: converged at the first sample.
    est[:, 4] = 4.0
    conv = Convergence(tolerance_percent=5.0, min_hold_s=1.0)
    got = convergence_times(t, est, np.column_stack([true] * 5), conv, period)
    assert got[0] == pytest.approx(3.0)
    assert got[1] == pytest.approx(5.10)
    assert math.isnan(got[2]) and math.isnan(got[3])
    assert got[4] == 0.0


def test_convergence_follows_a_changing_truth_and_an_absolute_band() -> None:
    period = 0.01
    t = np.arange(1000) * period
    true = np.where(t < 6.0, 4.0, 6.0)  # a payload event at t = 6
    est = np.where(t < 1.0, 0.0, np.where(t < 7.0, 4.0, 6.0))
    got = convergence_times(t, est[:, None], true[:, None], Convergence(5.0, 0.0, 0.5), period)
    assert got == [pytest.approx(7.0)]
    # A true value of 0: only the absolute part of the band can hold it.
    zero = np.zeros(1000)
    near = np.where(t < 4.0, 1.0, 0.04)
    assert math.isnan(convergence_times(t, near[:, None], zero[:, None], Convergence(5.0, 0.0, 0.5), period)[0])
    assert convergence_times(t, near[:, None], zero[:, None], Convergence(5.0, 0.05, 0.5), period) == [
        pytest.approx(4.0)]


# ---------------------------------------------------------------- engines give the same table

@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The determinism study run with one worker (in this process): (study file, results.csv)."""
    tmp = tmp_path_factory.mktemp("reference")
    study = _write(tmp, _study())
    outcome = sweep.run_sweep(load_study(study), tmp / "out", workers=1)
    assert outcome.status == "completed" and len(outcome.ran) == 8
    return study, tmp / "out" / "results.csv"


def test_one_row_per_point_with_the_documented_columns(reference: tuple[Path, Path]) -> None:
    study_path, results = reference
    rows = _table(results)
    study = load_study(study_path)
    assert [r["point"] for r in rows] == [p.id for p in expand(study)]
    assert list(rows[0]) == [c for c in sweep.columns(study) if c not in sweep.TIMING_COLUMNS]
    for c in ("controller.gamma", "final_m1", "error_m1", "converge_s_m1", "rms_e1_rad", "max_e2_rad", "resets"):
        assert c in rows[0]
    assert all(r["status"] == "completed" and r["failed"] == "false" for r in rows)
    assert all(int(r["seed"]) == p.seed for r, p in zip(rows, expand(study)))
    # Each point has its own seed: without noise the two samples of a grid point are the same
    # run, with noise they differ.
    metrics = [c for c in rows[0] if c.startswith(("final_", "rms_", "max_"))]
    for r0, r1 in zip(rows[::2], rows[1::2]):
        same = all(r0[c] == r1[c] for c in metrics)
        assert same == (float(r0["plant.torque_noise_Nm"]) == 0.0), (r0, r1)


def test_two_worker_processes_give_the_same_results(reference: tuple[Path, Path], tmp_path: Path) -> None:
    study, results = reference
    outcome = sweep.run_sweep(load_study(study), tmp_path / "out", workers=2)
    assert outcome.status == "completed"
    assert _without_timing(tmp_path / "out" / "results.csv") == _without_timing(results)


@pytest.fixture(scope="module")
def dask_cluster():
    distributed = pytest.importorskip(
        "distributed", reason="Dask distributed is not installed (pip install 'canarm[cluster]' or '.[test]')")
    import logging

    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, silence_logs=logging.ERROR)
    try:
        yield cluster
    finally:
        cluster.close()


def test_a_dask_local_cluster_gives_the_same_results(reference: tuple[Path, Path], tmp_path: Path,
                                                     dask_cluster) -> None:
    study, results = reference
    address = dask_cluster.scheduler_address
    assert address.startswith("tcp://127.0.0.1:")
    out = tmp_path / "out"
    assert sweep.cmd_sweep(_args(study, out, "--cluster", address, "--no-plots")) == 0
    assert _without_timing(out / "results.csv") == _without_timing(results)


def test_a_cluster_that_is_not_there_is_one_line(tmp_path: Path, reference: tuple[Path, Path], monkeypatch) -> None:
    pytest.importorskip("distributed", reason="Dask distributed is not installed")
    monkeypatch.setattr(engines, "CLUSTER_CONNECT_TIMEOUT_S", 1)
    study, _ = reference
    with pytest.raises(ScenarioError, match=r"--cluster tcp://127\.0\.0\.1:9: cannot connect"):
        sweep.run_sweep(load_study(study), tmp_path / "out", cluster="tcp://127.0.0.1:9")


# ---------------------------------------------------------------- resume

def test_an_interrupted_sweep_resumes_with_only_the_missing_points(reference: tuple[Path, Path],
                                                                   tmp_path: Path) -> None:
    study_path, results = reference
    study = load_study(study_path)
    out = tmp_path / "out"
    first = sweep.run_sweep(study, out, workers=1, limit=3)
    assert first.status == "limited" and len(first.ran) == 3
    before = {r["point"]: r for r in _rows(out / "results.csv")}
    second = sweep.run_sweep(study, out, workers=2)
    assert second.status == "completed" and second.skipped == 3
    assert sorted(second.ran) == sorted(p.id for p in expand(study) if p.id not in before)
    after = {r["point"]: r for r in _rows(out / "results.csv")}
    assert all(after[k] == v for k, v in before.items())  # kept as they were, timing included
    assert _without_timing(out / "results.csv") == _without_timing(results)
    third = sweep.run_sweep(study, out, workers=2)
    assert third.ran == [] and third.skipped == 8


def test_a_killed_sweep_resumes_and_a_torn_last_line_is_rerun(reference: tuple[Path, Path], tmp_path: Path) -> None:
    study_path, results = reference
    out = tmp_path / "out"
    code = ("import sys; import canarm.sweep as sweep; "
            f"sweep.run_sweep(sweep.load_study({str(study_path)!r}), {str(out)!r}, workers=1, "
            "on_row=lambda row: __import__('time').sleep(0.3))")
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            lines = (out / "results.csv").read_text().splitlines() if (out / "results.csv").exists() else []
            if len(lines) >= 1 + 3:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    done = [ln.split(",")[0] for ln in (out / "results.csv").read_text().splitlines()[1:]]
    assert 3 <= len(done) < 8
    with open(out / "results.csv", "a") as f:  # as if killed in the middle of a write
        f.write("deadbeef00000000,99,0,10,0.0")
    outcome = sweep.run_sweep(load_study(study_path), out, workers=1)
    assert outcome.skipped == len(done)
    assert len(outcome.ran) == 8 - len(done) and not set(outcome.ran) & set(done)
    assert _without_timing(out / "results.csv") == _without_timing(results)


@pytest.mark.parametrize("workers", [1, 2])
def test_a_stop_request_ends_the_sweep_and_a_rerun_completes_it(reference: tuple[Path, Path], tmp_path: Path,
                                                                 workers: int) -> None:
    study_path, results = reference
    study = load_study(study_path)
    out = tmp_path / "out"
    stop, seen = StopFlag(), []

    def on_row(row: dict) -> None:
        seen.append(row["point"])
        if len(seen) == 2:
            stop.request("test")

    first = sweep.run_sweep(study, out, workers=workers, stop=stop, on_row=on_row)
    assert first.status == "interrupted"
    # Nothing new is submitted; what the pool already holds (at most 2 x workers) finishes.
    assert 2 <= len(first.ran) <= (2 if workers == 1 else 2 + 2 * workers)
    second = sweep.run_sweep(study, out, workers=2)
    assert second.skipped == len(first.ran) and len(second.ran) == 8 - len(first.ran)
    assert _without_timing(out / "results.csv") == _without_timing(results)


def test_nothing_is_submitted_once_a_row_of_the_same_batch_has_set_stop(monkeypatch: pytest.MonkeyPatch) -> None:
    # On a busy host several points finish between two waits; a row that sets stop must end the
    # submissions for the rest of that batch too (they went on, so up to 8 of 8 points ran)
    import concurrent.futures as cf

    submitted: list[int] = []

    class Immediate:  # every point done at once: the whole window completes in one batch
        def __init__(self, **_kw: object) -> None:
            pass

        def __enter__(self) -> "Immediate":
            return self

        def __exit__(self, *_exc: object) -> None:
            return None

        def submit(self, fn: object, task: int) -> cf.Future:
            submitted.append(task)
            f: cf.Future = cf.Future()
            f.set_result({"point": task})
            return f

    monkeypatch.setattr(engines.cf, "ProcessPoolExecutor", Immediate)
    monkeypatch.setattr(engines, "_process_context", lambda: None)
    stop, rows = StopFlag(), []
    for row in engines.run_processes(list(range(8)), workers=2, stop=stop):
        rows.append(row["point"])
        if len(rows) == 2:
            stop.request("test")
    assert submitted == [0, 1, 2, 3, 4, 5]  # the window of 4, then one for each row before the stop
    assert sorted(rows) == submitted  # what the pool held finished as rows: 2 + 2 x workers at most


def test_ctrl_c_to_the_process_group_stops_a_pool_sweep(reference: tuple[Path, Path], tmp_path: Path) -> None:
    """As a terminal's Ctrl-C does: SIGINT to the sweep and its worker processes at once."""
    study_path, results = reference
    out = tmp_path / "out"
    code = ("import time; import canarm.sweep as sweep; from canarm.interrupt import StopFlag, stop_on_signals\n"
            "flag = StopFlag()\n"
            "with stop_on_signals(flag):\n"
            f"    o = sweep.run_sweep(sweep.load_study({str(study_path)!r}), {str(out)!r}, workers=2, stop=flag,\n"
            "                        on_row=lambda row: time.sleep(0.4))\n"
            "print(o.status, len(o.ran))\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / "results.csv").exists() and len((out / "results.csv").read_text().splitlines()) >= 3:
                break
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        stdout, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    status, ran = stdout.split()
    assert proc.returncode == 0 and status == "interrupted" and 2 <= int(ran) < 8
    outcome = sweep.run_sweep(load_study(study_path), out, workers=2)
    assert outcome.skipped == int(ran) and len(outcome.ran) == 8 - int(ran)
    assert _without_timing(out / "results.csv") == _without_timing(results)


# ---------------------------------------------------------------- failed points are rows

def test_an_invalid_point_is_a_failed_row_and_the_others_complete(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture) -> None:
    study = _write(tmp_path, _study(grid={"controller.alpha": [5, 25, 10]}, samples=1))
    out = tmp_path / "out"
    assert sweep.cmd_sweep(_args(study, out, "--workers", "2")) == 0
    rows = _table(out / "results.csv")
    assert [r["controller.alpha"] for r in rows] == ["5", "25", "10"]
    bad = rows[1]
    assert bad["status"] == "invalid" and bad["failed"] == "true"
    assert bad["reason"] == "controller.alpha[0]: SPR condition (18) needs 0 < alpha < kv, got alpha = 25, kv = 20"
    assert bad["final_m1"] == "" and bad["rms_e1_rad"] == ""
    assert all(r["status"] == "completed" and r["failed"] == "false" for r in (rows[0], rows[2]))
    printed = capsys.readouterr().out
    assert "1 of 3 failed" in printed and "SPR condition" in printed
    assert (out / "convergence_vs_controller_alpha.png").stat().st_size > 10_000
    assert (out / "summary.txt").read_text().startswith("sweep t: 3 points, 2 completed, 1 failed")


def test_an_engine_error_on_one_point_is_a_row_with_its_reason(tmp_path: Path, monkeypatch) -> None:
    import canarm.run.lockstep

    real = canarm.run.lockstep.run_lockstep

    def flaky(s, *a, **k):
        if s.controller.gamma.m1 == 20:
            raise FloatingPointError("overflow in the plant")
        return real(s, *a, **k)

    monkeypatch.setattr(canarm.run.lockstep, "run_lockstep", flaky)
    study = load_study(_write(tmp_path, _study(grid={"controller.gamma": [10, 20, 30]}, samples=1)))
    outcome = sweep.run_sweep(study, tmp_path / "out", workers=1)
    assert outcome.status == "completed" and outcome.failed == 1
    bad = outcome.rows[1]
    assert bad["status"] == "error" and bad["reason"].startswith("FloatingPointError: overflow in the plant (at ")


# ---------------------------------------------------------------- Monte-Carlo and plots

def test_monte_carlo_study_writes_its_distribution_plots(tmp_path: Path) -> None:
    study = _write(tmp_path, _study(grid=None, samples=4, random={
        "plant.m2": {"distribution": "uniform", "low": 2.0, "high": 6.0},
        "controller.initial.m1": {"distribution": "uniform", "low": 1.0, "high": 5.0},
    }))
    out = tmp_path / "out"
    assert sweep.cmd_sweep(_args(study, out, "--workers", "1")) == 0
    rows = _table(out / "results.csv")
    assert len(rows) == 4 and len({r["plant.m2"] for r in rows}) == 4
    assert all(float(r["true_m2"]) == float(r["plant.m2"]) for r in rows)
    for name in ("mc_convergence.png", "mc_final_error.png", "mc_servo_error.png", "mc_scatter.png"):
        assert (out / name).stat().st_size > 10_000, name


def test_two_axis_study_writes_heat_maps(reference: tuple[Path, Path]) -> None:
    from canarm.sweep.plots import write_plots

    study_path, results = reference
    rows = _rows(results)
    paths = write_plots(results.parent, load_study(study_path), rows)
    assert [p.name for p in paths] == ["heatmap_convergence.png", "heatmap_servo_error.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)
