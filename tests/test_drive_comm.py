"""The drive's communication tables compiled from its dictionary, and the TPDO timing rules."""

from __future__ import annotations

import struct

from firmware_sim.comm import DriveComm
from protocol.od import DriveDefaults, build_dictionary, map_entry
from protocol.pdo_default import Tpdo1, Tpdo2, encode_tpdo1, encode_tpdo2

NODE = 4


def _comm(**kw: int) -> DriveComm:
    return DriveComm(NODE, build_dictionary(NODE, DriveDefaults(**kw)))


def _write(c: DriveComm, index: int, sub: int, value: int) -> None:
    var = c.objects.variable(index, sub)
    c.objects.write(index, sub, var.encode_raw(value))


def test_defaults_compile_to_todays_wire() -> None:
    c = _comm()
    assert list(c.rpdos) == [0x200 + NODE]
    r = c.rpdos[0x200 + NODE]
    assert r.synchronous and r.deadline_s == 0.0 and r.codec.objects  # no deadline until a master sets one == ((0x6040, 0), (0x6071, 0))
    assert [(t.cob_id, t.transmission, t.carries_statusword) for t in c.tpdos] == \
        [(0x180 + NODE, 1, False), (0x280 + NODE, 20, True)]
    assert c.scaling.rated_torque_Nm == 100.0 and c.scaling.counts_per_rev == 2**20
    assert c.max_torque_permille == 3000 and c.heartbeat_s == 0.1 and c.consumer is None
    assert c.sync_cob_id == 0x80 and c.sync_period_s == 0.0  # no SYNC monitoring until 0x1006 is written and c.emcy_cob_id == 0x80 + NODE


def test_sync_frames_follow_transmission_types() -> None:
    c = _comm(tpdo2_every=5)
    v = c.values
    v[(0x6064, 0)], v[(0x606C, 0)] = 1234, -5
    v[(0x6041, 0)], v[(0x6077, 0)], v[(0x603F, 0)], v[(0x6061, 0)] = 0x237, 17, 0, 10
    sent = {k: [cob for cob, _ in c.sync_frames(k, k * 1e-3)] for k in range(1, 11)}
    assert all((0x180 + NODE) in cobs for cobs in sent.values())
    # the first SYNC reports the statusword (none was sent yet), then every 5th
    assert [k for k, cobs in sent.items() if 0x280 + NODE in cobs] == [1, 5, 10]
    v[(0x6041, 0)] = 0x637
    frames = dict(c.sync_frames(11, 11e-3))  # a state change: TPDO2 at once
    assert frames[0x180 + NODE] == encode_tpdo1(Tpdo1(NODE, 1234, -5))
    assert frames[0x280 + NODE] == encode_tpdo2(Tpdo2(NODE, 0x637, 17, 0, 10))


def test_reconfigured_by_sdo() -> None:
    c = _comm()
    changes = []
    c.on_change = lambda i, s: changes.append((i, s))
    _write(c, 0x1801, 1, (0x280 + NODE) | 1 << 31)
    assert [t.number for t in c.tpdos] == [1]
    _write(c, 0x1801, 2, 254)
    _write(c, 0x1801, 3, 20)  # 2 ms inhibit
    _write(c, 0x1801, 5, 5)  # 5 ms event timer
    _write(c, 0x1A01, 0, 0)
    _write(c, 0x1A01, 1, map_entry(0x6041, 0, 16))
    _write(c, 0x1A01, 0, 1)
    _write(c, 0x1801, 1, 0x280 + NODE)
    _write(c, 0x6076, 0, 40_000)
    _write(c, 0x1016, 1, 0x7F << 16 | 150)
    assert c.scaling.rated_torque_Nm == 40.0 and c.consumer == (0x7F, 0.150)
    slot = c.tpdos[1]
    assert (slot.transmission, slot.inhibit_s, slot.event_s) == (254, 0.002, 0.005)
    assert changes[-1] == (0x1016, 1)
    v = c.values
    v[(0x6041, 0)] = 0x40
    got = []
    for step in range(30):  # 0.5 ms ticks
        t = step * 0.0005
        if step == 4:
            v[(0x6041, 0)] = 0x21  # a change: sent once the 2 ms inhibit time has passed
        for cob, data in c.timer_frames(t):
            if cob == 0x280 + NODE:
                got.append((round(t * 1e4), struct.unpack("<H", data)[0]))
    # first at once (never sent), the change waits out the inhibit time, then the 5 ms timer
    assert got == [(0, 0x40), (20, 0x21), (70, 0x21), (120, 0x21)]


def test_rpdo_deadline_and_mode_mapping() -> None:
    c = _comm()
    _write(c, 0x1400, 5, 25)
    assert c.rpdos[0x200 + NODE].deadline_s == 0.025
    _write(c, 0x1400, 1, (0x200 + NODE) | 1 << 31)
    assert c.rpdos == {}
    _write(c, 0x1600, 0, 0)
    _write(c, 0x1600, 1, map_entry(0x6040, 0, 16))
    _write(c, 0x1600, 2, map_entry(0x6060, 0, 8))
    _write(c, 0x1600, 3, map_entry(0x6071, 0, 16))
    _write(c, 0x1600, 0, 3)
    _write(c, 0x1400, 2, 255)
    _write(c, 0x1400, 1, 0x200 + NODE)
    r = c.rpdos[0x200 + NODE]
    assert not r.synchronous and r.codec.length == 5 and r.codec.unpack(bytes([15, 0, 10, 0xFF, 0xFF])) == (15, 10, -1)
