"""Where a lockstep cycle goes, counted in Python bytecodes: a figure that repeats exactly on
any machine, busy or idle (wall time on a shared 2-core VM does not; callgrind's instruction
count repeats too, but needs valgrind and weighs string copies oddly).

The scenario runs in lockstep with all its outputs (trace.csv and bus.log) and, from trajectory
cycle ``--skip`` on, ``--cycles`` cycles are traced opcode by opcode (``sys.settrace`` with
``f_trace_opcodes``).  Printed: bytecodes per cycle in all, per room of the code (the arm's
RK4, the control law with its model and trajectory, the drives' firmware, the master, the frames' transport, bus.log
and the records), and the functions that execute the most.  CPython 3.11 runs roughly 5-15 ns
per bytecode here, so the totals are a work measure, not a time.

    python benchmarks/cycle_profile.py [SCENARIO] [--cycles 200] [--skip 500] [--top 25]
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
from pathlib import Path
from typing import Any

from canarm import scenario as scn
from canarm.run import loop as run_loop
from canarm.run.lockstep import run_lockstep

#: Rooms, by module path fragment and function-name fragment; the first match wins.
ROOMS: list[tuple[str, str, str]] = [
    ("plant: the arm's RK4", "dynamics/", "rk4"),
    ("plant: the arm's RK4", "dynamics/", "forward_dynamics"),
    ("plant: the arm's RK4", "dynamics/models.py", "_acc"),  # rk4's acceleration (a C function compiled)
    ("plant: the arm's RK4", "firmware_sim/plant.py", ""),
    ("control law: update, its model and trajectory", "controller/adaptive.py", ""),
    ("control law: update, its model and trajectory", "controller/trajectory.py", ""),
    ("control law: update, its model and trajectory", "dynamics/", ""),
    ("frames: bus.log", "canarm/run/buslog.py", ""),
    ("frames: transport (Frame, LockstepBus, polls)", "protocol/message.py", ""),
    ("frames: transport (Frame, LockstepBus, polls)", "canarm/run/lockbus.py", ""),
    ("frames: transport (Frame, LockstepBus, polls)", "firmware_sim/node.py", ""),
    ("master: CANopen node (send, receive, read, write)", "controller/", ""),
    ("drives: firmware (dispatch, CiA 402, PDOs, watchdogs)", "firmware_sim/", ""),
    ("drives: firmware (dispatch, CiA 402, PDOs, watchdogs)", "protocol/", ""),
    ("loop: phases, supervision, records, trace.csv", "canarm/run/", ""),
]


def room(filename: str, qualname: str = "") -> str:
    path = filename.replace("\\", "/")
    for name, fragment, function in ROOMS:
        if fragment in path and function in qualname:
            return name
    return "other"


def profile(s: scn.Scenario, cycles: int, skip: int) -> tuple[collections.Counter, collections.Counter, int]:
    by_function: collections.Counter = collections.Counter()
    by_room: collections.Counter = collections.Counter()

    def tracer(frame: Any, event: str, arg: Any) -> Any:
        frame.f_trace_opcodes = True
        code = frame.f_code
        key = (code.co_qualname, "/".join(Path(code.co_filename).parts[-2:]), room(code.co_filename, code.co_qualname))

        def local(frame: Any, event: str, arg: Any) -> Any:
            if event == "opcode":
                by_function[key] += 1
            return local
        return local

    original = run_loop.ControllerLoop.after_feedback
    traced = {"on": False, "cycles": 0}

    def after_feedback(self: Any, t_bus: float, *args: Any, **kwargs: Any) -> None:
        if self.k == skip and not traced["on"]:
            traced["on"] = True
            sys.settrace(tracer)
        elif traced["on"] and self.k == skip + cycles:
            sys.settrace(None)
            traced["on"] = False
            traced["cycles"] = cycles
        return original(self, t_bus, *args, **kwargs)

    run_loop.ControllerLoop.after_feedback = after_feedback  # type: ignore[method-assign]
    try:
        with tempfile.TemporaryDirectory() as d:
            r = run_lockstep(s, Path(d))
    finally:
        sys.settrace(None)
        run_loop.ControllerLoop.after_feedback = original  # type: ignore[method-assign]
    if r.status != "completed" or not traced["cycles"]:
        raise SystemExit(f"cycle_profile: the run did not trace {cycles} cycles ({r.status}: {r.error})")
    for (_, _, rm), n in by_function.items():
        by_room[rm] += n
    return by_function, by_room, cycles


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default="paper")
    ap.add_argument("--cycles", type=int, default=200)
    ap.add_argument("--skip", type=int, default=500, help="trajectory cycles before tracing starts")
    ap.add_argument("--top", type=int, default=25)
    a = ap.parse_args(argv)
    rate = scn.load(a.scenario, []).timing.rate_hz
    s = scn.load(a.scenario, [f"timing.duration_s={(a.skip + a.cycles + 50) / rate:g}"])
    by_function, by_room, n = profile(s, a.cycles, a.skip)
    total = sum(by_room.values())
    print(f"cycle_profile: {s.name}, {n} lockstep cycles traced (from trajectory cycle {a.skip}), outputs on")
    print(f"{total / n:8.0f} bytecodes per cycle")
    for name, count in by_room.most_common():
        print(f"{count / n:8.0f}  {100 * count / total:5.1f} %  {name}")
    print(f"top {a.top} functions (bytecodes per cycle):")
    for (qualname, where, _), count in by_function.most_common(a.top):
        print(f"{count / n:8.0f}  {100 * count / total:5.1f} %  {qualname} ({where})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
