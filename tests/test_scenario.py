"""The typed scenario: loading, shorthands, one-line errors, the exported JSON Schema and the
generated key table (its staleness test, against docs/scenarios.md, is in tests/test_docs.py)."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import msgspec
import pytest
import yaml

from canarm import scenario as scn
from canarm.cli import main
from canarm.scenario import Scenario, ScenarioError
from canarm.scenario import load as load_scenario
from canarm.scenario.export import BEGIN, END, json_schema, markdown_table
from canarm.scenario.table import main as table_main
from controller.adaptive import Adaptation, ConfigurationError, Gains
from dynamics.models import TwoLinkArm

PACKAGED = sorted(p for d in scn._scenario_dirs()[:1] for p in Path(d).rglob("*.yaml"))


def test_packaged_scenarios_exist() -> None:
    assert len(PACKAGED) >= 10


@pytest.mark.parametrize("path", PACKAGED, ids=lambda p: p.stem)
def test_every_packaged_scenario_loads_frozen_and_round_trips(path: Path) -> None:
    s = load_scenario(path)
    assert isinstance(s, Scenario)
    with pytest.raises(AttributeError):
        s.timing.rate_hz = 1.0  # type: ignore[misc]
    plain = s.to_dict()
    assert json.loads(json.dumps(plain)) == plain  # plain data only (lists, not tuples)
    assert load_scenario(plain) == s
    assert load_scenario(s) == s
    assert list(plain) == ["name", "seed", "timing", "bus", "arm", "plant", "drive", "controller", "trajectory",
                           "faults", "output", "drives", "master"]


def test_get_reads_dotted_keys_of_both_forms() -> None:
    s = load_scenario("faults/link-cut")
    assert scn.get(s, "timing.rate_hz") == scn.get(s.to_dict(), "timing.rate_hz") == s.timing.rate_hz
    assert scn.get(s, "controller.bounds.m1") == (0.5, 10.0)
    assert scn.get(s, "faults")[0].from_ == scn.get(s.to_dict(), "faults")[0]["from"]
    with pytest.raises(KeyError):
        scn.get(s, "timing.nope")


def test_shorthands_broadcast_and_scientific_strings(tmp_path: Path) -> None:
    f = tmp_path / "x.yaml"
    f.write_text("controller: {kp: 50, gamma: 7, delta: 1e-2}\ndrive: {position_limits_rad: null}\n"
                 "bus: {bitrate: 2e6}\n")
    s = load_scenario(f, ["trajectory.b=0.1"])
    assert s.name == "x"
    assert s.controller.kp == (50.0, 50.0) and all(type(x) is float for x in s.controller.kp)
    assert s.controller.gamma.values() == (7.0,) * 6
    assert s.controller.delta == 0.01
    assert s.drive.position_limits_rad == (None, None)
    assert s.bus.bitrate == 2_000_000 and type(s.bus.bitrate) is int
    assert s.trajectory.b == (0.1, 0.1)


def test_plant_events_are_sorted() -> None:
    s = load_scenario("paper", ["plant.events=[{t_s: 2, parameter: m2, value: 5}, {t_s: 1, parameter: m1, value: 3}]"])
    assert [e.t_s for e in s.plant.events] == [1.0, 2.0]


@pytest.mark.parametrize("override,message", [
    ("controller.kp=[1, abc]", "controller.kp[1]: expected a number, got 'abc'"),
    ("controller.kp=[1, 2, 3]", "controller.kp: expected a list of 2 values (one per joint), got [1, 2, 3]"),
    ("timing.rate_hz=0", "timing.rate_hz: expected a number from 1 to 100000, got 0"),
    # a single value for every joint is named by the key the user wrote, not by [0]
    ("controller.kp=fast", "controller.kp: expected a number (a single value: every joint), got 'fast'"),
    ("drive.position_limits_rad=5", "drive.position_limits_rad: expected [low, high] (a single value: every joint), got 5"),
    ("timing.mode=fast", "timing.mode: expected one of lockstep, realtime, got 'fast'"),
    ("plant.m2=.nan", "plant.m2: expected a number > 0, got nan"),
    ("seed=1.5", "seed: expected an integer from 0 to 9223372036854775807, got 1.5"),
    ("bus.bitrate=0", "bus.bitrate: expected an integer from 1 to 8000000, got 0"),
    ("bus.nodes=[1, 1]", "bus.nodes: expected distinct node ids, got [1, 1]"),
    ("bus.nodes=[1]", "bus.nodes: expected a list of 2 node ids (1..127), one per joint of the two_link arm, got [1]"),
    ("controller=3", "controller: expected a mapping, got 3"),
    ("plant.events=[{t_s: 1, parameter: m2}]",
     "plant.events[0]: expected a mapping with exactly t_s, parameter, value, got {'t_s': 1, 'parameter': 'm2'}"),
    ("faults=[{frames: [SYNC]}]", "faults[0]: expected a mapping with at least 'kind', got {'frames': ['SYNC']}"),
    ("faults=[{kind: drop, frames: [XX]}]",
     "faults[0].frames[0]: expected one of SYNC, RPDO1, TPDO1, TPDO2, NMT, HEARTBEAT, EMCY, SDO, got 'XX'"),
    ("faults=[{kind: drop, t_start_s: 2, t_end_s: 1}]",
     "faults[0].t_end_s: expected a time after t_start_s = 2, got 1.0"),
    ("trajectory.sines=[[{amplitude_rad: 0.1}], []]", "trajectory.sines[0][0]: expected a mapping with "
     "amplitude_rad, omega_radps and optional phase_rad, got {'amplitude_rad': 0.1}"),
    ("drive.position_limits_rad=[[1, -1], null]",
     "drive.position_limits_rad[0]: expected [low, high] with low < high, got [1, -1]"),
    # the controller's own rules, named by their scenario keys
    ("controller.alpha=[25, 5]",
     "controller.alpha[0]: SPR condition (18) needs 0 < alpha < kv, got alpha = 25, kv = 20"),
    ("controller.kp=[100, -1]", "controller.kp[1]: SPR condition (18) needs kp > 0, got -1"),
    ("controller.initial.m1=20", "controller.initial.m1: 20 lies outside controller.bounds.m1 [0.5, 10]"),
    ("controller.bounds.m1=[0.05, 10]",
     "controller.bounds.m1: low - delta must be > 0 to keep M^ invertible, got 0.05 - 0.1"),
    ("controller.bounds.k1=[3, 1]", "controller.bounds.k1: expected [low, high] with low < high, got [3, 1]"),
])
def test_messages_name_key_form_and_value(override: str, message: str) -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper", [override])
    assert str(info.value) == message


def test_unknown_key_lists_the_known_ones() -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper", ["output.colour=red"])
    assert str(info.value) == ("unknown key 'output.colour' (expected one of: trace_rate_hz, plots, compare_baseline, "
                               "tail_s, max_clamped_percent)")
    with pytest.raises(ScenarioError, match=r"^unknown key 'faults\[0\]\.colour' \(expected one of: kind, frames, "
                                            r"nodes, from, probability"):
        load_scenario("paper", ["faults=[{kind: drop, colour: red}]"])


def test_controller_rules_are_structured() -> None:
    v = Gains((100.0, 100.0), (20.0, 20.0), (5.0, 30.0)).spr_violation()
    assert v is not None and (v.rule, v.index, v.values) == ("alpha", 1, (30.0, 20.0))
    with pytest.raises(ConfigurationError) as info:
        Gains((100.0,), (20.0,), (25.0,)).check_spr()
    assert info.value.violation is not None and info.value.violation.rule == "alpha"
    assert str(info.value) == "joint 1: SPR condition (18) needs 0 < alpha < kv, got alpha = 25.0, kv = 20.0"
    ad = Adaptation(gamma=(1.0,) * 6, low=(0.05, 0.5, 0, 0, 0, 0), high=(10.0,) * 6, delta=0.1)
    v = ad.violation(TwoLinkArm(), (3.0, 2.0, 0, 0, 0, 0))
    assert v is not None and (v.rule, v.parameter, v.index) == ("low_delta", "m1", 0)
    assert Adaptation(gamma=(1.0,) * 6, low=(0.5,) * 6, high=(10.0,) * 6, delta=0.1).violation(
        TwoLinkArm(), (3.0,) * 6) is None


def test_sweep_key_tree_matches_the_schema() -> None:
    assert set(scn.SCHEMA) == {"name", "seed", *scn.SECTIONS}
    assert set(scn.SCHEMA["controller"]["gamma"]) == set(scn.PARAMETERS)
    assert not isinstance(scn.SCHEMA["faults"], dict)


# ---------------------------------------------------------------- JSON Schema

@pytest.fixture(scope="module")
def validator() -> jsonschema.protocols.Validator:
    schema = json_schema()
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


@pytest.mark.parametrize("path", PACKAGED, ids=lambda p: p.stem)
def test_json_schema_accepts_every_packaged_scenario(path: Path, validator: jsonschema.protocols.Validator) -> None:
    validator.validate(yaml.safe_load(path.read_text()) or {})


@pytest.mark.parametrize("doc", [
    {"controller": {"kpp": 1}},
    {"timing": {"rate_hz": 0}},
    {"timing": {"mode": "fast"}},
    {"faults": [{"kind": "melt"}]},
    {"faults": [{"frames": ["SYNC"]}]},
    {"drive": {"position_limits_rad": [[1, 2, 3], None]}},
])
def test_json_schema_refuses_what_the_loader_refuses(doc: dict, validator: jsonschema.protocols.Validator) -> None:
    with pytest.raises(jsonschema.ValidationError):
        validator.validate(doc)
    with pytest.raises(ScenarioError):
        load_scenario(doc)


def test_json_schema_accepts_the_shorthands(validator: jsonschema.protocols.Validator) -> None:
    doc = {"controller": {"kp": 50, "gamma": 7}, "drive": {"position_limits_rad": None}}
    validator.validate(doc)
    load_scenario(doc)


def test_cli_schema(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["schema"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(json.dumps(json_schema()))
    assert printed["$schema"].endswith("2020-12/schema")
    assert main(["schema", "--out", str(tmp_path / "s.json")]) == 0
    assert json.loads((tmp_path / "s.json").read_text()) == printed
    assert main(["schema", "--markdown"]) == 0
    assert capsys.readouterr().out.strip().endswith(markdown_table().splitlines()[-1])


# ---------------------------------------------------------------- the key table

def test_key_table_has_a_row_and_a_meaning_for_every_key() -> None:
    table = markdown_table()
    for section, keys in scn.SCHEMA.items():
        for key in keys if isinstance(keys, dict) else [None]:
            name = section if key is None else f"{section}.{key}"
            if name.startswith("controller.") and key in ("gamma", "initial", "bounds"):
                name += ".<p>"
            row = next((r for r in table.splitlines() if r.startswith(f"| `{name}` |")), None)
            assert row is not None, name
            assert row.rstrip(" |").split("|")[-1].strip(), f"{name} has no meaning"


def test_struct_defaults_are_the_paper_setup() -> None:
    # scenarios/paper.yaml restates the defaults: the built-in defaults and the file agree
    assert msgspec.structs.replace(load_scenario("paper"), name="paper") == load_scenario({})


def test_table_module_rewrites_a_stale_table(tmp_path: Path) -> None:
    readme = tmp_path / "scenarios.md"
    readme.write_text(f"# x\n\n{BEGIN}\n| old | table |\n{END}\n\nmore\n")
    assert table_main([str(readme), "--check"]) == 1
    assert table_main([str(readme)]) == 0
    assert readme.read_text() == f"# x\n\n{BEGIN}\n{markdown_table()}\n{END}\n\nmore\n"
    assert table_main([str(readme), "--check"]) == 0


def test_a_set_override_of_one_drives_key_keeps_the_files_other_keys_of_that_group() -> None:
    # --set drives.default.KEY=VALUE replaced the file's whole drives: section, so a vendor EDS and
    # its expected identity were silently dropped and a mapping was checked against canarm's own EDS
    data = {"drives": {"default": {"expect": {"vendor_id": 0xA0C3E}, "heartbeat_consumer_ms": 300},
                       "2": {"sdo_timeout_ms": 900}}}
    s = scn.load(data, ["drives.default.heartbeat_consumer_ms=100", "drives.2.sdo_retries=3"])
    assert s.drives["default"].expect.vendor_id == 0xA0C3E
    assert s.drives["default"].heartbeat_consumer_ms == 100
    assert s.drives["2"].sdo_timeout_ms == 900 and s.drives["2"].sdo_retries == 3


def test_an_unknown_scenario_name_points_to_the_list_and_the_closest_name(capsys: pytest.CaptureFixture) -> None:
    from canarm.cli import main

    assert main(["run", "papper"]) == 2
    err = capsys.readouterr().err
    assert err == ("canarm: error: scenario 'papper': no such file, and no packaged scenario of that name "
                   "(canarm scenarios lists them; did you mean 'paper'?)\n")
    assert main(["validate", "faults/link-cat"]) == 2
    assert "did you mean 'faults/link-cut'?" in capsys.readouterr().err
    assert main(["run", "xyzzy"]) == 2
    assert capsys.readouterr().err.endswith("(canarm scenarios lists them)\n")
