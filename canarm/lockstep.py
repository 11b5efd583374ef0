"""Lockstep mode: controller and drives on two python-can ``virtual`` buses of one channel,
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
from typing import Any, Mapping, TextIO

import can

from controller.linalg import NotPositiveDefiniteError
from firmware_sim.node import SimBusNode

from .loop import ControllerLoop, RunError, RunResult
from .setup import build

__all__ = ["RunError", "RunResult", "run_lockstep"]

_channel_ids = itertools.count()


def run_lockstep(
    scenario: Mapping[str, Any],
    out_dir: Path | None = None,
    *,
    adaptive: bool | None = None,
    progress: TextIO | None = None,
    label: str = "lockstep",
) -> RunResult:
    """Run one scenario in lockstep; ``out_dir`` gets ``trace.csv`` and ``bus.log``.

    The outputs are closed (flushed) whatever ends the run; a KeyboardInterrupt (Ctrl-C, or
    SIGTERM as the CLI maps it) marks the result ``interrupted`` instead of propagating.
    """
    setup = build(scenario)
    channel_name = setup.scenario["bus"]["channel"]
    # A private virtual channel per run, so that runs in one process never hear each other.
    virtual_channel = f"canarm-lockstep-{next(_channel_ids)}"
    ctrl_bus = can.Bus(interface="virtual", channel=virtual_channel, preserve_timestamps=True)
    sim_bus = can.Bus(interface="virtual", channel=virtual_channel, preserve_timestamps=True)
    sim = setup.simulator()
    node = SimBusNode(sim_bus, sim, channel_name)
    try:
        loop = ControllerLoop(setup, ctrl_bus, out_dir, adaptive=adaptive, channel_name=channel_name,
                              progress=progress, label=label)
    except BaseException:
        ctrl_bus.shutdown()
        sim_bus.shutdown()
        raise
    try:
        period = setup.period_s
        master = loop.master
        while not loop.done:
            t_bus = loop.c * period
            loop.sync(t_bus)
            node.poll_until_sync()
            master.poll()
            loop.after_feedback(t_bus)
        # One more SYNC so the drives apply the last command and report it.
        loop.sync(loop.c * period)
        node.poll_until_sync()
        master.poll()
    except NotPositiveDefiniteError as exc:
        loop.fail("failed", f"M^ not positive definite at cycle {loop.result.cycles_done}: {exc}")
        loop.result.mass_matrix_not_pd = True
    except RunError as exc:
        loop.fail("failed", str(exc))
    except KeyboardInterrupt:
        loop.fail("interrupted", f"interrupted at cycle {loop.result.cycles_done} of {setup.cycles}")
    finally:
        result = loop.close()
        ctrl_bus.shutdown()
        sim_bus.shutdown()
    result.rx_errors["drives"] = sim.rx_errors
    result.drive_states = [st.value for st in sim.states]
    result.plant_events = sim.applied_events
    return result

