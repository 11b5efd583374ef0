"""Interoperability (issue 8's acceptance): an independent master commissions canarm's drive,
canarm's master commissions a drive canarm did not write, wrong scaling is caught, and SDO
abuse during a run does not hurt.

The two-process tests run python-canopen and ``canarm`` over udp_multicast inside
``scripts/in-private-net`` (nothing leaves the machine), as tests/test_realtime.py does.
"""

from __future__ import annotations

import json
import random
import re
import struct
import subprocess
import sys
from pathlib import Path

import msgspec
import pytest
import yaml

from canarm import scenario as scn
from canarm.cli import main
from canarm.run.lockstep import run_lockstep
from canarm.run.report import build_report
from protocol import sdo
from protocol.od import DEVICE_NAME, DEVICE_TYPE, PRODUCT_CODE, REVISION, VENDOR_ID
from protocol.sdo import SdoAbortCode as A
from tests.test_realtime import IN_PRIVATE_NET, needs_netns  # one home for the private-namespace check

ROOT = Path(__file__).resolve().parent.parent
INTEROP = Path(__file__).with_name("interop")
ACME = Path(__file__).with_name("data") / "acme-cst-drive.eds"
GROUP = "239.74.163.2"
#: This vendor has no 0x603F: its TPDO2 carries statusword and torque only.
ACME_TPDOS = {1: {"mapping": [[0x6064, 0, 32], [0x606C, 0, 32]]},
              2: {"mapping": [[0x6041, 0, 16], [0x6077, 0, 16]], "transmission": 20}}


@needs_netns
def test_python_canopen_p402_master_drives_canarm_sim(tmp_path: Path) -> None:
    pytest.importorskip("msgpack")
    eds = tmp_path / "canarm-drive.eds"
    assert main(["eds", "--out", str(eds)]) == 0  # the master gets only the EDS
    p = subprocess.run([str(IN_PRIVATE_NET), sys.executable, str(INTEROP / "p402_master.py"), GROUP, str(eds),
                        str(tmp_path)], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    seen = json.loads(p.stdout.strip().splitlines()[-1])
    assert seen["device_type"] == DEVICE_TYPE
    assert seen["identity"] == [VENDOR_ID, PRODUCT_CODE, REVISION, 1]
    assert seen["device_name"] == DEVICE_NAME  # segmented upload
    assert seen["rated_torque_mNm"] == 100_000
    assert seen["power_on"] == {"1006": 0, "1019": 0, "1400:05": 0, "1016:01": 0}  # CiA 301's defaults
    assert seen["tpdo2_transmission"] == 1  # python-canopen's PDO save (a download sequence)
    assert seen["pdo_read"] == {"rpdo1": [0x6040, 0x6071], "tpdo1": [0x6064, 0x606C],
                                "tpdo2": [0x6041, 0x6077, 0x603F, 0x6061]}
    assert seen["op_mode"] == "CYCLIC SYNCHRONOUS TORQUE"
    assert seen["state"] == "OPERATION ENABLED"
    assert seen["position"][0] != seen["position"][1] and seen["velocity"][0] != seen["velocity"][1]
    assert seen["torque_actual"] == 400
    assert seen["final_state"] == "SWITCHED ON"
    sim = json.loads((tmp_path / "sim.json").read_text())
    assert sim["syncs"] > 50


@needs_netns
def test_canarm_configure_only_commissions_a_local_node(tmp_path: Path) -> None:
    pytest.importorskip("msgpack")
    path = tmp_path / "local.yaml"  # two LocalNode drives of a vendor's product, nodes 3 and 5
    path.write_text(yaml.safe_dump({
        "name": "local", "arm": {"model": "two_link"}, "bus": {"nodes": [3, 5]},
        "drives": {"default": {
            "eds": str(ACME), "expect": {"vendor_id": 0x000A0C3E, "product_code": 0x42},
            "tpdo": ACME_TPDOS}}}))
    out = _configure(tmp_path, path, nodes=[3, 5])
    assert out["returncode"] == 0, out["stderr"]
    text = out["stdout"]
    for node in (3, 5):
        assert f"node {node} (acme-cst-drive.eds)" in text
    assert "rated torque 2390 mNm" in text and "0x1A01:00" in text
    for node in (3, 5):
        values = out["values"][str(node)]
        assert values["1400:01"] == 0x200 + node and values["1A00:00"] == 2 and values["6061:00"] == 10
        assert values["1801:02"] == 20 and values["1006:00"] == 1000 and values["1017:00"] == 100


def _configure(tmp_path: Path, scenario: Path, nodes: list[int], eds: Path = ACME) -> dict:
    cmd = [str(IN_PRIVATE_NET), sys.executable, str(INTEROP / "configure_local.py"), GROUP, str(eds),
           ",".join(map(str, nodes)), str(scenario), str(tmp_path)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


@needs_netns
def test_configure_only_refuses_a_wrong_vendor_in_one_line(tmp_path: Path) -> None:
    pytest.importorskip("msgpack")
    path = tmp_path / "wrong.yaml"
    path.write_text(yaml.safe_dump({
        "name": "wrong", "bus": {"nodes": [3, 5]},
        "drives": {"default": {"eds": str(ACME), "expect": {"vendor_id": VENDOR_ID}, "tpdo": ACME_TPDOS}}}))
    out = _configure(tmp_path, path, nodes=[3, 5])
    assert out["returncode"] == 2
    assert out["stderr"].count("\n") == 1
    # both nodes are the wrong vendor's and are commissioned side by side: either may answer first
    assert re.match(r"canarm: error: node [35]: 0x1018:01 Identity: Vendor ID \(acme-cst-drive.eds\) "
                    r"is 0x000A0C3E, expected 0x00000CA4", out["stderr"]), out["stderr"]


@needs_netns
def test_configure_only_refuses_a_drive_without_cst(tmp_path: Path) -> None:
    pytest.importorskip("msgpack")
    eds = tmp_path / "acme-csp-only.eds"  # the same product with CSP and CSV only (bits 7, 8)
    text = ACME.read_text()
    assert "DefaultValue=0x00000380" in text
    eds.write_text(text.replace("DefaultValue=0x00000380", "DefaultValue=0x00000180"))
    path = tmp_path / "csp.yaml"
    path.write_text(yaml.safe_dump({"name": "csp", "bus": {"nodes": [3, 5]},
                                    "drives": {"default": {"eds": str(eds), "tpdo": ACME_TPDOS}}}))
    out = _configure(tmp_path, path, nodes=[3, 5], eds=eds)
    assert out["returncode"] == 2 and out["stderr"].count("\n") == 1
    # both nodes lack CST and are commissioned side by side: either may answer first (a busy host
    # made node 5 the first once)
    assert re.fullmatch(r"canarm: error: node [35]: 0x6502:00 Supported Drive Modes \(acme-csp-only\.eds\) is "
                        r"0x00000180: no cyclic synchronous torque \(bit 9\), which canarm needs\n", out["stderr"]), \
        out["stderr"]


# ---------------------------------------------------------------------------- in lockstep

def _paper(*overrides: str) -> scn.Scenario:
    return scn.load("paper", ["timing.duration_s=10", "output.plots=false", *overrides])


def _fuzz(rng: random.Random) -> tuple[bytes, int | None, int]:
    """One abusive SDO request with the abort it must get (None: no answer); its node."""
    node = rng.choice((1, 2))
    up = lambda index, sub: sdo.encode_request(sdo.InitiateUpload(index, sub))  # noqa: E731

    def down(index: int, sub: int, data: bytes) -> bytes:
        return sdo.encode_request(sdo.InitiateDownload(index, sub, True, len(data), data))

    kind = rng.randrange(14)
    if kind == 0:
        return up(rng.randrange(0x2000, 0x6000), rng.randrange(256)), A.NO_OBJECT, node
    if kind == 1:
        return up(0x1018, rng.randrange(5, 256)), A.NO_SUBINDEX, node
    if kind == 2:
        index, sub, size = rng.choice([(0x1000, 0, 4), (0x6041, 0, 2), (0x1018, 1, 4), (0x6064, 0, 4), (0x6502, 0, 4)])
        return down(index, sub, rng.randbytes(size)), A.READ_ONLY, node
    if kind == 3:
        return down(0x1017, 0, rng.randbytes(rng.randrange(3, 5))), A.LENGTH_TOO_HIGH, node
    if kind == 4:
        return down(0x6076, 0, rng.randbytes(rng.randrange(1, 4))), A.LENGTH_TOO_LOW, node
    if kind == 5:  # a segment with no transfer in progress
        seg = sdo.DownloadSegment(rng.randrange(2), True, rng.randbytes(rng.randrange(8)))
        return sdo.encode_request(seg), A.COMMAND, node
    if kind == 6:  # mapping changes while the PDO is enabled
        index, sub = rng.choice([(0x1A00, 0), (0x1A00, 1), (0x1600, 2), (0x1A01, 3)])
        data = bytes([0]) if sub == 0 else struct.pack("<I", 0x60410010)
        return down(index, sub, data), A.UNSUPPORTED_ACCESS, node
    if kind == 7:  # a valid PDO's COB-ID changed
        return down(0x1800, 1, struct.pack("<I", 0x190 + node)), A.VALUE_RANGE, node
    if kind == 8:
        return bytes([rng.randrange(0xE0, 0x100)]) + rng.randbytes(7), A.COMMAND, node
    if kind == 9:
        return sdo.encode_request(sdo.BlockTransfer(rng.choice((5, 6)), 0x1008, 0)), A.COMMAND, node
    if kind == 10:
        return rng.randbytes(rng.choice((0, 3, 7))), None, node  # not 8 bytes: ignored
    if kind == 11:
        return down(0x6060, 0, bytes([rng.randrange(1, 10)])), A.VALUE_RANGE, node  # unsupported modes
    if kind == 12:  # accepted (0: no abort) and acted on at once (CANopenNode writes the OD variable at once):
        # the controlword the master sends anyway, or a target torque that RPDO1 writes again before the SYNC
        if rng.randrange(2):
            return down(0x6040, 0, struct.pack("<H", 0x000F)), 0, node
        return down(0x6071, 0, struct.pack("<h", rng.randrange(-1000, 1000))), 0, node
    return down(0x6076, 0, struct.pack("<I", rng.randrange(1, 10**6))), A.DEVICE_STATE, node  # scaling, powered


def test_10000_fuzzed_sdo_requests_during_a_run(monkeypatch: pytest.MonkeyPatch) -> None:
    """Each gets the right abort or none, the drive never crashes, the cyclic exchange misses
    nothing, and the run ends exactly as the run without them."""
    from firmware_sim.node import SimBusNode

    base = run_lockstep(_paper())
    rng = random.Random(8)
    answers: list[tuple[int | None, bytes | None]] = []
    original = SimBusNode.poll

    def poll(self: SimBusNode, timeout_s: float = 0.0, count: int | None = None) -> int:
        n = original(self, timeout_s, count)
        sim = self.sim
        if sim.sync_count > 0 and len(answers) < 10_000:  # operational, powered: the run is on
            request, expected, node = _fuzz(rng)
            out: list[bytes] = []
            send = sim.send
            sim.send = lambda cob, data, t: out.append(data) if cob == 0x580 + node else send(cob, data, t)
            try:
                sim.handle(0x600 + node, request, sim.last_sync_s or 0.0)
            finally:
                sim.send = send
            answers.append((expected, out[0] if out else None))
        return n

    monkeypatch.setattr(SimBusNode, "poll", poll)
    fuzzed = run_lockstep(_paper())
    assert len(answers) == 10_000
    wrong = []
    for expected, response in answers:
        got = None if response is None else sdo.decode_response(response)
        if expected is None:
            ok = got is None
        elif expected == 0:
            ok = isinstance(got, sdo.DownloadResponse)
        else:
            ok = isinstance(got, sdo.Abort) and got.code == expected
        if not ok:
            wrong.append((hex(expected) if expected else None, got))
    assert not wrong, wrong[:5]
    assert fuzzed.status == "completed" and base.status == "completed"
    assert not [e for e in fuzzed.events if e["kind"] in ("feedback_missing", "drive_fault", "quick_stop")]
    a, b = build_report(base), build_report(fuzzed)
    assert a["parameters"]["final"] == b["parameters"]["final"]
    assert a["tracking"]["rms_error_rad"] == b["tracking"]["rms_error_rad"]


def test_master_uses_the_drives_own_scaling(monkeypatch: pytest.MonkeyPatch) -> None:
    """The drive's 0x6076 is 40 Nm and its encoder 4096 counts, the scenario says 100 Nm and
    2^20: the master reads the drive's values and the run tracks as well."""
    from canarm.run.setup import RunSetup
    from firmware_sim.drive import DriveSimulator
    from protocol.od import DriveDefaults

    base = build_report(run_lockstep(_paper()))
    original = RunSetup.simulator

    def simulator(self: RunSetup) -> DriveSimulator:  # the same arm behind drives of another rating
        sim = original(self)
        s = self.scenario
        drive = msgspec.structs.replace(s.drive, rated_torque_Nm=40.0, encoder_counts_per_rev=4096)
        other = DriveDefaults.from_scenario(drive, s.timing.rate_hz, s.bus.tpdo2_every)
        return DriveSimulator(plant=sim.plant, nodes=[d.node for d in sim.drives], scaling=sim.scaling,
                              config=sim.config, period_s=sim.period_s, tpdo2_every=sim.tpdo2_every,
                              torque_noise_Nm=sim.torque_noise_Nm, seed=s.seed,
                              parameter_events=sim.parameter_events, defaults=other)

    monkeypatch.setattr(RunSetup, "simulator", simulator)
    result = run_lockstep(_paper())
    rep = build_report(result)
    assert rep["status"] == "completed", rep["error"]
    sc = rep["drives"]["scaling"]["1"]
    assert {k: sc[k] for k in ("rated_torque_Nm", "counts_per_rev", "max_torque_Nm")} == \
        {"rated_torque_Nm": 40.0, "counts_per_rev": 4096, "max_torque_Nm": 300.0}
    assert base["drives"]["scaling"]["2"]["rated_torque_Nm"] == 100.0
    for a, b, name in zip(base["parameters"]["final"], rep["parameters"]["final"], base["parameters"]["names"]):
        assert b == pytest.approx(a, rel=0.01), name
    # 4096 counts per revolution quantize the position 256 times coarser: a little more RMS error
    for a, b in zip(base["tracking"]["rms_error_rad"], rep["tracking"]["rms_error_rad"]):
        assert a <= b < 1.3 * a


def _with_drive_defaults(monkeypatch: pytest.MonkeyPatch, **changes: object) -> None:
    """The simulator's drives power up with ``changes`` to their dictionary's defaults (the
    arm behind them unchanged); the master learns them by commissioning only."""
    import dataclasses

    from canarm.run.setup import RunSetup
    from firmware_sim.drive import DriveSimulator

    original = RunSetup.simulator

    def simulator(self: RunSetup) -> DriveSimulator:
        sim = original(self)
        return DriveSimulator(plant=sim.plant, nodes=[d.node for d in sim.drives], scaling=sim.scaling,
                              config=sim.config, period_s=sim.period_s, tpdo2_every=sim.tpdo2_every,
                              torque_noise_Nm=sim.torque_noise_Nm, seed=self.scenario.seed,
                              parameter_events=sim.parameter_events,
                              defaults=dataclasses.replace(sim.defaults, **changes))

    monkeypatch.setattr(RunSetup, "simulator", simulator)


def _joint_angles(out: Path) -> list[list[str]]:
    lines = (out / "trace.csv").read_text().splitlines()
    header = lines[0].split(",")
    keep = [i for i, name in enumerate(header) if name in ("t_s", "q1", "q2", "e1", "e2")]
    assert len(keep) == 5, header
    return [[row.split(",")[i] for i in keep] for row in lines[1:]]


def test_polarity_and_zero_offset_give_the_master_the_same_joint_angles(monkeypatch: pytest.MonkeyPatch,
                                                                        tmp_path: Path) -> None:
    """0x607E = 0xC0 (position and velocity negated), a home offset 0x607C, and the same offset
    given as drives.default.zero_counts instead: the master converts back to the same joint
    angles and velocities, so the run is the default drive's."""
    from canarm.run.lockstep import run_lockstep as run

    def one(name: str, *overrides: str, **changes: object) -> dict:
        monkeypatch.undo()
        if changes:
            _with_drive_defaults(monkeypatch, **changes)
        out = tmp_path / name
        out.mkdir()
        return build_report(run(scn.load("paper", ["timing.duration_s=2", "output.plots=false", *overrides]),
                                out_dir=out))

    base = one("base")
    flipped = one("flipped", polarity=0xC0)
    assert flipped["drives"]["scaling"]["1"]["polarity"] == 0xC0
    # negating the counts and the factor is exact: the same joint angles, errors, estimates, torques
    assert len(_joint_angles(tmp_path / "base")) > 100
    assert (tmp_path / "flipped" / "trace.csv").read_bytes() == (tmp_path / "base" / "trace.csv").read_bytes()
    assert flipped["parameters"]["final"] == base["parameters"]["final"]
    offset = one("offset", home_offset=-1_234_567)
    assert offset["drives"]["scaling"]["2"]["zero_counts"] == -1_234_567
    keyed = one("keyed", "drives.default.zero_counts=-1234567", home_offset=-1_234_567)
    for name, r in (("offset", offset), ("keyed", keyed)):
        for row_a, row_b in zip(_joint_angles(tmp_path / "base"), _joint_angles(tmp_path / name)):
            assert [float(x) for x in row_b] == pytest.approx([float(x) for x in row_a], rel=1e-9, abs=1e-12)
        for a, b in zip(base["parameters"]["final"], r["parameters"]["final"]):
            assert b == pytest.approx(a, rel=1e-9, abs=1e-12)
        for a, b in zip(base["tracking"]["rms_error_rad"], r["tracking"]["rms_error_rad"]):
            assert b == pytest.approx(a, rel=1e-9)
    # without the key or the home offset, the master sees the offset as a joint angle: not the same run
    wrong = one("wrong", "drives.default.zero_counts=0", home_offset=-1_234_567)
    assert wrong["parameters"]["final"] != base["parameters"]["final"]


def test_a_geared_drive_in_increments_per_second_tracks_as_the_default_one() -> None:
    """Gear 100, velocity in increments/s, 4096 increments per motor revolution, set on the
    drive side only: the master reads 0x6091, 0x60A9 and 0x608F and tracks as well."""
    base = build_report(run_lockstep(_paper()))
    geared = build_report(run_lockstep(_paper("drive.gear_ratio=100", "drive.velocity_unit=inc_per_s",
                                              "drive.encoder_counts_per_rev=4096")))
    assert geared["status"] == "completed", geared["error"]
    sc = geared["drives"]["scaling"]["1"]
    assert (sc["gear_ratio"], sc["velocity_unit"], sc["counts_per_rev"]) == (100.0, "inc_per_s", 4096)
    assert sc["velocity_resolution_radps"] == pytest.approx(2 * 3.141592653589793 / 409600)
    for a, b, name in zip(base["parameters"]["final"], geared["parameters"]["final"], base["parameters"]["names"]):
        assert b == pytest.approx(a, rel=0.01), name
    for a, b in zip(base["tracking"]["rms_error_rad"], geared["tracking"]["rms_error_rad"]):
        assert b < 1.5 * a


def test_a_drive_in_motor_rpm_completes_and_states_its_resolution() -> None:
    r = build_report(run_lockstep(_paper("drive.gear_ratio=100", "drive.velocity_unit=rpm")))
    assert r["status"] == "completed", r["error"]
    sc = r["drives"]["scaling"]["2"]
    assert sc["velocity_unit"] == "rpm"
    assert sc["velocity_resolution_radps"] == pytest.approx(1.047e-3, rel=1e-3)  # one motor rpm at the joint


# ---------------------------------------------------------------------------- sparse vendor EDS over udp_multicast

MINIMAL = Path(__file__).with_name("data") / "minimal-cst-drive.eds"
GEARED = Path(__file__).with_name("data") / "geared-rpm-drive.eds"
IO_MODULE = Path(__file__).with_name("data") / "io-module.eds"


@needs_netns
def test_configure_only_commissions_a_minimal_vendor_drive(tmp_path: Path) -> None:
    pytest.importorskip("msgpack")
    path = tmp_path / "minimal.yaml"
    path.write_text(yaml.safe_dump({"name": "minimal", "bus": {"nodes": [3, 5]}, "drive": {"max_torque_Nm": 40},
                                    "drives": {"default": {
        "eds": str(MINIMAL), "sdo_timeout_ms": 2000, "tpdo": {1: {"mapping": [[0x6064, 0, 32], [0x606C, 0, 32]]},
                                      2: {"mapping": [[0x6041, 0, 16], [0x6061, 0, 8]], "transmission": 20}}}}}))
    out = _configure(tmp_path, path, nodes=[3, 5], eds=MINIMAL)
    assert out["returncode"] == 0, out["stderr"]
    text = out["stdout"]
    assert "absent: 0x6072, the torque limit is the scenario's drive.max_torque_Nm (40 Nm)" in text
    assert "torque limit in force 40 Nm (the master's drive.max_torque_Nm)" in text
    assert "absent: 0x1006, SYNC monitoring is not configured" in text and "absent: 0x1016" in text
    assert "absent: 0x1400:05" in text
    for node in (3, 5):
        values = out["values"][str(node)]
        assert values["1400:01"] == 0x200 + node and values["1A01:02"] == 0x60610008 and values["6061:00"] == 10
        assert values["1017:00"] == 100


@needs_netns
def test_configure_only_commissions_a_factor_group_drive(tmp_path: Path) -> None:
    pytest.importorskip("msgpack")
    path = tmp_path / "geared.yaml"
    path.write_text(yaml.safe_dump({"name": "geared", "bus": {"nodes": [3, 5]}, "drive": {"max_torque_Nm": 20},
                                    "drives": {"default": {
        "eds": str(GEARED), "heartbeat_consumer_ms": 300, "sdo_timeout_ms": 2000, "tpdo": ACME_TPDOS}}}))
    out = _configure(tmp_path, path, nodes=[3, 5], eds=GEARED)
    assert out["returncode"] == 0, out["stderr"]
    text = out["stdout"]
    assert "gear 101:1, polarity 0xC0, zero -52000 inc, velocity unit 0x00B44700 (rpm)" in text
    assert "absent: 0x6502, CST is checked by writing 0x6060 = 10 and reading 0x6061" in text
    for node in (3, 5):
        values = out["values"][str(node)]
        assert values["1019:00"] == 240 and values["1006:00"] == 1000 and values["1400:05"] == 10
        assert values["1016:01"] == 127 << 16 | 300 and values["6061:00"] == 10


def test_a_device_that_is_not_a_drive_is_refused_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path = tmp_path / "io.yaml"
    path.write_text(yaml.safe_dump({"name": "io", "bus": {"nodes": [3, 5]}, "drives": {"default": {"eds": str(IO_MODULE)}}}))
    assert main(["control", str(path), "--configure-only", "--interface", "virtual", "--channel", "io-refused"]) == 2
    err = capsys.readouterr().err
    assert err == ("canarm: error: drives.default.eds: io-module.eds describes no drive: 0x1000 Device type is "
                   "0x000F0191, device profile 401, not CiA 402\n")


def test_sync_without_a_counter_for_drives_that_have_no_0x1019(tmp_path: Path) -> None:
    """master.sync_counter: false: SYNC has 0 data bytes, the drives' 0x1019 stays 0 (written 0),
    and the run is the same run (the drive only checks the SYNC's length)."""
    out = tmp_path / "counterless"
    out.mkdir()
    base = build_report(run_lockstep(scn.load("paper", ["timing.duration_s=2", "output.plots=false"])))
    r = build_report(run_lockstep(scn.load("paper", ["timing.duration_s=2", "output.plots=false",
                                                     "master.sync_counter=false"]), out_dir=out))
    assert r["status"] == "completed", r["error"]
    assert r["parameters"]["final"] == base["parameters"]["final"]
    syncs = [line for line in (out / "bus.log").read_text().splitlines() if " canarm 080#" in line]
    assert syncs and all(line.split("#")[1].startswith(" ") for line in syncs)  # no data bytes
    log = (out / "bus.log").read_text()
    assert "601#2F19100000000000" in log and "602#2F19100000000000" in log  # 0x1019 = 0 written
    assert not [e for e in r["events"] if e["kind"] in ("malformed_frame", "emcy_received")]
