"""canarm.run.buslog.BusLog writes exactly what python-can's CanutilsLogWriter writes, frame for frame."""

from __future__ import annotations

import io

import can
from hypothesis import given
from hypothesis import strategies as st

from canarm.run.buslog import BusLog
from protocol.message import Frame

_frames = st.builds(
    lambda ts, cid, ext, data, rx, err, remote, fd, brs, esi, chan: can.Message(
        timestamp=ts, arbitration_id=cid & (0x1FFFFFFF if ext else 0x7FF), is_extended_id=ext,
        data=b"" if remote else data[: (64 if fd else 8)], is_rx=rx, is_error_frame=err, is_remote_frame=remote and not fd,
        is_fd=fd, bitrate_switch=brs and fd, error_state_indicator=esi and fd, channel=chan, check=False),
    st.one_of(st.none(), st.floats(0, 1e6, allow_nan=False)), st.integers(0, 0x1FFFFFFF), st.booleans(),
    st.binary(max_size=64), st.booleans(), st.booleans(), st.booleans(), st.booleans(), st.booleans(), st.booleans(),
    st.one_of(st.none(), st.sampled_from(["canarm", "can1", "vcan0", "0", "7"]), st.integers(0, 3)),
)


def _both(frames: list[can.Message], flush_at: frozenset[int] = frozenset()) -> tuple[str, str]:
    """Both writers' output; BusLog buffers, and is flushed after the frames in ``flush_at``
    and at the end."""
    a, b = io.StringIO(), io.StringIO()
    ref, ours = can.CanutilsLogWriter(a, channel="canarm"), BusLog(b, channel="canarm")
    for i, m in enumerate(frames):
        ref.on_message_received(m)
        ours.on_message_received(m)
        if i in flush_at:
            ours.flush()
    ours.flush()
    return a.getvalue(), b.getvalue()


@given(st.lists(_frames, max_size=30), st.frozensets(st.integers(0, 30)))
def test_same_bytes_as_python_can_for_any_frames(frames: list[can.Message], flush_at: frozenset[int]) -> None:
    ref, ours = _both(frames, flush_at)
    assert ours == ref


def test_buffered_frames_reach_the_file_at_stop(tmp_path) -> None:
    log = BusLog(tmp_path / "bus.log", channel="canarm")
    log.on_message_received(Frame.standard(0x080, b"\x01", 0.001, "canarm"))
    assert (tmp_path / "bus.log").read_text() == ""  # buffered: nothing written yet
    log.stop()
    assert (tmp_path / "bus.log").read_text() == "(0.001000) canarm 080#01 T\n"


def test_the_fast_path_is_taken_and_right_for_canarm_frames() -> None:
    frames = [Frame.standard(0x080, b"\x01", 0.002, "canarm"), Frame.standard(0x181, bytes(range(8)), 0.003, "canarm", True),
              Frame.standard(0x201, b"\x0f\x00\xe8\x03", 0.001, None)]  # earlier than the first: clamped to it
    ref, ours = _both(frames)
    assert ours == ref == ("(0.002000) canarm 080#01 T\n(0.003000) canarm 181#0001020304050607 R\n"
                           "(0.002000) canarm 201#0F00E803 T\n")


@given(st.lists(_frames, max_size=30), st.lists(st.booleans(), min_size=30, max_size=30), st.frozensets(st.integers(0, 30)))
def test_frames_logged_without_a_message_write_the_same_bytes(frames: list[can.Message], raw: list[bool],
                                                               flush_at: frozenset[int]) -> None:
    """`BusLog.log` (time, id, data, is_rx, channel) of a classical 11-bit frame, mixed with
    messages in any order and flushed anywhere: python-can's bytes for the same messages."""
    a, b = io.StringIO(), io.StringIO()
    ref, ours = can.CanutilsLogWriter(a, channel="canarm"), BusLog(b, channel="canarm")
    for i, (m, as_raw) in enumerate(zip(frames, raw)):
        ref.on_message_received(m)
        if as_raw and not (m.is_error_frame or m.is_extended_id or m.is_remote_frame or m.is_fd):
            ours.log(m.timestamp, m.arbitration_id, bytes(m.data), m.is_rx, m.channel)
        else:
            ours.on_message_received(m)
        if i in flush_at:
            ours.flush()
    ours.flush()
    assert b.getvalue() == a.getvalue()
