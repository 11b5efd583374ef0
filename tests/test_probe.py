"""The host probe beside a real-time run: its sleep loop, the child process, the attribution
of missed cycles to the host or to canarm, and the verdict that uses both.  Attribution and
verdict are tested on made-up timelines (exact), the probe's own loop and process only for
what holds on any host (a deadline grid, lateness never negative)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from canarm.hil.probe import PHASES, WAKING, HostProbe, ProbeRecord, attribute, probe_summary, probe_threshold_ns, run_probe
from canarm.hil.verdict import OWN_MISS_LIMIT_PERCENT, run_verdict, with_missed

P = 1_000_000  # 1 ms
T0 = 5_000_000_000


def test_the_probe_loop_sleeps_to_a_deadline_grid_and_is_never_early() -> None:
    n = [0]

    def stopped() -> bool:
        n[0] += 1
        return n[0] > 50

    d, late, skipped = run_probe(P, stopped)
    d, late = np.frombuffer(d, dtype=np.int64), np.frombuffer(late, dtype=np.int64)
    assert d.size == 50 and (late >= 0).all()
    steps = np.diff(d)
    assert (steps % P == 0).all() and (steps >= P).all()
    # every skipped deadline is counted: those between the wake-ups, and those the last one overslept
    between = int(steps.sum() // P) - d.size + 1
    assert between <= skipped <= between + int(late[-1] // P)


def test_the_probe_process_records_until_stopped(tmp_path: Path) -> None:
    probe = HostProbe(P, tmp_path / "probe.bin", cpu=None, priority=81, rt=False)
    assert probe.wait_ready(20.0) is None
    time.sleep(0.2)
    rec, why = probe.finish()
    assert why is None and rec is not None
    assert rec.deadline_ns.size >= 1 and (rec.late_ns >= 0).all() and rec.period_ns == P
    assert (np.diff(rec.deadline_ns) % P == 0).all()
    assert not (tmp_path / "probe.bin").exists()  # read, then removed
    assert [s["setting"] for s in rec.settings] == ["realtime", "gc"]  # --no-rt: asked for none


def test_a_probe_that_cannot_start_is_a_reason_not_a_crash(tmp_path: Path) -> None:
    probe = HostProbe(0, tmp_path / "probe.bin", cpu=None, priority=81, rt=False)  # period 0: refused
    probe.proc.wait(20)
    why = probe.wait_ready(20.0)
    assert why is not None and "exited with status" in why


def _probe(late_at: dict[int, int], n: int = 100) -> ProbeRecord:
    """A probe with deadlines T0 + k P, on time except ``late_at`` (deadline index: ns late)."""
    d = T0 + np.arange(n, dtype=np.int64) * P
    late = np.full(n, 20_000, dtype=np.int64)
    for k, v in late_at.items():
        late[k] = v
    return ProbeRecord(P, d, late, 0)


def _loop(skips: dict[int, int], n: int = 60) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The loop's wake-ups from T0 + 10 P, with ``skips`` (cycle: deadlines skipped before it)."""
    wake, missed, k = [], [], 10
    for c in range(n):
        m = skips.get(c, 0)
        k += m
        wake.append(T0 + k * P + 5_000)
        missed.append(m)
        k += 1
    phases = np.tile(np.array([300_000, 30_000, 20_000, 10_000], dtype=np.int64), n)
    phases[4 * 19] = 2_500_000  # cycle 19 waited 2.5 ms for feedback before its overrun
    phases[4 * 39 + 3] = 1_800_000  # cycle 39 spent 1.8 ms on records
    return np.array(wake, dtype=np.int64), np.array(missed, dtype=np.int64), phases


def test_a_miss_is_host_when_the_probe_was_late_in_the_same_window_else_own() -> None:
    wake, missed, phases = _loop({20: 2, 40: 1, 50: 3})
    # the probe was 900 µs late at deadline 31 (inside the window of cycle 19 -> 20), and
    # 200 µs late (under the threshold) near the miss at 40; on time around 50
    probe = _probe({31: 900_000, 52: 200_000})
    m = attribute(probe, wake, missed, phases, P, T0 + 10 * P)
    assert (m["total"], m["host"], m["own"], m["unattributed"]) == (6, 2, 4, 0)
    assert (m["host_events"], m["own_events"]) == (1, 2)
    assert m["threshold_us"] == probe_threshold_ns(P) / 1e3 == 250.0
    worst = m["longest_own"]
    assert [x["cycle"] for x in worst] == [49, 39]  # the overrunning cycles, most missed first
    assert worst[1]["doing"] == "records" and worst[1]["phases_us"]["records"] == 1800.0
    assert set(worst[0]["phases_us"]) == {*PHASES, WAKING} and worst[0]["missed"] == 3


def test_a_stall_that_began_before_the_window_and_reached_into_it_counts() -> None:
    wake, missed, phases = _loop({20: 2})
    # deadline 25 (5 ms before the window of cycle 19) woke 6 ms late: asleep through the window
    m = attribute(_probe({25: 6_000_000}), wake, missed, phases, P, T0 + 10 * P)
    assert (m["host"], m["own"]) == (2, 0)


def test_misses_outside_the_probes_record_are_unattributed() -> None:
    wake, missed, phases = _loop({20: 2, 58: 1})
    m = attribute(_probe({}, n=60), wake, missed, phases, P, T0 + 10 * P)  # the probe stopped at 60 ms
    assert (m["host"], m["own"], m["unattributed"]) == (0, 2, 1)
    none = attribute(None, wake, missed, phases, P, T0 + 10 * P)
    assert (none["host"], none["own"], none["unattributed"]) == (None, None, 3)


def test_probe_summary_is_the_lateness_within_the_loop() -> None:
    probe = _probe({5: 5_000_000, 50: 300_000})
    s = probe_summary(probe, None, (T0 + 10 * P, T0 + 90 * P))
    assert s["available"] and s["wakeups"] == 81 and s["late_over_threshold"] == 1
    assert s["late_us"]["max"] == 300.0 and s["late_us"]["p50"] == 20.0
    off = probe_summary(None, "not requested (--no-probe)")
    assert not off["available"] and off["unavailable"] == "not requested (--no-probe)"


def _fit_gaps() -> dict:
    from canarm.hil.verdict import gap_summary

    t = np.arange(3000) * 1e-3
    g = gap_summary(t, 1e-3, 1.1e-3)
    return {"basis": "bus timestamps", "sync": g, "rpdo": {"1": g, "2": g}}


def _missed(own: int, host: int, unattributed: int = 0, cycles: int = 52_269) -> dict:
    total = own + host + unattributed
    possible = cycles + total
    return {"total": total, "own": own, "host": host, "unattributed": unattributed,
            "own_percent": 100 * own / possible, "host_percent": 100 * host / possible,
            "unattributed_percent": 100 * unattributed / possible}


def test_the_verdict_is_never_fit_when_canarm_misses_too_many_cycles() -> None:
    gaps_fit = run_verdict(1000.0, _fit_gaps(), 200.0, 0.5)
    assert gaps_fit["fit"] is True
    # the 14.9 % of the two-process run, watchdogs widened so that the drives saw nothing
    v = run_verdict(1000.0, _fit_gaps(), 200.0, 0.5, missed=_missed(own=7792, host=0))
    assert v["fit"] is False and v["cause"] == "canarm"
    assert "canarm is too slow for this rate" in v["line"] and "12.973 %" in v["line"]
    assert v["missed"]["own_limit_percent"] == OWN_MISS_LIMIT_PERCENT


def test_host_misses_make_it_this_host_and_a_few_misses_stay_fit() -> None:
    v = run_verdict(1000.0, _fit_gaps(), 200.0, 0.5, missed=_missed(own=3, host=900))
    assert v["fit"] is False and v["cause"] == "host" and "this host" in v["line"]
    assert "canarm is too slow" not in v["line"]
    ok = run_verdict(1000.0, _fit_gaps(), 200.0, 0.5, missed=_missed(own=3, host=20))
    assert ok["fit"] is True and ok["cause"] is None and "own 0.006 %" in ok["line"]


def test_unattributed_misses_count_against_canarm() -> None:
    v = with_missed(run_verdict(1000.0, _fit_gaps(), 200.0, 0.5), _missed(own=0, host=0, unattributed=100))
    assert v["fit"] is False and v["cause"] == "canarm" and "unattributed" in v["line"]


def test_without_drive_gaps_the_misses_still_judge() -> None:
    v = run_verdict(1000.0, None, 1.5, 0.01, missed=_missed(own=500, host=0))
    assert v["fit"] is False and v["line"].startswith("host verdict at 1000 Hz: NOT fit — canarm is too slow")
    unknown = run_verdict(1000.0, None, 1.5, 0.01, missed=_missed(own=0, host=0))
    assert unknown["fit"] is None


@pytest.mark.parametrize("ctrl,sim,expect", [(1, 0, 0), (None, 0, None)])
def test_the_probe_goes_where_the_controller_is_not(ctrl: int | None, sim: int | None, expect: int | None) -> None:
    from canarm.hil.probe import probe_cpu

    assert probe_cpu(ctrl, sim) == expect


def test_a_miss_is_host_when_the_loop_waited_on_its_own_run_queue() -> None:
    """The controller's CPU taken from it (a task at its priority, the hypervisor): the probe on
    the other CPU is on time, but the loop's run-queue wait grew by 3 ms in the window."""
    wake, missed, phases = _loop({20: 2, 40: 1})
    runq = np.zeros(wake.size, dtype=np.int64)
    runq[20:] += 3_000_000  # between the SYNCs of cycles 19 and 20
    runq[40:] += 100_000  # 100 µs before the miss at 40: under the threshold
    m = attribute(_probe({}), wake, missed, phases, P, T0 + 10 * P, runq)
    assert (m["host"], m["own"]) == (2, 1)
    assert m["host_events_by"] == {"probe": 0, "run_queue": 1}
    assert m["longest_own"][0]["run_queue_wait_us"] == 100.0


def test_a_wake_up_that_came_late_is_judged_on_its_own_window() -> None:
    """The loop slept through a 5 ms stall: its wake-up for cycle 20 came 5 ms late, and the
    skip shows on cycle 21 (the scheduler counts deadlines already past when it comes to wait).
    The window starts at cycle 20's deadline, so a probe stall there makes it the host's; with
    the probe on time it is own, and what the cycle was doing is waking up."""
    wake, missed, phases = _loop({21: 5})
    wake[20] += 5_000_000
    t0 = T0 + 10 * P
    m = attribute(_probe({31: 4_000_000}), wake, missed, phases, P, t0)  # deadline 30 is cycle 20's
    assert (m["host"], m["own"]) == (5, 0)
    m = attribute(_probe({}), wake, missed, phases, P, t0)
    assert (m["host"], m["own"]) == (0, 5)
    assert m["longest_own"][0]["cycle"] == 20 and m["longest_own"][0]["doing"] == WAKING
    assert m["longest_own"][0]["phases_us"][WAKING] == pytest.approx(5005.0)
