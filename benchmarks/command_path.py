"""Where the real-time command path goes: feedback in → the last RPDO1 out, piece by piece.

One real-time run (``canarm run --realtime``, the drives in a thread on ``virtual``, or in a
process on ``--interface udp_multicast`` inside ``scripts/in-private-net``) with the pieces of
the command path timed in the loop itself (``time.monotonic_ns`` around each call, a few hundred
ns of overhead each): the supervision check, ``CanMaster.read`` (the feedback decoded into the
joint state), ``update`` (the law), and ``CanMaster.write`` split into the frames' encoding and
each ``bus.send``.  Printed: the medians and p99s of each piece per cycle, next to the run's own
``command_latency_us`` and ``update_us``.  The timers add to the path they time, so the sum is a
little above the uninstrumented run's figure.

    python benchmarks/command_path.py [--seconds 10] [--interface virtual|udp_multicast --channel GROUP]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from canarm import scenario as scn
from canarm.hil.loop import RealtimeOptions
from canarm.hil.realtime import run_realtime


def _timed(cls: type, name: str, sink: list[int]) -> Any:
    base = getattr(cls, name)
    mono = time.monotonic_ns

    def wrapper(self: Any, *a: Any, **k: Any) -> Any:
        t = mono()
        try:
            return base(self, *a, **k)
        finally:
            sink.append(mono() - t)

    setattr(cls, name, wrapper)
    return base


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", nargs="?", default="paper")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--interface", default="virtual")
    p.add_argument("--channel", default=None)
    a = p.parse_args(argv)
    from canarm.run.supervision import Supervisor
    from controller.node import CanMaster

    sets = [f"timing.duration_s={a.seconds}", "timing.mode=realtime", f"bus.interface={a.interface}"]
    if a.channel:
        sets.append(f"bus.channel={a.channel}")
    s = scn.load(a.scenario, sets)
    times: dict[str, list[int]] = defaultdict(list)
    _timed(Supervisor, "check", times["supervision check"])
    _timed(CanMaster, "read", times["CanMaster.read (feedback -> joint state)"])
    _timed(CanMaster, "write", times["CanMaster.write (clamp, encode, send every RPDO1)"])
    _timed(CanMaster, "_send", times["  of which one frame: _send (Frame, bus.send, counters)"])
    sends: list[int] = times["    of which bus.send alone"]
    with tempfile.TemporaryDirectory() as d:
        real_bus_send: dict[int, Any] = {}

        def wrap_bus(bus: Any) -> None:
            if id(bus) in real_bus_send:
                return
            base = bus.send
            mono = time.monotonic_ns

            def send(msg: Any, timeout: Any = None) -> None:
                t = mono()
                base(msg, timeout)
                sends.append(mono() - t)

            real_bus_send[id(bus)] = base
            bus.send = send

        base_init = CanMaster.__init__

        def init(self: Any, bus: Any, *args: Any, **kw: Any) -> None:
            base_init(self, bus, *args, **kw)
            wrap_bus(bus)

        CanMaster.__init__ = init  # type: ignore[method-assign]
        report, _run = run_realtime(s, Path(d), opts=RealtimeOptions(floor_cycles=0))
    t = report["timing"]
    print(f"command path, {a.scenario} on {a.interface}, {a.seconds:g} s at {t['rate_hz']:g} Hz "
          f"(status {report['status']}, missed {t['missed_cycles']}):")
    print(f"  {'piece':58s} {'calls':>7s} {'p50 us':>8s} {'p99 us':>8s}")
    for name, v in times.items():
        x = np.asarray(v, dtype=float) / 1e3
        if x.size:
            print(f"  {name:58s} {x.size:7d} {np.percentile(x, 50):8.1f} {np.percentile(x, 99):8.1f}")
    cl, up = t["command_latency_us"], t["update_us"]
    print(f"  {'the run: command_latency_us':58s} {cl['n']:7d} {cl['p50']:8.1f} {cl['p99']:8.1f}")
    print(f"  {'the run: update_us (the law)':58s} {up['n']:7d} {up['p50']:8.1f} {up['p99']:8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
