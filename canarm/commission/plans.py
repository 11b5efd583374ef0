"""Commissioning from a scenario: the plans run on a bus, and ``--configure-only``.

The plans themselves (``drives:`` read against each drive's EDS) and their rules are
:mod:`canarm.scenario.drives`, re-exported here; this module runs them: the
:class:`~controller.commissioning.Commissioner` of each drive, the DBC frames of the PDOs the
master maps, and ``canarm control --configure-only`` with its table of what was found,
written and skipped.

The master itself: ``master.node_id`` (its heartbeat's COB-ID is 0x700 + it) and
``master.heartbeat_ms``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import can

from controller.commissioning import Commissioner, CommissioningError, torque_limit
from protocol.nmt import Nmt, NmtCommand, NmtState, encode_nmt
from protocol.od import map_entry
from protocol.sdo import InitiateUpload, encode_request

from ..scenario.drives import DrivesError, check, drive_settings, plans

__all__ = ["drive_settings", "plans", "pdo_frames", "commissioners", "table", "configure_only", "check", "DrivesError"]

if TYPE_CHECKING:
    from ..scenario import Scenario


def pdo_frames(s: Scenario) -> dict[int, list[Any]]:
    """Per node, the PDOs the master configures, as frames for the DBC."""
    from controller.commissioning import PREDEFINED_RPDO, PREDEFINED_TPDO
    from protocol.pdo import compile_pdo, pdo_frame

    out: dict[int, list[Any]] = {}
    for plan in plans(s):
        frames = []
        for configs, receive, bases in ((plan.rpdo, True, PREDEFINED_RPDO), (plan.tpdo, False, PREDEFINED_TPDO)):
            for c in configs:
                codec = compile_pdo(plan.od, [map_entry(*e) for e in c.mapping], receive=receive)
                cob = c.cob_id if c.cob_id is not None else bases[c.number - 1] + plan.node
                frames.append(pdo_frame(plan.od, codec, receive=receive, number=c.number, cob_id=cob))
        out[plan.node] = frames
    return out


def commissioners(s: Scenario) -> list[Commissioner]:
    out = []
    for plan in plans(s):
        cfg = drive_settings(s, plan.node)
        out.append(Commissioner(plan, timeout_s=cfg.sdo_timeout_ms / 1e3, retries=cfg.sdo_retries))
    return out


def _hex(value: Any) -> str:
    return f"0x{value:08X}" if isinstance(value, int) else "absent" if value is None else repr(value)


def table(done: Sequence[Commissioner]) -> str:
    """What was found on each drive and what was written to it, as a text table."""
    lines = []
    for c in done:
        f = c.found
        secs = f"{c.seconds * 1e3:.1f} ms" if c.seconds is not None else "not finished"
        lines.append(f"node {c.node} ({c.plan.eds_name}): {c.transfers} SDO transfers, {secs}")
        if f is not None:
            vendor, product, revision, serial = f.identity
            lines.append(f"  found    device type 0x{f.device_type:08X}, vendor {_hex(vendor)}, product {_hex(product)}, "
                         f"revision {_hex(revision)}, serial {_hex(serial)}")
            permille = f"{f.max_torque_permille} permille" if f.max_torque_permille is not None else "no 0x6072"
            sc = f.scaling
            lim = torque_limit(c.node, 0, c.plan.max_torque_Nm, f)
            lines.append(f"           modes {_hex(f.supported_modes)}, rated torque {f.rated_torque_mNm} mNm, "
                         f"max torque {permille} ({f.max_torque_Nm:g} Nm), "
                         f"encoder {f.encoder_increments} inc / {f.motor_revolutions} rev")
            lines.append(f"           torque limit in force {lim.limit_Nm:g} Nm ("
                         + ("the drive's 0x6072" if lim.from_drive else "the master's drive.max_torque_Nm")
                         + (f"; {lim.warning.split(': ', 1)[1]}" if lim.warning else "") + ")")
            lines.append(f"           gear {f.gear[0]}:{f.gear[1]}, polarity 0x{f.polarity:02X}, zero {f.zero_counts} inc, "
                         f"velocity unit 0x{f.velocity_unit:08X} ({sc.velocity_unit_name}): "
                         f"{sc.velocity_step_radps:.4g} rad/s at the joint per count")
        for line in c.skipped:
            lines.append(f"  skipped  {line}")
        final: dict[tuple[int, int], tuple[str, Any]] = {}
        for index, sub, name, value in c.written:  # the last write of each object, in the order of last writes
            final.pop((index, sub), None)
            final[(index, sub)] = (name, value)
        for (index, sub), (name, value) in final.items():
            shown = (f"0x{value:08X}" if isinstance(value, int) and value > 0xFFFF
                     else f"{value} (0x{value:X})" if isinstance(value, int) and value > 9 else str(value))
            lines.append(f"  wrote    0x{index:04X}:{sub:02X} {name:<48} {shown}")
    return "\n".join(lines)


def configure_only(s: Scenario, bus: can.BusABC, *, clock: Callable[[], float] = time.monotonic,
                   boot_timeout_s: float | None = None) -> list[Commissioner]:
    """``canarm control --configure-only``: commission every drive of the scenario on ``bus``
    and read everything back, without NMT start and without enabling power.

    Each node is first sent NMT reset communication (where ``master.reset_on_start`` allows),
    so that a drive powered up long ago answers with its boot-up message; commissioning starts
    at its boot-up or heartbeat, or at its answer to an SDO upload of 0x1000, which a node
    still silent after 0.25 s is sent every SDO timeout (a drive with its heartbeat off, or one
    that does not announce a reset by network command, as python-canopen's LocalNode does not),
    for ``master.boot_timeout_s``.  The master produces its own heartbeat
    (``master.heartbeat_ms``) throughout.  Raises CommissioningError (one line) on the first
    drive that fails, or naming the drives not found."""
    cs = commissioners(s)
    by_response = {0x580 + c.node: c for c in cs}
    by_heartbeat = {0x700 + c.node: c for c in cs}
    wait_s = boot_timeout_s if boot_timeout_s is not None else s.master.boot_timeout_s
    hb_s = s.master.heartbeat_ms / 1e3
    hb_id = 0x700 + s.master.node_id
    probe = encode_request(InitiateUpload(0x1000, 0))
    probed: dict[int, tuple[float, int]] = {}  # node -> (last probe sent, probes so far)
    t0 = clock()
    next_hb = 0.0

    def send(cob: int, data: bytes) -> None:
        bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))

    if s.master.reset_on_start:
        for c in cs:
            send(0x000, encode_nmt(Nmt(NmtCommand.RESET_COMMUNICATION, c.node)))
    while not all(c.done for c in cs):
        msg = bus.recv(0.001)
        t = clock() - t0
        if hb_s > 0 and t >= next_hb:
            send(hb_id, bytes([NmtState.PRE_OPERATIONAL]))
            next_hb = t + hb_s
        if msg is not None and not msg.is_error_frame:
            c = by_heartbeat.get(msg.arbitration_id) or by_response.get(msg.arbitration_id)
            if c is not None and c.started_s is None:  # its boot-up, heartbeat, or answer to the probe
                for req in c.start(t):
                    send(0x600 + c.node, req)
            elif c is not None and msg.arbitration_id == 0x580 + c.node:
                _run(c, lambda: c.on_response(msg.data, t), send)
        for c in cs:
            if c.started_s is not None and not c.done:
                _run(c, lambda c=c: c.step(t), send)
            elif c.started_s is None and t >= 0.25:
                last, n = probed.get(c.node, (-1e9, 0))
                if t - last > c.timeout_s:
                    send(0x600 + c.node, probe)
                    probed[c.node] = (t, n + 1)
        silent = [c.node for c in cs if c.started_s is None]
        if silent and t > wait_s:
            reset = "NMT reset communication, " if s.master.reset_on_start else ""
            tried = ", ".join(f"node {n}: {probed.get(n, (0, 0))[1]} SDO upload(s) of 0x1000 unanswered" for n in silent)
            raise CommissioningError(f"node(s) {', '.join(map(str, silent))} not found within {wait_s:g} s "
                                     f"(master.boot_timeout_s): {reset}no boot-up or heartbeat; {tried}")
    for j, c in enumerate(cs):  # a limit the wire cannot carry is refused here too, as the run does
        if c.found is not None:
            lim = torque_limit(c.node, j + 1, c.plan.max_torque_Nm, c.found)
            if lim.refused is not None:
                raise CommissioningError(lim.refused)
    return cs


def _run(c: Commissioner, step: Callable[[], list[bytes]], send: Callable[[int, bytes], None]) -> None:
    try:
        out = step()
    except CommissioningError:
        for req in c.flush():  # the client's abort goes out before the error does
            send(0x600 + c.node, req)
        raise
    for req in out:
        send(0x600 + c.node, req)
