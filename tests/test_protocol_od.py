"""The drive's object dictionary, its EDS, and the PDO codecs compiled from its mapping."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
from canopen.objectdictionary import ObjectDictionary, ODVariable, import_od
from canopen.objectdictionary import datatypes as dt
from hypothesis import given
from hypothesis import strategies as st

from protocol.eds import EDS_PATH, eds_text, write_eds
from protocol.od import (
    CST_SUPPORTED,
    DEFAULT_RPDO_MAPS,
    DEFAULT_TPDO_MAPS,
    DEVICE_TYPE,
    DriveDefaults,
    build_dictionary,
    interpolation_period,
    map_entry,
)
from protocol.pdo import PdoMappingError, compile_pdo
from protocol.pdo_default import (
    RPDO1_FRAME,
    TPDO1_FRAME,
    TPDO2_FRAME,
    Rpdo1,
    Tpdo1,
    Tpdo2,
    decode_rpdo1,
    decode_tpdo1,
    decode_tpdo2,
    encode_rpdo1,
    encode_tpdo1,
    encode_tpdo2,
)
from protocol.sdo import SdoAbortCode

REPO = Path(__file__).resolve().parents[1]

# every object issue 8 asks for, with its sub-indexes
REQUIRED = {
    0x1000: [0], 0x1001: [0], 0x1003: [0, 1], 0x1005: [0], 0x1006: [0], 0x1007: [0], 0x1008: [0],
    0x1014: [0], 0x1016: [0, 1], 0x1017: [0], 0x1018: [0, 1, 2, 3, 4], 0x1029: [0, 1],
    **{0x1400 + k: [0, 1, 2, 5] for k in range(4)}, **{0x1800 + k: [0, 1, 2, 3, 5, 6] for k in range(4)},
    **{0x1600 + k: list(range(9)) for k in range(4)}, **{0x1A00 + k: list(range(9)) for k in range(4)},
    0x603F: [0], 0x6007: [0], 0x6040: [0], 0x6041: [0], 0x605A: [0], 0x605E: [0], 0x6060: [0], 0x6061: [0],
    0x6064: [0], 0x606C: [0], 0x6071: [0], 0x6072: [0], 0x6076: [0], 0x6077: [0], 0x608F: [1, 2],
    0x60C2: [1, 2], 0x6502: [0],
}


def _variables(od: ObjectDictionary) -> dict[tuple[int, int], ODVariable]:
    out = {}
    for obj in od.values():
        for var in [obj] if isinstance(obj, ODVariable) else obj.values():
            out[(var.index, var.subindex)] = var
    return out


def test_every_required_object_is_there() -> None:
    variables = _variables(build_dictionary(1))
    missing = [f"0x{i:04X}:{s}" for i, subs in REQUIRED.items() for s in subs if (i, s) not in variables]
    assert not missing


def test_types_access_and_mappability() -> None:
    v = _variables(build_dictionary(3))
    assert v[(0x1000, 0)].default == DEVICE_TYPE and DEVICE_TYPE & 0xFFFF == 402
    assert v[(0x1008, 0)].data_type == dt.VISIBLE_STRING
    assert v[(0x6502, 0)].default & CST_SUPPORTED and CST_SUPPORTED == 0x200
    assert (v[(0x6040, 0)].access_type, v[(0x6040, 0)].data_type, v[(0x6040, 0)].pdo_mappable) == \
        ("rw", dt.UNSIGNED16, True)
    assert (v[(0x6041, 0)].access_type, v[(0x6041, 0)].pdo_mappable) == ("ro", True)
    assert v[(0x6071, 0)].data_type == dt.INTEGER16 and v[(0x6061, 0)].data_type == dt.INTEGER8
    assert not v[(0x6076, 0)].pdo_mappable and v[(0x6076, 0)].min == 1
    assert v[(0x1000, 0)].access_type == "const" and not v[(0x1000, 0)].writable
    assert v[(0x1014, 0)].default == 0x83 and v[(0x1800, 1)].default == 0x183
    assert v[(0x1402, 1)].default == 0x80000403  # disabled
    assert v[(0x1600, 0)].default == 2 and v[(0x1A01, 0)].default == 4


def test_scenario_values_become_power_on_defaults() -> None:
    drive = {"rated_torque_Nm": 40.0, "max_torque_Nm": 120.0, "encoder_counts_per_rev": 4096,
             "heartbeat_ms": 50.0, "rpdo_timeout_ms": 8.0, "quick_stop_reaction": "ramp",
             "fault_reaction": "torque_off"}
    d = DriveDefaults.from_scenario(SimpleNamespace(**drive), rate_hz=500.0, tpdo2_every=10)
    v = _variables(build_dictionary(2, d))
    assert v[(0x6076, 0)].default == 40_000
    assert v[(0x6072, 0)].default == 3000
    assert v[(0x608F, 1)].default == 4096 and v[(0x608F, 2)].default == 1
    assert v[(0x1017, 0)].default == 50
    # the timing objects power up as a CiA 301 device's do, whatever the scenario: commissioning sets them
    assert v[(0x1400, 5)].default == 0 and v[(0x1006, 0)].default == 0 and v[(0x1019, 0)].default == 0
    assert v[(0x1016, 1)].default == 0
    assert v[(0x6091, 1)].default == 1 and v[(0x60A9, 0)].default == 0xFA100300 and v[(0x607E, 0)].default == 0
    assert (v[(0x60C2, 1)].default, v[(0x60C2, 2)].default) == (2, -3)
    assert v[(0x1801, 2)].default == 10
    assert v[(0x605A, 0)].default == 2 and v[(0x605E, 0)].default == 0
    with pytest.raises(ValueError, match="drive.heartbeat_ms"):
        DriveDefaults.from_scenario(SimpleNamespace(**{**drive, "heartbeat_ms": 2.5}), rate_hz=500.0)
    units = DriveDefaults.from_scenario(SimpleNamespace(**drive, gear_ratio=2.5, velocity_unit="rpm", polarity=0xC0),
                                        rate_hz=500.0)
    v = _variables(build_dictionary(2, units))
    assert (v[(0x6091, 1)].default, v[(0x6091, 2)].default) == (5, 2)
    assert v[(0x60A9, 0)].default == 0x00B44700 and v[(0x607E, 0)].default == 0xC0


def test_interpolation_period() -> None:
    assert interpolation_period(0.001) == (1, -3)
    assert interpolation_period(0.0025) == (25, -4)
    assert interpolation_period(0.0002) == (2, -4)
    with pytest.raises(ValueError):
        interpolation_period(1 / 3)


def test_committed_eds_is_current() -> None:
    assert EDS_PATH == REPO / "protocol" / "canarm-drive.eds"
    assert EDS_PATH.read_bytes() == eds_text().encode("utf-8"), (
        "protocol/canarm-drive.eds is stale: run `canarm eds --out protocol/canarm-drive.eds`")


def test_eds_is_deterministic_and_follows_the_defaults(tmp_path: Path) -> None:
    assert eds_text() == eds_text()
    other = eds_text(DriveDefaults(rated_torque_mNm=7_000))
    assert other != eds_text() and "DefaultValue=0x1B58" in other
    out = write_eds(tmp_path / "x.eds")
    assert out.read_bytes() == eds_text().encode()


@pytest.mark.parametrize("node", [1, 17, 127])
def test_import_od_reads_the_eds_back_equal(node: int) -> None:
    ours = _variables(build_dictionary(node))
    theirs = _variables(import_od(str(EDS_PATH), node))
    assert set(ours) == set(theirs)
    for key, a in ours.items():
        b = theirs[key]
        for attr in ("name", "data_type", "access_type", "default", "pdo_mappable", "min", "max", "unit"):
            assert getattr(a, attr) == getattr(b, attr), (hex(key[0]), key[1], attr)
    od = import_od(str(EDS_PATH), node)
    assert od.device_information.vendor_number == ours[(0x1018, 1)].default
    assert od.device_information.nr_of_RXPDO == 4


def test_cli_writes_the_eds(tmp_path: Path) -> None:
    out = tmp_path / "drive.eds"
    done = subprocess.run([sys.executable, "-m", "canarm.cli", "eds", "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert out.read_bytes() == EDS_PATH.read_bytes()
    bad = subprocess.run([sys.executable, "-m", "canarm.cli", "eds", "--out", str(tmp_path / "no" / "x.eds")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "--out" in bad.stderr


# ---------------------------------------------------------------------------- PDO codecs

OD = build_dictionary(1)
RPDO1 = compile_pdo(OD, DEFAULT_RPDO_MAPS[0], receive=True)
TPDO1 = compile_pdo(OD, DEFAULT_TPDO_MAPS[0], receive=False)
TPDO2 = compile_pdo(OD, DEFAULT_TPDO_MAPS[1], receive=False)

u16 = st.integers(0, 0xFFFF)
i16 = st.integers(-0x8000, 0x7FFF)
i32 = st.integers(-2**31, 2**31 - 1)
i8 = st.integers(-128, 127)
nodes = st.integers(1, 127)


def test_default_mapping_is_todays_wire() -> None:
    assert RPDO1.objects == ((0x6040, 0), (0x6071, 0)) and RPDO1.length == RPDO1_FRAME.length
    assert TPDO1.objects == ((0x6064, 0), (0x606C, 0)) and TPDO1.length == TPDO1_FRAME.length
    assert TPDO2.objects == ((0x6041, 0), (0x6077, 0), (0x603F, 0), (0x6061, 0))
    assert TPDO2.length == TPDO2_FRAME.length
    assert [s.index for s in TPDO2_FRAME.signals] == [i for i, _ in TPDO2.objects]


@given(nodes, u16, i16)
def test_rpdo1_bytes_equal_frames(node: int, cw: int, torque: int) -> None:
    data = encode_rpdo1(Rpdo1(node, cw, torque))
    assert RPDO1.pack(cw, torque) == data
    assert RPDO1.unpack(data) == decode_rpdo1(node, data)[1:]


@given(nodes, i32, i32)
def test_tpdo1_bytes_equal_frames(node: int, position: int, velocity: int) -> None:
    data = encode_tpdo1(Tpdo1(node, position, velocity))
    assert TPDO1.pack(position, velocity) == data
    assert TPDO1.unpack(data) == decode_tpdo1(node, data)[1:]


@given(nodes, u16, i16, u16, i8)
def test_tpdo2_bytes_equal_frames(node: int, sw: int, torque: int, error: int, mode: int) -> None:
    data = encode_tpdo2(Tpdo2(node, sw, torque, error, mode))
    assert TPDO2.pack(sw, torque, error, mode) == data
    assert TPDO2.unpack(data) == decode_tpdo2(node, data)[1:]


def test_other_mappings_compile() -> None:
    rp = compile_pdo(OD, [map_entry(0x6040, 0, 16), map_entry(0x6060, 0, 8), map_entry(0x6071, 0, 16)],
                     receive=True)
    assert rp.length == 5 and rp.pack(0x0F, 10, -5) == bytes([0x0F, 0, 10, 0xFB, 0xFF])
    tp = compile_pdo(OD, [map_entry(0x6041, 0, 16), map_entry(0x0006, 0, 16), map_entry(0x6064, 0, 32)],
                     receive=False)  # a dummy entry (UNSIGNED16) pads two bytes
    assert tp.objects == ((0x6041, 0), (0x6064, 0)) and tp.pack(0x237, -1) == bytes.fromhex("37020000ffffffff")
    assert tp.unpack(bytes.fromhex("3702abcd01000000")) == (0x237, 1)


@pytest.mark.parametrize("entries, receive, code", [
    ([map_entry(0x6041, 0, 16)], True, SdoAbortCode.NOT_MAPPABLE),  # read-only into an RPDO
    ([map_entry(0x6076, 0, 32)], False, SdoAbortCode.NOT_MAPPABLE),  # not mappable
    ([map_entry(0x6064, 0, 16)], False, SdoAbortCode.NOT_MAPPABLE),  # length is not the type's
    ([map_entry(0x6064, 0, 32)] * 3, False, SdoAbortCode.MAP_LENGTH),
    ([map_entry(0x6041, 0, 16)] * 9, False, SdoAbortCode.MAP_LENGTH),
    ([map_entry(0x2100, 0, 16)], False, SdoAbortCode.NO_OBJECT),
    ([map_entry(0x6064, 3, 32)], False, SdoAbortCode.NO_SUBINDEX),
])
def test_bad_mappings_carry_the_abort_code(entries: list[int], receive: bool, code: SdoAbortCode) -> None:
    with pytest.raises(PdoMappingError) as err:
        compile_pdo(OD, entries, receive=receive)
    assert err.value.code == code
