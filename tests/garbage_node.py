"""A third node on a udp_multicast bus that misbehaves, for the bus-integrity tests.

At ``--rate`` Hz it sends one frame with a random id that is none of the run's (not NMT,
SYNC, echo, nor any frame of ``--nodes``), random length 0–8, and one too-short RPDO1
(0–3 bytes) to a random node of ``--nodes``.  With ``--sync-after S`` it also becomes a
second SYNC producer after S seconds.  Run it inside scripts/in-private-net only.

    python tests/garbage_node.py --channel 239.74.163.2 --nodes 1,2 --rate 500 --seconds 30
"""

from __future__ import annotations

import argparse
import random
import time

import can

from protocol.echo import ECHO_REPLY_ID, ECHO_REQUEST_ID
from protocol.frames import Function, cob_id


def ours(nodes: list[int]) -> set[int]:
    ids = {int(Function.NMT), int(Function.SYNC), ECHO_REQUEST_ID, ECHO_REPLY_ID}
    for n in nodes:
        for fn in (Function.SYNC, Function.TPDO1, Function.TPDO2, Function.RPDO1, Function.HEARTBEAT):
            ids.add(cob_id(fn, n))
        ids.update({0x300 + n, 0x380 + n, 0x400 + n, 0x480 + n, 0x500 + n, 0x580 + n, 0x600 + n})
    return ids


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--channel", required=True)
    ap.add_argument("--nodes", default="1,2")
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--sync-after", type=float, default=None)
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args()
    nodes = [int(x) for x in a.nodes.split(",")]
    taken = ours(nodes)
    others = [i for i in range(0x800) if i not in taken]
    rng = random.Random(a.seed)
    bus = can.Bus(interface="udp_multicast", channel=a.channel)
    period = 1.0 / a.rate
    t0 = time.monotonic()
    nxt = t0
    counter = 0
    try:
        while time.monotonic() - t0 < a.seconds:
            n = rng.randrange(0, 9)
            bus.send(can.Message(arbitration_id=rng.choice(others), data=bytes(rng.randrange(256) for _ in range(n)),
                                 is_extended_id=False))
            node = rng.choice(nodes)
            short = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 4)))
            bus.send(can.Message(arbitration_id=cob_id(Function.RPDO1, node), data=short, is_extended_id=False))
            if a.sync_after is not None and time.monotonic() - t0 >= a.sync_after:
                counter = counter % 240 + 1
                bus.send(can.Message(arbitration_id=int(Function.SYNC), data=bytes([counter]), is_extended_id=False))
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
