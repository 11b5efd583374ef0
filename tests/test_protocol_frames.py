"""Wire codecs: exact bytes, round trips, typed errors, decode fuzz."""

from __future__ import annotations

import math

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import (
    FRAMES,
    Emcy,
    FrameLengthError,
    Function,
    Heartbeat,
    Nmt,
    NmtCommand,
    NmtState,
    ProtocolError,
    Rpdo1,
    Sync,
    Tpdo1,
    Tpdo2,
    UnknownFrameError,
    ValueRangeError,
    classify,
    cob_id,
    decode,
    decode_emcy,
    decode_heartbeat,
    decode_nmt,
    decode_rpdo1,
    decode_sync,
    decode_tpdo1,
    decode_tpdo2,
    encode,
    encode_emcy,
    encode_heartbeat,
    encode_nmt,
    encode_rpdo1,
    encode_sync,
    encode_tpdo1,
    encode_tpdo2,
    lookup,
    next_sync_counter,
)
from protocol.dispatch import FRAME_BY_NAME
from protocol.emcy import EMCY_FRAME
from protocol.heartbeat import HEARTBEAT_FRAME
from protocol.nmt import NMT_FRAME
from protocol.pdo_default import RPDO1_FRAME, TPDO1_FRAME, TPDO2_FRAME
from protocol.scaling import DriveScaling
from protocol.sync import SYNC_FRAME

# ---------------------------------------------------------------- strategies

u8 = st.integers(0, 0xFF)
i8 = st.integers(-0x80, 0x7F)
u16 = st.integers(0, 0xFFFF)
i16 = st.integers(-0x8000, 0x7FFF)
i32 = st.integers(-0x8000_0000, 0x7FFF_FFFF)
nodes = st.integers(1, 127)

syncs = st.builds(Sync, st.integers(1, 240))
rpdo1s = st.builds(Rpdo1, nodes, u16, i16)
tpdo1s = st.builds(Tpdo1, nodes, i32, i32)
tpdo2s = st.builds(Tpdo2, nodes, u16, i16, u16, i8)
nmts = st.builds(Nmt, st.sampled_from(NmtCommand), st.integers(0, 127))
heartbeats = st.builds(Heartbeat, nodes, st.sampled_from(NmtState))
emcys = st.builds(Emcy, nodes, u16, u8, st.binary(min_size=5, max_size=5))
messages = st.one_of(syncs, rpdo1s, tpdo1s, tpdo2s, nmts, heartbeats, emcys)

# ---------------------------------------------------------------- the table


def test_frames_table_is_consistent() -> None:
    assert [f.name for f in FRAMES] == [
        "NMT", "SYNC", "EMCY", "TPDO1", "RPDO1", "TPDO2", "HEARTBEAT"]
    for f in FRAMES:
        assert f.codec.size == f.length == sum(s.size for s in f.signals)
        assert FRAME_BY_NAME[f.name] is f
    assert (SYNC_FRAME.length, RPDO1_FRAME.length, TPDO1_FRAME.length,
            TPDO2_FRAME.length, NMT_FRAME.length, HEARTBEAT_FRAME.length,
            EMCY_FRAME.length) == (1, 4, 8, 7, 2, 1, 8)
    assert RPDO1_FRAME.signal("target_torque").index == 0x6071
    # the velocity's unit is the drive's 0x60A9: canarm's 1e-6 rad/s by default
    assert TPDO1_FRAME.signal("velocity").si_scale(DriveScaling()) == 1e-6
    assert TPDO1_FRAME.signal("velocity").si_scale(DriveScaling(counts_per_rev=4096, gear_ratio=100,
                                                                velocity_unit=0x00B44700)) == \
        pytest.approx(2 * math.pi / 6000)
    assert [s.index for s in TPDO2_FRAME.signals] == [0x6041, 0x6077, 0x603F, 0x6061]


def test_function_bases() -> None:
    assert (Function.NMT, Function.SYNC, Function.TPDO1, Function.RPDO1,
            Function.TPDO2, Function.HEARTBEAT) == (0x000, 0x080, 0x180, 0x200, 0x280, 0x700)
    assert Function.EMCY is Function.SYNC


# ---------------------------------------------------------------- exact bytes


def test_exact_bytes() -> None:
    assert encode_rpdo1(Rpdo1(2, 0x000F, 1000)) == bytes([0x0F, 0x00, 0xE8, 0x03])
    assert encode_rpdo1(Rpdo1(1, 0x0006, -1)) == bytes([0x06, 0x00, 0xFF, 0xFF])
    assert encode_tpdo1(Tpdo1(1, -1, -2)) == bytes.fromhex("FFFFFFFF FEFFFFFF")
    assert encode_tpdo1(Tpdo1(3, -2**31, 1_000_000)) == bytes.fromhex("00000080 40420F00")
    assert encode_tpdo2(Tpdo2(2, 0x0237, -12, 0x8611, 10)) == bytes.fromhex("3702 F4FF 1186 0A")
    assert encode_tpdo2(Tpdo2(2, 0, 0, 0, -1))[-1] == 0xFF
    assert encode_sync(1) == b"\x01"
    assert encode_sync(240) == b"\xF0"
    assert encode_nmt(Nmt(NmtCommand.START, 0)) == bytes([0x01, 0x00])
    assert encode_nmt(Nmt(NmtCommand.RESET_NODE, 5)) == bytes([0x81, 0x05])
    assert encode_heartbeat(Heartbeat(1, NmtState.OPERATIONAL)) == b"\x05"
    assert encode_heartbeat(Heartbeat(1, NmtState.PRE_OPERATIONAL)) == b"\x7F"
    assert encode_emcy(Emcy(1, 0x8130, 0x11, b"\x01\x02\x03\x04\x05")) == \
        bytes.fromhex("3081 11 0102030405")


def test_exact_decode() -> None:
    assert decode(0x202, bytes([0x0F, 0x00, 0xE8, 0x03])) == Rpdo1(2, 0x000F, 1000)
    assert decode(0x181, bytes.fromhex("FFFFFFFFFEFFFFFF")) == Tpdo1(1, -1, -2)
    assert decode(0x080, b"\x05") == Sync(5)
    assert decode(0x000, b"\x01\x00") == Nmt(NmtCommand.START, 0)
    hb = decode(0x701, b"\x05")
    assert hb == Heartbeat(1, NmtState.OPERATIONAL) and hb.state is NmtState.OPERATIONAL
    assert decode(0x000, b"\x82\x07").command is NmtCommand.RESET_COMMUNICATION
    emcy = decode(0x0FF, bytes.fromhex("1086000000000000"))
    assert emcy == Emcy(127, 0x8610, 0, bytes(5))
    assert isinstance(emcy.manufacturer, bytes)


def test_cob_ids_and_classify() -> None:
    assert cob_id(Function.RPDO1, 2) == 0x202
    assert cob_id(Function.TPDO1, 127) == 0x1FF
    assert cob_id(Function.TPDO2, 1) == 0x281
    assert cob_id(Function.HEARTBEAT, 3) == 0x703
    assert cob_id(Function.SYNC) == 0x080
    assert cob_id(Function.EMCY, 4) == 0x084
    assert cob_id(Function.NMT) == 0x000
    assert classify(0x000) == (Function.NMT, 0)
    assert classify(0x080) == (Function.SYNC, 0)
    assert classify(0x081) == (Function.EMCY, 1)
    assert classify(0x0FF) == (Function.EMCY, 127)
    assert classify(0x27F) == (Function.RPDO1, 127)
    assert classify(0x705) == (Function.HEARTBEAT, 5)
    assert lookup(0x081) == (EMCY_FRAME, 1)
    assert lookup(0x080) == (SYNC_FRAME, 0)
    for f in FRAMES:
        for node in ((1, 64, 127) if f.per_node else (0,)):
            assert lookup(f.cob_id(node)) == (f, node)


@pytest.mark.parametrize("bad", [0x001, 0x07F, 0x100, 0x180, 0x200, 0x280, 0x300,
                                 0x580, 0x600, 0x700, 0x780, 0x7FF, 0x800, -1, 2**29])
def test_classify_rejects_foreign_ids(bad: int) -> None:
    with pytest.raises(UnknownFrameError, match="unknown COB-ID"):
        classify(bad)
    with pytest.raises(UnknownFrameError):
        decode(bad, b"")


def test_unknown_id_message() -> None:
    with pytest.raises(UnknownFrameError, match=r"^unknown COB-ID 0x123$"):
        decode(0x123, b"")
    with pytest.raises(UnknownFrameError, match=r"0x180 \(TPDO1 base with node 0"):
        decode(0x180, bytes(8))
    with pytest.raises(UnknownFrameError, match="not an 11-bit identifier"):
        classify(0x800)


@pytest.mark.parametrize("function,node", [
    (Function.RPDO1, 0), (Function.TPDO1, 128), (Function.HEARTBEAT, -1),
    (Function.NMT, 1), (Function.SYNC, 200),
])
def test_cob_id_rejects_bad_node(function: Function, node: int) -> None:
    with pytest.raises(ValueRangeError, match="node"):
        cob_id(function, node)


def test_next_sync_counter_wraps() -> None:
    seq = [1]
    for _ in range(480):
        seq.append(next_sync_counter(seq[-1]))
    assert seq[:3] == [1, 2, 3]
    assert seq[239:242] == [240, 1, 2]
    assert set(seq) == set(range(1, 241))
    for bad in (0, 241, -1):
        with pytest.raises(ValueRangeError, match="SYNC"):
            next_sync_counter(bad)


# ---------------------------------------------------------------- round trips


@given(syncs)
def test_sync_round_trip(msg: Sync) -> None:
    assert decode_sync(encode_sync(msg.counter)) == msg


@given(rpdo1s)
def test_rpdo1_round_trip(msg: Rpdo1) -> None:
    assert decode_rpdo1(msg.node, encode_rpdo1(msg)) == msg


@given(tpdo1s)
def test_tpdo1_round_trip(msg: Tpdo1) -> None:
    assert decode_tpdo1(msg.node, encode_tpdo1(msg)) == msg


@given(tpdo2s)
def test_tpdo2_round_trip(msg: Tpdo2) -> None:
    assert decode_tpdo2(msg.node, encode_tpdo2(msg)) == msg


@given(nmts)
def test_nmt_round_trip(msg: Nmt) -> None:
    assert decode_nmt(encode_nmt(msg)) == msg


@given(heartbeats)
def test_heartbeat_round_trip(msg: Heartbeat) -> None:
    assert decode_heartbeat(msg.node, encode_heartbeat(msg)) == msg


@given(emcys)
def test_emcy_round_trip(msg: Emcy) -> None:
    assert decode_emcy(msg.node, encode_emcy(msg)) == msg


@given(messages, st.sampled_from([bytes, bytearray, memoryview]))
def test_generic_round_trip(msg: object, wrap: type) -> None:
    can_id, data = encode(msg)  # type: ignore[arg-type]
    assert isinstance(data, bytes)
    assert 0 <= can_id <= 0x7FF
    assert decode(can_id, wrap(data)) == msg


def test_encode_rejects_non_messages() -> None:
    with pytest.raises(UnknownFrameError):
        encode((1, 2, 3))  # type: ignore[arg-type]


# ---------------------------------------------------------------- typed errors


def test_length_errors_name_frame_node_expected_got() -> None:
    with pytest.raises(FrameLengthError, match=r"^RPDO1 of node 2: expected 4 data bytes, got 3$"):
        decode_rpdo1(2, b"\x00\x01\x02")
    with pytest.raises(FrameLengthError, match=r"^TPDO1 of node 1: expected 8 data bytes, got 9$"):
        decode(0x181, bytes(9))
    with pytest.raises(FrameLengthError, match=r"^TPDO2 of node 5: expected 7 data bytes, got 8$"):
        decode(0x285, bytearray(8))
    with pytest.raises(FrameLengthError, match=r"^SYNC: expected 1 data byte, got 0$"):
        decode(0x080, b"")
    with pytest.raises(FrameLengthError, match=r"^NMT: expected 2 data bytes, got 1$"):
        decode(0x000, b"\x01")
    with pytest.raises(FrameLengthError, match=r"^HEARTBEAT of node 9: expected 1 data byte, got 2$"):
        decode(0x709, memoryview(b"\x05\x05"))
    with pytest.raises(FrameLengthError, match=r"^EMCY of node 3: expected 8 data bytes, got 0$"):
        decode(0x083, b"")


def test_decode_enum_and_range_errors() -> None:
    with pytest.raises(ValueRangeError, match=r"^HEARTBEAT of node 1: state 0x12 is not a valid NmtState"):
        decode(0x701, b"\x12")
    with pytest.raises(ValueRangeError, match=r"^NMT: command 0x03 is not a valid NmtCommand"):
        decode(0x000, b"\x03\x00")
    with pytest.raises(ValueRangeError, match=r"^NMT: node 128 outside 0\.\.127$"):
        decode(0x000, b"\x01\x80")
    with pytest.raises(ValueRangeError, match=r"^SYNC: counter 0 outside 1\.\.240$"):
        decode(0x080, b"\x00")
    with pytest.raises(ValueRangeError, match=r"^SYNC: counter 241 outside 1\.\.240$"):
        decode_sync(b"\xF1")
    with pytest.raises(ValueRangeError, match=r"^TPDO1: node 0 outside 1\.\.127$"):
        decode_tpdo1(0, bytes(8))


def test_decode_rejects_non_buffers_with_protocol_error() -> None:
    for junk in (None, "abcd", 4, [1, 2, 3, 4]):
        with pytest.raises(ProtocolError, match="RPDO1 of node 1"):
            decode(0x201, junk)  # type: ignore[arg-type]
    with pytest.raises(ProtocolError, match="not contiguous"):
        decode(0x201, memoryview(bytes(8))[::2])
    with pytest.raises(UnknownFrameError):
        decode("0x201", b"1234")  # type: ignore[arg-type]
    with pytest.raises(UnknownFrameError):
        decode(None, b"1234")  # type: ignore[arg-type]


def test_decode_accepts_any_buffer_type() -> None:
    raw = encode_tpdo1(Tpdo1(4, 123456, -7))
    for data in (raw, bytearray(raw), memoryview(raw), memoryview(b"xx" + raw)[2:]):
        assert decode(0x184, data) == Tpdo1(4, 123456, -7)
    # a memoryview with 2-byte items still means 8 bytes
    wide = memoryview(bytearray(raw)).cast("H")
    assert decode_tpdo1(4, wide) == Tpdo1(4, 123456, -7)


@pytest.mark.parametrize("msg,pattern", [
    (Tpdo1(1, 2**31, 0),
     r"^TPDO1 of node 1: position 2147483648 counts outside i32 \[-2147483648, 2147483647\]$"),
    (Tpdo1(1, 0, -2**31 - 1),
     r"^TPDO1 of node 1: velocity -2147483649 urad/s outside i32 "),
    (Rpdo1(2, 0x10000, 0), r"^RPDO1 of node 2: controlword 65536 outside u16 \[0, 65535\]$"),
    (Rpdo1(2, 0, 40000),
     r"^RPDO1 of node 2: target_torque 40000 permille outside i16 \[-32768, 32767\]$"),
    (Rpdo1(2, 0, 1.5), r"^RPDO1 of node 2: target_torque 1\.5 is not an integer$"),
    (Rpdo1(0, 0, 0), r"^RPDO1: node 0 outside 1\.\.127$"),
    (Rpdo1(128, 0, 0), r"^RPDO1: node 128 outside 1\.\.127$"),
    (Tpdo2(3, 0, 0, -1, 10), r"^TPDO2 of node 3: error_code -1 outside u16"),
    (Tpdo2(3, 0, 0, 0, 128), r"^TPDO2 of node 3: mode_display 128 outside i8 \[-128, 127\]$"),
    (Nmt(3, 0), r"^NMT: command 0x03 is not a valid NmtCommand \(valid: 0x01, 0x02, 0x80, 0x81, 0x82\)$"),
    (Nmt(NmtCommand.START, 128), r"^NMT: node 128 outside 0\.\.127$"),
    (Heartbeat(1, 6), r"^HEARTBEAT of node 1: state 0x06 is not a valid NmtState"),
    (Heartbeat(0, NmtState.OPERATIONAL), r"^HEARTBEAT: node 0 outside 1\.\.127$"),
    (Emcy(1, 0x1000, 0, b"\x01"), r"^EMCY of node 1: manufacturer expected 5 bytes, got 1$"),
    (Emcy(1, 0x1000, 256), r"^EMCY of node 1: error_register 256 outside u8 \[0, 255\]$"),
])
def test_encode_range_errors(msg: object, pattern: str) -> None:
    with pytest.raises(ValueRangeError, match=pattern):
        encode(msg)  # type: ignore[arg-type]


@pytest.mark.parametrize("counter", [0, 241, 256, -1, 1.0])
def test_encode_sync_range(counter: object) -> None:
    with pytest.raises(ValueRangeError, match="^SYNC: counter"):
        encode_sync(counter)  # type: ignore[arg-type]


def test_errors_are_value_errors() -> None:
    for cls in (FrameLengthError, UnknownFrameError, ValueRangeError):
        assert issubclass(cls, ProtocolError) and issubclass(cls, ValueError)


# ---------------------------------------------------------------- fuzz

# mostly ids of our own frames (so length/enum checks get exercised), but any
# 11-bit id and some ids outside the 11-bit range too
_ids = st.one_of(
    st.sampled_from([f.cob_id(n) for f in FRAMES for n in ((1, 2, 127) if f.per_node else (0,))]),
    st.integers(0, 0x7FF),
    st.integers(-(2**31), 2**31),
)
_payloads = st.one_of(
    st.binary(max_size=8),
    st.binary(max_size=64),
    st.sampled_from([1, 2, 4, 7, 8]).flatmap(lambda n: st.binary(min_size=n, max_size=n)),
)


@settings(max_examples=2000, deadline=None)
@given(_ids, _payloads, st.sampled_from([bytes, bytearray, memoryview]))
def test_decode_fuzz_raises_only_protocol_errors(can_id: int, data: bytes, wrap: type) -> None:
    try:
        msg = decode(can_id, wrap(data))
    except ProtocolError:
        return
    # whatever decodes must re-encode to exactly the same frame
    assert encode(msg) == (can_id, data)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(max_size=8))
def test_classify_agrees_with_decode(can_id: int, data: bytes) -> None:
    try:
        function, node = classify(can_id)
    except UnknownFrameError:
        with pytest.raises(UnknownFrameError):
            decode(can_id, data)
        return
    assert function + node == can_id


def test_struct_error_never_escapes() -> None:
    # direct decoders, bad node types: still ProtocolError, never TypeError
    for node in (None, "1", 1.5, object()):
        with pytest.raises(ProtocolError):
            decode_rpdo1(node, bytes(4))  # type: ignore[arg-type]
    assert struct.calcsize("<Hh") == 4  # sanity of the layout assumption
