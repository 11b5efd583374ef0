"""``canarm bench``: speed figures, measured side by side in one run and printed as ratios.

Timing on a shared machine is noisy, so every figure is the median of ``--repeats`` and is set
against a floor measured in the same run (issue 10's acceptance figures, targets for the paper
scenario):

* lockstep with all outputs, in this process: the run as ``canarm run`` does it (trace.csv and
  bus.log during the loop; report.json and the PNGs after it, `canarm.run.command.write_outputs`),
  as the loop's time (target <= 1.2 s for 30 s, >= 25x real time) and the outputs' time after it;
* the whole ``canarm run`` process (``python -m canarm.cli run ... -q`` into a temporary
  directory): interpreter start-up, imports, the run and every output; target <= 2.0 s;
* lockstep without outputs (set-up and loop only), and the outputs' cost as the ratio of the
  two runs' whole times (set-up to the last PNG against set-up and loop); target <= 1.25x;
* the lockstep cycle (the all-outputs loop's time per cycle) against the median
  `AdaptiveComputedTorque.update`, measured between the same repeats: the ratio is the figure to
  trust on a noisy host, as both sides slow down together (target <= 4x);
* the python-can floor: the same frame traffic (SYNC, 2 x RPDO1, 2 x TPDO1, 2 x TPDO2 every
  ``bus.tpdo2_every`` cycles) sent and received on two ``virtual`` buses with no work at all,
  per cycle; the ratio says how much of a lockstep cycle python-can's own cost would be;
* real time (``--no-realtime`` skips it; `canarm.hil.bench`): one run on ``virtual`` (drives in
  a thread) and one on ``udp_multicast`` (two processes, inside ``scripts/in-private-net``),
  each with its floors measured in the same run: loop jitter p99 against the wake-up floor,
  missed cycles against the floor's, round-trip p99 against the raw echo floor, the command
  latency against ``update()`` alone, the verdict; ``--load`` repeats them under a CPU hog;
  and the highest rate of 1, 2, 4, 5, 8, 10 kHz that runs ``--realtime-seconds`` with no
  missed cycle (and feedback in time).

The first in-process repeat pays the one-off imports (matplotlib among them); the median of
three does not, and the whole-process figure does, as every ``canarm run`` does.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import can

from protocol.message import Frame

from . import scenario as scn
from .compiled import describe
from .run.lockstep import run_lockstep
from .run.setup import build


def _lockstep_once(s: scn.Scenario, with_outputs: bool) -> tuple[float, float]:
    """One run: (the loop's seconds, the whole seconds from set-up to the last output)."""
    from .run.command import write_outputs

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        r = run_lockstep(s, Path(d) if with_outputs else None)
        if r.status != "completed":
            raise RuntimeError(f"benchmark run failed: {r.error}")
        if with_outputs:
            write_outputs(Path(d), r)  # report.json and the PNGs, as canarm run writes them
        return r.wall_s, time.perf_counter() - t0


def _speed(s: scn.Scenario, runs: list[tuple[float, float]]) -> dict[str, float]:
    sim_s = s.timing.duration_s
    loop = statistics.median(r[0] for r in runs)
    whole = statistics.median(r[1] for r in runs)
    # wall_s_*: the loop alone (trace.csv and bus.log are written during it), as r.wall_s
    return {"simulated_s": sim_s, "wall_s_median": loop, "wall_s_min": min(r[0] for r in runs),
            "whole_s_median": whole, "after_loop_s_median": statistics.median(r[1] - r[0] for r in runs),
            "speed_factor": sim_s / loop, "cycle_us": loop / (sim_s * s.timing.rate_hz) * 1e6}


def process_wall(scenario: str, sets: list[str], repeats: int) -> dict[str, float]:
    """Wall seconds of whole ``canarm run`` processes (interpreter start-up to exit, every output)."""
    walls = []
    if Path(scenario).exists():
        scenario = str(Path(scenario).resolve())
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as d:
            cmd = [sys.executable, "-m", "canarm.cli", "run", scenario, *(f"--set={x}" for x in sets), "--out", d, "-q"]
            t0 = time.perf_counter()
            # run from the temporary directory: the installed canarm (compiled or not, as this
            # process imports it), not a checkout's source that may be the working directory
            done = subprocess.run(cmd, cwd=d, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            walls.append(time.perf_counter() - t0)
        if done.returncode != 0:
            last = (done.stderr.strip().splitlines() or ["(no message)"])[-1]
            raise RuntimeError(f"benchmark process failed (exit {done.returncode}): {last}")
    return {"wall_s_median": statistics.median(walls), "wall_s_min": min(walls), "command": " ".join(cmd[1:-2])}


def python_can_floor(cycles: int, tpdo2_every: int, n_nodes: int = 2) -> float:
    """Microseconds per cycle of the lockstep frame pattern on python-can's virtual bus alone
    (one bus carrying all ``n_nodes`` drives' frames)."""
    a = can.Bus(interface="virtual", channel="canarm-bench-floor", preserve_timestamps=True)
    b = can.Bus(interface="virtual", channel="canarm-bench-floor", preserve_timestamps=True)
    try:
        # the frames canarm sends (protocol.message.Frame), reused: python-can's cost alone
        sync = Frame.standard(0x080, b"\x01", 0.0)
        nodes = range(1, n_nodes + 1)
        rpdo = [Frame.standard(0x200 + n, bytes(4), 0.0) for n in nodes]
        tpdo1 = [Frame.standard(0x180 + n, bytes(8), 0.0) for n in nodes]
        tpdo2 = [Frame.standard(0x280 + n, bytes(7), 0.0) for n in nodes]
        t0 = time.perf_counter()
        for c in range(cycles):
            a.send(sync)
            while b.recv(0.0) is not None:
                pass
            for m in tpdo1:
                b.send(m)
            if c % tpdo2_every == 0:
                for m in tpdo2:
                    b.send(m)
            while a.recv(0.0) is not None:
                pass
            for m in rpdo:
                a.send(m)
        return (time.perf_counter() - t0) / cycles * 1e6
    finally:
        a.shutdown()
        b.shutdown()


def controller_compute(s: scn.Scenario, cycles: int) -> dict[str, float]:
    """Per-call time of the controller's update on a recorded-like state sequence."""
    setup = build(s)
    ctl = setup.controller()
    from controller.adaptive import JointState

    times = []
    period = setup.period_s
    pc = time.perf_counter_ns
    for k in range(cycles):
        d = setup.trajectory(k * period)
        st = JointState(tuple(x + 1e-4 for x in d.position), tuple(v - 1e-3 for v in d.velocity))
        t0 = pc()
        ctl.update(k * period, period, st)
        times.append(pc() - t0)
    times.sort()
    q = lambda f: times[min(len(times) - 1, int(f * len(times)))] / 1e3  # noqa: E731
    return {"median_us": q(0.5), "p99_us": q(0.99), "max_us": times[-1] / 1e3}


def analyze_cpu_us_per_frame(s: scn.Scenario, repeats: int) -> tuple[int, float]:
    """`canarm analyze` of this scenario's lockstep bus.log (reading, statistics, report; no
    plots): (frames, CPU µs a frame, the median of ``repeats``)."""
    from .analyze.engine import Analysis
    from .analyze.mapping import Mapping
    from .analyze.reader import open_capture
    from .analyze.report import build_report

    with tempfile.TemporaryDirectory() as d:
        r = run_lockstep(s, Path(d))
        if r.status != "completed":
            raise RuntimeError(f"benchmark run failed: {r.error}")
        times, n = [], 0
        for _ in range(repeats):
            t0 = time.process_time()
            a = Analysis(open_capture(Path(d) / "bus.log"), Mapping())
            a.run()
            build_report(a, float(s.bus.bitrate), "bench", None, None)
            times.append(time.process_time() - t0)
            n = a.capture.frames
    return n, statistics.median(times) / n * 1e6


def identify_cpu_s(s: scn.Scenario, repeats: int) -> float | None:
    """`canarm identify` of this scenario's lockstep bus.log (no plot): CPU seconds per 60 s
    simulated, the median of ``repeats``; None when the run is shorter than one period of its
    trajectory (nothing to identify from)."""
    from .identify.engine import run_identification
    from .identify.filters import trajectory_period_s
    from .run.setup import build

    period = trajectory_period_s(build(s).trajectory)
    if period is not None and s.timing.duration_s < period[0] * 1.2:
        return None
    with tempfile.TemporaryDirectory() as d:
        r = run_lockstep(s, Path(d))
        if r.status != "completed":
            raise RuntimeError(f"benchmark run failed: {r.error}")
        times = []
        for _ in range(repeats):
            t0 = time.process_time()
            run_identification(str(Path(d) / "bus.log"), s, None)
            times.append(time.process_time() - t0)
    return statistics.median(times) / s.timing.duration_s * 60.0
#: The joints scaling row: a packaged scenario per number of joints (no 7-joint arm is packaged).
SCALING = ((2, "paper"), (6, "ur5-payload"))


def joints_scaling(seconds: float, repeats: int) -> list[dict[str, Any]]:
    """Lockstep cycle cost (all outputs, the loop's time) against the number of joints: each of
    `SCALING` run ``seconds`` long, the median of ``repeats``."""
    out = []
    for n, name in SCALING:
        s = scn.load(name, [f"timing.duration_s={seconds:g}"])
        sp = _speed(s, [_lockstep_once(s, with_outputs=True) for _ in range(repeats)])
        out.append({"joints": n, "scenario": name, **sp})
    return out


def run(args: Any) -> int:
    s = scn.load(args.scenario, args.set or [])
    repeats = args.repeats
    paper = s.name == "paper"
    build = describe()
    print(f"canarm bench: scenario {s.name}, {s.timing.duration_s:g} s at {s.timing.rate_hz:g} Hz, "
          f"median of {repeats} runs; {build}", file=sys.stderr)
    # Interleaved, so that a busy spell on the machine hits each figure and its reference alike.
    full_runs, bare_runs, computes, ratios = [], [], [], []
    for _ in range(repeats):
        full_runs.append(_lockstep_once(s, with_outputs=True))
        bare_runs.append(_lockstep_once(s, with_outputs=False))
        computes.append(controller_compute(s, 20_000))
        ratios.append(full_runs[-1][0] / (s.timing.duration_s * s.timing.rate_hz) * 1e6 / computes[-1]["median_us"])
    full, bare = _speed(s, full_runs), _speed(s, bare_runs)
    compute = {k: statistics.median(c[k] for c in computes) for k in ("median_us", "p99_us")}
    compute["max_us"] = max(c["max_us"] for c in computes)
    cycle_over_update = statistics.median(ratios)
    outputs_cost = full["whole_s_median"] / bare["whole_s_median"]
    process = process_wall(args.scenario, list(args.set or []), repeats)
    n_nodes = sum(len(b.nodes) for b in s.bus.buses) or len(s.bus.nodes)
    floor_us = statistics.median(python_can_floor(20_000, s.bus.tpdo2_every, n_nodes) for _ in range(repeats))
    analyze_frames, analyze_us = analyze_cpu_us_per_frame(s, repeats)
    identify_s = identify_cpu_s(s, repeats)
    arms_s = getattr(args, "arms_seconds", 10.0)
    scaling = joints_scaling(arms_s, repeats) if paper and arms_s > 0 else []
    results = {
        "build": build,
        "lockstep": full,
        "lockstep_no_outputs": bare,
        "outputs_cost": outputs_cost,
        "canarm_run_process": process,
        "cycle_over_update": cycle_over_update,
        "python_can_floor_us_per_cycle": floor_us,
        "controller_compute_us": compute,
        "analyze_us_per_frame": analyze_us,
        "identify_cpu_s_per_60s": identify_s,
        "joints_scaling": scaling,
    }
    sim = f"{full['simulated_s']:g} s"
    target = "; target >= 25x" if paper else "; target >= 8x" if s.name == "ur5-payload" else ""
    rows = [
        ("lockstep speed, all outputs (canarm run)", f"{full['speed_factor']:.1f}x real time",
         f"loop {full['wall_s_median']:.2f} s for {sim}{target}; then report.json and PNGs "
         f"{full['after_loop_s_median']:.2f} s"),
        ("canarm run, whole process", f"{process['wall_s_median']:.2f} s wall",
         f"python -m canarm.cli run, interpreter start to exit{'; target <= 2.5 s' if paper else ''}"),
        ("lockstep speed, no outputs", f"{bare['speed_factor']:.1f}x real time",
         f"loop {bare['wall_s_median']:.2f} s; outputs cost {outputs_cost:.2f}x (set-up to last output)"
         + ("; target <= 1.25x" if paper else "")),
        ("lockstep cycle", f"{full['cycle_us']:.1f} us",
         f"{full['cycle_us'] / floor_us:.2f}x the python-can floor{' (target <= 1.0x)' if paper else ''}, "
         f"{cycle_over_update:.2f}x the controller's update"),
        ("python-can virtual-bus floor", f"{floor_us:.1f} us/cycle",
         f"{floor_us / full['cycle_us']:.0%} of a lockstep cycle"),
        ("controller compute per cycle", f"{compute['median_us']:.1f} us median",
         f"p99 {compute['p99_us']:.1f} us, max {compute['max_us']:.1f} us"),
        ("canarm analyze of the run's bus.log", f"{analyze_us:.2f} us/frame",
         f"{analyze_frames:,} frames, CPU; 1 M frames in {analyze_us:.1f} s (target <= 10 s)"),
        ("canarm identify of the run's bus.log",
         f"{identify_s:.2f} s per 60 s" if identify_s is not None else "not measured",
         "CPU, per 60 s simulated (target <= 5 s)" if identify_s is not None else
         "the run is shorter than one period of its trajectory"),
    ]
    by_n = {r["joints"]: r for r in scaling}
    if 6 in by_n:
        u = by_n[6]
        rows.append(("ur5-payload lockstep, all outputs", f"{u['speed_factor']:.1f}x real time",
                     f"loop {u['wall_s_median']:.2f} s for {u['simulated_s']:g} s; target >= 8x"))
    if scaling:
        rows.append(("lockstep cycle by joints", " / ".join(f"{r['cycle_us']:.0f}" for r in scaling) + " us",
                     ", ".join(f"{r['joints']} joints ({r['scenario']})" for r in scaling)
                     + f", {arms_s:g} s each, all outputs; 7 joints: no 7-joint arm is packaged"))
    if getattr(args, "realtime", True):
        from .hil.bench import realtime_figures

        rt, rt_rows = realtime_figures(s, args.realtime_seconds, load=getattr(args, "load", False))
        results["realtime"] = rt
        rows += rt_rows
    w = max(len(r[0]) for r in rows)
    for name, value, note in rows:
        print(f"{name:<{w}}  {value:>20}  {note}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0
