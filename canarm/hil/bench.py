"""``canarm bench``'s real-time figures: one run on ``virtual`` (drives in a thread) and one on
``udp_multicast`` (two processes, inside ``scripts/in-private-net``), each against its floors
measured in the same run, and the highest rate that runs without a missed cycle.

The runs use the default real-time flags (``drive.watchdogs: record``), so a stall of the
machine is counted (missed cycles, watchdog findings, the verdict) instead of ending the run.
With ``--load`` the same figures are measured again while a CPU hog keeps the other core (the
drive side's) busy, and printed next to the unloaded ones.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .loop import RealtimeOptions
from .realtime import run_realtime
from .scheduler import default_cpus
from .. import scenario as scn

RT_RATES_HZ = (1000, 2000, 4000, 5000, 8000, 10000)
UDP_GROUP = "239.74.163.2"
ROOT = Path(__file__).resolve().parent.parent.parent


def _rt_scenario(s: scn.Scenario, seconds: float, rate_hz: float | None = None) -> scn.Scenario:
    over = [f"timing.duration_s={seconds}", "timing.mode=realtime", "output.plots=false"]
    if rate_hz is not None:
        # Above 1 kHz two drives exceed 1 Mbit/s; the rate search measures the host, not a bus.
        over += [f"timing.rate_hz={rate_hz}", "bus.bitrate=8000000",
                 # The spin is at most a fifth of the period, so that a short period keeps room for feedback.
                 f"timing.spin_us={min(s.timing.spin_us, 0.2 * 1e6 / rate_hz)!r}"]
    return scn.load(s, over)


def realtime_virtual(s: scn.Scenario, floor_cycles: int | None) -> dict:
    """One real-time run on the virtual bus, in this process (drives in a thread)."""
    with tempfile.TemporaryDirectory() as d:
        report, _run = run_realtime(s, Path(d), opts=RealtimeOptions(floor_cycles=floor_cycles))
    return report


def realtime_udp(s: scn.Scenario, seconds: float) -> dict | str:
    """The same on udp_multicast, two processes, inside scripts/in-private-net; a string
    says why it could not run."""
    script = ROOT / "scripts" / "in-private-net"
    if not script.exists() or shutil.which("unshare") is None:
        return "scripts/in-private-net or unshare is not available"
    if subprocess.run([str(script), "true"], capture_output=True).returncode != 0:
        return "unshare -n is not permitted here"
    with tempfile.TemporaryDirectory() as d:
        scen = Path(d) / "bench-scenario.json"
        scen.write_text(json.dumps(s.to_dict()))
        cmd = [str(script), sys.executable, "-m", "canarm.cli", "run", str(scen), "--realtime", "--interface",
               "udp_multicast", "--channel", UDP_GROUP, "--duration", str(seconds), "--out", d, "--quiet", "--no-plots"]
        p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        try:
            return json.loads((Path(d) / "report.json").read_text())
        except (OSError, ValueError):
            return f"the udp_multicast run failed (exit {p.returncode}): {p.stderr.strip().splitlines()[-1:]}"


def rate_search(s: scn.Scenario, seconds: float) -> list[dict]:
    """The rates of RT_RATES_HZ, in order, until one misses a cycle in ``seconds``."""
    out = []
    for rate in RT_RATES_HZ:
        sr = _rt_scenario(s, seconds, rate)
        r = realtime_virtual(sr, floor_cycles=0)
        t = r["timing"]
        timeouts = t["feedback_timeouts"]
        # "Runs": no missed cycle, and feedback in time for all but 0.1 % of the cycles.
        ok = t["missed_cycles"] == 0 and timeouts <= 0.001 * t["bus_cycles"] and r["status"] == "completed"
        out.append({"rate_hz": rate, "missed_cycles": t["missed_cycles"], "feedback_timeouts": timeouts,
                    "status": r["status"], "period_error_p99_us": t["period_error_us"]["p99"],
                    "compute_p50_us": t["compute_us"]["p50"], "ok": ok})
        print(f"  rate search: {rate} Hz: missed {t['missed_cycles']}, feedback timeouts {timeouts}, {r['status']}",
              file=sys.stderr)
        if not ok:
            break
    return out


def _f(x: float | None, fmt: str = ".1f") -> str:
    return "n/a" if x is None else format(x, fmt)


def _by_cause(t: dict) -> str:
    m = t["missed"]
    if m["own"] is None:
        return f"{m['unattributed']} unattributed"
    return f"own {m['own']} ({_f(m['own_percent'], '.3f')} %), host {m['host']} ({_f(m['host_percent'], '.3f')} %)" + \
        (f", {m['unattributed']} unattributed" if m["unattributed"] else "")


def rt_rows(label: str, r: dict) -> list[tuple[str, str, str]]:
    t = r["timing"]
    fl = t["floor"]
    ratios = t["ratios"]
    cl, up = t["command_latency_us"], t["update_us"]
    return [
        (f"{label}: |period error| p99", f"{_f(t['period_error_us']['p99'], '.2f')} us",
         f"{_f(ratios['period_error_p99_over_wakeup_floor_p99'], '.2f')}x the wake-up floor "
         f"({_f(fl['wakeup_error_us']['p99'], '.2f')} us)"),
        (f"{label}: missed cycles", f"{t['missed_cycles']} of {t['bus_cycles'] + t['missed_cycles']}",
         f"{_f(ratios['missed_rate_over_wakeup_floor_missed_rate'], '.2f')}x the wake-up floor's rate "
         f"({fl['wakeup_missed_cycles']} of {fl['cycles']})"),
        (f"{label}: missed cycles by cause", _by_cause(t),
         f"host probe late p99 {_f(t['probe']['late_us']['p99'])} us, max {_f(t['probe']['late_us']['max'])} us; "
         f"{t['probe']['late_over_threshold']} wake-ups > {_f(t['probe']['threshold_us'], 'g')} us"
         if t["probe"]["available"] else f"no host probe: {t['probe']['unavailable']}"),
        (f"{label}: round trip p99", f"{_f(t['rtt_us']['p99'])} us",
         f"{_f(ratios['rtt_p99_over_echo_floor_p99'], '.2f')}x the raw echo floor ({_f(fl['echo_rtt_us']['p99'])} us)"),
        (f"{label}: command latency", f"{_f(cl['p50'])} us median",
         f"{_f(ratios['command_latency_p50_over_update_p50'], '.2f')}x update() alone ({_f(up['p50'])} us); "
         f"p99 {_f(cl['p99'])} us (last TPDO1 in -> last RPDO1 out)"),
        (f"{label}: cycle", f"{_f(t['compute_us']['p50'])} us median",
         f"p99 {_f(t['compute_us']['p99'])} us, max {_f(t['compute_us']['max'])} us (last TPDO1 in -> cycle done)"),
        (f"{label}: SYNC jitter at the drive p99", f"{_f(t['sync_jitter_us']['p99'], '.2f')} us",
         f"{_f(ratios['sync_jitter_p99_over_wakeup_floor_p99'], '.2f')}x the wake-up floor"),
        (f"{label}: verdict", "fit" if r["verdict"]["fit"] else "NOT fit", r["verdict"]["line"]),
    ]


@contextlib.contextmanager
def cpu_hog(cpu: int | None) -> Iterator[subprocess.Popen]:
    """A process that burns one CPU (``cpu``, or wherever the scheduler puts it) until the
    block ends."""
    proc = subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL)
    try:
        if cpu is not None:
            with contextlib.suppress(OSError):  # pinning is best effort; the load is what counts
                os.sched_setaffinity(proc.pid, {cpu})
        yield proc
    finally:
        proc.kill()
        proc.wait()


def _one_set(sr: scn.Scenario, seconds: float, label: str) -> tuple[dict, list[tuple[str, str, str]]]:
    results: dict[str, Any] = {}
    rows: list[tuple[str, str, str]] = []
    v = realtime_virtual(sr, floor_cycles=None)
    results["virtual"] = {"timing": v["timing"], "status": v["status"], "bus": v["bus"], "verdict": v["verdict"]}
    rows += rt_rows(f"real time{label}, virtual (thread)", v)
    u = realtime_udp(sr, seconds)
    if isinstance(u, str):
        results["udp_multicast"] = {"skipped": u}
        rows.append((f"real time{label}, udp_multicast (2 processes)", "skipped", u))
    else:
        results["udp_multicast"] = {"timing": u["timing"], "status": u["status"], "bus": u["bus"],
                                    "verdict": u["verdict"]}
        rows += rt_rows(f"real time{label}, udp_multicast (2 processes)", u)
    return results, rows


def realtime_figures(s: scn.Scenario, seconds: float, load: bool = False) -> tuple[dict, list[tuple[str, str, str]]]:
    """Real-time figures, each against its floor from the same run; with ``load``, again
    under a CPU hog on the drive side's CPU."""
    print(f"canarm bench: real time, {seconds:g} s runs (floors as long as the run, at most 10000 cycles)",
          file=sys.stderr)
    sr = _rt_scenario(s, seconds)
    results, rows = _one_set(sr, seconds, "")
    if load:
        _ctrl, other = default_cpus()
        print(f"canarm bench: the same under load (a CPU hog on CPU {other})", file=sys.stderr)
        with cpu_hog(other):
            loaded, loaded_rows = _one_set(sr, seconds, " under load")
        results["loaded"] = loaded
        rows += loaded_rows
    search = rate_search(s, seconds)
    results["rate_search"] = search
    best = max((x["rate_hz"] for x in search if x["ok"]), default=None)
    tried = ", ".join(f"{x['rate_hz'] / 1000:g} kHz " + ("ok" if x["ok"] else
                      f"missed {x['missed_cycles']}, feedback timeouts {x['feedback_timeouts']}") for x in search)
    rows.append((f"highest rate with no overrun in {seconds:g} s (virtual)",
                 f"{best:g} Hz" if best else "none", tried))
    return results, rows
