"""Lockstep mode: controller and drives on two python-can buses of one channel (`LockstepBus`),
exchanging real frames, with simulated time advancing exactly one period per SYNC.

No wall clock paces anything, so a run is deterministic: the same scenario and seed give the
same frames, the same ``trace.csv`` and the same ``report.json`` (machine timing aside).
Frames are stamped with simulated bus time (``preserve_timestamps``), so ``bus.log`` is
deterministic too.

Each cycle, in this order (one thread, so the order *is* the schedule):
  controller: SYNC → drives: physics over the last period, latch → active, TPDO1/TPDO2
  → controller: read feedback, update, RPDO1 per joint (latched until the next SYNC).
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import TextIO


from dynamics.linalg import NotPositiveDefiniteError
from firmware_sim.node import SimBusNode
from protocol.errors import ProtocolError

from ..interrupt import StopFlag
from ..scenario import Scenario
from .faults import FaultInjector, reset_node_frame
from .lockbus import LockstepBus
from .loop import ControllerLoop
from .records import BringupError, RunError, RunResult
from .setup import build

__all__ = ["RunError", "RunResult", "run_lockstep"]

_channel_ids = itertools.count()


def run_lockstep(
    scenario: Scenario,
    out_dir: Path | None = None,
    *,
    adaptive: bool | None = None,
    progress: TextIO | None = None,
    label: str = "lockstep",
    stop: StopFlag | None = None,
) -> RunResult:
    """Run one scenario in lockstep; ``out_dir`` gets ``trace.csv`` and ``bus.log``.

    Whatever ends the run, the outputs are flushed.  At the end of the run, and when ``stop``
    is set (the CLI sets it on Ctrl-C or SIGTERM), the drives are shut down as the master does
    it: torque ramped to zero, Shutdown, NMT stop; the result is then ``interrupted``.  A
    KeyboardInterrupt (a second signal) skips that and only closes the outputs.
    """
    setup = build(scenario)
    s = setup.scenario
    channels = setup.bus_channels
    period = setup.period_s
    sim = setup.simulator()  # before any bus exists: nothing to leak if the scenario is refused here
    # A private virtual channel per run and bus, so that runs in one process never hear each other.
    virtual = [f"canarm-lockstep-{next(_channel_ids)}" for _ in channels]
    pairs = [[LockstepBus(channel=v) for _ in range(2)] for v in virtual]
    raw_buses = [b for pair in pairs for b in pair]
    clock = _Clock()
    injected: list[dict] = []
    injectors = []
    drive_injectors: list[FaultInjector] = []
    several = len(channels) > 1
    try:
        ctrl_buses, sim_buses = [p[0] for p in pairs], [p[1] for p in pairs]
        if s.faults:
            ctrl_buses = [FaultInjector(b, s.faults, "controller", s.seed, clock, injected) for b in ctrl_buses]
            sim_buses = [FaultInjector(b, s.faults, "drive", s.seed, clock, injected) for b in sim_buses]
            injectors = [*ctrl_buses, *sim_buses]
            drive_injectors = sim_buses if any(f.kind == "reset" for f in s.faults) else []
        nodes = [SimBusNode(b, sim, name, i if several else None) for i, (b, name) in enumerate(zip(sim_buses, channels))]
        loop = ControllerLoop(setup, ctrl_buses if several else ctrl_buses[0], out_dir, adaptive=adaptive,
                              channel_name=channels if several else channels[0], progress=progress, label=label,
                              stop=stop)
    except BaseException:
        for b in [*injectors, *raw_buses]:
            b.shutdown()
        raise
    master = loop.master
    masters = master.masters if several else [master]

    # Without fault injection every frame one side sends is in the other side's queue at once,
    # so each side reads exactly what the other sent since its last read: no empty read ends
    # a poll.  With faults (drops, duplicates, delays) each side drains its queue instead.
    # Several buses: every bus's SYNC goes out, then the drives answer bus by bus, and the
    # master reads all of them before the control law runs (loop.after_feedback).
    exact = not injectors
    read_by_sim = [0] * len(channels)
    read_by_master = [0] * len(channels)
    pairs_io = list(zip(nodes, masters))

    def cycle() -> None:
        t = clock.now = loop.c * period
        for inj in injectors:
            inj.pump(t)
        if drive_injectors:
            for i, inj in enumerate(drive_injectors):  # a drive that resets itself (faults kind reset)
                for node in inj.resets_due(t):
                    sim.handle(0x000, reset_node_frame(node), t, None, False, i)
        loop.sync(t)
        if exact:
            for i, (node, m) in enumerate(pairs_io):
                node.poll(count=m.sent - read_by_sim[i])
                read_by_sim[i] = m.sent
            sim.tick(t)
            for i, (node, m) in enumerate(pairs_io):
                m.poll(count=node.tx - read_by_master[i])
                read_by_master[i] = node.tx
        else:
            for node in nodes:
                node.poll()
            sim.tick(t)
            for m in masters:
                m.poll()
        loop.after_feedback(t)

    try:
        sim.start(0.0)
        while not loop.done:
            cycle()
        clock.now = loop.c * period
        for node in nodes:
            node.poll()  # the drives hear the last frames (Shutdown, NMT stop)
        sim.tick(clock.now)
        for m in masters:
            m.poll()
    except NotPositiveDefiniteError as exc:
        loop.fail("failed", f"M^ not positive definite at cycle {loop.result.cycles_done}: {exc}")
        loop.result.mass_matrix_not_pd = True
    except BringupError as exc:
        loop.fail("bringup_failed", str(exc))
    except ProtocolError as exc:  # a value the wire cannot carry: the set-up's, reported as exit 2
        loop.fail("protocol_error", f"{type(exc).__name__}: {exc}")
    except RunError as exc:
        loop.fail("failed", str(exc))
    except KeyboardInterrupt:
        loop.fail("interrupted", f"hard interrupt at bus time {clock.now:.3f} s: drives not shut down by the master")
    finally:
        sim.stop(clock.now)
        result = loop.close()
        for b in [*injectors, *raw_buses]:
            b.shutdown()
    result.rx_errors["drives"] = sim.rx_errors
    result.drive_states = [st.value for st in sim.states]
    result.plant_events = sim.applied_events
    result.lost_frames = sum(inj.lost_frames for inj in injectors)
    result.events = sorted(loop.events + sim.events + injected, key=lambda e: e["t_s"])
    return result


class _Clock:
    """Simulated bus time, shared by the fault injectors of one run."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now
