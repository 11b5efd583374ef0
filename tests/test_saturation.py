"""The drives' torque limits (issue 28): saturation counted per joint and cycle, the rehearsal
verdict, the adaptation policies under a clamp, the feasibility check before the run, and a
limit the wire cannot carry refused at commissioning."""

from __future__ import annotations

import json
import math
import re
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from canarm import scenario as scn
from canarm.cli import main
from canarm.run.lockstep import run_lockstep
from canarm.run.report import build_report
from controller.adaptive import Adaptation, AdaptiveComputedTorque, Gains, JointState, error_filter
from controller.trajectory import paper_trajectory
from dynamics.models import TwoLinkArm
from tests.test_interop import GROUP, INTEROP
from tests.test_realtime import IN_PRIVATE_NET, needs_netns

DATA = Path(__file__).with_name("data")
ROOT = Path(__file__).resolve().parent.parent


def _paper(*overrides: str) -> scn.Scenario:
    return scn.load("paper", ["output.plots=false", *overrides])


# ---------------------------------------------------------------- saturation, measured

def _runs(flags: np.ndarray) -> tuple[int, int | None]:
    """Longest run of true values and the first index, counted one by one (not as the report does)."""
    longest = current = 0
    first = None
    for k, x in enumerate(flags):
        if x:
            current += 1
            longest = max(longest, current)
            if first is None:
                first = k
        else:
            current = 0
    return longest, first


def test_the_45_Nm_paper_run_counts_its_clamped_cycles(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """The issue's run: report.json ``saturation`` with the counts, the summary names both
    joints, the verdict says "not a valid rehearsal", validate warned before."""
    assert main(["validate", "paper", "--set", "drive.max_torque_Nm=45"]) == 0
    err = capsys.readouterr().err
    assert err.startswith("canarm: warning: joint 1 (node 1): the desired trajectory needs 113.0 N·m at t = "), err
    assert err.count("\n") == 1  # joint 2 needs 40.7 N·m: it fits

    out = tmp_path / "run"
    assert main(["run", "paper", "--set", "drive.max_torque_Nm=45", "--no-plots", "-q", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] == "completed"
    sat = rep["saturation"]
    assert not sat["valid_rehearsal"] and sat["verdict"].startswith("not a valid rehearsal: the drives' torque limit")
    for j in (1, 2):
        assert re.search(rf"^saturation: joint {j} \(node {j}\) clamped on \d+ of 30000 cycles", text, re.M), text
    assert "verdict: not a valid rehearsal: the drives' torque limit" in text
    # the counts against the trace: every clamped cycle went out at the limit, every other one below it
    trace = np.genfromtxt(out / "trace.csv", delimiter=",", names=True)
    for j in (1, 2):
        x = sat["joints"][j - 1]
        assert x["limit_Nm"] == 45.0 and x["limit_source"] == "master"
        clamped = trace[f"sat{j}"] != 0
        assert np.all(np.abs(trace[f"tau{j}"][clamped]) == 45.0)
        assert np.all(np.abs(trace[f"tau{j}"][~clamped]) <= 45.0)
        assert x["peak_demand_Nm"] > 45.0 and x["by_master"] == x["cycles_clamped"] and x["by_drive"] == 0
    assert sat["feasibility"]["joints"][0]["fits"] is False and sat["feasibility"]["joints"][1]["fits"] is True
    # the default policy (correct) keeps the estimates though the run is lost: m1, m2 within 5 %
    assert sat["policy"] == "correct" and rep["adaptation"]["resets"] == 0
    assert max(abs(x) for x in rep["parameters"]["error_percent"][:2]) < 5.0


def test_the_45_Nm_run_adapting_through_the_clamp_is_the_independent_implementations() -> None:
    """An implementation of the same loop that is not canarm's (the issue's), adapting through
    the clamp: 24 409 of 30 000 cycles with a joint clamped, 54 097 resets, m1 ends +150 %.
    Its own noise stream and integrator: the counts agree within 1 %."""
    rep = build_report(run_lockstep(_paper("drive.max_torque_Nm=45", "controller.saturation=through")))
    assert rep["saturation"]["cycles_any_clamped"] == pytest.approx(24409, rel=0.01)
    assert rep["adaptation"]["resets"] == pytest.approx(54097, rel=0.01)
    assert rep["parameters"]["error_percent"][0] == pytest.approx(150.0, abs=0.5)  # m1 at its upper bound


def test_the_counts_are_the_records_counted_one_by_one() -> None:
    result = run_lockstep(_paper("drive.max_torque_Nm=45", "timing.duration_s=3"))
    sat = build_report(result)["saturation"]
    codes = result.clamped
    assert codes.shape == (3000, 2) and set(np.unique(codes)) <= {0, 1}
    for j, x in enumerate(sat["joints"]):
        flags = [bool(c) for c in codes[:, j]]
        longest, first = _runs(flags)
        assert x["cycles_clamped"] == sum(flags) > 0
        assert x["percent"] == pytest.approx(100.0 * sum(flags) / 3000)
        assert x["longest_run_cycles"] == longest
        assert x["first_t_s"] == pytest.approx(first * 0.001)
        assert x["tail_cycles_clamped"] == sum(flags)  # the 5 s tail holds the whole 3 s run
        sent = np.abs(result.torque_Nm[:, j])
        assert x["peak_demand_Nm"] >= sent.max()
    assert sat["cycles_any_clamped"] == int(np.any(codes != 0, axis=1).sum())


def test_default_paper_has_no_saturation_line_and_no_warning(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["validate", "paper"]) == 0
    assert capsys.readouterr().err == ""
    out = tmp_path / "run"
    assert main(["run", "paper", "--duration", "3", "--no-plots", "-q", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "saturation" not in cap.out and "verdict" not in cap.out and "warning" not in cap.out + cap.err
    sat = json.loads((out / "report.json").read_text())["saturation"]
    assert sat["valid_rehearsal"] and sat["verdict"] is None and sat["cycles_any_clamped"] == 0
    assert sat["feasibility"]["fits"]
    header = (out / "trace.csv").read_text().splitlines()[0].split(",")
    assert header[-2:] == ["sat1", "sat2"] and header[:3] == ["t_s", "m1", "m2"]  # new columns appended


def test_the_drives_statusword_bit_11_is_counted_by_the_run_and_by_analyze(tmp_path: Path) -> None:
    """Drives told 0x6072 = 200 per mille (20 N·m) after the master read it (an extra SDO
    write among drives.*.sdo): the drives clamp where the master does not, and say so in bit 11
    of the statusword (TPDO2); the run and ``canarm analyze`` of its bus.log count the same."""
    out = tmp_path / "run"
    assert main(["run", "paper", "--set", "drives.default.sdo=[[0x6072, 0, 200]]", "--duration", "2", "--no-plots",
                 "-q", "--out", str(out)]) == 0
    sat = json.loads((out / "report.json").read_text())["saturation"]
    an = tmp_path / "an"
    assert main(["analyze", str(out / "bus.log"), "--out", str(an), "--no-plots"]) == 0
    nodes = json.loads((an / "report.json").read_text())["buses"][0]["per_node"]
    for x in sat["joints"]:
        b11 = nodes[str(x["node"])]["statusword_bit11"]
        assert x["statusword_bit11"] > 0 and x["statuswords"] > x["statusword_bit11"]
        assert (b11["set"], b11["statuswords"]) == (x["statusword_bit11"], x["statuswords"])


def test_master_counts_bit_11_and_names_the_limit_that_clamped() -> None:
    import can

    from controller.commissioning import Found
    from controller.node import CLAMP_DRIVE, CLAMP_MASTER, CanMaster
    from protocol.scaling import DriveScaling

    bus = can.Bus(interface="virtual", channel="torque-master-unit")
    try:
        m = CanMaster(bus, [1, 2], DriveScaling(rated_torque_Nm=100.0, counts_per_rev=2**20), 50.0)
        base = Found(0x00020192, (0xCA4, None, None, None), None, 100_000, None, 2**20, 1, 50.0)
        m.configure(0, _default_plan(1), base._replace(max_torque_permille=300, max_torque_Nm=30.0))  # 0x6072: 30 Nm
        m.configure(1, _default_plan(2), base)  # no 0x6072: the master's own 50 Nm
        assert m.max_torques_Nm == [30.0, 50.0] and m.limit_source == [CLAMP_DRIVE, CLAMP_MASTER]
        assert m.limit_warnings == ["node 1 (joint 1): the master's torque limit 50 N·m is above the drive's 0x6072 = "
                                    "300 per mille (30 N·m of 0x6076 = 100000 mNm): 30 N·m in force"]
        raws = m.write([40.0, -60.0], [0x0F, 0x0F], 0.0)
        assert raws == [300, -500] and m.clamped == [CLAMP_DRIVE, CLAMP_MASTER]
        assert m.peak_clamped_Nm == [40.0, 60.0]
        m.write([10.0, 10.0], [0x0F, 0x0F], 0.001)
        assert m.clamped == [0, 0] and m.peak_clamped_Nm == [40.0, 60.0]
        # TPDO2 of node 1 (statusword, torque actual, error code, mode): Operation enabled with bit 11 set, then clear
        for sw in (0x0827, 0x0027):
            m.handle(can.Message(arbitration_id=0x281, data=struct.pack("<HhHB", sw, 300, 0, 10), is_extended_id=False))
        assert m.statuswords[0] == 2 and m.limit_active == [1, 0]
    finally:
        bus.shutdown()


def _default_plan(node: int):  # noqa: ANN202
    from canarm.commission.plans import plans

    return [p for p in plans(_paper("bus.nodes=[1, 2]")) if p.node == node][0]


# ---------------------------------------------------------------- adaptation policies

@pytest.mark.parametrize("kp, kv", [(100.0, 20.0), (400.0, 20.0), (25.0, 40.0)])
def test_error_filter_is_the_exact_step_response(kp: float, kv: float) -> None:
    """A step held from t = 0 is what a zero-order hold gives exactly: the discrete filter's
    samples are the continuous step response of z'' + kv z' + kp z = 1, in closed form."""
    period = 0.001
    (a, b) = error_filter(kp, kv, period)
    zeta, wn = kv / (2 * math.sqrt(kp)), math.sqrt(kp)

    def exact(t: float) -> tuple[float, float]:
        if abs(zeta - 1.0) < 1e-12:
            return (1 - math.exp(-wn * t) * (1 + wn * t)) / kp, t * math.exp(-wn * t)
        if zeta < 1.0:
            wd = wn * math.sqrt(1 - zeta * zeta)
            e = math.exp(-zeta * wn * t)
            return ((1 - e * (math.cos(wd * t) + zeta * wn / wd * math.sin(wd * t))) / kp, e * math.sin(wd * t) / wd)
        r1, r2 = -zeta * wn + wn * math.sqrt(zeta**2 - 1), -zeta * wn - wn * math.sqrt(zeta**2 - 1)
        z = 1 / kp + (r2 * math.exp(r1 * t) - r1 * math.exp(r2 * t)) / (kp * (r1 - r2))
        return z, r1 * r2 * (math.exp(r1 * t) - math.exp(r2 * t)) / (kp * (r1 - r2))

    z = zd = 0.0
    for k in range(1, 2001):
        z, zd = a[0][0] * z + a[0][1] * zd + b[0], a[1][0] * z + a[1][1] * zd + b[1]
        if k % 50 == 0:
            ez, ezd = exact(k * period)
            assert z == pytest.approx(ez, rel=1e-9, abs=1e-15) and zd == pytest.approx(ezd, rel=1e-9, abs=1e-15)


def test_error_filter_against_scipy() -> None:
    signal = pytest.importorskip("scipy.signal")
    kp, kv, alpha, period = 100.0, 20.0, 5.0, 0.001
    (a, b) = error_filter(kp, kv, period)
    ad, bd, *_ = signal.cont2discrete((np.array([[0, 1], [-kp, -kv]]), np.array([[0], [1]]), np.eye(2),
                                       np.zeros((2, 1))), period, method="zoh")
    assert np.allclose(np.array(a), ad, rtol=1e-12, atol=1e-15) and np.allclose(np.array(b), bd[:, 0], rtol=1e-12)
    # the output y = z' + alpha z is (s + alpha) / (s^2 + kv s + kp) of the held input
    rng = np.random.default_rng(3)
    u = rng.normal(size=400)
    _, y, _ = signal.dlsim((ad, bd, np.array([[alpha, 1.0]]), np.zeros((1, 1)), period), u)
    z = zd = 0.0
    mine = []
    for x in u:
        mine.append(zd + alpha * z)
        z, zd = a[0][0] * z + a[0][1] * zd + b[0] * x, a[1][0] * z + a[1][1] * zd + b[1] * x
    assert np.allclose(mine, y[:, 0], rtol=1e-10, atol=1e-14)


def _law(policy: str, initial: tuple[float, ...] = (3, 2, 0, 0, 0, 0)) -> AdaptiveComputedTorque:
    return AdaptiveComputedTorque(
        model=TwoLinkArm(), gains=Gains((100.0, 100.0), (20.0, 20.0), (5.0, 5.0)),
        adaptation=Adaptation(gamma=(30.0,) * 6, low=(0.5, 0.5, 0, 0, 0, 0), high=(10, 10, 5, 5, 5, 5), delta=0.1),
        trajectory=paper_trajectory((0.0, 0.0), (0.5, 0.25)), initial=initial, period_s=0.001, saturation=policy)


def test_freeze_skips_the_update_that_measures_the_clamped_period_and_the_one_after() -> None:
    """The command of cycle k acts over [t(k+1), t(k+2)]: the update of cycle k+2 differences
    the velocity over it, and k+3 is the one after; those two are skipped, no other."""
    law = _law("freeze")
    moved = []
    for k in range(12):
        before = list(law.estimates)
        out = law.update(k * 0.001, 0.001, JointState([0.1 + 0.001 * k, 0.2], [0.3 + 0.01 * k, -0.1]))
        moved.append(list(out.estimates) != before)
        law.applied(out.effort, out.effort, [1, 0] if k == 5 else [0, 0])
    assert moved[0] is False  # no previous velocity: nothing to difference
    assert [k for k in range(1, 12) if not moved[k]] == [7, 8] and law.frozen_updates == 2


def test_correct_subtracts_the_filter_response_to_the_clamp() -> None:
    """The correction is the error filter driven by M^-1 D of each command, D held over the
    period it acted in (two cycles later), computed here independently with numpy."""
    law = _law("correct")
    model = law.model
    (a, b) = error_filter(100.0, 20.0, 0.001)
    ad, bd = np.array(a), np.array(b)
    x = np.zeros((2, 2))  # (joint, [z, z'])
    pending: list[np.ndarray] = [np.zeros(2), np.zeros(2)]
    rng = np.random.default_rng(7)
    for k in range(40):
        q, qd = [0.1 + 0.002 * k, -0.3], [0.2, 0.1 - 0.003 * k]
        out = law.update(k * 0.001, 0.001, JointState(q, qd))
        u = pending.pop(0)
        x = np.array([ad @ x[j] + bd * u[j] for j in range(2)])
        assert law.correction == pytest.approx(list(x[:, 1] + 5.0 * x[:, 0]), rel=1e-12, abs=1e-15)
        clamp = [int(rng.random() < 0.4), 0]
        sent = [t - 3.0 * c for t, c in zip(out.effort, clamp)]
        law.applied(out.effort, sent, clamp)
        d = np.array([3.0 * clamp[0], 0.0])
        pending.append(np.linalg.solve(np.array(model.mass_matrix(law.estimates, q)), d))
    assert any(law.correction)


@pytest.mark.parametrize("policy", ["freeze", "correct"])
def test_a_policy_changes_nothing_when_nothing_is_clamped(policy: str) -> None:
    base = run_lockstep(_paper("timing.duration_s=2"))
    other = run_lockstep(_paper("timing.duration_s=2", f"controller.saturation={policy}"))
    assert np.array_equal(base.estimates, other.estimates) and np.array_equal(base.torque_Nm, other.torque_Nm)


def test_correct_keeps_true_estimates_through_a_clamp_that_through_spoils() -> None:
    """Estimates that start at the truth, no noise, a 70 N·m limit (the trajectory needs 113):
    adapting through the clamp drags them off; correcting the error equation keeps them."""
    sets = ["timing.duration_s=8", "drive.max_torque_Nm=70", "plant.torque_noise_Nm=0",
            "controller.initial={m1: 4, m2: 4, k1: 2, v1: 1.5, k2: 1, v2: 1}"]
    err = {}
    for policy in ("through", "freeze", "correct"):
        r = build_report(run_lockstep(_paper(*sets, f"controller.saturation={policy}")))
        assert r["saturation"]["cycles_any_clamped"] > 400
        err[policy] = max(abs(x) for x in r["parameters"]["error_percent"][:2])  # m1, m2
    # (measured: through 102 %, freeze 89 %, correct 4.1 %; what correct leaves is the one-period
    # transport delay and the differenced acceleration, which the error equation does not model)
    assert err["through"] > 50.0 and err["correct"] < 10.0 and err["correct"] < err["freeze"] < err["through"], err


def test_the_urdf_law_runs_each_policy() -> None:
    s = scn.load("two-link-urdf", ["output.plots=false", "timing.duration_s=2", "drive.max_torque_Nm=60"])
    for policy in ("freeze", "correct"):
        r = run_lockstep(scn.load(s, [f"controller.saturation={policy}"]))
        assert r.status == "completed" and (r.clamped != 0).any()
        if policy == "freeze":
            assert r.frozen_updates > 0


# ---------------------------------------------------------------- feasibility before the run

def test_two_link_need_is_pinocchio_rnea_along_the_trajectory() -> None:
    """The closed form's need, against Pinocchio's RNEA on the two-link URDF (point masses of
    4 kg at the links' ends), friction added by hand."""
    pin = pytest.importorskip("pinocchio")
    from canarm.run.feasibility import needs, torque_needed
    from canarm.run.setup import build

    setup = build(_paper("drive.max_torque_Nm=45"))
    t, tau = torque_needed(setup)
    model = pin.buildModelFromUrdf(str(ROOT / "scenarios" / "arms" / "two-link.urdf"))
    data = model.createData()
    traj = setup.trajectory
    for k in range(0, len(t), 997):
        d = traj(float(t[k]))
        ref = pin.rnea(model, data, np.array(d.position), np.array(d.velocity), np.array(d.acceleration))
        ref = ref + np.array([1.5, 1.0]) * np.array(d.velocity) + np.array([2.0, 1.0]) * np.sign(d.velocity)
        assert tau[k] == pytest.approx(ref, rel=1e-9, abs=1e-9)
    first, second = needs(setup)
    assert not first.fits and second.fits and first.peak_Nm == pytest.approx(np.abs(tau[:, 0]).max())


def test_a_payload_step_is_in_the_need() -> None:
    from canarm.run.feasibility import needs
    from canarm.run.setup import build

    with_step = needs(build(scn.load("payload", ["drive.max_torque_Nm=90"])))
    without = needs(build(scn.load("payload", ["drive.max_torque_Nm=90", "plant.events=[]"])))
    assert with_step[0].peak_Nm > without[0].peak_Nm + 10.0 and with_step[0].t_s >= 20.0


def test_a_urdf_arm_over_its_limits_warns_per_joint_and_strict_refuses(capsys: pytest.CaptureFixture) -> None:
    """ur5-payload with its URDF effort limits scaled to 0.2 (30 N·m on the big joints, 5.6 on
    the wrists): the shoulder lift, the elbow and wrist 1 need more."""
    args = ["validate", "ur5-payload", "--set", "arm.effort_limit_scale=0.2"]
    assert main(args) == 0
    err = capsys.readouterr().err.splitlines()
    assert [line.split(":")[2].strip() for line in err] == ["joint 2 (node 2)", "joint 3 (node 3)", "joint 4 (node 4)"]
    assert all(re.search(r"needs \d+\.\d N·m at t = \d+\.\d{3} s, above its torque limit of (30|5.6) N·m", x)
               for x in err), err
    assert main([*args, "--strict"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("canarm: error: joint 2 (node 2): ") and "joint 4 (node 4)" in err
    assert main(["plan", "ur5-payload", "--set", "arm.effort_limit_scale=0.2", "--strict"]) == 2


# ---------------------------------------------------------------- a limit the wire cannot carry

def test_a_limit_that_does_not_fit_0x6076_is_refused_by_configure_only() -> None:
    """python-canopen LocalNode drives of a sparse vendor EDS (0x6076 = 1.27 N·m, no 0x6072)
    and the default 300 N·m: refused in one line naming 0x6076 and the largest limit that fits."""
    from controller.commissioning import CommissioningError
    from tests.test_commissioning import MINIMAL, MINIMAL_TPDOS, _configure_local

    with pytest.raises(CommissioningError) as err:
        _configure_local("torque-refused-local", MINIMAL, {"tpdo": MINIMAL_TPDOS})
    assert str(err.value) == ("node 3 (joint 1): the master's torque limit (drive.max_torque_Nm) of 300 N·m is "
                              "236220 per mille of the drive's rated torque (0x6076 = 1270 mNm), outside the i16 "
                              "target torque 0x6071; the largest limit that fits is 41.6141 N·m")


def _sparse_1p5_Nm(tmp_path: Path) -> Path:
    """The minimal vendor EDS with a 1.5 N·m rated torque (0x6076 = 1500 mNm) and no 0x6072."""
    text = (DATA / "minimal-cst-drive.eds").read_text()
    block = text.split("[6076]", 1)[1].split("\n\n", 1)[0]
    assert "DefaultValue=1270" in block and "[6072]" not in text
    eds = tmp_path / "minimal-1p5.eds"
    eds.write_text(text.replace("[6076]" + block, "[6076]" + block.replace("DefaultValue=1270", "DefaultValue=1500")))
    return eds


@needs_netns
def test_canarm_control_refuses_300_Nm_on_1p5_Nm_drives_before_nmt_start(tmp_path: Path) -> None:
    """``canarm control`` against drives with 0x6076 = 1.5 N·m and a 300 N·m limit: exit 2
    before NMT start, one line naming 0x6076, no traceback, the report of what was
    commissioned written."""
    pytest.importorskip("msgpack")

    eds = _sparse_1p5_Nm(tmp_path)
    path = tmp_path / "refused.yaml"
    path.write_text(yaml.safe_dump({
        "name": "refused", "arm": {"model": "two_link"}, "bus": {"nodes": [3, 5]},
        "timing": {"rate_hz": 50, "duration_s": 2}, "drive": {"max_torque_Nm": 300},
        "output": {"plots": False},
        "drives": {"default": {"eds": str(eds), "sdo_timeout_ms": 2000, "tpdo": {
            1: {"mapping": [[0x6064, 0, 32], [0x606C, 0, 32]]},
            2: {"mapping": [[0x6041, 0, 16], [0x6061, 0, 8]], "transmission": 20}}}}}))
    cmd = [str(IN_PRIVATE_NET), sys.executable, str(INTEROP / "bringup_local.py"), GROUP, str(path), str(tmp_path),
           json.dumps([{"eds": str(eds), "nodes": [3, 5], "after_s": None}])]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    err = out["stderr"]
    assert out["returncode"] == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert re.match(r"canarm: error: node [35] \(joint [12]\): the master's torque limit \(drive.max_torque_Nm\) of "
                    r"300 N·m is 200000 per mille of the drive's rated torque \(0x6076 = 1500 mNm\), outside the i16 "
                    r"target torque 0x6071; the largest limit that fits is 49.1505 N·m \(report: ", err), err
    rep = out["report"]
    assert rep["status"] == "bringup_failed"
    done = [n for n, c in rep["drives"]["commissioned"].items() if c["done"]]
    assert done and all(rep["drives"]["commissioned"][n]["found"]["rated_torque_mNm"] == 1500 for n in done)
    kinds = [e["kind"] for e in rep["events"] if e["source"] == "controller"]
    assert "enabled" not in kinds
    log = (tmp_path / "run" / "bus.log").read_text()
    assert not re.search(r" 000#01", log)  # no NMT start, to any node


def test_the_correction_filter_comes_to_rest_after_the_last_clamp() -> None:
    """After a clamp the filter runs until its response is below FILTER_REST, then it is
    exactly zero and off: a run that stops being clamped goes back to the plain law."""
    from controller.adaptive import FILTER_REST

    law = _law("correct")
    out = law.update(0.0, 0.001, JointState([0.1, 0.2], [0.3, -0.1]))
    law.applied(out.effort, [out.effort[0] - 20.0, out.effort[1]], [1, 0])
    assert law.filter_active
    seen = 0.0
    for k in range(1, 6000):
        law.update(k * 0.001, 0.001, JointState([0.1, 0.2], [0.3, -0.1]))
        seen = max(seen, abs(law.correction[0]))
        if not law.filter_active:
            break
    assert seen > 1e-3 and not law.filter_active and law.correction == [0.0, 0.0]
    assert 1.0 < k * 0.001 < 5.0 and FILTER_REST == 1e-12  # e^(-10 t) from ~0.1: about 2.8 s


def test_a_protocol_error_mid_run_is_one_line_exit_2_and_the_report(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """A value the wire cannot carry, however it comes (here: a torque the scaling refuses at
    cycle 500): no traceback, one line, exit 2, and the report of the run so far."""
    from controller.node import CanMaster
    from protocol.errors import ValueRangeError

    calls = {"n": 0}
    original = CanMaster.write

    def write(self: CanMaster, *args: object, **kw: object) -> list[int]:
        calls["n"] += 1
        if calls["n"] == 500:
            raise ValueRangeError("torque 300.0 Nm is 200000.0 permille of 1.5 Nm, outside i16 [-32768, 32767]")
        return original(self, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(CanMaster, "write", write)
    out = tmp_path / "run"
    assert main(["run", "paper", "--duration", "2", "--no-plots", "-q", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("canarm: error: ValueRangeError: torque 300.0 Nm is ") and \
        "Traceback" not in err, err
    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] == "protocol_error" and 400 < rep["timing"]["cycles"] < 600


def test_canarm_sim_turns_a_protocol_error_into_one_line(capsys: pytest.CaptureFixture,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    import canarm.hil.command as hc
    from protocol.errors import ValueRangeError

    def refuse(*args: object, **kw: object) -> None:
        raise ValueRangeError("statusword 70000 outside u16 [0, 65535]")

    monkeypatch.setattr(hc, "build", refuse)
    assert main(["sim", "paper", "--interface", "udp_multicast", "--channel", "239.74.163.9", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err == "canarm: error: statusword 70000 outside u16 [0, 65535]\n", err
