"""Commissioning from a scenario: the ``drives:`` section as plans, and ``--configure-only``.

``drives:`` is per node, in the spirit of ros2_canopen's ``bus.yml``; ``drives.default``
applies to every node of ``bus.nodes`` and a node's own entry (``drives.2: ...``) overrides
it key by key:

- ``eds``: the drive's EDS (null: canarm's own, ``protocol/canarm-drive.eds``);
- ``expect``: ``device_type``, ``vendor_id``, ``product_code``, ``revision`` (null or 0: not
  checked);
- ``rpdo`` / ``tpdo``: per PDO number ``{mapping: [[index, sub, bits], ...], transmission,
  event_timer_ms, inhibit_100us, cob_id}``; null: today's wire (RPDO1 controlword + target
  torque; TPDO1 position + velocity; TPDO2 statusword + torque + error code + mode display
  every ``bus.tpdo2_every``-th SYNC);
- ``heartbeat_producer_ms`` (0x1017), ``heartbeat_consumer_ms`` (0x1016: the drive watches
  the master's heartbeat), ``rpdo_deadline_ms`` (0x14xx:05), ``sync_period_us`` (0x1006; null:
  1e6 / ``timing.rate_hz``), ``mode`` (0x6060, 10), ``sdo`` (extra writes ``[index, sub,
  value]`` in order), ``sdo_timeout_ms`` and ``sdo_retries``.

The master itself: ``master.node_id`` (its heartbeat's COB-ID is 0x700 + it) and
``master.heartbeat_ms``.
"""

from __future__ import annotations

import time
from functools import lru_cache
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
from canopen.objectdictionary import ObjectDictionary

from controller.commissioning import Commissioner, CommissioningError, DrivePlan, Expect, PdoConfig
from protocol import frames as pf
from protocol.sdo import InitiateUpload, encode_request
from protocol.eds import EDS_PATH, read_eds
from protocol.od import DEFAULT_RPDO_MAPS, DEFAULT_TPDO_MAPS, build_dictionary, map_entry, split_map_entry

__all__ = ["drive_settings", "plans", "pdo_frames", "commissioners", "table", "configure_only", "check", "DrivesError"]

if TYPE_CHECKING:
    from ..scenario import Scenario
    from ..scenario.schema import DriveSetup, Pdo


class DrivesError(ValueError):
    """A mistake in ``drives:`` or ``master:`` that the types cannot see; one line naming the key."""


@lru_cache(maxsize=64)
def _dictionary(eds: str | None, node: int, mtime_ns: int) -> ObjectDictionary:
    """The dictionary the master reads for a node (read only, so shared): a vendor's EDS as
    python-canopen imports it, parsed once per file version and node; canarm's own EDS is an
    export of ``build_dictionary``, which tests/test_protocol_od.py shows ``import_od`` reads
    back equal, so it is built directly (50 ms less per node and scenario load)."""
    return read_eds(eds, node) if eds is not None else build_dictionary(node)


def drive_settings(s: Scenario, node: int) -> DriveSetup:
    """Node ``node``'s entry of ``drives:`` (the loader has merged ``drives.default`` under it),
    else ``drives.default``, else the schema's defaults."""
    from ..scenario.schema import DriveSetup

    return s.drives.get(str(node)) or s.drives.get("default") or DriveSetup()


def _default_pdos(maps: Sequence[tuple[int, ...]], transmissions: Sequence[int]) -> tuple[PdoConfig, ...]:
    return tuple(PdoConfig(k + 1, tuple(split_map_entry(e) for e in entries), transmission=transmissions[k])
                 for k, entries in enumerate(maps) if entries)


def _pdos(spec: Mapping[int, Pdo] | None, default: tuple[PdoConfig, ...], deadline_ms: int | None = None,
          has_deadline: Callable[[int], bool] = lambda number: True) -> tuple[PdoConfig, ...]:
    if spec is None:
        configs = default
    else:
        configs = tuple(PdoConfig(int(number), tuple(tuple(e) for e in p.mapping), transmission=p.transmission,
                                  event_timer_ms=p.event_timer_ms, inhibit_100us=p.inhibit_100us, cob_id=p.cob_id)
                        for number, p in sorted(spec.items()))
    if deadline_ms is None:
        return configs
    # the deadline goes to each RPDO's 0x14xx:05 where the drive's EDS has one
    return tuple(c if c.event_timer_ms is not None or not has_deadline(c.number)
                 else PdoConfig(c.number, c.mapping, c.transmission, deadline_ms, c.inhibit_100us, c.cob_id)
                 for c in configs)


def plans(s: Scenario) -> list[DrivePlan]:
    """One plan per node of ``bus.nodes``, in that order."""
    d = s.drive
    out = []
    for node in s.bus.nodes:
        cfg = drive_settings(s, node)
        eds = Path(cfg.eds) if cfg.eds else EDS_PATH
        od = _dictionary(str(eds.resolve()) if cfg.eds else None, node, eds.stat().st_mtime_ns if cfg.eds else 0)
        e = cfg.expect
        explicit = cfg.rpdo_deadline_ms is not None
        deadline = cfg.rpdo_deadline_ms if explicit else round(d.rpdo_timeout_ms)

        def has_deadline(number: int, od: Any = od, node: int = node, explicit: bool = explicit,
                         eds: Path = eds) -> bool:
            comm = od.get(0x1400 + number - 1)
            there = comm is not None and 5 in getattr(comm, "subindices", {})
            if explicit and not there:  # asked for, and the drive cannot do it
                raise DrivesError(f"drives.{node}.rpdo_deadline_ms: {eds.name} has no "
                                  f"0x{0x1400 + number - 1:04X}:05 (RPDO event timer)")
            return there

        producer = cfg.heartbeat_producer_ms if cfg.heartbeat_producer_ms is not None else round(d.heartbeat_ms)
        out.append(DrivePlan(
            node=node, od=od, eds_name=eds.name,
            expect=Expect(e.device_type, e.vendor_id, e.product_code, e.revision),
            rpdo=_pdos(cfg.rpdo, _default_pdos(DEFAULT_RPDO_MAPS, [1] * 4), deadline, has_deadline),
            tpdo=_pdos(cfg.tpdo, _default_pdos(DEFAULT_TPDO_MAPS, [1, s.bus.tpdo2_every, 1, 1])),
            heartbeat_producer_ms=producer,
            heartbeat_consumer=(s.master.node_id, cfg.heartbeat_consumer_ms) if cfg.heartbeat_consumer_ms else None,
            sync_period_us=cfg.sync_period_us if cfg.sync_period_us is not None else round(1e6 / s.timing.rate_hz),
            mode=cfg.mode,
            sdo=tuple((int(i), int(sub), v) for i, sub, v in cfg.sdo),
            mode_timeout_s=cfg.mode_timeout_s,
        ))
    return out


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


def _bad(key: str, expected: str, got: Any) -> DrivesError:
    return DrivesError(f"{key}: expected {expected}, got {got!r}")


def check(s: Scenario) -> None:
    """What ``drives:`` and ``master:`` must satisfy beyond their types: node ids, readable
    EDS files, mappings the drive's dictionary accepts, and the objects the cyclic exchange
    needs; DrivesError names the key."""
    from protocol.pdo import PdoMappingError, compile_pdo

    nodes = list(s.bus.nodes)
    if s.master.node_id in nodes:
        raise _bad("master.node_id", f"a node id no drive uses (bus.nodes: {nodes})", s.master.node_id)
    for name, cfg in s.drives.items():
        if name != "default" and (not name.isdigit() or int(name) not in nodes):
            raise _bad("drives key", f"'default' or a node id of bus.nodes {nodes}", name)
        for kind, spec in (("rpdo", cfg.rpdo), ("tpdo", cfg.tpdo)):
            for number, p in (spec or {}).items():
                if not 1 <= number <= 4:
                    raise _bad(f"drives.{name}.{kind} key", "a PDO number 1..4", number)
                if 240 < p.transmission < 254:
                    raise _bad(f"drives.{name}.{kind}.{number}.transmission",
                               "0..240 (synchronous) or 254/255 (event-driven)", p.transmission)
    try:
        all_plans = plans(s)
    except OSError as exc:
        raise DrivesError(f"drives.eds: cannot read {exc.filename!r} ({exc.strerror})") from None
    for plan in all_plans:
        where = f"drives.{plan.node}" if str(plan.node) in s.drives else "drives.default"
        for kind, configs, receive in (("rpdo", plan.rpdo, True), ("tpdo", plan.tpdo, False)):
            for c in configs:
                try:
                    compile_pdo(plan.od, [map_entry(*e) for e in c.mapping], receive=receive)
                except PdoMappingError as exc:
                    raise DrivesError(f"{where}.{kind}.{c.number}.mapping: {exc} in {plan.eds_name} "
                                      f"(abort 0x{exc.code:08X} on a drive)") from None
        for c in plan.tpdo:
            for i, sub, _ in c.mapping:
                if (i, sub) in ((0x6064, 0), (0x606C, 0)) and c.transmission != 1:
                    raise _bad(f"{where}.tpdo.{c.number}.transmission",
                               f"1 (it carries 0x{i:04X}, which the control law reads every SYNC)", c.transmission)
        rx = {(i, sub) for c in plan.rpdo for i, sub, _ in c.mapping}
        tx = {(i, sub) for c in plan.tpdo for i, sub, _ in c.mapping}
        for obj, name, side, keys in (((0x6040, 0), "controlword", "rpdo", rx),
                                      ((0x6071, 0), "target torque", "rpdo", rx),
                                      ((0x6064, 0), "position actual value", "tpdo", tx),
                                      ((0x606C, 0), "velocity actual value", "tpdo", tx),
                                      ((0x6041, 0), "statusword", "tpdo", tx)):
            if obj not in keys:
                raise _bad(f"{where}.{side}", f"a mapping that carries 0x{obj[0]:04X} {name} for node {plan.node} "
                           "(the cyclic exchange needs it)", "none")


def table(done: Sequence[Commissioner]) -> str:
    """What was found on each drive and what was written to it, as a text table."""
    lines = []
    for c in done:
        f = c.found
        secs = f"{c.seconds * 1e3:.1f} ms" if c.seconds is not None else "not finished"
        lines.append(f"node {c.node} ({c.plan.eds_name}): {c.transfers} SDO transfers, {secs}")
        if f is not None:
            vendor, product, revision, serial = f.identity
            lines.append(f"  found    device type 0x{f.device_type:08X}, vendor 0x{vendor:08X}, product 0x{product:08X}, "
                         f"revision 0x{revision:08X}, serial 0x{serial:08X}")
            lines.append(f"           modes 0x{f.supported_modes:08X}, rated torque {f.rated_torque_mNm} mNm, "
                         f"max torque {f.max_torque_permille} permille ({f.max_torque_Nm:g} Nm), "
                         f"encoder {f.encoder_increments} inc / {f.motor_revolutions} rev")
        final: dict[tuple[int, int], tuple[str, Any]] = {}
        for index, sub, name, value in c.written:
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
            send(0x000, pf.encode_nmt(pf.Nmt(pf.NmtCommand.RESET_COMMUNICATION, c.node)))
    while not all(c.done for c in cs):
        msg = bus.recv(0.001)
        t = clock() - t0
        if hb_s > 0 and t >= next_hb:
            send(hb_id, bytes([pf.NmtState.PRE_OPERATIONAL]))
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
