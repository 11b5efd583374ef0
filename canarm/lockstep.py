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
import time
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, TextIO

import can
import numpy as np

from controller.linalg import NotPositiveDefiniteError
from controller.node import CanMaster
from firmware_sim.node import SimBusNode
from protocol.cia402 import ControlCommand

from .setup import RunSetup, build

#: Cycles allowed for the CiA 402 enable sequence (3 transitions need 4 SYNCs).
MAX_BRINGUP_CYCLES = 50

_channel_ids = itertools.count()


class RunError(RuntimeError):
    """A run that could not complete (a drive that never enabled, lost feedback, M^ not PD)."""


@dataclass
class RunResult:
    """Everything a run measured, at the full control rate; the report is built from it."""

    setup: RunSetup
    adaptive: bool
    t_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    estimates: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))  # (cycles, r)
    error_rad: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))  # (cycles, n)
    position_rad: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))  # measured (encoder)
    torque_Nm: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))  # sent in RPDO1
    true_parameters: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))  # (cycles, r)
    cycles_done: int = 0
    bringup_cycles: int = 0
    resets: int = 0
    wall_s: float = 0.0
    status: str = "completed"
    mass_matrix_not_pd: bool = False
    error: str | None = None
    bus_frames: dict[str, int] = field(default_factory=dict)
    bus_frame_lengths: dict[tuple[str, int], int] = field(default_factory=dict)
    rx_errors: dict[str, int] = field(default_factory=dict)
    bus_time_s: float = 0.0
    trajectory_start_bus_s: float = 0.0
    drive_states: list[str] = field(default_factory=list)
    plant_events: list[dict] = field(default_factory=list)


class TraceWriter:
    """``trace.csv``, streamed: estimates and position errors, then measured positions, the
    torques sent, and the true parameters; every ``every``-th cycle. Shortest-repr floats, so a
    value read back is the value computed, bit for bit."""

    def __init__(self, path: Path, names: tuple[str, ...], n_joints: int, every: int) -> None:
        j = range(1, n_joints + 1)
        header = ["t_s", *names, *(f"e{i}" for i in j), *(f"q{i}" for i in j), *(f"tau{i}" for i in j),
                  *(f"true_{p}" for p in names)]
        self.file: TextIO = open(path, "w", newline="")
        self.file.write(",".join(header) + "\n")
        self.every = every

    def write(self, k: int, row: tuple[float, ...]) -> None:
        if k % self.every == 0:
            self.file.write(",".join(map(repr, row)) + "\n")

    def close(self) -> None:
        self.file.close()


def trace_every(scenario: Mapping[str, Any]) -> int:
    """Cycles between trace rows for ``output.trace_rate_hz`` (never less than one row a cycle)."""
    return max(1, int(scenario["timing"]["rate_hz"] // scenario["output"]["trace_rate_hz"]))


class Progress:
    """One updating line on a terminal; a line per 10 % otherwise."""

    def __init__(self, total_s: float, stream: TextIO | None, label: str) -> None:
        self.total_s = total_s
        self.stream = stream
        self.label = label
        self.tty = bool(stream and stream.isatty())
        self.t0 = time.perf_counter()
        self.last_wall = 0.0
        self.last_decile = -1

    def update(self, sim_s: float) -> None:
        if self.stream is None:
            return
        wall = time.perf_counter() - self.t0
        frac = min(1.0, sim_s / self.total_s)
        if self.tty:
            if wall - self.last_wall < 0.2 and frac < 1.0:
                return
            self.last_wall = wall
            speed = sim_s / wall if wall > 0 else 0.0
            self.stream.write(f"\r{self.label}: {sim_s:7.2f} / {self.total_s:.2f} s simulated  {frac:4.0%}  "
                              f"{speed:5.1f}x real time ")
            self.stream.flush()
        else:
            decile = int(frac * 10)
            if decile > self.last_decile:
                self.last_decile = decile
                self.stream.write(f"{self.label}: {frac:4.0%} ({sim_s:.2f} / {self.total_s:.2f} s simulated)\n")
                self.stream.flush()

    def done(self) -> None:
        if self.stream is not None and self.tty:
            self.stream.write("\n")
            self.stream.flush()


def run_lockstep(
    scenario: Mapping[str, Any],
    out_dir: Path | None = None,
    *,
    adaptive: bool | None = None,
    progress: TextIO | None = None,
    label: str = "lockstep",
    on_cycle: Callable[[int], None] | None = None,
) -> RunResult:
    """Run one scenario in lockstep; ``out_dir`` gets ``trace.csv`` and ``bus.log``.

    The outputs are closed (flushed) whatever ends the run, including KeyboardInterrupt; the
    result is then marked ``interrupted`` and re-raised by the caller's choice (see cli).
    """
    setup = build(scenario)
    s = setup.scenario
    period = setup.period_s
    n_cycles = setup.cycles
    names = setup.names
    n = setup.model.n_joints
    r = len(names)
    ctl = setup.controller(adaptive)
    sim = setup.simulator()
    result = RunResult(setup=setup, adaptive=ctl.adaptation.enabled)
    est = err = pos = tau_log = true_log = array("d")

    channel_name = s["bus"]["channel"]
    virtual_channel = f"canarm-lockstep-{next(_channel_ids)}"
    ctrl_bus = can.Bus(interface="virtual", channel=virtual_channel, preserve_timestamps=True)
    sim_bus = can.Bus(interface="virtual", channel=virtual_channel, preserve_timestamps=True)
    log = trace = None
    prog = Progress(n_cycles * period, progress, label)
    t_wall0 = time.perf_counter()
    master = CanMaster(ctrl_bus, s["bus"]["nodes"], setup.scaling, s["drive"]["max_torque_Nm"],
                       channel_name=channel_name)
    node = SimBusNode(sim_bus, sim, channel_name)
    c = 0  # bus cycle (SYNC count), bring-up included
    try:
        if out_dir is not None:
            log = master.listener = can.CanutilsLogWriter(out_dir / "bus.log", channel=channel_name)
            trace = TraceWriter(out_dir / "trace.csv", names, n, trace_every(s))
        to_nm = setup.scaling.permille_to_torque
        zeros = [0.0] * n
        enable_words = [ControlCommand.ENABLE_OPERATION] * n
        # Full-rate records in flat C arrays: an extend is ~10x cheaper than a numpy row write.
        est, err, pos, tau_log, true_log = (array("d") for _ in range(5))
        plant_params = sim.plant.parameters
        k = -1  # trajectory cycle; -1 while the drives are brought up
        while k < n_cycles:
            t_bus = c * period
            master.send_sync(t_bus)
            node.poll_until_sync()
            master.poll()
            if k < 0:
                if master.all_enabled:  # this feedback is the trajectory's t = 0
                    k = 0
                    result.bringup_cycles = c
                    result.trajectory_start_bus_s = t_bus
                elif c >= MAX_BRINGUP_CYCLES:
                    states = ", ".join(f"node {nd}: {st.value if st else 'no statusword'}"
                                       for nd, st in zip(master.nodes, master.states))
                    raise RunError(f"drives did not reach Operation enabled within {MAX_BRINGUP_CYCLES} cycles ({states})")
                else:
                    master.write(zeros, master.enable_controlwords(), t_bus)
                    c += 1
                    continue
            if not master.all_fresh:
                missing = [nd for nd, f in zip(master.nodes, master.fresh) if not f]
                raise RunError(f"cycle {k}: no TPDO1 from node(s) {missing} after SYNC (lockstep never loses frames)")
            state = master.read()
            t_s = k * period
            out = ctl.update(t_s, period, state)
            raws = master.write(out.effort, enable_words, t_bus)
            sent = [to_nm(x) for x in raws]
            est.extend(out.estimates)
            err.extend(out.error)
            pos.extend(state.position)
            tau_log.extend(sent)
            true_log.extend(plant_params)
            result.cycles_done = k + 1
            if trace is not None:
                trace.write(k, (t_s, *out.estimates, *out.error, *state.position, *sent, *plant_params))
            if on_cycle is not None:
                on_cycle(k)
            if k % 500 == 0:
                prog.update(t_s)
            k += 1
            c += 1
        # One more SYNC so the drives apply the last command and report it (the log then
        # ends with the state the last torque produced, as a real bus would show).
        master.send_sync(c * period)
        node.poll()
        master.poll()
        prog.update(n_cycles * period)
    except NotPositiveDefiniteError as exc:
        result.status = "failed"
        result.mass_matrix_not_pd = True
        result.error = f"M^ not positive definite at cycle {result.cycles_done}: {exc}"
    except RunError as exc:
        result.status = "failed"
        result.error = str(exc)
    except KeyboardInterrupt:
        result.status = "interrupted"
        result.error = f"interrupted at cycle {result.cycles_done} of {n_cycles}"
    finally:
        prog.done()
        result.wall_s = time.perf_counter() - t_wall0
        if trace is not None:
            trace.close()
        if log is not None:
            log.stop()
        ctrl_bus.shutdown()
        sim_bus.shutdown()
    k = result.cycles_done
    result.t_s = np.arange(k) * period
    result.estimates = np.frombuffer(est, dtype=float)[: k * r].reshape(k, r).copy()
    result.error_rad = np.frombuffer(err, dtype=float)[: k * n].reshape(k, n).copy()
    result.position_rad = np.frombuffer(pos, dtype=float)[: k * n].reshape(k, n).copy()
    result.torque_Nm = np.frombuffer(tau_log, dtype=float)[: k * n].reshape(k, n).copy()
    result.true_parameters = np.frombuffer(true_log, dtype=float)[: k * r].reshape(k, r).copy()
    result.resets = ctl.resets
    result.bus_frames = master.frame_counts()
    result.bus_frame_lengths = dict(master.tx + master.rx)
    result.rx_errors = {"controller": dict(master.rx_errors), "drives": sim.rx_errors}
    result.bus_time_s = result.bus_frames.get("SYNC", 0) * period
    result.drive_states = [st.value for st in sim.states]
    result.plant_events = sim.applied_events
    return result
