"""Drives canarm did not write: python-canopen LocalNodes (their SDO server, dictionary and
heartbeat producer) loaded from a vendor-style EDS, one per node id, on udp_multicast.  0x6061
follows 0x6060 as the vendor's firmware would do it.  Prints "ready", serves until SIGTERM,
then writes every value of its dictionary to OUT_JSON, by node.  Run inside
``scripts/in-private-net`` (tests/test_interop.py, tests/test_interop_bringup.py).

With ``--cycle`` each node also runs what a LocalNode does not (python-canopen's PDOs are not
linked to its dictionary, and it sends no TPDO on SYNC): the vendor's firmware cycle, written
here from CiA 301/402 and not from canarm's code.  In operational it latches each valid RPDO
by its mapping in the dictionary (0x1400.., 0x1600..), and at each SYNC applies them, steps
the CiA 402 state machine on 0x6040 (statusword 0x6041), moves a joint (an inertia of
0.05 kg m^2 with viscous friction, torque 0x6071 in per mille of 0x6076 while Operation
enabled; a brake holds it otherwise; position in 0x608F counts per revolution, velocity in the
manual's 1e-6 rad/s) and sends each valid TPDO its transmission type makes due (0x1800..,
0x1A00..).

    usage: local_drive.py CHANNEL EDS NODE[,NODE...] OUT_JSON [--cycle] [--boot-after-sync S]

CHANNEL is a udp_multicast group (an IPv4 address) or a SocketCAN interface (vcan0, can0: the
vcan tier, tests/test_vcan.py).

``--boot-after-sync S``: the drive is powered but boots S seconds after the master's first
SYNC or heartbeat (canarm's master sends no SYNC before every drive is commissioned; its
boot-up is then the first thing the drive sends).
"""

from __future__ import annotations

import json
import math
import signal
import struct
import sys
import threading
import time

import canopen
from canopen.objectdictionary import ODVariable

SOD, READY, SWITCHED_ON, ENABLED, QUICK_STOP, FAULT = 0x0040, 0x0021, 0x0023, 0x0027, 0x0007, 0x0008
INERTIA_KGM2 = 0.05
FRICTION_NMS = 0.5


def _next_state(state: int, cw: int, last_cw: int) -> int:
    """CiA 402's device control (transitions 2-12, 15) on a controlword."""
    if state == FAULT:
        return SOD if cw & 0x80 and not last_cw & 0x80 else FAULT
    if state == QUICK_STOP:
        return SOD  # the quick-stop reaction is over by the next SYNC (option code 2)
    if not cw & 0x02:
        return SOD  # disable voltage
    if state == ENABLED and cw & 0x06 == 0x02:
        return QUICK_STOP
    if cw & 0x87 == 0x06:
        return READY if state in (SOD, READY, SWITCHED_ON, ENABLED) else state
    if cw & 0x8F == 0x07:
        return SWITCHED_ON if state in (READY, SWITCHED_ON, ENABLED) else state
    if cw & 0x8F == 0x0F:
        return ENABLED if state in (SWITCHED_ON, ENABLED) else SWITCHED_ON if state == READY else state
    return state


class Firmware:
    """One node's cycle (see the module's docstring)."""

    def __init__(self, network: canopen.Network, node: canopen.LocalNode) -> None:
        self.network, self.node = network, node
        self.state, self.last_cw = SOD, 0
        self.pending: dict[int, bytes] = {}  # RPDO number -> its last frame since the SYNC
        self.syncs = 0
        self.q = self.qd = 0.0
        self.last_sync: float | None = None
        for k in range(4):
            network.subscribe(0x200 + 0x100 * k + node.id, self.on_rpdo)
        network.subscribe(0x080, self.on_sync)
        self._set(0x6041, 0, struct.pack("<H", self.state))

    def _get(self, index: int, sub: int) -> int:
        var = self.node.object_dictionary[index]
        var = var if isinstance(var, ODVariable) else var[sub]
        return var.decode_raw(self.node.get_data(index, sub))

    def _set(self, index: int, sub: int, data: bytes) -> None:
        self.node.set_data(index, sub, data)

    def _mapping(self, base: int, k: int) -> list[tuple[int, int, int]]:
        n = self._get(base + k, 0)
        return [(e >> 16, (e >> 8) & 0xFF, e & 0xFF) for e in (self._get(base + k, i) for i in range(1, n + 1))]

    def on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.node.nmt.state != "OPERATIONAL":
            return
        k = (can_id - 0x200 - self.node.id) // 0x100
        if 0x1400 + k not in self.node.object_dictionary or self._get(0x1400 + k, 1) & 0x80000000:
            return
        self.pending[k] = bytes(data)

    def on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.node.nmt.state != "OPERATIONAL":
            self.last_sync = None
            return
        now = time.monotonic()
        dt = min(0.1, now - self.last_sync) if self.last_sync is not None else 0.0
        self.last_sync = now
        self.syncs += 1
        for k, frame in sorted(self.pending.items()):
            at = 0
            for index, sub, bits in self._mapping(0x1600, k):
                self._set(index, sub, frame[at:at + bits // 8])
                at += bits // 8
        self.pending.clear()
        cw = self._get(0x6040, 0)
        self.state = _next_state(self.state, cw, self.last_cw)
        self.last_cw = cw
        torque = self._get(0x6071, 0) if self.state == ENABLED else 0
        if self.state == ENABLED:
            tau = torque / 1000.0 * self._get(0x6076, 0) / 1000.0
            self.qd += (tau - FRICTION_NMS * self.qd) / INERTIA_KGM2 * dt
            self.q += self.qd * dt
        else:
            self.qd = 0.0  # the brake holds the joint
        counts = self._get(0x608F, 1) // max(1, self._get(0x608F, 2))
        self._set(0x6064, 0, struct.pack("<i", round(self.q / (2 * math.pi) * counts)))
        self._set(0x606C, 0, struct.pack("<i", round(self.qd * 1e6)))
        self._set(0x6077, 0, struct.pack("<h", torque))
        self._set(0x6041, 0, struct.pack("<H", self.state))
        for k in range(4):
            if 0x1800 + k not in self.node.object_dictionary:
                continue
            cob = self._get(0x1800 + k, 1)
            trans = self._get(0x1800 + k, 2)
            if cob & 0x80000000 or not 1 <= trans <= 240 or self.syncs % trans:
                continue
            frame = b"".join(self.node.get_data(index, sub) for index, sub, _ in self._mapping(0x1A00, k))
            self.network.send_message(cob & 0x7FF, frame)


def main(group: str, eds: str, node_ids: list[int], out_json: str, cycle: bool = False,
         boot_after_sync_s: float | None = None) -> None:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    network = canopen.Network()
    interface = "udp_multicast" if group[:1].isdigit() else "socketcan"
    network.connect(interface=interface, channel=group)
    if boot_after_sync_s is not None:  # powered, booting: nothing on the bus until then
        master_up = threading.Event()
        network.subscribe(0x080, lambda *_: master_up.set())
        network.subscribe(0x77F, lambda *_: master_up.set())  # canarm's heartbeat: no SYNC while one is missing
        print("ready", flush=True)
        master_up.wait(60)
        time.sleep(boot_after_sync_s)
    nodes = []
    for node_id in node_ids:
        node = canopen.LocalNode(node_id, eds)
        network.add_node(node)

        def follow(index: int, subindex: int, od: object, data: bytes, node: canopen.LocalNode = node) -> None:
            if index == 0x6060:
                node.sdo[0x6061].raw = struct.unpack("<b", data)[0]

        node.add_write_callback(follow)
        if cycle:
            Firmware(network, node)
        node.nmt.send_command(0x82)  # boot-up message
        node.nmt.send_command(0x80)  # pre-operational, heartbeat per 0x1017
        nodes.append(node)
    if boot_after_sync_s is None:
        print("ready", flush=True)
    try:
        stop.wait(120)
    finally:
        values: dict = {}
        for node in nodes:
            mine = values[str(node.id)] = {}
            for obj in node.object_dictionary.values():
                for var in [obj] if isinstance(obj, ODVariable) else obj.values():
                    value = (node.sdo[var.index].raw if isinstance(obj, ODVariable)
                             else node.sdo[var.index][var.subindex].raw)
                    mine[f"{var.index:04X}:{var.subindex:02X}"] = value if isinstance(value, (int, str)) else repr(value)
        network.disconnect()
        with open(out_json, "w") as fh:
            json.dump(values, fh)


if __name__ == "__main__":
    argv = sys.argv[1:]
    after = None
    if "--boot-after-sync" in argv:
        i = argv.index("--boot-after-sync")
        after = float(argv[i + 1])
        del argv[i:i + 2]
    args = [a for a in argv if a != "--cycle"]
    main(args[0], args[1], [int(n) for n in args[2].split(",")], args[3], cycle="--cycle" in argv,
         boot_after_sync_s=after)
