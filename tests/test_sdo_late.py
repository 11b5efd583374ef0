"""The master's SDO client against correct servers that answer late, on bus time (no wall
clock): every answer 60 ms or 120 ms after its request, a late answer to an attempt the client
gave up on, answers to other requests, and expedited answers longer than the object."""

from __future__ import annotations

import struct

import pytest

from controller.commissioning import Commissioner, CommissioningError, Expect
from controller.sdo_client import SdoTransfer
from protocol import sdo as ps
from tests.test_commissioning import NODE, _drive, _plan


def _late_run(c: Commissioner, answer, late_s: float, period_s: float = 0.001, limit_s: float = 60.0) -> list:
    """Bus time in steps of ``period_s``: each request is answered ``late_s`` after it was sent
    by ``answer(request, t)`` (None: no answer).  Returns every request sent, with its time."""
    t = 0.0
    sent = [(t, r) for r in c.start(t)]
    pending = [(t + late_s, r) for _, r in sent]
    while not c.done:
        t = round(t + period_s, 9)
        if t > limit_s:
            raise AssertionError("commissioning did not finish")
        due = [r for when, r in pending if when <= t + 1e-9]
        pending = [(when, r) for when, r in pending if when > t + 1e-9]
        out: list[bytes] = []
        for req in due:
            a = answer(req, t)
            if a is not None:
                out += c.on_response(a, t)
        out += c.step(t)
        sent += [(t, r) for r in out]
        pending += [(t + late_s, r) for r in out if r[0] >> 5 != 4]  # an abort needs no answer
    return sent


@pytest.mark.parametrize("late_ms", [60, 120])
def test_default_timeout_meets_a_server_that_answers_late(late_ms: int) -> None:
    """The default (500 ms, CANopenNode's client) meets drives that take 60 or 120 ms; on
    main's 50 ms every transfer timed out."""
    objects, server = _drive()
    c = Commissioner(_plan())  # the default timeout and retries
    sent = _late_run(c, lambda req, t: server.handle(req, t), late_ms / 1e3)
    assert c.error is None and c.found is not None
    assert not [r for _, r in sent if r[0] == 0x80], "no transfer timed out"
    assert objects[(0x6061, 0)] == 10 and objects[(0x1017, 0)] == 20
    assert c.seconds == pytest.approx(c.transfers * late_ms / 1e3, rel=0.05)


def test_the_scenario_default_is_500_ms() -> None:
    from canarm import scenario as scn
    from canarm.commission.plans import commissioners

    assert [c.timeout_s for c in commissioners(scn.load("paper"))] == [0.5, 0.5]


def _counting_server():
    """A correct server of 0x1000 whose every answer carries the number of the request it
    answers (1, 2, ...): which answer the client took is then visible."""
    count = 0

    def answer(req: bytes, t: float) -> bytes:
        nonlocal count
        count += 1
        r = ps.decode_request(req)
        # CiA 402 (0x0192) in the low 16 bits, which the master checks; the count above them
        return ps.encode_response(ps.UploadResponse(r.index, r.sub, True, 4, struct.pack("<I", 0x0192 | count << 16)))
    return answer


def test_a_late_answer_is_never_taken_for_the_retrys() -> None:
    """Timeout 100 ms, the server 120 ms late: the first attempt's answer comes 20 ms after
    it was given up; it is dropped, the retry waits out a quiet timeout, and the transfer
    fails in one line naming how late the answer came -- it never takes answer 1 for
    attempt 2."""
    c = Commissioner(_plan(expect=Expect()), timeout_s=0.1, retries=1)
    with pytest.raises(CommissioningError) as err:
        _late_run(c, _counting_server(), 0.120)
    msg = str(err.value)
    assert msg.startswith(f"node {NODE}: 0x1000:00 Device type") and "no answer within 100 ms (2 attempts" in msg
    assert "an answer came 120 ms after its request: raise drives.3.sdo_timeout_ms" in msg
    assert c.transfers == 1 and c.found is None and c.strays == 1


def test_after_a_late_answer_the_retry_gets_its_own() -> None:
    """The first answer comes 150 ms late (timeout 100 ms), later ones 60 ms: the value taken is
    the retry's own answer (request 2), not the late one (request 1)."""
    answers = _counting_server()
    c = Commissioner(_plan(expect=Expect()), timeout_s=0.1, retries=1)
    t = 0.0
    c.start(t)
    first = None
    got: list[int] = []
    for step in range(1, 400):
        t = step * 0.001
        if step == 150:  # the first attempt's answer, given up on at 100 ms
            first = answers(ps.encode_request(ps.InitiateUpload(0x1000, 0)), t)
            assert c.on_response(first, t) == []
        out = c.step(t)
        for req in out:
            if req[0] == 0x40:  # the retry, sent after 100 ms of quiet
                got.append(step)
        if got and step == got[0] + 60:
            c.on_response(answers(ps.encode_request(ps.InitiateUpload(0x1000, 0)), t), t)
            break
    assert got == [201]  # timed out at 101 ms (strictly later than 100), then 100 ms of quiet
    assert c._op is not None and c._op.index == 0x1018  # 0x1000 done, identity next
    assert c.found is None and c.transfers == 2
    assert c.strays == 1 and c.error is None


def test_answers_to_other_requests_are_dropped() -> None:
    tr = SdoTransfer(0x1018, 1)
    tr.first()
    other = ps.encode_response(ps.UploadResponse(0x1000, 0, True, 4, b"\x92\x01\x02\x00"))
    ack = ps.encode_response(ps.DownloadResponse(0x1018, 1))
    refusal = ps.encode_response(ps.Abort(0x1017, 0, 0x06090030))
    for late in (other, ack, refusal):
        assert tr.on_response(late) is None and not tr.done
    assert tr.strays == 3
    assert tr.on_response(ps.encode_response(ps.UploadResponse(0x1018, 1, True, 4, b"\xa4\x0c\x00\x00"))) is None
    assert tr.done and tr.value == b"\xa4\x0c\x00\x00"


@pytest.mark.parametrize("sized", [False, True])
def test_an_expedited_answer_longer_than_the_object_is_cut(sized: bool) -> None:
    """0x1017 is a U16; the server answers four bytes (a U32), with or without the size: the
    master takes the first two, as python-canopen's client does."""
    objects, server = _drive()

    def answer(req: bytes, t: float) -> bytes | None:
        r = ps.decode_request(req)
        if isinstance(r, ps.InitiateUpload) and (r.index, r.sub) == (0x1017, 0):
            value = struct.pack("<I", objects[(0x1017, 0)])
            return ps.encode_response(ps.UploadResponse(0x1017, 0, True, 4 if sized else None, value))
        return server.handle(req, t)

    c = Commissioner(_plan())
    _late_run(c, answer, 0.001)
    assert c.error is None and c.done and objects[(0x1017, 0)] == 20


@pytest.mark.parametrize("late_s", [0.06, 0.12])
def test_a_lockstep_run_whose_drives_answer_sdo_late(late_s: float) -> None:
    """The drives' every SDO answer held 60 or 120 ms (fault injection, bus time): bring-up
    takes 68 such round trips per drive and the run is the run without the delay (the arm
    stands still until the first enable)."""
    from canarm import scenario as scn
    from canarm.run.lockstep import run_lockstep
    from canarm.run.report import build_report

    base = build_report(run_lockstep(scn.load("paper", ["timing.duration_s=2", "output.plots=false"])))
    late = build_report(run_lockstep(scn.load("paper", [
        "timing.duration_s=2", "output.plots=false",
        f"faults=[{{kind: delay, frames: [SDO], from: drive, delay_s: {late_s}}}]"])))
    assert late["status"] == "completed", late["error"]
    assert not [e for e in late["events"] if e["source"] == "controller" and "abort" in e["detail"]]
    for node in ("1", "2"):
        assert late["drives"]["commissioning_s"][node] == pytest.approx(76 * (late_s + 0.001), rel=0.02)
    assert late["parameters"]["final"] == base["parameters"]["final"]
    assert late["tracking"]["rms_error_rad"] == base["tracking"]["rms_error_rad"]
