"""DBC database generated from :data:`protocol.dispatch.FRAMES`, the PDO mapping in force, the\ndrives' SDO channels and the master's heartbeat.

The DBC is a *view* of the definition for candump/cantools/SavvyCAN users:
one message per frame and node (SYNC and NMT once), signals in SI units for
a given :class:`DriveScaling`.  ``protocol/canarm.dbc`` is the committed
output for the default deployment (nodes 1 and 2); regenerate it with
``python -m protocol.dbc`` and a test keeps it byte-identical to
:func:`dbc_text`.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Final

from cantools.database.can import Database, Message, Node
from cantools.database.can import Signal as DbcSignal
from cantools.database.conversion import BaseConversion

from .dispatch import FRAMES
from .frames import NODE_ID_MAX, NODE_ID_MIN, FrameDef, Signal
from .scaling import DriveScaling

__all__ = ["DBC_PATH", "CONTROLLER", "drive_name", "message_name", "build_database",
           "dbc_text", "write_dbc"]

#: The packaged DBC for the default deployment (nodes 1, 2; default scaling).
DBC_PATH: Final = Path(__file__).with_name("canarm.dbc")

CONTROLLER: Final = "controller"
DEFAULT_NODES: Final = (1, 2)
DEFAULT_MASTER_NODE: Final = 127  # the scenario's master.node_id default

# frames the controller produces; every other frame is sent by a drive
_FROM_CONTROLLER: Final = frozenset({"NMT", "SYNC", "RPDO1"})


def drive_name(node: int) -> str:
    return f"drive{node}"


def message_name(frame: FrameDef, node: int = 0) -> str:
    """DBC message name: 'SYNC', 'NMT', or e.g. 'RPDO1_node1'."""
    return f"{frame.name}_node{node}" if frame.per_node else frame.name


def _signal_comment(sig: Signal) -> str:
    where = f"0x{sig.index:04X} " if sig.index is not None else ""
    return f"{where}{sig.comment}".strip()


def _tidy(x: float) -> float:
    # 32767 * 0.1 is 3276.7000000000003 in binary; 15 significant digits is
    # all a float can promise and keeps the DBC limits readable
    return x if isinstance(x, int) else float(f"{x:.15g}")


def _dbc_signal(sig: Signal, start_bit: int, scaling: DriveScaling,
                receivers: list[str]) -> DbcSignal:
    scale = sig.si_scale(scaling)
    if scale == 1:
        scale = 1  # an int keeps the DBC factor "1", not "1.0"
    choices = ({int(m): m.name for m in sig.choices}
               if sig.choices is not None else None)
    offset = sig.si_offset(scaling)
    offset = _tidy(offset) if offset else 0
    conversion = BaseConversion.factory(scale=scale, offset=offset, choices=choices,
                                        is_float=False)
    lo, hi = sig.minimum, sig.maximum
    if sig.allowed is not None:
        lo, hi = sig.allowed.start, sig.allowed.stop - 1
    return DbcSignal(
        name=sig.name,
        start=start_bit,
        length=sig.bits,
        byte_order="little_endian",
        is_signed=sig.is_signed,
        conversion=conversion,
        minimum=_tidy(min(lo * scale, hi * scale) + offset),
        maximum=_tidy(max(lo * scale, hi * scale) + offset),
        unit=sig.unit or None,
        comment=_signal_comment(sig) or None,
        receivers=receivers,
    )


def _message(frame: FrameDef, node: int, drive_nodes: Sequence[int],
             scaling: DriveScaling) -> Message:
    if frame.name in _FROM_CONTROLLER or frame.name.startswith("RPDO"):
        sender = CONTROLLER
        receivers = ([drive_name(node)] if frame.per_node
                     else [drive_name(n) for n in drive_nodes])
    else:
        sender, receivers = drive_name(node), [CONTROLLER]
    signals = [
        _dbc_signal(sig, 8 * offset, scaling, receivers)
        for sig, offset in zip(frame.signals, frame.offsets)
    ]
    return Message(
        frame_id=frame.cob_id(node),
        name=message_name(frame, node),
        length=frame.length,
        signals=signals,
        senders=[sender],
        comment=frame.comment or None,
        is_extended_frame=False,
    )


def _raw(name: str, start: int, bits: int, receivers: list[str], comment: str) -> DbcSignal:
    return DbcSignal(name=name, start=start, length=bits, byte_order="little_endian", is_signed=False,
                     conversion=BaseConversion.factory(scale=1, offset=0, choices=None, is_float=False),
                     minimum=0, maximum=(1 << bits) - 1, comment=comment, receivers=receivers)


def _sdo_messages(node: int) -> list[Message]:
    """The drive's SDO channel (CiA 301 default COB-IDs 0x600+n / 0x580+n), so that a log of
    commissioning decodes too.  Laid out as an initiate or expedited frame (command byte,
    index, sub-index, 4 data bytes); a segment frame carries 7 data bytes after its command
    byte, which these fields then only show raw."""
    out = []
    for cob, name, sender, receiver in ((0x600 + node, f"SDO_request_node{node}", CONTROLLER, drive_name(node)),
                                        (0x580 + node, f"SDO_response_node{node}", drive_name(node), CONTROLLER)):
        out.append(Message(
            frame_id=cob, name=name, length=8, senders=[sender], is_extended_frame=False,
            comment="SDO (CiA 301): command specifier, then index, sub-index and data for an initiate or "
                    "expedited transfer; segments carry 7 data bytes after the command byte",
            signals=[_raw("command", 0, 8, [receiver], "command specifier (ccs/scs, n, e, s, toggle)"),
                     _raw("index", 8, 16, [receiver], "object index (initiate and abort frames)"),
                     _raw("subindex", 24, 8, [receiver], "sub-index (initiate and abort frames)"),
                     _raw("data", 32, 32, [receiver], "expedited data, size, or abort code (little endian)")]))
    return out


def _master_heartbeat(master_node: int, drive_nodes: Sequence[int], scaling: DriveScaling) -> Message:
    """The master's own heartbeat (0x700 + its node id), which the drives' 0x1016 watches: the
    wire's HEARTBEAT layout, sent by the controller."""
    hb = next(f for f in FRAMES if f.name == "HEARTBEAT")
    receivers = [drive_name(n) for n in drive_nodes]
    return Message(frame_id=hb.cob_id(master_node), name="HEARTBEAT_master", length=hb.length,
                   senders=[CONTROLLER], is_extended_frame=False,
                   comment=f"the controller's heartbeat (CANopen node {master_node}), watched by the drives' 0x1016",
                   signals=[_dbc_signal(sig, 8 * off, scaling, receivers) for sig, off in zip(hb.signals, hb.offsets)])


def _same_layout(frame: Any, default: FrameDef, node: int) -> bool:
    return (frame.cob_id(node) == default.cob_id(node)
            and [s.index for s in frame.signals] == [s.index for s in default.signals]
            and tuple(frame.offsets) == default.offsets and frame.length == default.length)


def build_database(nodes: Sequence[int] = DEFAULT_NODES,
                   scaling: DriveScaling = DriveScaling(),
                   pdos: Mapping[int, Sequence[Any]] | None = None,
                   master_node: int = DEFAULT_MASTER_NODE) -> Database:
    """cantools database of the protocol for drives ``nodes``.

    ``pdos``: per node, the PDOs of the mapping in force (:func:`protocol.pdo.pdo_frame`);
    they replace the default RPDO1/TPDO1/TPDO2 of that node, and a PDO laid out as today's
    wire is written exactly as the default one."""
    drive_nodes = sorted(set(nodes))
    if not drive_nodes or any(not NODE_ID_MIN <= n <= NODE_ID_MAX for n in drive_nodes):
        raise ValueError(f"nodes must be ids in {NODE_ID_MIN}..{NODE_ID_MAX}, got {nodes!r}")
    pdo_names = {"RPDO1", "TPDO1", "TPDO2"}
    messages = []
    for frame in FRAMES:
        for node in (drive_nodes if frame.per_node else [0]):
            if pdos is not None and node in pdos and frame.name in pdo_names:
                continue
            messages.append(_message(frame, node, drive_nodes, scaling))
    by_name = {f.name: f for f in FRAMES}
    for node, frames in (pdos or {}).items():
        for pdo in frames:
            default = by_name.get(pdo.name)
            same = default is not None and default.name in pdo_names and _same_layout(pdo, default, node)
            messages.append(_message(default if same else pdo, node, drive_nodes, scaling))
    for node in drive_nodes:
        messages += _sdo_messages(node)
    if master_node not in drive_nodes:
        messages.append(_master_heartbeat(master_node, drive_nodes, scaling))
    messages.sort(key=lambda m: m.frame_id)
    dbc_nodes = [Node(CONTROLLER, comment="canarm adaptive computed-torque controller")]
    dbc_nodes += [Node(drive_name(n), comment=f"CiA 402 drive, CANopen node {n}")
                  for n in drive_nodes]
    return Database(messages=messages, nodes=dbc_nodes, version="")


def dbc_text(nodes: Sequence[int] = DEFAULT_NODES,
             scaling: DriveScaling = DriveScaling(),
             pdos: Mapping[int, Sequence[Any]] | None = None,
             master_node: int = DEFAULT_MASTER_NODE) -> str:
    """The DBC file contents; deterministic for given arguments."""
    return build_database(nodes, scaling, pdos, master_node).as_dbc_string()


def write_dbc(path: str | Path = DBC_PATH, nodes: Sequence[int] = DEFAULT_NODES,
              scaling: DriveScaling = DriveScaling()) -> Path:
    """Write the DBC to ``path`` (default: the packaged file) and return it."""
    out = Path(path)
    # newline="" keeps the text byte-identical to dbc_text() on every OS
    with out.open("w", encoding="utf-8", newline="") as fh:
        fh.write(dbc_text(nodes, scaling))
    return out


if __name__ == "__main__":  # python -m protocol.dbc [path]
    print(write_dbc(sys.argv[1] if len(sys.argv) > 1 else DBC_PATH))
