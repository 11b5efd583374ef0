"""A verdict a user can act on: each cause of a "NOT fit" verdict comes with its first remedy
(`canarm.hil.remedies`), the docs list every remedy of every cause, and ``--strict`` turns a
"NOT fit" verdict into exit status 3 for a CI gate."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from canarm.cli import main
from canarm.hil.command import exit_status
from canarm.hil.remedies import LABELS, REMEDIES, SEE, Context, causes, with_remedies
from canarm.hil.verdict import gap_summary, long_cut_s, run_verdict
from canarm.usage import EXIT_INTERRUPTED, EXIT_NOT_FIT, EXIT_OK, EXIT_RUN_FAILED

ROOT = Path(__file__).resolve().parent.parent
T = 1e-3
FIFO = ({"setting": "sched_fifo", "applied": True, "detail": "SCHED_FIFO priority 80"},)
NO_FIFO = ({"setting": "sched_fifo", "applied": False, "detail": "SCHED_FIFO 80 refused: EPERM"},)


def _gaps(sync: np.ndarray, rpdo: np.ndarray, k: float = 1.5, rpdo_s: float = 0.010, period_s: float = T) -> dict:
    cut = long_cut_s(period_s, k, rpdo_s)
    return {"basis": "test", "sync": gap_summary(sync, period_s, cut), "rpdo": {"1": gap_summary(rpdo, period_s, cut)}}


def _missed(own: int = 0, host: int = 0, cycles: int = 10_000) -> dict:
    possible = cycles + own + host
    return {"total": own + host, "own": own, "host": host, "unattributed": 0, "own_percent": 100 * own / possible,
            "host_percent": 100 * host / possible, "unattributed_percent": 0.0}


def _line_remedies(line: str) -> str:
    assert ". First remedy: " in line and line.endswith(f"({SEE})"), line
    return line.split(". First remedy: ", 1)[1]


def test_every_cause_of_a_not_fit_verdict_names_its_first_remedy() -> None:
    t = np.arange(5000) * T
    t[1000:] += 0.0008  # a SYNC gap of 1.8 periods: trips 1.5 periods; a 0.8 ms stall fits at 500 Hz
    v = run_verdict(1000.0, _gaps(t, np.arange(5000) * T), 1.5, 0.010, missed=_missed(own=50, host=30))
    assert v["fit"] is False and causes(v) == ["canarm", "host", "sync"]
    out = with_remedies(v, Context(interface="udp_multicast", settings=FIFO, compiled=True))
    assert [r["cause"] for r in out["remedies"]] == ["canarm", "host", "sync"]
    tail = _line_remedies(out["line"])
    assert out["line"].startswith(v["line"])  # the causes as before, then what to do
    for r in out["remedies"]:
        assert f"for {LABELS[r['cause']]}, {r['remedy']}" in tail
    rem = {r["cause"]: r["remedy"] for r in out["remedies"]}
    assert rem["canarm"].startswith("a lower rate (--set timing.rate_hz=500")
    assert "isolcpus" in rem["host"] and "--cpu" in rem["host"]
    assert rem["sync"] == "a lower rate: these stalls fit at 500 Hz (--set timing.rate_hz=500)"


def test_the_first_remedy_follows_what_the_run_knows() -> None:
    v = run_verdict(1000.0, _gaps(np.arange(3000) * T, np.arange(3000) * T), 1.5, 0.010,
                    missed=_missed(own=50, host=30))
    pure = with_remedies(v, Context(interface="udp_multicast", settings=NO_FIFO, compiled=False))
    rem = {r["cause"]: r["remedy"] for r in pure["remedies"]}
    assert rem["canarm"].startswith("install canarm compiled (pip install .")
    assert "rtprio" in rem["host"] and "limits.conf" in rem["host"]
    virtual = with_remedies(v, Context(interface="virtual", settings=FIFO, compiled=True))
    assert "a process of their own" in virtual["remedies"][0]["remedy"]


def test_a_watchdog_shorter_than_a_period_and_a_stall_no_rate_can_hold() -> None:
    t = np.arange(3000) * T
    tiny = run_verdict(1000.0, _gaps(t, t, rpdo_s=0.0005), 1.5, 0.0005, missed=_missed())
    out = with_remedies(tiny, Context())
    assert out["cause"] == "watchdogs" and causes(tiny) == ["rpdo"]
    assert out["remedies"][0]["remedy"].startswith("drive.rpdo_timeout_ms 0.5 ms is not longer than one period (1 ms)")
    stalled = t.copy()
    stalled[1500:] += 0.028
    long = with_remedies(run_verdict(1000.0, _gaps(stalled, t), 1.5, 0.010), Context())
    assert long["fit_at_hz"] is None
    sync = long["remedies"][0]["remedy"]
    assert sync.startswith("the host stalls for up to 28.0 ms") and "PREEMPT_RT" in sync
    assert "drive.sync_timeout_periods" in sync


def test_a_fit_or_unknown_verdict_keeps_its_line() -> None:
    t = np.arange(3000) * T
    fit = run_verdict(1000.0, _gaps(t, t), 1.5, 0.010, missed=_missed())
    assert fit["fit"] is True
    assert with_remedies(fit, Context()) == {**fit, "remedies": []}
    unknown = run_verdict(1000.0, None, 1.5, 0.010)
    assert with_remedies(unknown, Context())["line"] == unknown["line"]


def test_every_cause_has_a_remedy_and_a_place_in_the_docs() -> None:
    page = (ROOT / "docs" / "realtime-timing.md").read_text()
    assert "## Making a host fit" in page
    section = page.split("## Making a host fit", 1)[1].split("\n## ", 1)[0]
    for cause in REMEDIES:
        assert f"`{cause}`" in section, f"the docs' Making a host fit says nothing of cause {cause!r}"
    for what in ("isolcpus", "governor", "rtprio", "steal", "PREEMPT_RT", "timing.rate_hz",
                 "drive.sync_timeout_periods", "drive.rpdo_timeout_ms", "run-queue", "probe"):
        assert what in section, what
    # a real fit example from this project's runs
    assert re.search(r"host verdict at \d+ Hz: fit for these drives", section)


@pytest.mark.parametrize("status,fit,strict,rc", [
    ("completed", True, True, EXIT_OK),
    ("completed", None, True, EXIT_OK),  # unknown (canarm control alone): not a proven NOT fit
    ("completed", False, True, EXIT_NOT_FIT),
    ("stopped", False, True, EXIT_NOT_FIT),  # a drive faulted on the stall the verdict names
    ("stopped", True, True, EXIT_RUN_FAILED),
    ("completed", False, False, EXIT_OK),  # without --strict a rehearsal reports, it does not gate
    ("stopped", False, False, EXIT_RUN_FAILED),
    ("interrupted", False, True, EXIT_INTERRUPTED),
])
def test_exit_status_of_a_realtime_run(status: str, fit: bool | None, strict: bool, rc: int) -> None:
    assert exit_status(status, {"fit": fit}, strict) == rc


def _rt(tmp_path: Path, *extra: str) -> tuple[int, dict]:
    out = tmp_path / "rt"
    rc = main(["run", "--realtime", "--duration", "0.5", "--out", str(out), "--floor-cycles", "0", "--quiet",
               "--no-plots", *extra])
    return rc, json.loads((out / "report.json").read_text())


def test_strict_exits_3_on_a_not_fit_verdict(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # an RPDO watchdog of half a period: every RPDO1 gap trips it, whatever the host does
    rc, r = _rt(tmp_path, "--strict", "--set", "drive.rpdo_timeout_ms=0.5")
    captured = capsys.readouterr()
    v = r["verdict"]
    assert rc == EXIT_NOT_FIT == 3, (r["status"], r["error"], v["line"])
    assert v["fit"] is False and "rpdo" in causes(v)
    assert "canarm: the verdict is NOT fit (--strict): exit 3" in captured.err
    assert v["line"] in captured.out
    assert "for the RPDO1 gaps, drive.rpdo_timeout_ms 0.5 ms is not longer than one period" in v["line"]


def test_strict_exits_0_on_a_fit_verdict(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture) -> None:
    """A fit verdict cannot be had on demand from a shared 2-core host, so the run's verdict is
    the one its measurements would give on a quiet one: the same wiring, a fit verdict."""
    import canarm.hil.report as rep

    def quiet(rate_hz: float, gaps: dict | None, *args: object, **kw: object) -> dict:
        t = np.arange(500) / rate_hz
        g = gap_summary(t, 1 / rate_hz, 1.1 / rate_hz)
        return run_verdict(rate_hz, {"basis": "test", "sync": g, "rpdo": {"1": g, "2": g}}, 200.0, 0.5,
                           missed=_missed())

    monkeypatch.setattr(rep, "run_verdict", quiet)
    rc, r = _rt(tmp_path, "--strict", "--set", "drive.sync_timeout_periods=200", "--set", "drive.rpdo_timeout_ms=500",
                "--set", "controller.max_missed_feedback=200", "--set", "controller.heartbeat_timeout_ms=2000")
    assert r["verdict"]["fit"] is True
    assert rc == (EXIT_OK if r["status"] == "completed" else EXIT_RUN_FAILED), (r["status"], r["error"])
    assert "NOT fit" not in capsys.readouterr().err


def test_the_cli_reference_documents_exit_3() -> None:
    page = (ROOT / "docs" / "cli.md").read_text()
    head = page.split("<!-- cli-reference:begin", 1)[0]
    assert re.search(r"\b3\b[^.]*--strict[^.]*NOT fit", head), "docs/cli.md's exit statuses do not name 3"
    from canarm.cli import make_parser

    sub = next(a for a in make_parser()._actions if hasattr(a, "choices") and isinstance(a.choices, dict))
    for name in ("run", "control"):
        (strict,) = [a for a in sub.choices[name]._actions if "--strict" in a.option_strings]
        assert "exit status 3" in strict.help, name


def test_every_cause_the_verdict_can_name_has_a_remedy() -> None:
    """The causes the verdict module writes (``"cause": "..."``, and the watchdogs it judges)
    are REMEDIES' keys: a new cause without a first remedy fails here."""
    src = (ROOT / "canarm" / "hil" / "verdict.py").read_text()
    named = set(re.findall(r'"cause": "(\w+)"', src)) | set(re.findall(r'\(\("(\w+)", sync_streams', src)) \
        | set(re.findall(r'\("(\w+)", rpdo_streams', src))
    assert {"canarm", "host", "sync", "rpdo"} <= named
    assert named <= set(REMEDIES), named - set(REMEDIES)
