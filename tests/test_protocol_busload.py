"""Bus load: frame bit counts per include/linux/can/length.h, and canarm's load."""

from __future__ import annotations

import pytest

from protocol import ValueRangeError, bus_load_percent, cycle_bits, frame_bits, load_for_cycle
from protocol import busload
from protocol.busload import bitstuffing_len, canarm_traffic, frame_bytes


def test_header_constants() -> None:
    # values of the #defines in include/linux/can/length.h (Linux >= 6.3)
    assert busload.CAN_FRAME_HEADER_SFF_BITS == 19
    assert busload.CAN_FRAME_HEADER_EFF_BITS == 39
    assert busload.CANFD_FRAME_HEADER_SFF_BITS == 22
    assert busload.CANFD_FRAME_HEADER_EFF_BITS == 41
    assert busload.CAN_FRAME_CRC_FIELD_BITS == 16
    assert busload.CANFD_FRAME_CRC17_FIELD_BITS == 28
    assert busload.CANFD_FRAME_CRC21_FIELD_BITS == 33
    assert busload.CAN_FRAME_FOOTER_BITS == 9
    assert busload.CAN_INTERMISSION_BITS == 3
    # can_bitstuffing_len(n) = n + (n - 1) / 4
    assert bitstuffing_len(99) == 123
    assert bitstuffing_len(35) == 43


# (data_len, extended, fd, worst_case_stuffing, intermission) -> bits, each
# worked by hand from the header's macros and cross-checked against the C
# macros compiled with gcc.
KNOWN_BITS = [
    # classical, 11-bit id
    ((0, False, False, True, True), 55),    # stuff(19+0+16)=43, +9+3
    ((1, False, False, True, True), 65),    # SYNC: stuff(43)=53, +12
    ((4, False, False, True, True), 95),    # RPDO1: stuff(67)=83, +12
    ((7, False, False, True, True), 125),   # TPDO2: stuff(91)=113, +12
    ((8, False, False, True, True), 135),   # TPDO1: stuff(99)=123, +12
    ((8, False, False, True, False), 132),  # same without intermission
    ((8, False, False, False, True), 111),  # 99 + 9 + 3, no dynamic stuffing
    ((0, False, False, False, False), 44),
    # classical, 29-bit id
    ((8, True, False, True, True), 160),    # stuff(39+64+16=119)=148, +12
    ((8, True, False, False, True), 131),   # -> can_frame_bytes = 17 = CAN_FRAME_LEN_MAX
    # CAN FD (CRC17 up to 16 bytes, CRC21 from 20)
    ((8, False, True, True, True), 147),    # stuff(22+64)=107, +28+9+3
    ((16, False, True, False, True), 190),  # 150 + 28 + 12
    ((20, False, True, False, True), 227),  # 182 + 33 + 12
    ((64, False, True, False, True), 579),  # 534 + 33 + 12
    ((64, False, True, True, True), 712),   # stuff(534)=667, +33+12
    ((64, True, True, False, True), 598),   # -> can_frame_bytes = 75 = CANFD_FRAME_LEN_MAX
]


@pytest.mark.parametrize("args,bits", KNOWN_BITS)
def test_frame_bits_matches_kernel(args: tuple[int, bool, bool, bool, bool], bits: int) -> None:
    data_len, extended, fd, stuffing, intermission = args
    assert frame_bits(data_len, extended=extended, fd=fd,
                      worst_case_stuffing=stuffing, intermission=intermission) == bits


def test_frame_len_max_macros() -> None:
    # CAN_FRAME_LEN_MAX = can_frame_bytes(false, true, false, CAN_MAX_DLEN)
    assert frame_bytes(8, extended=True, worst_case_stuffing=False) == 17
    # CANFD_FRAME_LEN_MAX = can_frame_bytes(true, true, false, CANFD_MAX_DLEN)
    assert frame_bytes(64, extended=True, fd=True, worst_case_stuffing=False) == 75


def test_frame_bits_rejects_impossible_lengths() -> None:
    for bad in (-1, 9, 64):
        with pytest.raises(ValueRangeError):
            frame_bits(bad)
    for bad in (9, 10, 17, 65):
        with pytest.raises(ValueRangeError):
            frame_bits(bad, fd=True)


def test_bus_load_percent_forms_agree() -> None:
    pairs = [(8, 1000.0), (4, 500.0)]
    expected = (135 * 1000 + 95 * 500) * 100 / 500_000
    assert bus_load_percent(pairs, 500_000) == pytest.approx(expected)
    assert bus_load_percent(dict(pairs), 500_000) == pytest.approx(expected)
    assert bus_load_percent([], 1_000_000) == 0.0
    assert cycle_bits([1, 4, 4, 8, 8]) == 65 + 2 * 95 + 2 * 135
    with pytest.raises(ValueRangeError):
        bus_load_percent(pairs, 0)
    with pytest.raises(ValueRangeError):
        bus_load_percent([(8, -1.0)], 1_000_000)


def test_canarm_nominal_load() -> None:
    traffic = canarm_traffic(2, 1000, 10)
    assert traffic == [(1, 1000.0), (4, 2000.0), (8, 2000.0), (7, 200.0)]
    load = load_for_cycle(2, 1000, 10, 1_000_000)
    # per 1 ms cycle: SYNC 65 + 2 x RPDO1 95 + 2 x TPDO1 135 + 2 x TPDO2 125 / 10
    assert load == pytest.approx((65 + 190 + 270 + 25) * 1000 * 100 / 1e6)
    assert load == pytest.approx(55.0)
    assert load <= 55.0
    print(f"canarm bus load, 2 joints @ 1 kHz, TPDO2 every 10th SYNC, 1 Mbit/s: {load:.2f} %")
    best_case = load_for_cycle(2, 1000, 10, 1_000_000, worst_case_stuffing=False)
    assert best_case == pytest.approx(45.56)


def test_load_scales_with_joints_and_rate() -> None:
    assert load_for_cycle(4, 500, 10, 1_000_000) > load_for_cycle(2, 500, 10, 1_000_000)
    assert load_for_cycle(2, 500, 10, 1_000_000) == pytest.approx(27.5)
    with pytest.raises(ValueRangeError):
        load_for_cycle(0, 1000, 10, 1_000_000)
