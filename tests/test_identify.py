"""``canarm identify``: the regressor against Pinocchio's inverse dynamics, exact values from a
synthetic noise-free capture, the filter's delay, the paper run's bus.log identified within
2 %, a foreign (python-can logger) capture identifying the same values, ``--all``,
``--write-scenario``, and each bad input as one line and exit 2."""

from __future__ import annotations

import json
import math
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from canarm import scenario as scn
from canarm.cli import main
from canarm.identify.engine import regression
from canarm.identify.filters import (cutoff_for, decimation_for, filter_at, lowpass_taps, mid_cycle, trajectory_period_s,
                                     zero_phase)
from canarm.identify.fit import wls
from canarm.identify.model import adapted_problem, all_problem, pivoted_qr
from canarm.identify.samples import JointSource, Samples
from canarm.run.setup import build
from dynamics.models import TwoLinkArm

ROOT = Path(__file__).resolve().parent.parent
PAPER_TRUTH = {"m1": 4.0, "m2": 4.0, "k1": 2.0, "v1": 1.5, "k2": 1.0, "v2": 1.0}


def _identify(capture: Path, scenario: str, out: Path, *extra: str) -> dict:
    assert main(["identify", str(capture), scenario, "--out", str(out), "--quiet", "--no-plots", *extra]) == 0
    return json.loads((out / "identify.json").read_text())


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("paper")
    assert main(["run", "paper", "--out", str(out), "--quiet", "--no-plots"]) == 0
    return out


# ---------------------------------------------------------------- the regressor


def test_closed_form_regressor_against_pinocchio_rnea_on_random_states() -> None:
    pin = pytest.importorskip("pinocchio")
    from dynamics.urdf import UrdfArm

    arm = TwoLinkArm()
    urdf = UrdfArm(ROOT / "scenarios" / "arms" / "two-link.urdf", groups=("friction",))
    model = urdf.description
    data = model.createData()
    p = np.array([4.0, 4.0, 2.0, 1.5, 1.0, 1.0])
    prob = adapted_problem(arm, p)
    rng = np.random.default_rng(1)
    q, qd, qdd = rng.uniform(-3, 3, (50, 2)), rng.normal(size=(50, 2)) * 2, rng.normal(size=(50, 2)) * 5
    w = prob.columns(q, qd, qdd)
    for i in range(50):
        rigid = pin.rnea(model, data, q[i], qd[i], qdd[i])  # Pinocchio's own inverse dynamics of the URDF
        friction = np.array([2.0, 1.0]) * np.sign(qd[i]) + np.array([1.5, 1.0]) * qd[i]
        assert w[i] @ p == pytest.approx(rigid + friction, rel=1e-10, abs=1e-9)


def test_urdf_regressors_against_pinocchio_rnea_with_the_payload(tmp_path: Path) -> None:
    pin = pytest.importorskip("pinocchio")
    s = scn.load("ur5-payload")
    setup = build(s)
    pm = setup.plant_model
    payload = s.plant.events[0].value
    pp = pm.changed_parameters(np.array(setup.plant_parameters), "payload", payload)
    truth_adapted = setup.model.changed_parameters(np.array(setup.true_parameters), "payload", payload)
    adapted = adapted_problem(setup.model, truth_adapted)
    names = pm.parameter_names
    fr = [pp[names.index(f"{j}.{x}")] for j in pm.joint_names for x in ("coulomb", "viscous")]
    std_truth = np.concatenate([pm.joint_parameters(pp), fr])
    whole = all_problem(pm, std_truth)
    # an independent arm: Pinocchio's model of the URDF with the payload appended as a body
    model = pm.description.copy()
    f = model.frames[model.getFrameId(s.arm.tool_frame)]
    from dynamics.urdf import Payload

    body = Payload(payload.mass_kg, tuple(payload.com_m), tuple(payload.inertia)).parameters()
    model.appendBodyToJoint(f.parentJoint, pin.Inertia.FromDynamicParameters(body), f.placement)
    data = model.createData()
    k = np.array(fr[0::2])
    v = np.array(fr[1::2])
    rng = np.random.default_rng(2)
    n = 6
    q, qd, qdd = rng.uniform(-2, 2, (20, n)), rng.normal(size=(20, n)), rng.normal(size=(20, n)) * 3
    wa, ka = adapted.columns(q, qd, qdd), adapted.known(q, qd, qdd)
    wb, kb = whole.columns(q, qd, qdd), whole.known(q, qd, qdd)
    for i in range(20):
        expected = pin.rnea(model, data, q[i], qd[i], qdd[i]) + k * np.sign(qd[i]) + v * qd[i]
        assert wa[i] @ truth_adapted + ka[i] == pytest.approx(expected, rel=1e-9, abs=1e-9)
        assert wb[i] @ whole.truth + kb[i] == pytest.approx(expected, rel=1e-9, abs=1e-9)
    assert len(whole.names) < len(std_truth)  # the base: fewer than the standard parameters


def test_pivoted_qr_finds_rank_and_dependent_columns() -> None:
    rng = np.random.default_rng(3)
    a = rng.normal(size=(40, 3))
    full = np.column_stack([a, a[:, 0] - 2 * a[:, 2]])  # column 3 depends on 0 and 2
    r, perm = pivoted_qr(full)
    d = np.abs(np.diag(r))
    assert (np.diff(d) <= 1e-12).all() and d[-1] < 1e-12 * d[0]
    assert np.allclose(np.linalg.qr(full[:, perm], mode="r")[:3, :3] ** 2, r[:3, :3] ** 2)


# ---------------------------------------------------------------- a synthetic noise-free capture


def _synthetic(model: object, p: np.ndarray, seconds: float = 12.0, rate: float = 1000.0) -> Samples:
    """Samples whose torque is exactly W(mid-cycle state) p: the trajectory of the paper."""
    s = scn.load("paper")
    traj = build(s).trajectory
    period = 1.0 / rate
    k = int(seconds * rate)
    t = np.arange(k + 1) * period
    d = [traj(x) for x in t]
    q = np.array([x.position for x in d])
    qd = np.array([x.velocity for x in d])
    m = mid_cycle(t, np.arange(k + 1), q, qd, np.zeros((k + 1, 2)), period)
    w = np.array([np.asarray(model.regressor(a, b, c), dtype=float) for a, b, c in zip(m.q, m.qd, m.qdd)])
    tau = np.vstack([w @ p, [[np.nan, np.nan]]])
    src = [JointSource(j + 1, "canarm", j + 1, "synthetic", "actual", "", {}) for j in range(2)]
    return Samples(t, q, qd, tau, np.ones(k + 1, dtype=bool), period, src, 0, "synthetic", ["canarm"])


def test_noise_free_synthetic_capture_identifies_to_1e_9() -> None:
    arm = TwoLinkArm()
    p = np.array([4.0, 4.0, 2.0, 1.5, 1.0, 1.0])
    samples = _synthetic(arm, p)
    prob = adapted_problem(arm, p)
    taps = lowpass_taps(9.55, 1000.0)
    reg, dropped = regression(samples, prob, None, taps, decimation_for(9.55, 1000.0))
    assert dropped == 0 and reg.t_s.size > 100
    fit = wls(reg.a, reg.y)
    assert np.abs(fit.estimate - p).max() / np.abs(p).min() < 1e-9
    assert (fit.rel_std < 1e-6).all()


def test_noise_free_synthetic_capture_of_a_urdf_arm_identifies_to_1e_9() -> None:
    pytest.importorskip("pinocchio")
    from dynamics.urdf import UrdfArm

    arm = UrdfArm(ROOT / "scenarios" / "arms" / "two-link.urdf", groups=("mass:link1", "mass:link2", "friction"))
    p = np.array([4.0, 4.0, 2.0, 1.5, 1.0, 1.0])

    class Full:  # the known part plus W p: what the arm's torque is
        regressor = staticmethod(lambda a, b, c: arm.regressor(a, b, c))

    samples = _synthetic(Full, p, seconds=8.0)
    known = adapted_problem(arm, p).known
    mc = mid_cycle(samples.t_s, np.arange(samples.t_s.size), samples.q, samples.qd, samples.tau, samples.period_s)
    samples.tau[:-1] += known(mc.q, mc.qd, mc.qdd)
    reg, _ = regression(samples, adapted_problem(arm, p), None, lowpass_taps(9.55, 1000.0), 20)
    fit = wls(reg.a, reg.y)
    assert np.abs(fit.estimate - p).max() / np.abs(p).min() < 1e-9


# ---------------------------------------------------------------- the filters


def test_the_low_pass_has_no_delay_and_a_flat_band() -> None:
    rate, fc = 1000.0, 10.0
    taps = lowpass_taps(fc, rate)
    assert taps.size % 2 == 1 and np.allclose(taps, taps[::-1]) and taps.sum() == pytest.approx(1.0)
    half = (taps.size - 1) // 2
    t = np.arange(6000) / rate
    for f in (0.5, 1.0, 3.0):
        x = np.sin(2 * np.pi * f * t + 0.3)
        y = zero_phase(x, taps)  # output i is input i + half: same instant, same phase
        assert np.abs(y - x[half:-half]).max() < 5e-4
    # the delay by cross-correlation of a band-limited random signal: zero samples
    rng = np.random.default_rng(4)
    x = zero_phase(rng.normal(size=20000), lowpass_taps(3.0, rate))
    y = zero_phase(x, taps)
    ref = x[half:-half]
    lags = range(-5, 6)
    corr = [float(np.dot(y[10:-10], np.roll(ref, lag)[10:-10])) for lag in lags]
    assert list(lags)[int(np.argmax(corr))] == 0
    # well above the cutoff: gone
    z = zero_phase(np.sin(2 * np.pi * 3 * fc * t), taps)
    assert np.abs(z).max() < 1e-3


def test_filter_at_is_the_filter_sampled() -> None:
    taps = lowpass_taps(20.0, 1000.0)
    half = (taps.size - 1) // 2
    x = np.random.default_rng(5).normal(size=(3000, 2, 3))
    at = np.arange(half, 3000 - half, 37)
    full = np.stack([zero_phase(x[:, i, j], taps) for i in range(2) for j in range(3)], axis=1).reshape(-1, 2, 3)
    assert np.allclose(filter_at(x, taps, at), full[at - half])


def test_mid_cycle_acceleration_belongs_to_the_middle_of_the_cycle() -> None:
    period = 1e-3
    t = np.arange(2000) * period
    w = 6.0
    q, qd = np.sin(w * t)[:, None], (w * np.cos(w * t))[:, None]
    m = mid_cycle(t, np.arange(t.size), q, qd, np.zeros_like(q), period)
    exact = -w * w * np.sin(w * m.t_s)
    assert np.abs(m.qdd[:, 0] - exact).max() < 1e-5 * w * w  # second order: (w T)^2 / 24
    assert np.abs(m.qdd[:, 0] + w * w * np.sin(w * t[:-1])).max() > 1e-3 * w * w  # at SYNC k it would be wrong


def test_cutoff_and_period_come_from_the_trajectory() -> None:
    traj = build(scn.load("paper")).trajectory
    fc, why = cutoff_for(traj, 1000.0)
    assert fc == pytest.approx(10 * 6.0 / (2 * math.pi)) and "highest frequency" in why
    assert trajectory_period_s(traj)[0] == pytest.approx(2 * math.pi)


def test_a_late_tpdo_still_answers_its_own_sync() -> None:
    from canarm.identify.samples import _last_per_cycle

    st = np.array([0.0, 1.0, 2.0, 3.0])
    slot = np.arange(4)
    t = np.array([0.1, 2.05, 2.1, 3.1])  # the answer to SYNC 1 came after SYNC 2
    v = np.array([10.0, 11.0, 12.0, 13.0])
    assert _last_per_cycle(st, t, v, slot, 4, answers=True).tolist() == [10.0, 11.0, 12.0, 13.0]
    # sparse or event-driven values are taken by their time: cycle 1 has none, cycle 2 the last
    by_time = _last_per_cycle(st, t, v, slot, 4)
    assert math.isnan(by_time[1]) and by_time[2] == 12.0


# ---------------------------------------------------------------- the paper run


def test_the_paper_runs_bus_log_identifies_every_parameter_within_2_percent(paper_run: Path, tmp_path: Path) -> None:
    r = _identify(paper_run / "bus.log", "paper", tmp_path / "id")
    p = r["parameters"]
    assert p["names"] == list(PAPER_TRUTH)
    assert p["true"] == list(PAPER_TRUTH.values())
    for name, est, true in zip(p["names"], p["estimate"], p["true"]):
        assert abs(est - true) / true < 0.02, (name, est)
    assert all(x < 0.10 for x in p["rel_std"]) and not any(p["not_excited"])
    assert r["condition_number"] > 1 and len(r["validation"]["torque_rms_Nm"]) == 2
    assert all(0.5 < x < 1.2 for x in r["validation"]["ratio_to_noise"])
    assert r["torque"][0]["object"] == "target" and "next SYNC" in r["torque"][0]["alignment"]
    # the drive's 0x6077 (every 20th SYNC) agrees with the aligned 0x6071 to the wire's step
    assert r["torque"][0]["check"]["cycles"] > 1000 and r["torque"][0]["check"]["max_abs_diff_Nm"] == 0.0
    assert r["filter"]["delay_samples"] == 0 and r["filter"]["cutoff_hz"] == pytest.approx(9.549, rel=1e-3)
    assert all(c["ok"] for c in r["consistency"])


def test_all_gives_the_same_six_for_the_closed_form_and_write_scenario_reloads(paper_run: Path, tmp_path: Path) -> None:
    a = _identify(paper_run / "bus.log", "paper", tmp_path / "a", "--all")
    b = _identify(paper_run / "bus.log", "paper", tmp_path / "b", "--write-scenario", str(tmp_path / "id.yaml"))
    assert a["parameters"]["names"] == b["parameters"]["names"]
    assert a["parameters"]["estimate"] == pytest.approx(b["parameters"]["estimate"], rel=1e-9)
    assert all(len(c) == 1 for c in a["parameters"]["combines"])
    s = scn.load(str(tmp_path / "id.yaml"))
    for name, est in zip(b["parameters"]["names"], b["parameters"]["estimate"]):
        assert getattr(s.plant, name) == est
        assert getattr(s.controller.initial, name) == est


def test_the_identified_scenario_rehearses(paper_run: Path, tmp_path: Path) -> None:
    _identify(paper_run / "bus.log", "paper", tmp_path / "b", "--write-scenario", str(tmp_path / "id.yaml"))
    assert main(["run", str(tmp_path / "id.yaml"), "--duration", "3", "--out", str(tmp_path / "rehearsal"),
                 "--quiet", "--no-plots"]) == 0
    rep = json.loads((tmp_path / "rehearsal" / "report.json").read_text())
    # started at the identified values, the estimates stay near them
    assert rep["parameters"]["initial"] == rep["parameters"]["true"]
    assert np.allclose(rep["parameters"]["final"], rep["parameters"]["true"], rtol=0.05)


def test_validate_predicts_another_capture_of_the_arm(paper_run: Path, tmp_path: Path) -> None:
    other = tmp_path / "seed1"
    assert main(["run", "paper", "--duration", "10", "--set", "seed=1", "--out", str(other), "--quiet",
                 "--no-plots"]) == 0
    r = _identify(paper_run / "bus.log", "paper", tmp_path / "v", "--validate", str(other / "bus.log"))
    v = r["validation"]
    assert str(other / "bus.log") in v["on"] and v["samples"] > 50
    # fitted on all of the first run, the other run (other noise) is predicted to its floor
    assert r["samples"]["fit"] > 500 and all(0.8 < x < 1.2 for x in v["ratio_to_noise"])


# ---------------------------------------------------------------- bad input


def _one_line_exit_2(capsys: pytest.CaptureFixture, argv: list[str], needle: str) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("canarm: error: ") and needle in err, err
    return err


def test_no_tpdo_of_a_named_node(paper_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # node 2's TPDOs removed from the capture
    lines = [x for x in (paper_run / "bus.log").read_text().splitlines(True) if " 182#" not in x and " 282#" not in x]
    cap = tmp_path / "no-tpdo.log"
    cap.write_text("".join(lines))
    _one_line_exit_2(capsys, ["identify", str(cap), "paper", "--out", str(tmp_path / "o"), "-q"],
                     "no TPDO of node 2 on canarm")


def test_no_torque_in_the_capture(paper_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    lines = [x for x in (paper_run / "bus.log").read_text().splitlines(True) if " 201#" not in x]
    cap = tmp_path / "no-rpdo.log"
    cap.write_text("".join(lines))
    err = _one_line_exit_2(capsys, ["identify", str(cap), "paper", "--out", str(tmp_path / "o"), "-q"],
                           "no torque in the capture for node 1")
    assert "0x6077 is mapped, but not at every SYNC" in err


def test_a_window_shorter_than_a_period(paper_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    _one_line_exit_2(capsys, ["identify", str(paper_run / "bus.log"), "paper", "--window", "5:9", "--out",
                              str(tmp_path / "o"), "-q"], "shorter than one period of the trajectory (6.28 s")
    _one_line_exit_2(capsys, ["identify", str(paper_run / "bus.log"), "paper", "--window", "9:5", "-q"],
                     "--window 9:5: expected A:B")


def test_a_parameter_the_data_cannot_see_warns_and_fails_strict(paper_run: Path, tmp_path: Path,
                                                                capsys: pytest.CaptureFixture) -> None:
    pytest.importorskip("pinocchio")
    # the paper's arm as a URDF with link 2's ten inertial parameters adapted: a planar motion
    # sees its mass, its first moments in the plane and its inertia about the joint axis only
    text = (ROOT / "scenarios" / "two-link-urdf.yaml").read_text()
    start = text.index("  adapt: [")
    end = text.index("  delta:")
    scenario = tmp_path / "link2.yaml"
    scenario.write_text(text[:start] + '  adapt: ["link:link2", friction]\n' + text[end:])
    argv = ["identify", str(paper_run / "bus.log"), str(scenario), "--out", str(tmp_path / "o"), "--no-plots", "-q"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "canarm: warning: link2.Izz not excited: the data cannot see it (relative standard deviation infinite)" in err
    assert "canarm: warning: link2.hx not excited: relative standard deviation " in err  # true value 0
    assert "link2.m not excited" not in err and "joint2.coulomb not excited" not in err
    r = json.loads((tmp_path / "o" / "identify.json").read_text())
    p = dict(zip(r["parameters"]["names"], r["parameters"]["estimate"]))
    assert p["link2.m"] == pytest.approx(4.0, rel=0.01) and p["link2.Iyy"] == pytest.approx(4.0, rel=0.01)
    assert r["parameters"]["std"][r["parameters"]["names"].index("link2.Izz")] is None  # infinite
    assert main([*argv, "--strict"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("canarm: error: --strict: ") and "not excited" in err[-1]


def test_missing_capture_and_bad_flags(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    _one_line_exit_2(capsys, ["identify", str(tmp_path / "none.log"), "paper", "-q"], "no such capture file")
    cap = tmp_path / "x.log"
    cap.write_text("(0.0) can0 080#01\n")
    _one_line_exit_2(capsys, ["identify", str(cap), "paper", "--all", "--write-scenario", "f.yaml", "-q"],
                     "--write-scenario")
    _one_line_exit_2(capsys, ["identify", str(cap), "paper", "-q"], "no TPDO of node 1")


# ---------------------------------------------------------------- a foreign capture

from tests.test_realtime import GROUP, IN_PRIVATE_NET, TOLERANT, needs_netns  # noqa: E402


@needs_netns
def test_a_python_can_logger_capture_of_the_same_run_identifies_the_same_values(tmp_path: Path) -> None:
    """python-can's own logger (``python -m can.logger``, as its documentation tells a user)
    records a real-time paper run on udp_multicast from another process; identify reads its
    .asc and canarm's bus.log of the same run to the same values."""
    pytest.importorskip("msgpack")
    asc, out = tmp_path / "capture.asc", tmp_path / "run"
    # `timeout -s INT`: should this test fail half-way, the logger still ends (as by Ctrl-C)
    logger = ["timeout", "-s", "INT", "150", sys.executable, "-m", "can.logger", "-i", "udp_multicast", "-c", GROUP,
              "-f", str(asc)]
    # 100 Hz: a Python logger on a busy 2-core host keeps up with 500 frames/s (at 1 kHz it lost one
    # frame in eight here), and a frame late by a whole period, which two captures may order either
    # side of a SYNC, is rare (at 250 Hz, one of five runs here failed this comparison under load)
    rate = ["--set", "timing.rate_hz=100"]
    run = [sys.executable, "-m", "canarm.cli", "run", "paper", "--realtime", "--interface", "udp_multicast",
           "--channel", GROUP, "--duration", "10", "--out", str(out), "--floor-cycles", "0", "--quiet", "--no-plots",
           *TOLERANT, *rate]
    # the logger says "Connected to ..." once it listens; the run starts after that; Ctrl-C
    # (SIGINT) ends it, which a background job receives only with job control on (set -m)
    script = (f"set -m; {shlex.join(logger)} > {shlex.quote(str(tmp_path / 'logger.txt'))} 2>&1 & g=$!; "
              f"for i in $(seq 600); do grep -q Connected {shlex.quote(str(tmp_path / 'logger.txt'))} && break; "
              f"sleep 0.1; done; {shlex.join(run)}; rc=$?; kill -INT $g; wait $g; exit $rc")
    p = subprocess.run([str(IN_PRIVATE_NET), "bash", "-c", script], capture_output=True, text=True, timeout=180,
                       cwd=ROOT)
    assert p.returncode == 0, (p.stdout, p.stderr, (tmp_path / "logger.txt").read_text())
    import can

    cyclic = {0x080, 0x181, 0x182, 0x201, 0x202, 0x281, 0x282}  # SYNC and the PDOs identify reads
    ours_frames = sum(1 for line in (out / "bus.log").open() if line.startswith("(")
                      and int(line.split()[2].partition("#")[0], 16) in cyclic)
    ours = _identify(out / "bus.log", "paper", tmp_path / "ours", *rate)
    theirs = _identify(asc, "paper", tmp_path / "theirs", *rate)
    assert theirs["capture"]["format"] == "asc"
    # every SYNC and PDO reached the logger; if not, the host dropped multicast datagrams and no
    # comparison can hold
    theirs_frames = sum(1 for m in can.LogReader(str(asc)) if m.arbitration_id in cyclic)
    assert theirs_frames == ours_frames, f"the logger lost {ours_frames - theirs_frames} frames"
    assert theirs["samples"] == ours["samples"]
    assert theirs["parameters"]["estimate"] == pytest.approx(ours["parameters"]["estimate"], rel=1e-6)


# ---------------------------------------------------------------- the Fourier excitation


def test_fourier_trajectory_is_swevers_series_with_its_derivatives() -> None:
    from controller.trajectory import fourier_trajectory

    a, b, q0, f = [[0.3, -0.2, 0.1], [0.5]], [[0.1, 0.0, -0.4], [0.2]], [0.1, -0.2], 0.2
    traj = fourier_trajectory(q0, a, b, f)
    wf = 2 * math.pi * f
    for t in (0.0, 0.37, 2.9, 4.99):
        d = traj(t)
        for j in range(2):
            q = q0[j] + sum(x / (wf * (l + 1)) * math.sin(wf * (l + 1) * t) - y / (wf * (l + 1)) * math.cos(wf * (l + 1) * t)
                            for l, (x, y) in enumerate(zip(a[j], b[j])))
            qd = sum(x * math.cos(wf * (l + 1) * t) + y * math.sin(wf * (l + 1) * t) for l, (x, y) in enumerate(zip(a[j], b[j])))
            assert d.position[j] == pytest.approx(q, abs=1e-12) and d.velocity[j] == pytest.approx(qd, abs=1e-12)
    assert traj(0.0).position == pytest.approx(traj(1 / f).position, abs=1e-12)  # periodic in 1 / base_hz
    assert trajectory_period_s(traj)[0] == pytest.approx(1 / f)


def test_fourier_scenario_keys_are_checked(capsys: pytest.CaptureFixture) -> None:
    assert main(["validate", "paper", "--set", "trajectory.kind=fourier", "--set",
                 "trajectory.fourier=[{a: [0.3, 0.2], b: [0.1]}, {a: [0.5], b: [0.2]}]"]) == 2
    assert "trajectory.fourier[0]: expected as many b as a coefficients" in capsys.readouterr().err
    assert main(["validate", "paper", "--set", "trajectory.kind=fourier"]) == 2
    assert "needs a nonzero coefficient" in capsys.readouterr().err
    s = scn.load("paper-fourier")
    assert s.trajectory.kind == "fourier" and len(s.trajectory.fourier) == 2 and s.timing.duration_s == 60


def test_excite_writes_a_feasible_better_conditioned_scenario(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "exc.yaml"
    assert main(["excite", "paper", "--out", str(out), "--iterations", "40", "--base-hz", "0.2", "--set",
                 "drive.max_torque_Nm=60"]) == 0
    printed = capsys.readouterr().out
    s = scn.load(str(out))
    assert s.trajectory.kind == "fourier" and s.timing.duration_s == pytest.approx(15.0)
    setup = build(s)
    period = 5.0
    t = np.linspace(0, period, 2000, endpoint=False)
    d = [setup.trajectory(x) for x in t]
    q, qd, qdd = (np.array([getattr(x, k) for x in d]) for k in ("position", "velocity", "acceleration"))
    assert np.abs(q).max() <= 1.0 + 1e-6 and np.abs(qd).max() <= 3.0 + 1e-6
    tau = np.array([setup.model.inverse_dynamics(setup.true_parameters, a, b, c) for a, b, c in zip(q, qd, qdd)])
    assert np.abs(tau).max() <= 0.8 * 60 * 1.01
    w = adapted_problem(setup.model, None).columns(q, qd, qdd).reshape(-1, 6)
    old = build(scn.load("paper"))
    d0 = [old.trajectory(x) for x in np.linspace(0, 2 * math.pi, 2000, endpoint=False)]
    q0, qd0, qdd0 = (np.array([getattr(x, k) for x in d0]) for k in ("position", "velocity", "acceleration"))
    w0 = adapted_problem(old.model, None).columns(q0, qd0, qdd0).reshape(-1, 6)
    assert np.linalg.cond(w) < np.linalg.cond(w0)
    assert "condition number" in printed
    assert main(["excite", "paper", "--out", str(out), "--harmonics", "0"]) == 2


def test_the_fourier_excitation_identifies_the_paper_arm_within_half_a_percent(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["run", "paper-fourier", "--out", str(out), "--quiet", "--no-plots"]) == 0
    r = _identify(out / "bus.log", "paper-fourier", tmp_path / "id")
    p = r["parameters"]
    errors = [abs(e - t) / t for e, t in zip(p["estimate"], p["true"])]
    assert max(errors) < 0.005, dict(zip(p["names"], errors))


def test_ur5_after_its_payload_step_identifies_the_payload_mass(tmp_path: Path) -> None:
    pytest.importorskip("pinocchio")
    out = tmp_path / "run"
    # the payload comes at t = 10 s of the trajectory; 12 s after it are more than one period (9 s)
    assert main(["run", "ur5-payload", "--duration", "22", "--set", "output.compare_baseline=false", "--out", str(out),
                 "--quiet", "--no-plots"]) == 0
    r = _identify(out / "bus.log", "ur5-payload", tmp_path / "id", "--window", "10.5:")
    p = dict(zip(r["parameters"]["names"], zip(r["parameters"]["estimate"], r["parameters"]["true"])))
    est, true = p["payload.m"]
    assert true == 2.5 and abs(est - true) / true < 0.03
    assert all(x <= 1.2 for x in r["validation"]["ratio_to_noise"]), r["validation"]
    assert r["torque"][5]["bus"] == "can2" and r["torque"][5]["node"] == 6
