"""CAN bus load from frame lengths, using the Linux kernel's bit-count formula.

Reproduces ``can_frame_bits()`` from ``include/linux/can/length.h`` (the 2023
rewrite by Vincent Mailhol, "can: length: refactor frame lengths definition
to add size in bits"), which is what SocketCAN uses for its own frame-length
accounting.  The header's building blocks::

    CAN_FRAME_HEADER_SFF_BITS     19   SOF, 11-bit id, RTR, IDE, FDF, DLC
    CAN_FRAME_HEADER_EFF_BITS     39   SOF, id A, SRR, IDE, id B, RTR, FDF, r0, DLC
    CANFD_FRAME_HEADER_SFF_BITS   22   SOF, id, RRS, IDE, FDF, res, BRS, ESI, DLC
    CANFD_FRAME_HEADER_EFF_BITS   41
    CAN_FRAME_CRC_FIELD_BITS      16   CRC15 + delimiter
    CANFD_FRAME_CRC17_FIELD_BITS  28   stuff count 4 + CRC17 + delimiter + 6 fixed stuff bits (len <= 16)
    CANFD_FRAME_CRC21_FIELD_BITS  33   stuff count 4 + CRC21 + delimiter + 7 fixed stuff bits (len >= 20)
    CAN_FRAME_FOOTER_BITS          9   ACK slot, ACK delimiter, 7 EOF
    CAN_INTERMISSION_BITS          3

    can_bitstuffing_len(n) = n + (n - 1) / 4          (C integer division)

    classical: stuff(header + 8*len + CRC_FIELD) + FOOTER + (intermission ? 3 : 0)
    CAN FD:    stuff(header + 8*len) + (len <= 16 ? CRC17 : CRC21) + FOOTER + (intermission ? 3 : 0)

"stuff" is the worst case (one stuff bit per 4 bits after the first) when
``bitstuffing`` is true and the identity otherwise; CAN FD's fixed stuff bits
in the CRC field are always counted.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Final

from .errors import ValueRangeError
from .pdo_default import RPDO1_FRAME, TPDO1_FRAME, TPDO2_FRAME
from .sync import SYNC_FRAME

__all__ = [
    "CAN_FRAME_HEADER_SFF_BITS",
    "CAN_FRAME_HEADER_EFF_BITS",
    "CANFD_FRAME_HEADER_SFF_BITS",
    "CANFD_FRAME_HEADER_EFF_BITS",
    "CAN_FRAME_CRC_FIELD_BITS",
    "CANFD_FRAME_CRC17_FIELD_BITS",
    "CANFD_FRAME_CRC21_FIELD_BITS",
    "CAN_FRAME_FOOTER_BITS",
    "CAN_INTERMISSION_BITS",
    "CANFD_LENGTHS",
    "bitstuffing_len",
    "frame_bits",
    "frame_bytes",
    "cycle_bits",
    "bus_load_percent",
    "canarm_traffic",
    "load_for_cycle",
]

CAN_FRAME_HEADER_SFF_BITS: Final = 19
CAN_FRAME_HEADER_EFF_BITS: Final = 39
CANFD_FRAME_HEADER_SFF_BITS: Final = 22
CANFD_FRAME_HEADER_EFF_BITS: Final = 41
CAN_FRAME_CRC_FIELD_BITS: Final = 16
CANFD_FRAME_CRC17_FIELD_BITS: Final = 28
CANFD_FRAME_CRC21_FIELD_BITS: Final = 33
CAN_FRAME_FOOTER_BITS: Final = 9
CAN_INTERMISSION_BITS: Final = 3

CAN_MAX_DLEN: Final = 8
#: Data lengths a CAN FD frame can actually have (DLC 0..15).
CANFD_LENGTHS: Final = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))


def bitstuffing_len(destuffed_len: int) -> int:
    """``can_bitstuffing_len()``: worst-case length after bit stuffing."""
    # the header's (n - 1) / 4 is C division; n >= 19 here so // is identical
    return destuffed_len + (destuffed_len - 1) // 4


def frame_bits(
    data_len: int,
    *,
    extended: bool = False,
    fd: bool = False,
    worst_case_stuffing: bool = True,
    intermission: bool = True,
) -> int:
    """Bits on the wire for one frame: ``can_frame_bits(fd, extended,
    worst_case_stuffing, intermission, data_len)``.

    Unlike the kernel macro (which trusts its caller) ``data_len`` is checked:
    0..8 for classical CAN, a valid FD length otherwise.  Bits are counted at
    one bit rate; CAN FD bit-rate switching is not modelled.
    """
    if fd:
        if data_len not in CANFD_LENGTHS:
            raise ValueRangeError(
                f"CAN FD data length {data_len!r} is not one of {sorted(CANFD_LENGTHS)}"
            )
        header = CANFD_FRAME_HEADER_EFF_BITS if extended else CANFD_FRAME_HEADER_SFF_BITS
        stuffed = header + data_len * 8
        crc = CANFD_FRAME_CRC17_FIELD_BITS if data_len <= 16 else CANFD_FRAME_CRC21_FIELD_BITS
    else:
        if data_len not in range(CAN_MAX_DLEN + 1):
            raise ValueRangeError(f"classical CAN data length {data_len!r} outside 0..8")
        header = CAN_FRAME_HEADER_EFF_BITS if extended else CAN_FRAME_HEADER_SFF_BITS
        stuffed = header + data_len * 8 + CAN_FRAME_CRC_FIELD_BITS
        crc = 0  # already inside the stuffed part for classical CAN
    if worst_case_stuffing:
        stuffed = bitstuffing_len(stuffed)
    return stuffed + crc + CAN_FRAME_FOOTER_BITS + (CAN_INTERMISSION_BITS if intermission else 0)


def frame_bytes(data_len: int, *, extended: bool = False, fd: bool = False,
                worst_case_stuffing: bool = True) -> int:
    """``can_frame_bytes()``: frame length in bytes, rounded up, with intermission."""
    bits = frame_bits(data_len, extended=extended, fd=fd,
                      worst_case_stuffing=worst_case_stuffing, intermission=True)
    return -(-bits // 8)


def cycle_bits(
    data_lens: Iterable[int],
    *,
    extended: bool = False,
    fd: bool = False,
    worst_case_stuffing: bool = True,
    intermission: bool = True,
) -> int:
    """Total bits of a sequence of frames given by their data lengths."""
    return sum(
        frame_bits(n, extended=extended, fd=fd,
                   worst_case_stuffing=worst_case_stuffing, intermission=intermission)
        for n in data_lens
    )


def bus_load_percent(
    traffic: Iterable[tuple[int, float]] | Mapping[int, float],
    bitrate: float,
    *,
    extended: bool = False,
    fd: bool = False,
    worst_case_stuffing: bool = True,
) -> float:
    """Bus load in percent of ``bitrate`` (bit/s).

    ``traffic`` is ``(data_len, frames_per_second)`` pairs, or a mapping
    data_len -> frames per second.  Each frame counts with its intermission
    (the minimum gap to the next SOF), so 100 % is a saturated bus.
    """
    if not bitrate > 0:
        raise ValueRangeError(f"bitrate must be positive, got {bitrate!r}")
    pairs = traffic.items() if isinstance(traffic, Mapping) else traffic
    bits_per_s = 0.0
    for data_len, rate in pairs:
        if rate < 0:
            raise ValueRangeError(f"negative frame rate {rate!r} for data length {data_len}")
        bits_per_s += rate * frame_bits(data_len, extended=extended, fd=fd,
                                        worst_case_stuffing=worst_case_stuffing)
    return bits_per_s * 100.0 / bitrate


def canarm_traffic(n_joints: int, rate_hz: float, tpdo2_every: int) -> list[tuple[int, float]]:
    """Nominal canarm traffic as (data_len, frames/s): per SYNC one SYNC, and
    per joint one RPDO1 and one TPDO1, plus one TPDO2 every ``tpdo2_every``
    SYNCs.  Heartbeats, EMCY and NMT are sporadic and left out."""
    if n_joints < 1 or tpdo2_every < 1 or not rate_hz > 0:
        raise ValueRangeError(
            f"need n_joints >= 1, tpdo2_every >= 1, rate_hz > 0; "
            f"got {n_joints}, {tpdo2_every}, {rate_hz}"
        )
    return [
        (SYNC_FRAME.length, float(rate_hz)),
        (RPDO1_FRAME.length, float(n_joints * rate_hz)),
        (TPDO1_FRAME.length, float(n_joints * rate_hz)),
        (TPDO2_FRAME.length, n_joints * rate_hz / tpdo2_every),
    ]


def load_for_cycle(
    n_joints: int,
    rate_hz: float,
    tpdo2_every: int,
    bitrate: float,
    *,
    worst_case_stuffing: bool = True,
) -> float:
    """Nominal canarm bus load in percent (classical CAN, 11-bit ids)."""
    return bus_load_percent(canarm_traffic(n_joints, rate_hz, tpdo2_every), bitrate,
                            worst_case_stuffing=worst_case_stuffing)
