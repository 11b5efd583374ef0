"""The rules of a scenario's ``drives:`` section: one plan per drive, and what it must satisfy.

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
  value]`` in order), ``sdo_timeout_ms``, ``sdo_retries``, ``zero_counts`` (the joint's zero:
  0x6064 at joint angle 0; null: the drive's 0x607C).

The plan follows the drive's EDS: an optional object it lacks (0x1006, 0x1016, 0x1017,
0x1019, 0x14xx:05, ...) is left out and named in ``DrivePlan.skipped``; only a key the
scenario sets explicitly for an object the EDS lacks is an error (:class:`DrivesError`).

This module sits in the scenario room, below the commissioning room that runs the plans
(:mod:`canarm.commission.plans`), so that the loader checks ``drives:`` without importing
that room.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

from canopen.objectdictionary import ObjectDictionary

from controller.commissioning import PROFILE_DRIVE, DrivePlan, Expect, PdoConfig
from protocol.eds import EDS_PATH, read_eds
from protocol.od import DEFAULT_RPDO_MAPS, DEFAULT_TPDO_MAPS, build_dictionary, map_entry, split_map_entry
from protocol.scaling import VELOCITY_UNITS, VELOCITY_UNIT_INC_PER_S, VELOCITY_UNIT_NAMES, DriveScaling
from protocol.sync import SYNC_COUNTER_MAX

from .schema import DriveSetup

if TYPE_CHECKING:
    from .schema import Pdo, Scenario

__all__ = ["DrivesError", "drive_settings", "plans", "check", "power_on_scaling", "heartbeat_producers_ms",
           "heartbeat_consumer_s"]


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


def _has(od: ObjectDictionary, index: int, sub: int = 0) -> bool:
    obj = od.get(index)
    if obj is None:
        return False
    return sub == 0 if not hasattr(obj, "subindices") else sub in obj.subindices


def plans(s: Scenario) -> list[DrivePlan]:
    """One plan per node of ``bus.nodes``, in that order, each from its drive's EDS: what the
    EDS lacks is skipped (``DrivePlan.skipped`` says so) unless the scenario asked for it
    explicitly, which is a DrivesError naming the key."""
    d = s.drive
    out = []
    for node in s.bus.nodes:
        cfg = drive_settings(s, node)
        eds = Path(cfg.eds) if cfg.eds else EDS_PATH
        od = _dictionary(str(eds.resolve()) if cfg.eds else None, node, eds.stat().st_mtime_ns if cfg.eds else 0)
        e = cfg.expect
        key = f"drives.{node}" if str(node) in s.drives else "drives.default"
        skipped: list[str] = []

        def wanted(index: int, sub: int, explicit: bool, name: str, why: str) -> bool:
            """Whether the plan writes (index, sub): the EDS has it, or the scenario did not
            insist (then a table line says it is skipped)."""
            if _has(od, index, sub):
                return True
            where = f"0x{index:04X}" + (f":{sub:02X}" if sub else "")
            if explicit:  # asked for, and the drive cannot do it
                raise DrivesError(f"{key}.{name}: {eds.name} has no {where} ({why})")
            skipped.append(f"absent: {where}, {why} is not configured")
            return False

        explicit = cfg.rpdo_deadline_ms is not None
        deadline = cfg.rpdo_deadline_ms if explicit else round(d.rpdo_timeout_ms)

        def has_deadline(number: int) -> bool:
            return wanted(0x1400 + number - 1, 5, explicit, "rpdo_deadline_ms",
                          f"the RPDO{number} deadline (event timer)")

        producer = cfg.heartbeat_producer_ms if cfg.heartbeat_producer_ms is not None else round(d.heartbeat_ms)
        if not wanted(0x1017, 0, cfg.heartbeat_producer_ms is not None, "heartbeat_producer_ms",
                      "the drive's heartbeat producer"):
            producer = None
        consumer = (s.master.node_id, cfg.heartbeat_consumer_ms) if cfg.heartbeat_consumer_ms else None
        if consumer is not None and not _has(od, 0x1016, 1):
            raise DrivesError(f"{key}.heartbeat_consumer_ms: {eds.name} has no 0x1016:01 (consumer heartbeat): "
                              f"this drive cannot watch the master's heartbeat")
        if not _has(od, 0x1016, 1):
            skipped.append("absent: 0x1016, the drive does not watch the master's heartbeat")
        sync_us = cfg.sync_period_us if cfg.sync_period_us is not None else round(1e6 / s.timing.rate_hz)
        if not wanted(0x1006, 0, cfg.sync_period_us is not None, "sync_period_us", "SYNC monitoring"):
            sync_us = None
        # the drive must expect what the master's SYNC carries (0x1019): a counter 1..240, or none
        counter = (SYNC_COUNTER_MAX if s.master.sync_counter else 0) if _has(od, 0x1019) else None
        if counter is None:
            skipped.append("absent: 0x1019, the drive cannot be told what SYNC carries" +
                           (" (canarm's has a counter; master.sync_counter: false sends none)"
                            if s.master.sync_counter else " (canarm's has no counter)"))
        if not _has(od, 0x1029, 1):
            skipped.append("absent: 0x1029, the drive's error behaviour is its own")
        rpdo = _pdos(cfg.rpdo, _default_pdos(DEFAULT_RPDO_MAPS, [1] * 4), deadline, has_deadline)
        out.append(DrivePlan(
            node=node, od=od, eds_name=eds.name,
            expect=Expect(e.device_type, e.vendor_id, e.product_code, e.revision),
            rpdo=rpdo,
            tpdo=_pdos(cfg.tpdo, _default_pdos(DEFAULT_TPDO_MAPS, [1, s.bus.tpdo2_every, 1, 1])),
            heartbeat_producer_ms=producer,
            heartbeat_consumer=consumer,
            sync_period_us=sync_us,
            mode=cfg.mode,
            sdo=tuple((int(i), int(sub), v) for i, sub, v in cfg.sdo),
            mode_timeout_s=cfg.mode_timeout_s,
            sync_counter_overflow=counter,
            max_torque_Nm=float(d.max_torque_Nm),
            counts_per_rev=int(d.encoder_counts_per_rev),
            zero_counts=cfg.zero_counts,
            skipped=tuple(dict.fromkeys(skipped)),
        ))
    return out


def heartbeat_producers_ms(s: Scenario, all_plans: Sequence[DrivePlan] | None = None) -> list[int]:
    """Each drive's heartbeat producer time 0x1017 as the master knows it, in ``bus.nodes``
    order: what its plan writes, else the EDS's default, else 0 (no heartbeat)."""
    out = []
    for plan in all_plans if all_plans is not None else plans(s):
        if plan.heartbeat_producer_ms is not None:
            out.append(int(plan.heartbeat_producer_ms))
            continue
        default = getattr(plan.od.get(0x1017), "default", None)
        out.append(default if isinstance(default, int) and not isinstance(default, bool) else 0)
    return out


def heartbeat_consumer_s(s: Scenario) -> list[float | None]:
    """The master's heartbeat consumer time for each drive (``bus.nodes`` order), s; None: not
    watched.  As a CANopenNode consumer's 0x1016 entry: each drive at its own producer time
    0x1017 plus ``controller.heartbeat_margin_ms``, or ``controller.heartbeat_timeout_ms`` for
    every drive; a drive with no heartbeat (0x1017 = 0) is not watched (CiA 301: a consumer
    time with no producer is never met)."""
    c = s.controller
    return [None if not producer else
            (c.heartbeat_timeout_ms if c.heartbeat_timeout_ms is not None else producer + c.heartbeat_margin_ms) / 1e3
            for producer in heartbeat_producers_ms(s)]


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
    sync_us = round(1e6 / s.timing.rate_hz)
    for name, cfg in s.drives.items():
        hb = cfg.heartbeat_consumer_ms
        if hb and hb < s.master.heartbeat_ms:
            # the drive would declare the master lost between two of its heartbeats
            raise _bad(f"drives.{name}.heartbeat_consumer_ms",
                       f"0 or at least the master's own heartbeat period (master.heartbeat_ms = "
                       f"{s.master.heartbeat_ms} ms)", hb)
        if cfg.sync_period_us not in (None, 0, sync_us):
            # CiA 301 0x1006 is the SYNC interval: a consumer times out at 1.5 x 0x1006
            raise _bad(f"drives.{name}.sync_period_us",
                       f"0 (no SYNC monitoring) or the master's SYNC period 1e6 / timing.rate_hz = {sync_us} µs",
                       cfg.sync_period_us)
    timeout = s.controller.heartbeat_timeout_ms
    if timeout is not None:
        for plan, producer in zip(all_plans, heartbeat_producers_ms(s, all_plans)):
            if producer and timeout <= producer:
                raise _bad("controller.heartbeat_timeout_ms",
                           f"more than drive node {plan.node}'s heartbeat period 0x1017 = {producer} ms "
                           "(or null: each drive's 0x1017 + controller.heartbeat_margin_ms)", timeout)
    for plan in all_plans:
        where = f"drives.{plan.node}" if str(plan.node) in s.drives else "drives.default"
        device = plan.od.get(0x1000)
        device_type = getattr(device, "default", None)
        if isinstance(device_type, int) and device_type & 0xFFFF != PROFILE_DRIVE:
            raise DrivesError(f"{where}.eds: {plan.eds_name} describes no drive: 0x1000 Device type is "
                              f"0x{device_type:08X}, device profile {device_type & 0xFFFF}, not CiA 402")
        unit = getattr(plan.od.get(0x60A9), "default", None)
        if isinstance(unit, int) and unit not in VELOCITY_UNIT_NAMES:
            raise DrivesError(f"{where}.eds: {plan.eds_name}'s 0x60A9 SI unit velocity 0x{unit:08X} is a unit canarm "
                              f"cannot convert (it knows 0x{VELOCITY_UNITS['urad_per_s']:08X} 1e-6 rad/s, "
                              f"0x{VELOCITY_UNITS['inc_per_s']:08X} increments/s, 0x{VELOCITY_UNITS['rpm']:08X} rpm)")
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




def power_on_scaling(s: Scenario, node: int) -> DriveScaling:
    """The units of node ``node`` as its drive powers up (for the DBC, written before any
    drive is asked): a vendor EDS's defaults of 0x6076, 0x608F, 0x6091, 0x607E, 0x607C and
    0x60A9, or canarm's drive from the scenario's ``drive.*``; ``drives.<n>.zero_counts``
    overrides the zero.  A running master uses what it read instead (report.json)."""
    from protocol.od import DriveDefaults

    cfg = drive_settings(s, node)
    plan = next(p for p in plans(s) if p.node == node)
    if cfg.eds:
        od = plan.od

        def default(index: int, sub: int, fallback: int) -> int:
            obj = od.get(index)
            var = obj if obj is not None and sub == 0 and not hasattr(obj, "subindices") else \
                getattr(obj, "subindices", {}).get(sub) if obj is not None else None
            value = getattr(var, "default", None)
            return value if isinstance(value, int) and not isinstance(value, bool) else fallback

        increments, revolutions = default(0x608F, 1, int(s.drive.encoder_counts_per_rev)), default(0x608F, 2, 1)
        scaling = DriveScaling(rated_torque_Nm=default(0x6076, 0, round(s.drive.rated_torque_Nm * 1000)) / 1000.0,
                               counts_per_rev=max(1, increments // max(1, revolutions)),
                               gear_ratio=default(0x6091, 1, 1) / max(1, default(0x6091, 2, 1)),
                               polarity=default(0x607E, 0, 0), zero_counts=default(0x607C, 0, 0),
                               velocity_unit=default(0x60A9, 0, VELOCITY_UNIT_INC_PER_S))
    else:
        d = DriveDefaults.from_scenario(s.drive, s.timing.rate_hz, s.bus.tpdo2_every)
        scaling = DriveScaling(rated_torque_Nm=d.rated_torque_mNm / 1000.0, counts_per_rev=d.encoder_increments,
                               gear_ratio=d.gear_motor_revolutions / d.gear_shaft_revolutions, polarity=d.polarity,
                               zero_counts=d.home_offset, velocity_unit=d.velocity_unit)
    if cfg.zero_counts is not None:
        scaling = dataclasses.replace(scaling, zero_counts=cfg.zero_counts)
    return scaling
