"""The vcan tier: canarm over real Linux SocketCAN interfaces (vcan0; vcan1 and vcan2 for a run
on two buses).

These tests need a kernel with SocketCAN and interfaces ``vcan0`` (``vcan1``, ``vcan2``) that
are up.  The project's machines have no SocketCAN, so ``scripts/vcan-vm`` boots a small VM that
has it, creates them, captures all their traffic with ``candump -L`` (the capture's path is in
``CANARM_CANDUMP``) and runs this file there.  Anywhere else the tests are skipped with the reason; with
``CANARM_VCAN_REQUIRED=1`` (set by scripts/vcan-vm) they fail instead, so a VM whose vcan0 is
missing cannot pass by skipping.

Timing inside the VM (software emulation) means nothing, so nothing here asserts a duration;
every check is about function: frames arrive intact, the drives enable, the arm tracks, no
frame is lost, and every frame on the wire decodes with the project DBC.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import re
import socket
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import can
import pytest

from protocol.cia402 import PowerState, state_from_statusword
from protocol.dispatch import classify, decode, encode
from protocol.frames import Function
from protocol.heartbeat import Heartbeat
from protocol.nmt import NmtCommand, NmtState
from protocol.pdo_default import decode_tpdo2

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "protocol" / "canarm.dbc"
CHANNEL = "vcan0"
NODES = (1, 2)  # the default scenario's bus.nodes

# The HIL run: `canarm run tests/vm/vcan-hil.yaml --realtime --interface socketcan --channel vcan0
# --duration 3`.  The scenario (read it for why) runs the arm at 20 Hz on a gentle task: under
# the VM's software emulation Python is 25-100x slower than on the host, so the paper's 1 kHz
# cannot be held there and the drives' SYNC watchdog rightly faults them.
# CANARM_VCAN_HIL_SET (space-separated KEY=VALUE) adds --set overrides, for experiments.
HIL_SCENARIO = ROOT / "tests" / "vm" / "vcan-hil.yaml"
HIL_DURATION_S = 3.0
# Tracking.  The bound is set against the same scenario and seed run in lockstep (no clock at
# all) by this test: its RMS error over the last second is 3.2 mrad (e1) and 2.4 mrad (e2), its
# worst 18 / 58 mrad in the first periods.  The real-time run adds the wall clock: the plant
# integrates over the measured time between SYNCs, the VM's stalls make periods long or skip
# them, and the trajectory starts one period after the brakes are released (on the host, over
# the virtual bus, no cycle missed: 2.5 / 4.2 mrad RMS, worst 39 / 117 mrad; in the VM with a
# quarter of the cycles missed, at 25 Hz: 5.6 / 17.8 mrad).  A loop that is broken is far
# worse: with the feedback gains near zero (feedforward of the exact model alone) the RMS is
# 139 / 23 mrad; without torque, or with a wrong sign or scale, the arm falls (radians).
# Bounds: RMS over the last second below 2x lockstep + 7 mrad (13.4 / 11.7 mrad); the worst
# error below 3x lockstep + 60 mrad (0.11 / 0.23 rad).
HIL_RMS_FACTOR, HIL_RMS_MARGIN_RAD = 2.0, 7e-3
HIL_MAX_FACTOR, HIL_MAX_MARGIN_RAD = 3.0, 60e-3
# The same run on two buses (bus.buses): node 1 on vcan1, node 2 on vcan2, the same bounds.
HIL_BUSES_SCENARIO = ROOT / "tests" / "vm" / "vcan-hil-buses.yaml"
BUS_CHANNELS = ("vcan1", "vcan2")


def _load_decoder():
    spec = importlib.util.spec_from_file_location("decode_capture", ROOT / "tests" / "vm" / "decode_capture.py")
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


def vcan_problem(channel: str = CHANNEL) -> str | None:
    """Why the vcan tier cannot run here, or None if it can."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"this kernel has no SocketCAN (AF_CAN socket: {exc.strerror}); run scripts/vcan-vm"
    try:
        s.bind((channel,))
    except OSError as exc:
        return f"no CAN interface {channel} ({exc.strerror}); run scripts/vcan-vm"
    finally:
        s.close()
    try:
        flags = int(Path(f"/sys/class/net/{channel}/flags").read_text(), 16)
    except (OSError, ValueError):
        flags = 1
    if not flags & 0x1:  # IFF_UP
        return f"{channel} is down (ip link set up {channel})"
    try:
        with can.Bus(interface="socketcan", channel=channel):
            pass
    except (can.CanError, OSError) as exc:
        return f"python-can cannot open a socketcan bus on {channel}: {exc}"
    return None


def _need(channel: str) -> str:
    problem = vcan_problem(channel)
    if problem is not None:
        if os.environ.get("CANARM_VCAN_REQUIRED") == "1":
            pytest.fail(f"CANARM_VCAN_REQUIRED=1 but {problem}", pytrace=False)
        pytest.skip(problem)
    return channel


@pytest.fixture(scope="module")
def vcan0() -> str:
    return _need(CHANNEL)


@pytest.fixture(scope="module")
def vcan_buses() -> tuple[str, ...]:
    return tuple(_need(ch) for ch in BUS_CHANNELS)


# --------------------------------------------------------------------------------------------
# (a) python-can's socketcan interface on vcan0
# --------------------------------------------------------------------------------------------


def _recv_exactly(bus: can.BusABC, timeout_s: float = 10.0) -> can.Message:
    msg = bus.recv(timeout=timeout_s)
    assert msg is not None, f"no frame within {timeout_s} s"
    return msg


def test_socketcan_two_buses_exchange_frames(vcan0: str) -> None:
    """Two python-can socketcan buses on vcan0: protocol frames go both ways intact.

    The frames are heartbeats of the project's protocol, so the tier's capture of vcan0 holds
    nothing the DBC does not know."""
    sent = [Heartbeat(node=1, state=NmtState.PRE_OPERATIONAL),
            Heartbeat(node=2, state=NmtState.OPERATIONAL)]
    with can.Bus(interface="socketcan", channel=vcan0) as a, can.Bus(interface="socketcan", channel=vcan0) as b:
        for tx, rx, msg in ((a, b, sent[0]), (b, a, sent[1])):
            cob, data = encode(msg)
            tx.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
            got = _recv_exactly(rx)
            assert (got.arbitration_id, bytes(got.data), got.is_extended_id, got.is_error_frame) == (cob, data, False, False)
            assert got.channel == vcan0
            assert decode(got.arbitration_id, got.data) == msg
            # the sender does not get its own frame back (receive_own_messages is off)
            assert tx.recv(timeout=0.2) is None


# --------------------------------------------------------------------------------------------
# (b) the two-process HIL over socketcan: canarm run --realtime
# --------------------------------------------------------------------------------------------

_LINE = re.compile(r"^\((?P<ts>\d+\.\d+)\) (?P<iface>\S+) (?P<id>[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#(?P<data>[0-9A-Fa-f]*)")


def _capture_path() -> Path | None:
    p = os.environ.get("CANARM_CANDUMP")
    return Path(p) if p else None


def _wait_quiet(path: Path, quiet_s: float = 1.0, limit_s: float = 30.0) -> None:
    """Wait until candump has written everything: the file stops growing for quiet_s."""
    end = time.monotonic() + limit_s
    size, since = -1, time.monotonic()
    while time.monotonic() < end:
        now = path.stat().st_size
        if now != size:
            size, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            return
        time.sleep(0.1)


def _frames_between(path: Path, t0: float, t1: float, ifaces: set[str] | None = None) -> list[str]:
    """The capture's lines with a timestamp in [t0, t1] (the guest's wall clock, which is
    candump's -L timestamp), on ``ifaces`` (default: any interface)."""
    out = []
    for line in path.read_text().splitlines():
        m = _LINE.match(line)
        if m is None:
            out.append(line)  # not a frame line: kept, so the decode check reports it
        elif t0 <= float(m["ts"]) <= t1 and (ifaces is None or m["iface"] in ifaces):
            out.append(line)
    return out


def _artifacts(tmp_path: Path, name: str) -> Path:
    """A run's output directory: in the VM's shared output directory when there is one, so
    it survives the VM for a look after a failure."""
    base = os.environ.get("CANARM_VCAN_ARTIFACTS")
    out = Path(base) / name if base else tmp_path / name
    if out.exists():
        for f in out.iterdir():
            if f.is_file():
                f.unlink()
    return out


@pytest.fixture
def hil_out(tmp_path: Path) -> Path:
    return _artifacts(tmp_path, "hil-run")


@pytest.fixture
def hil_buses_out(tmp_path: Path) -> Path:
    return _artifacts(tmp_path, "hil-buses-run")


def _frame(line: str) -> tuple[float, int, bytes]:
    m = _LINE.match(line)
    assert m is not None, f"not a candump -L frame line: {line!r}"
    return float(m["ts"]), int(m["id"], 16), bytes.fromhex(m["data"])


def _power_states(lines: list[str]) -> dict[int, list[tuple[float, PowerState]]]:
    """Per node, the power states its TPDO2 statuswords report, in order, with the time."""
    states: dict[int, list[tuple[float, PowerState]]] = {n: [] for n in NODES}
    for line in lines:
        ts, cob, data = _frame(line)
        if 0x281 <= cob <= 0x2FF and classify(cob)[0] is Function.TPDO2:
            t = decode_tpdo2(cob - 0x280, data)
            states.setdefault(t.node, []).append((ts, state_from_statusword(t.statusword)))
    return states


def _changes(seq: list[PowerState]) -> list[PowerState]:
    return [x for i, x in enumerate(seq) if i == 0 or seq[i - 1] is not x]


def _lockstep_reference(settings: list[str], out: Path, scenario: Path = HIL_SCENARIO) -> dict:
    """The same scenario and seed in lockstep (no wall clock): the tracking reference."""
    proc = subprocess.run(
        [sys.executable, "-m", "canarm.cli", "run", str(scenario), "--duration", f"{HIL_DURATION_S:g}", "--out", str(out),
         "--quiet", "--no-plots", *[a for kv in settings for a in ("--set", kv)]],
        check=False, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"lockstep reference exited {proc.returncode}: {proc.stderr[-2000:]}"
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "completed"
    return report


def _check_tracking(report: dict, ref: dict) -> None:
    tr, rtr = report["tracking"], ref["tracking"]
    assert tr["tail_s"] == rtr["tail_s"] == 1
    rms, worst = tr["rms_error_rad"], tr["max_abs_error_rad"]
    assert len(rms) == len(NODES) and all(math.isfinite(x) for x in rms + worst), tr
    for j in range(len(NODES)):
        rms_bound = HIL_RMS_FACTOR * rtr["rms_error_rad"][j] + HIL_RMS_MARGIN_RAD
        max_bound = HIL_MAX_FACTOR * rtr["max_abs_error_rad"][j] + HIL_MAX_MARGIN_RAD
        assert rms[j] < rms_bound, f"e{j + 1}: RMS over the last 1 s {rms[j]:.5f} rad, bound {rms_bound:.5f} (lockstep {rtr['rms_error_rad'][j]:.5f})"
        assert worst[j] < max_bound, f"e{j + 1}: max |error| {worst[j]:.5f} rad, bound {max_bound:.5f} (lockstep {rtr['max_abs_error_rad'][j]:.5f})"


def _run_hil(args: list[str], out: Path) -> tuple[list[str], dict]:
    settings = os.environ.get("CANARM_VCAN_HIL_SET", "").split()
    # a longer wait for the drive process to start: it needs 30-60 s under emulation
    cmd = [sys.executable, "-m", "canarm.cli", "run", *args, "--realtime",
           "--ready-timeout", os.environ.get("CANARM_READY_TIMEOUT_S", "300"),
           "--duration", f"{HIL_DURATION_S:g}", "--out", str(out), "--quiet", "--no-plots"]
    for kv in settings:
        cmd += ["--set", kv]
    proc = subprocess.run(cmd, check=False, cwd=ROOT, capture_output=True, text=True, timeout=600)
    if out.is_dir():
        (out / "stdout.txt").write_text(proc.stdout)
        (out / "stderr.txt").write_text(proc.stderr)
    assert proc.returncode == 0, (
        f"{' '.join(cmd)} exited {proc.returncode}\n--- stdout\n{proc.stdout[-3000:]}\n--- stderr\n{proc.stderr[-3000:]}")
    print(proc.stdout)  # the run's summary, shown with -s or on failure
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "completed", (report["status"], report.get("error"))
    assert report["timing"]["mode"] == "realtime"
    assert report["bus"]["lost_frames"] == 0, report["bus"]
    assert report["drives"]["nodes"] == list(NODES)
    return settings, report


def test_realtime_two_process_hil_over_socketcan(vcan0: str, hil_out: Path) -> None:
    """canarm run --realtime over vcan0: the controller here, the drives in a child process
    (canarm sim), every frame through the kernel's SocketCAN; candump sees the wire."""
    capture = _capture_path()
    if capture is None and os.environ.get("CANARM_VCAN_REQUIRED") == "1":
        pytest.fail("CANARM_VCAN_REQUIRED=1 but CANARM_CANDUMP is not set", pytrace=False)
    t0 = time.time()
    settings, report = _run_hil([str(HIL_SCENARIO), "--interface", "socketcan", "--channel", vcan0], hil_out)

    # tracking, against the lockstep reference of the same scenario (see HIL_RMS_FACTOR)
    _check_tracking(report, _lockstep_reference(settings, hil_out.parent / "hil-lockstep"))

    # the controller's own log of the frames (bus.log) decodes completely with the DBC
    decoder = _load_decoder()
    log = [line for line in (hil_out / "bus.log").read_text().splitlines() if line.strip()]
    log_decoded = decoder.decode(log, DBC)
    bad = [line for line, name in log_decoded if name is None]
    assert log and not bad, f"{len(bad)} of {len(log)} bus.log lines do not decode, e.g. {bad[:3]}"
    log_names = Counter(name for _, name in log_decoded)

    # the drives went through the CiA 402 enable sequence to Operation enabled (bus.log's TPDO2)
    for n, seq in _power_states(log).items():
        order = _changes([st for _, st in seq])
        assert PowerState.FAULT not in order, f"node {n}: {order}"
        enable = [PowerState.READY_TO_SWITCH_ON, PowerState.SWITCHED_ON, PowerState.OPERATION_ENABLED]
        it = iter(order)
        assert all(st in it for st in enable), f"node {n} did not enable in order: {[s.value for s in order]}"
        enabled = [ts for ts, st in seq if st is PowerState.OPERATION_ENABLED]
        # held Operation enabled over the run (TPDO2 comes every 20th SYNC): bus.log's
        # timestamps are the controller's clock, and only their differences are used
        assert enabled[-1] - enabled[0] >= 0.8 * HIL_DURATION_S, f"node {n}: enabled {enabled[0]} .. {enabled[-1]}"

    # the wire, as candump saw it (independent of canarm's own accounting)
    if capture is None:
        pytest.skip("CANARM_CANDUMP is not set (scripts/vcan-vm sets it): the wire capture was not checked")
    _wait_quiet(capture)
    lines = _frames_between(capture, t0, time.time(), {vcan0})
    assert lines, f"candump captured no frame of the run in {capture} after {t0}"
    # the floor probe's echo frames are a measurement, not the protocol, and not in the DBC
    echo_ids = decoder.echo_ids()
    assert echo_ids, "no echo probe ids found in protocol.echo"
    proto = [line for line in lines if not (_LINE.match(line) and int(_LINE.match(line)["id"], 16) in echo_ids)]
    decoded = decoder.decode(proto, DBC)
    bad = [line for line, name in decoded if name is None]
    assert not bad, f"{len(bad)} of {len(proto)} captured frames do not decode with {DBC.name}, e.g. {bad[:3]}"
    names = Counter(name for _, name in decoded)
    # candump saw exactly the frames the controller logged, kind by kind (bus.log covers the
    # run; the drives' heartbeats started before it, while the controller measured its floors)
    beats = {k for k in names | log_names if k.startswith("HEARTBEAT")}
    assert {k: v for k, v in names.items() if k not in beats} == {k: v for k, v in log_names.items() if k not in beats}, (
        f"capture {dict(names)} != bus.log {dict(log_names)}")
    assert all(names[k] >= log_names[k] > 0 for k in beats), (dict(names), dict(log_names))

    # one TPDO1 per drive for every SYNC while the drives are NMT operational (between the
    # controller's NMT start and stop; a SYNC right before the stop may go unanswered)
    nmt = [(i, decode(0, _frame(line)[2])) for i, (line, name) in enumerate(decoded) if name == "NMT"]
    starts = [i for i, m in nmt if m.command is NmtCommand.START]
    stops = [i for i, m in nmt if m.command is NmtCommand.STOP]
    assert starts and stops and starts[0] < stops[-1], f"NMT frames: {nmt}"
    span = Counter(name for _, name in decoded[starts[0]:stops[-1] + 1])
    syncs = span["SYNC"]
    assert syncs > 0
    for n in NODES:
        tpdo1 = span[f"TPDO1_node{n}"]
        assert syncs - 1 <= tpdo1 <= syncs, f"node {n}: {tpdo1} TPDO1 for {syncs} SYNC while operational ({dict(span)})"
        assert span[f"RPDO1_node{n}"] > 0, dict(span)

    # and on the wire, too, the drives were in Operation enabled
    for n, seq in _power_states(proto).items():
        assert PowerState.OPERATION_ENABLED in [st for _, st in seq], f"node {n}: {[st.value for _, st in seq][:10]}"


# --------------------------------------------------------------------------------------------
# (c) the same HIL on two buses (bus.buses): node 1 on vcan1, node 2 on vcan2
# --------------------------------------------------------------------------------------------


def test_realtime_hil_on_two_socketcan_buses(vcan_buses: tuple[str, ...], hil_buses_out: Path) -> None:
    """canarm run --realtime with bus.buses over vcan1 and vcan2 (--channel vcan1,vcan2): each
    bus carries its own SYNC, its drive's feedback and command, and nothing of the other's;
    candump sees on each interface exactly what bus.log lists under its name."""
    capture = _capture_path()
    if capture is None and os.environ.get("CANARM_VCAN_REQUIRED") == "1":
        pytest.fail("CANARM_VCAN_REQUIRED=1 but CANARM_CANDUMP is not set", pytrace=False)
    t0 = time.time()
    settings, report = _run_hil([str(HIL_BUSES_SCENARIO), "--interface", "socketcan",
                                 "--channel", ",".join(vcan_buses)], hil_buses_out)
    buses = report["bus"]["buses"]
    assert [x["channel"] for x in buses] == list(vcan_buses) and [x["nodes"] for x in buses] == [[1], [2]]
    cycles = report["timing"]["syncs"]
    for x in buses:
        assert x["frames"]["SYNC"] == cycles and x["drive_side"]["syncs"] == cycles, x
    _check_tracking(report, _lockstep_reference(settings, hil_buses_out.parent / "hil-buses-lockstep",
                                                HIL_BUSES_SCENARIO))

    decoder = _load_decoder()
    home = {1: vcan_buses[0], 2: vcan_buses[1]}  # each node's bus

    def by_bus(lines: list[str]) -> Counter:
        """(interface, message name) counts, heartbeats left out; every node's frames on its own bus."""
        out: Counter = Counter()
        for line, name in decoder.decode(lines, DBC):
            assert name is not None, f"does not decode with {DBC.name}: {line}"
            iface = _LINE.match(line)["iface"]
            m = re.search(r"_node(\d+)$", name)
            if m:
                assert iface == home[int(m.group(1))], f"node {m.group(1)}'s frame on {iface}: {line}"
            if not name.startswith("HEARTBEAT"):
                out[iface, name] += 1
        return out

    log = [line for line in (hil_buses_out / "bus.log").read_text().splitlines() if line.strip()]
    log_counts = by_bus(log)
    for iface in vcan_buses:
        assert log_counts[iface, "SYNC"] == cycles, dict(log_counts)
    if capture is None:
        pytest.skip("CANARM_CANDUMP is not set (scripts/vcan-vm sets it): the wire capture was not checked")
    _wait_quiet(capture)
    t1 = time.time()
    assert not [x for x in _frames_between(capture, t0, t1, {CHANNEL}) if _LINE.match(x)], \
        f"frames on {CHANNEL} during the run on {vcan_buses}"
    lines = _frames_between(capture, t0, t1, set(vcan_buses))
    echo_ids = decoder.echo_ids()
    proto = [line for line in lines if not (_LINE.match(line) and int(_LINE.match(line)["id"], 16) in echo_ids)]
    assert proto, f"candump captured no frame of the run on {vcan_buses} in {capture}"
    assert by_bus(proto) == log_counts

    # on each bus, one TPDO1 for every SYNC while its drive is NMT operational
    for n, iface in home.items():
        mine = [line for line in proto if _LINE.match(line)["iface"] == iface]
        decoded = decoder.decode(mine, DBC)
        nmt = [(i, decode(0, _frame(line)[2])) for i, (line, name) in enumerate(decoded) if name == "NMT"]
        starts = [i for i, m in nmt if m.command is NmtCommand.START]
        stops = [i for i, m in nmt if m.command is NmtCommand.STOP]
        assert starts and stops and starts[0] < stops[-1], f"{iface}: NMT frames {nmt}"
        span = Counter(name for _, name in decoded[starts[0]:stops[-1] + 1])
        assert span["SYNC"] > 0 and span["SYNC"] - 1 <= span[f"TPDO1_node{n}"] <= span["SYNC"], (iface, dict(span))
        assert span[f"RPDO1_node{n}"] > 0, (iface, dict(span))


# --------------------------------------------------------------------------------------------
# (d) commissioning a drive canarm did not write, over SocketCAN, as candump saw it
# --------------------------------------------------------------------------------------------

GEARED_EDS = ROOT / "tests" / "data" / "geared-rpm-drive.eds"  # gear, rpm, polarity; has 0x1019, 0x1006
_WROTE = re.compile(r"^  wrote    0x(?P<index>[0-9A-F]{4}):(?P<sub>[0-9A-F]{2}) .*? (?P<value>-?\d+|0x[0-9A-F]{8})(?: \(0x[0-9A-F]+\))?$")


def _sdo_transfers(proto: list[str], node: int) -> tuple[list[tuple[int, int, int]], dict[tuple[int, int], int]]:
    """The expedited SDO downloads to ``node`` in order (index, sub, value), and the value each
    expedited upload answered last, from the capture's frames."""
    downloads, uploads = [], {}
    for line in proto:
        _, cob, data = _frame(line)
        if len(data) != 8:
            continue
        cmd, index, sub = data[0], int.from_bytes(data[1:3], "little"), data[3]
        size = 4 - (cmd >> 2 & 3)
        value = int.from_bytes(data[4:4 + size], "little")
        if cob == 0x600 + node and cmd & 0xE3 == 0x23:  # initiate download, expedited, size given
            downloads.append((index, sub, value))
        elif cob == 0x580 + node and cmd & 0xE3 == 0x43:  # initiate upload response, expedited
            uploads[(index, sub)] = value
    return downloads, uploads


def test_commissioning_a_vendor_drive_over_socketcan_is_captured_and_decoded(vcan0: str, tmp_path: Path) -> None:
    """canarm control --configure-only over vcan0 against two python-canopen LocalNode drives
    from a sparse vendor EDS (gear, rpm, polarity): candump's capture decodes with the DBC,
    carries exactly the writes of the configure-only table, each read back with its value,
    0x1019 written while 0x1006 is 0, and no SYNC at all (nothing is cyclic before NMT start)."""
    import yaml

    capture = _capture_path()
    if capture is None and os.environ.get("CANARM_VCAN_REQUIRED") == "1":
        pytest.fail("CANARM_VCAN_REQUIRED=1 but CANARM_CANDUMP is not set", pytrace=False)
    scenario = tmp_path / "geared.yaml"
    # 0x6076 = 640 mNm: the largest torque limit its i16 per mille carries is 20.97 N·m (300 is refused)
    scenario.write_text(yaml.safe_dump({"name": "geared", "bus": {"nodes": list(NODES)},
                                        "drive": {"max_torque_Nm": 20}, "drives": {"default": {
        "eds": str(GEARED_EDS), "heartbeat_consumer_ms": 300, "sdo_timeout_ms": 2000, "sdo_retries": 3,
        "tpdo": {1: {"mapping": [[0x6064, 0, 32], [0x606C, 0, 32]]},
                 2: {"mapping": [[0x6041, 0, 16], [0x6077, 0, 16]], "transmission": 20}}}}}))
    values = tmp_path / "drive-values.json"
    drive = subprocess.Popen([sys.executable, str(ROOT / "tests" / "interop" / "local_drive.py"), vcan0,
                              str(GEARED_EDS), ",".join(map(str, NODES)), str(values)],
                             stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert drive.stdout is not None and drive.stdout.readline().strip() == "ready"
        t0 = time.time()
        proc = subprocess.run([sys.executable, "-m", "canarm.cli", "control", str(scenario), "--configure-only",
                               "--interface", "socketcan", "--channel", vcan0], cwd=ROOT, capture_output=True,
                              text=True, timeout=600)
        t1 = time.time()
    finally:
        drive.terminate()
        drive.wait(60)
    assert proc.returncode == 0, proc.stderr[-3000:]
    print(proc.stdout)
    table: dict[int, dict[tuple[int, int], int]] = {}
    node = None
    for line in proc.stdout.splitlines():
        m = re.match(r"^node (\d+) \(", line)
        if m:
            node = int(m.group(1))
            table[node] = {}
        w = _WROTE.match(line)
        if w and node is not None:
            table[node][(int(w["index"], 16), int(w["sub"], 16))] = int(w["value"], 0)
    assert set(table) == set(NODES) and all(len(t) > 15 for t in table.values()), table
    assert "absent: 0x6502, CST is checked by writing 0x6060 = 10 and reading 0x6061" in proc.stdout
    drive_values = json.loads(values.read_text())
    for n in NODES:
        assert drive_values[str(n)]["1019:00"] == 240 and drive_values[str(n)]["6061:00"] == 10

    if capture is None:
        pytest.skip("CANARM_CANDUMP is not set (scripts/vcan-vm sets it): the wire capture was not checked")
    _wait_quiet(capture)
    lines = _frames_between(capture, t0, t1, {vcan0})
    decoder = _load_decoder()
    decoded = decoder.decode(lines, DBC)
    bad = [line for line, name in decoded if name is None]
    assert lines and not bad, f"{len(bad)} of {len(lines)} captured frames do not decode with {DBC.name}: {bad[:3]}"
    names = Counter(name for _, name in decoded)
    assert names["SYNC"] == 0 and all(names[f"SDO_request_node{n}"] > 30 for n in NODES), dict(names)
    for n in NODES:
        downloads, uploads = _sdo_transfers(lines, n)
        final = {}
        for index, sub, value in downloads:
            final[(index, sub)] = value
        # the table's writes are the wire's (0x6060 as a signed byte), and each reads back
        assert final == {k: v & 0xFF if k == (0x6060, 0) else v & 0xFFFFFFFF for k, v in table[n].items()}, n
        for key, value in final.items():
            if key != (0x6060, 0):
                assert uploads.get(key) == value, (n, hex(key[0]), key[1], uploads.get(key), value)
        order = [(i, s, v) for i, s, v in downloads if i in (0x1006, 0x1019)]
        assert order == [(0x1006, 0, 0), (0x1019, 0, 240), (0x1006, 0, 1000)], order


# --------------------------------------------------------------------------------------------
# (e) canarm analyze of the tier's whole candump capture (after the runs above)
# --------------------------------------------------------------------------------------------


def test_canarm_analyze_decodes_every_frame_of_the_capture(vcan0: str, tmp_path: Path) -> None:
    """Every frame candump saw on vcan0, vcan1 and vcan2 during this file's tests, analysed:
    each interface a bus, every frame read and explained (no garbled line, unknown id, PDO
    without a mapping or frame of the wrong length), every node found on its bus."""
    capture = _capture_path()
    if capture is None:
        if os.environ.get("CANARM_VCAN_REQUIRED") == "1":
            pytest.fail("CANARM_VCAN_REQUIRED=1 but CANARM_CANDUMP is not set", pytrace=False)
        pytest.skip("CANARM_CANDUMP is not set (scripts/vcan-vm sets it)")
    from canarm.cli import main

    _wait_quiet(capture)
    frames_in = sum(1 for line in capture.read_text().splitlines() if _LINE.match(line))
    out = tmp_path / "analyze"
    assert main(["analyze", str(capture), "--out", str(out), "--quiet", "--no-plots"]) == 0
    r = json.loads((out / "report.json").read_text())
    assert r["capture"]["bad_lines"] == 0 and r["capture"]["stopped"] is None, r["capture"]
    buses = {b["channel"]: b for b in r["buses"]}
    assert sum(b["frames_total"] for b in buses.values()) == frames_in
    for name, b in buses.items():
        assert b["error_frames"] == 0, name
        assert b["unknown_ids"] == {} and b["unknown_extended_ids"] == {}, (name, b["unknown_ids"])
        assert b["unmapped_pdo_ids"] == {} and b["length_mismatches"] == {}, (name, b["length_mismatches"])
    assert r["sdo"]["undecodable_frames"] == 0 and r["sdo"]["transfers"] > 0
    # the drives on each bus (127: canarm's master, by its heartbeat)
    assert set(NODES) <= set(buses[vcan0]["nodes"]) <= {*NODES, 127}, buses[vcan0]["nodes"]
    if all(ch in buses for ch in BUS_CHANNELS):
        assert 1 in buses[BUS_CHANNELS[0]]["nodes"] and 2 not in buses[BUS_CHANNELS[0]]["nodes"]
        assert 2 in buses[BUS_CHANNELS[1]]["nodes"] and 1 not in buses[BUS_CHANNELS[1]]["nodes"]
    for name, b in buses.items():
        for n, x in b["per_node"].items():
            if n != "127":
                assert x["tpdo_cycles"] > 0 and "operational" in [s["state"] for s in x["nmt_states"]], (name, n)
