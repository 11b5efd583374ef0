"""A URDF scenario's mistakes are one line naming the key, exit status 2 (the issue's list: a
URDF that does not parse, a joint or a payload frame that does not exist, an adapted group that
names nothing), and canarm plan shows the one-bus refusal next to the chosen topology."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("pinocchio")

from canarm.cli import main  # noqa: E402


@pytest.mark.parametrize(("override", "start"), [
    ("arm.urdf=BAD", "arm.urdf: "),
    ("arm.urdf=nope.urdf", "arm.urdf: nope.urdf: cannot read it"),
    ("arm.joints=[elbow_joint, nope]", "arm.joints: no movable joint 'nope'"),
    ("arm.tool_frame=gripper", "arm.tool_frame: no frame 'gripper'"),
    ("controller.adapt=[payload, links]", "controller.adapt: group 'links' names nothing"),
    ("controller.adapt=[payload, 'link:nope']", "controller.adapt: group 'link:nope': no link 'nope'"),
    ("controller.adapt_settings={nope: {gamma: 1}}", "controller.adapt_settings.nope: not a group"),
    ("plant.events=[{t_s: 1, parameter: nope, value: 1}]", "plant.events[0].parameter: expected payload or one of"),
    ("plant.friction={coulomb_Nm: [1, 2], viscous_Nms: [1, 2]}", "plant.friction: expected coulomb_Nm and viscous_Nms with 6"),
    ("bus.buses=[{channel: one, nodes: [1, 2, 3, 4, 5, 6]}]", "bus.buses: bus one: 6 drives at 1000 Hz"),
])
def test_urdf_scenario_mistakes_are_one_line_exit_2(override, start, tmp_path: Path, capsys) -> None:
    if "BAD" in override:
        bad = tmp_path / "bad.urdf"
        bad.write_text("<robot name='x'><link name='a'></robot>")
        override = override.replace("BAD", str(bad))
    assert main(["validate", "ur5-payload", "--set", override]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"canarm: error: {start}"), err
    assert err.count("\n") == 1


def test_plan_ur5_payload(capsys) -> None:
    assert main(["plan", "ur5-payload"]) == 0
    out = capsys.readouterr().out
    assert "1 bus    [1,2,3,4,5,6]  busiest  148.2 %" in out and "(refused)" in out
    for line in out.splitlines():
        if line.strip().startswith("can"):
            assert "53.8 %  ok" in line


def test_run_ur5_payload_short(tmp_path: Path, capsys) -> None:
    """The whole path for six joints on three buses: a payload picked up, report, trace, plots."""
    import json

    event = ("plant.events=[{t_s: 0.2, parameter: payload, "
             "value: {mass_kg: 2.5, com_m: [0, 0, 0.05], inertia: [0.004, 0.004, 0.003]}}]")
    out = tmp_path / "out"
    assert main(["run", "ur5-payload", "--set", "timing.duration_s=0.5", "--set", event,
                 "--set", "output.compare_baseline=false", "--out", str(out), "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "completed"
    assert [b["channel"] for b in report["bus"]["buses"]] == ["can0", "can1", "can2"]
    assert all(b["load_percent"] < 55.0 for b in report["bus"]["buses"])
    assert report["plant_events"][0]["value"]["mass_kg"] == 2.5
    assert report["parameters"]["true"][0] == 2.5  # the controller's payload.m, true after the pick-up
    assert report["adaptation"]["bodies_consistent_every_cycle"] is True
    assert report["adaptation"]["mass_matrix_positive_definite"] is True
    assert len(report["tracking"]["rms_error_rad"]) == 6
    assert (out / "estimates_payload.png").is_file() and (out / "estimates_friction.png").is_file()
    log = (out / "bus.log").read_text().splitlines()
    assert {line.split()[1] for line in log} == {"can0", "can1", "can2"}
    assert "bus can1:" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [
    ["sim", "ur5-payload", "--set", "bus.interface=udp_multicast"],
    ["control", "ur5-payload", "--set", "bus.interface=udp_multicast", "--set", "output.compare_baseline=false"],
])
def test_several_buses_on_udp_need_a_group_per_bus_with_one_line(argv, tmp_path: Path, capsys) -> None:
    """Real time runs bus.buses (tests/test_realtime_buses.py); ur5-payload's channels can0..can2
    are no multicast groups, which the first bus's key says in one line."""
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("canarm: error: bus.buses[0].channel: udp_multicast needs a multicast group") \
        and err.count("\n") == 1, err
