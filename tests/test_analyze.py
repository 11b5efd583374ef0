"""``canarm analyze``: a capture's CANopen timing report, checked against canarm's own runs
(lockstep: frame counts and load equal; real time: SYNC period error and round trip agree
with the run's timing report), against captures built frame by frame (SDO, EMCY, NMT,
missing frames, several buses, other file formats), on bad input, across chunk boundaries,
and run.mcap read back with the mcap reader.
"""

from __future__ import annotations

import csv
import gzip
import json
from pathlib import Path

import can
import numpy as np
import pytest

from canarm.analyze import stats
from canarm.analyze.engine import Analysis
from canarm.analyze.mapping import Mapping
from canarm.analyze.reader import open_capture
from canarm.analyze.report import build_report
from canarm.cli import main
from protocol import sdo
from protocol.dispatch import encode
from protocol.emcy import Emcy
from protocol.heartbeat import Heartbeat
from protocol.nmt import NmtState
from protocol.od import DEVICE_NAME

TOLERANT = ["--set", "drive.sync_timeout_periods=200", "--set", "drive.rpdo_timeout_ms=500",
            "--set", "controller.max_missed_feedback=200", "--set", "controller.heartbeat_timeout_ms=2000"]


def _analyze(capture: Path, out: Path, *extra: str) -> dict:
    assert main(["analyze", str(capture), *extra, "--out", str(out), "--quiet", "--no-plots"]) == 0
    return json.loads((out / "report.json").read_text())


def _one_line_exit_2(capsys: pytest.CaptureFixture, argv: list[str], needle: str) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err, err
    assert err.startswith("canarm: error: "), err  # one prefix for every command's errors
    return err


# ---------------------------------------------------------------------------- lockstep run
@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("lockstep") / "run"
    assert main(["run", "paper", "--duration", "2", "--out", str(out), "--quiet", "--no-plots", "--mcap"]) == 0
    return out


def test_a_lockstep_bus_log_says_simulated_time_has_no_latency(lockstep_run: Path, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture) -> None:
    """Every frame of a lockstep cycle has its SYNC's time: the summary and the report say the
    capture is on simulated time instead of printing latencies of 0.0 and a '-'."""
    from canarm.analyze.report import SIMULATED_TIME

    capsys.readouterr()
    assert main(["analyze", str(lockstep_run / "bus.log"), "paper", "--out", str(tmp_path), "--no-plots"]) == 0
    printed = capsys.readouterr().out
    (b,) = json.loads((tmp_path / "report.json").read_text())["buses"]
    assert b["simulated_time"] is True and b["rtt_us"]["max"] == 0.0
    assert f"latencies: none measured — {SIMULATED_TIME}" in printed
    assert "lockstep" in SIMULATED_TIME and "rtt" not in printed and "command latency" not in printed
    assert "p50 0.0/0.0" not in printed and "TPDO 0 missing;" in printed


def test_lockstep_bus_log_frame_counts_and_load_equal_the_runs_report(lockstep_run: Path, tmp_path: Path) -> None:
    run = json.loads((lockstep_run / "report.json").read_text())["bus"]
    r = _analyze(lockstep_run / "bus.log", tmp_path / "a", "paper")
    (b,) = r["buses"]
    assert b["frames"] == run["frames"]
    assert b["frames_total"] == run["frames_total"]
    assert b["seconds"] == pytest.approx(run["seconds"], rel=1e-12)
    assert b["load_percent"] == pytest.approx(run["load_percent"], rel=1e-12)
    assert b["bitrate"] == run["bitrate"]
    assert r["capture"]["bad_lines"] == 0 and r["capture"]["stopped"] is None
    assert b["unknown_ids"] == {} and b["unmapped_pdo_ids"] == {} and b["length_mismatches"] == {}
    assert {1, 2} <= set(b["nodes"])
    # lockstep: every frame of a cycle carries the cycle's time, the SYNC grid is exact
    assert b["sync_period_us"]["max"] == b["sync_period_us"]["min"] == 1000.0
    assert b["sync_jitter_us"]["max"] == 0.0 and b["sync_gaps"] == 0
    for n in ("1", "2"):
        x = b["per_node"][n]
        assert x["tpdo_latency_last_us"]["max"] == 0.0
        assert x["rpdo_slack_us"]["p0.1"] == 1000.0
        assert x["rpdo_misses"] == 0 and x["rpdo_late"] == 0
        assert {k: v["missing"] for k, v in x["tpdo_missing"].items()} == {"TPDO1": 0, "TPDO2": 0}
        assert x["tpdo_missing"]["TPDO2"]["every_syncs"] == 20  # bus.tpdo2_every
        # the heartbeat of the 0x1017 write (pre-operational), then the one at NMT start
        assert [s["state"] for s in x["nmt_states"]][:3] == ["boot-up", "pre-operational", "operational"]
        assert x["heartbeat"]["expected_from"] == "capture" and x["heartbeat"]["gaps"] == 0
        # the mapping the commissioning wrote, read from the capture's own SDO downloads
        assert x["heartbeat"]["expected_ms"] == 100.0
        assert b["mapping"][n]["TPDO1"]["entries"] == ["0x6064:00/32", "0x606C:00/32"]
        assert b["mapping"][n]["TPDO1"]["source"] == "capture"
    assert r["sdo"]["transfers"] > 0 and r["sdo"]["aborts"] == 0 and r["sdo"]["undecodable_frames"] == 0


def test_the_same_capture_in_other_formats_and_gzip_gives_the_same_counts(lockstep_run: Path, tmp_path: Path) -> None:
    msgs = list(can.LogReader(str(lockstep_run / "bus.log")))
    base = _analyze(lockstep_run / "bus.log", tmp_path / "log")["buses"][0]
    for suffix, writer in ((".asc", can.ASCWriter), (".blf", can.BLFWriter), (".trc", can.TRCWriter)):
        path = tmp_path / f"capture{suffix}"
        w = writer(str(path))
        for m in msgs:
            w.on_message_received(m)
        w.stop()
        (b,) = _analyze(path, tmp_path / suffix[1:])["buses"]
        assert b["frames"] == base["frames"], suffix
        assert b["load_percent"] == pytest.approx(base["load_percent"], rel=1e-9), suffix
        assert b["syncs"] == base["syncs"]
    gz = tmp_path / "bus.log.gz"
    gz.write_bytes(gzip.compress((lockstep_run / "bus.log").read_bytes()))
    (b,) = _analyze(gz, tmp_path / "gz")["buses"]
    assert b["frames"] == base["frames"] and b["load_percent"] == base["load_percent"]


def test_chunk_boundaries_do_not_change_any_figure(lockstep_run: Path) -> None:
    def run(chunk: int) -> dict:
        a = Analysis(open_capture(lockstep_run / "bus.log", chunk_frames=chunk), Mapping())
        a.run()
        return build_report(a, 1e6, "test", None, None)

    whole, pieces = run(10**7), run(97)
    whole["capture"].pop("path"), pieces["capture"].pop("path")
    assert json.dumps(whole, sort_keys=True) == json.dumps(pieces, sort_keys=True)


def test_run_mcap_reads_back_frames_joints_and_schemas(lockstep_run: Path) -> None:
    from jsonschema import Draft202012Validator
    from mcap.reader import make_reader

    lines = [x for x in (lockstep_run / "bus.log").read_text().splitlines() if x.strip()]
    with open(lockstep_run / "trace.csv", newline="") as fh:
        trace = list(csv.DictReader(fh))
    counts: dict[str, int] = {}
    joints: list[list[float]] = []
    statuses: set[str] = set()
    with open(lockstep_run / "run.mcap", "rb") as fh:
        reader = make_reader(fh)
        validators = {}
        for schema, channel, message in reader.iter_messages():
            v = validators.get(schema.id)
            if v is None:
                v = validators[schema.id] = Draft202012Validator(json.loads(schema.data))
            body = json.loads(message.data)
            v.validate(body)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/joint_states":
                joints.append(body["position_measured_rad"])
                assert body["error_rad"] == [float(trace[len(joints) - 1][f"e{j}"]) for j in (1, 2)]
            if channel.topic == "/can/canarm/frames" and counts[channel.topic] == 1:
                first = lines[0].split()
                assert body["id"] == int(first[2].split("#")[0], 16)
                assert bytes(body["data"]) == bytes.fromhex(first[2].split("#")[1])
            if channel.topic.endswith("/status"):
                statuses.add(body["state"])
    assert counts["/can/canarm/frames"] == len(lines)
    assert joints == [[float(r["q1"]), float(r["q2"])] for r in trace]
    assert counts["/torque_command"] == counts["/parameter_estimates"] == len(trace)
    assert counts["/node/1/TPDO1"] > 0 and "operation enabled" in statuses


def _mcap_topics(path: Path) -> dict[str, list[dict]]:
    """Every message of an MCAP file by topic, each validated against its channel's schema."""
    from jsonschema import Draft202012Validator
    from mcap.reader import make_reader

    out: dict[str, list[dict]] = {}
    validators: dict[int, Draft202012Validator] = {}
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            v = validators.get(schema.id)
            if v is None:
                v = validators[schema.id] = Draft202012Validator(json.loads(schema.data))
            body = json.loads(message.data)
            v.validate(body)
            out.setdefault(channel.topic, []).append(body)
    return out


def test_analyze_mcap_of_a_capture_holds_its_frames_and_decoded_pdos(lockstep_run: Path, tmp_path: Path) -> None:
    r = _analyze(lockstep_run / "bus.log", tmp_path / "a", "--mcap")
    (b,) = r["buses"]
    topics = _mcap_topics(tmp_path / "a" / "run.mcap")
    assert len(topics["/can/canarm/frames"]) == b["frames_total"]
    tpdo1 = topics["/node/1/TPDO1"]
    assert len(tpdo1) == b["frames"]["TPDO1"] // 2
    # the fields by the captured mapping: position (counts) and velocity, signed as 0x6064/0x606C are
    lines = [x.split()[2] for x in (lockstep_run / "bus.log").read_text().splitlines() if " 181#" in x]
    first = bytes.fromhex(lines[-1].split("#")[1])
    assert tpdo1[-1]["fields"] == {"0x6064:00": int.from_bytes(first[:4], "little", signed=True),
                                   "0x606C:00": int.from_bytes(first[4:], "little", signed=True)}
    states = [m["state"] for m in topics["/node/2/status"]]
    assert states[0] == "switch on disabled" and "operation enabled" in states


def test_mcap_without_the_package_is_one_line(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture,
                                               tmp_path: Path) -> None:
    import builtins

    real = builtins.__import__

    def no_mcap(name: str, *a, **k):  # type: ignore[no-untyped-def]
        if name == "mcap" or name.startswith("mcap."):
            raise ImportError("no mcap")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_mcap)
    _one_line_exit_2(capsys, ["run", "paper", "--duration", "0.1", "--mcap", "--out", str(tmp_path / "r")],
                     "canarm[mcap]")
    log = tmp_path / "x.log"
    log.write_text("(0.000000) can0 080#\n")
    _one_line_exit_2(capsys, ["analyze", str(log), "--mcap", "--out", str(tmp_path / "a")], "canarm[mcap]")


# ---------------------------------------------------------------------------- real-time run
def test_realtime_bus_log_agrees_with_the_runs_timing_report(tmp_path: Path) -> None:
    """Tolerance 1 µs (+ 1 ns for timing.csv's rounding): bus.log prints times to the
    microsecond, and each figure is a difference of two of them, each within 0.5 µs of the
    value the run measured.  The run's figures and bus.log's come from the same clock
    readings (the SYNC's wake-up, the TPDO1's bus timestamp), so the host's load moves both
    alike and the agreement does not depend on it."""
    out = tmp_path / "rt"
    assert main(["run", "--realtime", "--duration", "1.5", "--out", str(out), "--floor-cycles", "0", "--quiet",
                 "--no-plots", "--mcap", *TOLERANT]) == 0
    t = json.loads((out / "report.json").read_text())["timing"]
    r = _analyze(out / "bus.log", tmp_path / "a", "paper", "--cycles")
    (b,) = r["buses"]
    tol = 1.001
    assert b["simulated_time"] is False  # a real-time bus.log has latencies
    # SYNC: |interval - period| of the wake-ups, the run's period_error_us
    pe, sj = t["period_error_us"], b["sync_jitter_us"]
    assert sj["n"] == pe["n"]
    for k in ("p50", "p99", "p999", "max"):
        assert abs(sj[k] - pe[k]) <= tol, (k, sj, pe)
    # round trip SYNC -> the cycle's last TPDO1, cycle by cycle against timing.csv, for the
    # cycles where both this and the previous cycle's TPDO1s came inside their own SYNC
    # window (a late TPDO1 is matched by sequence in the run, by window on a wire)
    with open(out / "timing.csv", newline="") as fh:
        run_rtt = {round(float(x["t_bus_s"]) * 1e6): float(x["rtt_us"]) if x["rtt_us"] else None
                   for x in csv.DictReader(fh)}
    per_cycle: dict[int, list[float]] = {}
    with open(tmp_path / "a" / "cycles.csv", newline="") as fh:
        for x in csv.DictReader(fh):
            if x["last_tpdo1_us"]:
                per_cycle.setdefault(round(float(x["t_sync_s"]) * 1e6), []).append(float(x["last_tpdo1_us"]))
    syncs = sorted(run_rtt)
    compared = 0
    for prev, now, nxt in zip(syncs, syncs[1:], syncs[2:]):
        a, p = run_rtt[now], run_rtt[prev]
        if a is None or p is None or a >= nxt - now or p >= now - prev:
            continue
        assert len(per_cycle.get(now, [])) == 2, (now, per_cycle.get(now))
        assert abs(max(per_cycle[now]) - a) <= tol, (now, per_cycle[now], a)
        compared += 1
    answered = sum(v is not None for v in run_rtt.values())
    assert compared >= 0.5 * answered > 0, (compared, answered)
    # run.mcap's timing channel: one message a cycle, the run's own figures
    topics = _mcap_topics(out / "run.mcap")
    timing = topics["/timing"]
    assert len(timing) == len(run_rtt)
    assert [m["rtt_us"] for m in timing] == [run_rtt[k] for k in syncs]
    cmd = [m["command_latency_us"] for m in timing if m["command_latency_us"] is not None]
    assert len(cmd) == t["command_latency_us"]["n"]
    assert np.median(cmd) == pytest.approx(t["command_latency_us"]["p50"], abs=1e-6)


# ---------------------------------------------------------------------------- built captures
def _line(t: float, cob: int, data: bytes, chan: str = "can0") -> str:
    return f"({t:.6f}) {chan} {cob:03X}#{data.hex().upper()}\n"


def _hb(t: float, node: int, state: NmtState, chan: str = "can0") -> str:
    return _line(t, *encode(Heartbeat(node, state)), chan=chan)


def test_sdo_emcy_nmt_and_missing_frames_are_decoded(tmp_path: Path) -> None:
    L = [_hb(0.0, 3, NmtState.BOOTUP), _hb(0.001, 3, NmtState.PRE_OPERATIONAL)]
    t = 0.002

    def req(d: bytes) -> None:
        nonlocal t
        L.append(_line(t, 0x603, d))
        t += 0.0005

    def resp(d: bytes) -> None:
        nonlocal t
        L.append(_line(t, 0x583, d))
        t += 0.0005

    # expedited download of 0x1017 = 50 ms (the heartbeat the analysis then expects)
    req(sdo.encode_request(sdo.InitiateDownload(0x1017, 0, True, 2, (50).to_bytes(2, "little"))))
    resp(sdo.encode_response(sdo.DownloadResponse(0x1017, 0)))
    # segmented upload of 0x1008
    name = DEVICE_NAME.encode()
    req(sdo.encode_request(sdo.InitiateUpload(0x1008, 0)))
    resp(sdo.encode_response(sdo.UploadResponse(0x1008, 0, False, len(name), b"")))
    toggle = 0
    for i in range(0, len(name), 7):
        req(sdo.encode_request(sdo.UploadSegment(toggle)))
        resp(sdo.encode_response(sdo.UploadSegmentResponse(toggle, i + 7 >= len(name), name[i:i + 7])))
        toggle ^= 1
    # a refused write: abort with its CiA 301 text
    req(sdo.encode_request(sdo.InitiateDownload(0x6060, 0, True, 1, b"\x07")))
    resp(sdo.encode_response(sdo.Abort(0x6060, 0, 0x06090030)))
    L.append(_line(t, 0x000, bytes([0x01, 3])))  # NMT start node 3
    # 100 SYNC cycles at 2 ms: TPDO1 100 µs after, RPDO1 500 µs after; cycle 40 has no TPDO1,
    # cycle 60 no RPDO1; SYNC 80 is missing on the bus
    for k in range(100):
        ts = 1.0 + k * 0.002
        if k == 80:
            continue
        L.append(_line(ts, 0x080, b""))
        if k != 40:
            L.append(_line(ts + 0.0001, 0x183, bytes(8)))
        if k != 60:
            L.append(_line(ts + 0.0005, 0x203, bytes(4)))
        if k % 25 == 0:
            L.append(_hb(ts + 0.0009, 3, NmtState.OPERATIONAL))
    L.append(_line(1.1003, *encode(Emcy(3, 0x8130, 0x11))))
    L.append(_line(1.1004, 0x183, bytes(5)))  # a TPDO1 of the wrong length
    L.append(_line(1.1005, 0x6F0, b"\x01"))  # an id no one owns
    path = tmp_path / "built.log"
    path.write_text("".join(L))
    r = _analyze(path, tmp_path / "a")
    (b,) = r["buses"]
    assert b["nodes"] == [3]
    assert b["sync_period_nominal_us"] == 2000.0 and b["sync_gaps"] == 1
    assert b["unknown_ids"] == {"0x6F0": 1}
    assert b["length_mismatches"] == {"0x183": {"frames": 1, "expected": 8}}
    x = b["per_node"]["3"]
    assert x["tpdo_latency_first_us"]["p50"] == pytest.approx(100.0)
    assert x["rpdo_slack_us"]["p50"] == pytest.approx(1500.0)
    # cycle 40; a missing SYNC asks for no TPDO (it is counted as a SYNC gap)
    assert x["tpdo_missing"]["TPDO1"]["missing"] == 1
    assert x["rpdo_misses"] == 1  # cycle 60
    assert x["heartbeat"]["expected_ms"] == 50.0 and x["heartbeat"]["expected_from"] == "capture"
    assert x["heartbeat"]["gaps"] >= 1  # 1 ms boot-up -> 1 s; 50 ms each after
    assert [s["state"] for s in x["nmt_states"]] == ["boot-up", "pre-operational", "operational"]
    (e,) = x["emcy"]
    assert e["code"] == "0x8130" and "heartbeat" in e["text"] and "communication" in e["register_text"]
    assert b["nmt_commands"][0]["command"] == "start" and b["nmt_commands"][0]["node"] == 3
    transfers = r["sdo"]["list"]
    assert [(x["index"], x["direction"], x["mode"]) for x in transfers] == [
        ("0x1017", "download", "expedited"), ("0x1008", "upload", "segmented"), ("0x6060", "download", "expedited")]
    assert bytes.fromhex(transfers[1]["hex"]).decode() == DEVICE_NAME
    assert transfers[2]["abort"] == {"code": "0x06090030", "text": sdo.abort_meaning(0x06090030)}
    assert r["sdo"]["aborts"] == 1


def test_a_remap_mid_capture_reads_each_frame_by_the_mapping_in_force_when_it_came(tmp_path: Path) -> None:
    # TPDO2 of node 3 flows with the default 7-byte mapping, then the drive is commissioned again
    # with statusword + torque actual (4 bytes): all in one chunk, each frame by its own mapping
    L = [_hb(0.0, 3, NmtState.OPERATIONAL)]
    for k in range(20):
        L += [_line(0.01 + k * 0.002, 0x080, b""), _line(0.0101 + k * 0.002, 0x283, bytes(7))]
    t = 0.1
    for sub, value, size in ((0, 0, 1), (1, 0x60410010, 4), (2, 0x60770010, 4), (0, 2, 1)):
        L.append(_line(t, 0x603, sdo.encode_request(sdo.InitiateDownload(0x1A01, sub, True, size,
                                                                          value.to_bytes(size, "little")))))
        L.append(_line(t + 0.0002, 0x583, sdo.encode_response(sdo.DownloadResponse(0x1A01, sub))))
        t += 0.001
    for k in range(20):
        L += [_line(0.2 + k * 0.002, 0x080, b""), _line(0.2001 + k * 0.002, 0x283, bytes(4))]
    path = tmp_path / "remap.log"
    path.write_text("".join(L))
    (b,) = _analyze(path, tmp_path / "a")["buses"]
    assert b["length_mismatches"] == {} and b["unmapped_pdo_ids"] == {}
    assert b["frames"]["TPDO2"] == 40


def test_several_interfaces_are_several_buses(tmp_path: Path) -> None:
    L = []
    for k in range(50):
        L.append(_line(k * 0.001, 0x080, b"", "can0"))
        L.append(_line(k * 0.001 + 0.0002, 0x181, bytes(8), "can0"))
        L.append(_line(k * 0.002, 0x080, b"", "can1"))
        L.append(_line(k * 0.002 + 0.0003, 0x182, bytes(8), "can1"))
    (tmp_path / "two.log").write_text("".join(sorted(L, key=lambda s: float(s[1:s.index(")")]))))
    r = _analyze(tmp_path / "two.log", tmp_path / "a")
    a, b = r["buses"]
    assert (a["channel"], a["nodes"], a["sync_period_nominal_us"]) == ("can0", [1], 1000.0)
    assert (b["channel"], b["nodes"], b["sync_period_nominal_us"]) == ("can1", [2], 2000.0)
    assert a["per_node"]["1"]["tpdo_latency_first_us"]["p50"] == pytest.approx(200.0)
    assert b["per_node"]["2"]["tpdo_latency_first_us"]["p50"] == pytest.approx(300.0)


def test_an_eds_mapping_decodes_a_capture_without_commissioning(tmp_path: Path) -> None:
    acme = Path(__file__).with_name("data") / "acme-cst-drive.eds"
    L = []
    for k in range(20):
        L.append(_line(k * 0.001, 0x080, b""))
        L.append(_line(k * 0.001 + 0.0001, 0x185, bytes(6)))  # this vendor's TPDO1: statusword, position
    (tmp_path / "c.log").write_text("".join(L))
    r = _analyze(tmp_path / "c.log", tmp_path / "a", "--eds", str(acme))
    assert r["buses"][0]["mapping"]["5"]["TPDO1"]["source"] == "eds"
    assert r["buses"][0]["mapping"]["5"]["TPDO1"]["entries"] == ["0x6041:00/16", "0x6064:00/32"]
    assert r["buses"][0]["length_mismatches"] == {} and r["buses"][0]["unmapped_pdo_ids"] == {}
    # without the EDS, canarm's default TPDO1 (8 bytes) does not fit: every frame is a mismatch
    r = _analyze(tmp_path / "c.log", tmp_path / "b")
    assert r["buses"][0]["length_mismatches"] == {"0x185": {"frames": 20, "expected": 8}}


# ---------------------------------------------------------------------------- bad input
def test_garbled_lines_are_counted_with_their_line_numbers(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    L = [_line(k * 0.001, 0x080, b"") for k in range(10)]
    L[3] = "(0.003000) can0 08G#\n"
    L[6] = "this is not a frame\n"
    (tmp_path / "g.log").write_text("".join(L) + "(0.0100")  # and a truncated last line
    assert main(["analyze", str(tmp_path / "g.log"), "--out", str(tmp_path / "a"), "--no-plots"]) == 0
    r = json.loads((tmp_path / "a" / "report.json").read_text())
    assert r["capture"]["bad_lines"] == 3
    assert [x["line"] for x in r["capture"]["examples"]] == [4, 7, 11]
    assert r["buses"][0]["syncs"] == 8
    assert "3 garbled line(s) skipped, the first at line 4" in capsys.readouterr().out


def test_a_truncated_gzip_is_analysed_up_to_the_cut(lockstep_run: Path, tmp_path: Path) -> None:
    data = gzip.compress((lockstep_run / "bus.log").read_bytes())
    (tmp_path / "cut.log.gz").write_bytes(data[: len(data) // 2])
    r = _analyze(tmp_path / "cut.log.gz", tmp_path / "a")
    assert r["capture"]["stopped"] and "line" in r["capture"]["stopped"]
    assert 0 < r["capture"]["frames"] < len((lockstep_run / "bus.log").read_text().splitlines())


def test_unknown_format_empty_and_missing_captures_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "x.bin").write_bytes(b"\x00\x01\x02 not a capture")
    _one_line_exit_2(capsys, ["analyze", str(tmp_path / "x.bin"), "--out", str(tmp_path / "a")], "unknown capture format")
    (tmp_path / "empty.log").write_text("")
    _one_line_exit_2(capsys, ["analyze", str(tmp_path / "empty.log"), "--out", str(tmp_path / "b")], "no CAN frames")
    _one_line_exit_2(capsys, ["analyze", str(tmp_path / "nope.log"), "--out", str(tmp_path / "c")], "no such capture")
    (tmp_path / "bad.blf").write_bytes(b"LOGG" + bytes(100))  # a BLF header and nothing sane
    _one_line_exit_2(capsys, ["analyze", str(tmp_path / "bad.blf"), "--out", str(tmp_path / "d")], "bad.blf")


# ---------------------------------------------------------------------------- statistics
def test_streaming_percentiles_are_exact_then_within_half_a_bin(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(3)
    v = np.rint(rng.gamma(2.0, 50_000.0, 200_000)).astype(np.int64)  # ns, a latency-like tail
    exact = stats.Sample()
    exact.add(v)
    assert exact.exact
    assert exact.percentiles([50, 99, 99.9]) == pytest.approx(list(np.percentile(v, [50, 99, 99.9])))
    monkeypatch.setattr(stats, "EXACT_MAX", 10_000)
    s = stats.Sample()
    for part in np.array_split(v, 37):
        s.add(part)
    assert not s.exact and s.n == v.size and (s.lo, s.hi) == (v.min(), v.max())
    for got, want in zip(s.percentiles([0.1, 50, 99, 99.9]), np.percentile(v, [0.1, 50, 99, 99.9])):
        assert abs(got - want) <= 50.0 + 1e-6, (got, want)
    assert s.count_above(200_000) == int(np.count_nonzero(np.rint(v / 100) * 100 > 200_000))


def test_plots_are_written(lockstep_run: Path, tmp_path: Path) -> None:
    assert main(["analyze", str(lockstep_run / "bus.log"), "--out", str(tmp_path / "p"), "--quiet"]) == 0
    for name in ("analyze_sync_jitter.png", "analyze_latency.png", "analyze_timeline.png"):
        assert (tmp_path / "p" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ---------------------------------------------------------------------------- a foreign master
def test_a_python_canopen_masters_session_captured_on_the_wire(tmp_path: Path) -> None:
    """BaseNode402 (python-canopen) commissions and runs ``canarm sim``; a bystander captures
    the wire.  The SYNC is python-canopen's timer thread at 5 ms (p402_master.SYNC_PERIOD_S):
    its median period is within 5 % of that on a loaded host (python-can's cyclic sender keeps
    absolute deadlines, so a stall moves single periods, not the median)."""
    import subprocess
    import sys

    from protocol.od import DEVICE_TYPE
    from tests.test_realtime import IN_PRIVATE_NET, _unshare_works

    if not _unshare_works():
        pytest.skip("unshare -n is not permitted here, so udp_multicast cannot be kept on this machine")
    pytest.importorskip("msgpack")
    root = Path(__file__).resolve().parent.parent
    eds = tmp_path / "canarm-drive.eds"
    assert main(["eds", "--out", str(eds)]) == 0
    p = subprocess.run([str(IN_PRIVATE_NET), sys.executable, str(root / "tests" / "interop" / "capture_p402.py"),
                        "239.74.163.2", str(eds), str(tmp_path)], capture_output=True, text=True, timeout=120,
                       cwd=root)
    assert p.returncode == 0, p.stderr[-3000:]
    capture = tmp_path / "capture.log"
    lines = [x for x in capture.read_text().splitlines() if x.strip()]
    r = _analyze(capture, tmp_path / "a")
    (b,) = r["buses"]
    assert r["capture"]["bad_lines"] == 0 and b["frames_total"] == len(lines)
    # canarm sim runs the paper's two drives; the master drives node 1, node 2 only beats
    assert b["nodes"] == [1, 2]
    assert b["per_node"]["2"]["heartbeat"]["count"] > 0 and b["per_node"]["2"]["tpdo_cycles"] == 0
    assert b["sync_period_us"]["p50"] == pytest.approx(5000.0, rel=0.05)
    assert b["unknown_ids"] == {} and b["length_mismatches"] == {} and b["unmapped_pdo_ids"] == {}
    x = b["per_node"]["1"]
    assert x["tpdo_cycles"] > 50 and x["heartbeat"]["count"] > 0
    assert "operational" in [s["state"] for s in x["nmt_states"]]
    s = r["sdo"]
    assert s["undecodable_frames"] == 0 and s["transfers"] > 10
    by = {(t["index"], t["sub"], t["direction"]): t for t in s["list"] if t["abort"] is None}
    assert by[("0x1000", 0, "upload")]["value"] == DEVICE_TYPE
    assert by[("0x1000", 0, "upload")]["mode"] == "expedited"
    name = by[("0x1008", 0, "upload")]
    assert name["mode"] == "segmented" and bytes.fromhex(name["hex"]).decode() == DEVICE_NAME
    # python-canopen's PDO save: TPDO2 made synchronous (transmission type 1), read from the capture
    assert by[("0x1801", 2, "download")]["value"] == 1
    assert b["mapping"]["1"]["TPDO2"]["transmission"] == 1 and b["mapping"]["1"]["TPDO2"]["source"] == "capture"


def test_extended_remote_fd_and_error_frames_as_python_can_writes_them(tmp_path: Path) -> None:
    msgs = [can.Message(timestamp=0.0, arbitration_id=0x080, data=b"", is_extended_id=False),
            can.Message(timestamp=0.0001, arbitration_id=0x1ABCDE0, data=b"\x01\x02", is_extended_id=True),
            can.Message(timestamp=0.0002, arbitration_id=0x181, is_remote_frame=True, dlc=8, is_extended_id=False),
            can.Message(timestamp=0.0003, arbitration_id=0x7E0, data=bytes(12), is_fd=True, is_extended_id=False),
            can.Message(timestamp=0.0004, arbitration_id=0x004, data=bytes(8), is_error_frame=True),
            can.Message(timestamp=0.001, arbitration_id=0x080, data=b"", is_extended_id=False)]
    path = tmp_path / "odd.log"
    w = can.CanutilsLogWriter(str(path), channel="can0")
    for m in msgs:
        w.on_message_received(m)
    w.stop()
    r = _analyze(path, tmp_path / "a")
    (b,) = r["buses"]
    assert r["capture"]["bad_lines"] == 0 and b["frames_total"] == len(msgs)
    assert b["error_frames"] == 1 and b["unknown_extended_ids"] == {"0x01ABCDE0": 1}
    assert b["frames"]["TPDO1"] == 1 and b["frames"]["ECHO"] == 1 and b["frames"]["SYNC"] == 2
    assert b["length_mismatches"] == {}  # a remote frame carries no data to check
