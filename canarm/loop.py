"""The controller's side of a run, whatever paces it: bring-up, control cycles, records.

`ControllerLoop` owns the CAN master, the controller and the run's records (full-rate arrays,
``trace.csv``, ``bus.log``).  A schedule drives it: the lockstep runner calls
``sync`` → (drives answer) → ``master.poll`` → ``after_feedback`` in one thread with simulated
time; a real-time runner calls the same methods at wall-clock deadlines.
"""

from __future__ import annotations

import itertools
import time
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, TextIO

import can
import numpy as np

from controller.node import CanMaster
from protocol.cia402 import ControlCommand

from .setup import RunSetup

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


class ControllerLoop:
    """Bring the drives up, then run one control cycle per SYNC for ``setup.cycles`` cycles."""

    def __init__(
        self,
        setup: RunSetup,
        bus: can.BusABC,
        out_dir: Path | None = None,
        *,
        adaptive: bool | None = None,
        channel_name: str | None = None,
        progress: TextIO | None = None,
        label: str = "run",
    ) -> None:
        s = setup.scenario
        self.setup = setup
        self.period_s = setup.period_s
        self.n_cycles = setup.cycles
        self.ctl = setup.controller(adaptive)
        self.master = CanMaster(bus, s["bus"]["nodes"], setup.scaling, s["drive"]["max_torque_Nm"],
                                channel_name=channel_name)
        self.result = RunResult(setup=setup, adaptive=self.ctl.adaptation.enabled)
        self.k = -1  # trajectory cycle; -1 while the drives are brought up
        self.c = 0  # bus cycle (SYNC count), bring-up included
        self.log: can.Listener | None = None
        self.trace: TraceWriter | None = None
        n = setup.model.n_joints
        self._zeros = [0.0] * n
        self._enable_words = [ControlCommand.ENABLE_OPERATION] * n
        # Full-rate records in flat C arrays: an extend is ~10x cheaper than a numpy row write.
        self._est, self._err, self._pos, self._tau, self._true = (array("d") for _ in range(5))
        self._to_nm = setup.scaling.permille_to_torque
        self._events = sorted(s["plant"]["events"], key=lambda e: e["t_s"])
        self._next_event = 0
        self._true_now = list(setup.true_parameters)
        self.progress = Progress(self.n_cycles * self.period_s, progress, label)
        self._t_wall0 = time.perf_counter()
        if out_dir is not None:
            self.log = self.master.listener = can.CanutilsLogWriter(out_dir / "bus.log", channel=channel_name)
            self.trace = TraceWriter(out_dir / "trace.csv", setup.names, n, trace_every(s))

    @property
    def done(self) -> bool:
        return self.k >= self.n_cycles

    def sync(self, t_bus: float) -> None:
        """Start a cycle: SYNC at bus time ``t_bus``."""
        self.master.send_sync(t_bus)

    def _true_parameters(self, t_s: float) -> list[float]:
        """The scenario's true arm at trajectory time t_s (its events applied in order)."""
        ev = self._events
        while self._next_event < len(ev) and ev[self._next_event]["t_s"] <= t_s + 1e-12:
            e = ev[self._next_event]
            self._true_now[self.setup.names.index(e["parameter"])] = e["value"]
            self._next_event += 1
        return self._true_now

    def after_feedback(self, t_bus: float, measured_period_s: float | None = None) -> None:
        """The feedback of this cycle's SYNC is in: one step of bring-up or of control."""
        m = self.master
        k = self.k
        if k < 0:
            if m.all_enabled:  # this feedback is the trajectory's t = 0
                k = self.k = 0
                self.result.bringup_cycles = self.c
                self.result.trajectory_start_bus_s = t_bus
            elif self.c >= MAX_BRINGUP_CYCLES:
                states = ", ".join(f"node {nd}: {st.value if st else 'no statusword'}"
                                   for nd, st in zip(m.nodes, m.states))
                raise RunError(f"drives did not reach Operation enabled within {MAX_BRINGUP_CYCLES} cycles ({states})")
            else:
                m.write(self._zeros, m.enable_controlwords(), t_bus)
                self.c += 1
                return
        if not m.all_fresh:
            missing = [nd for nd, f in zip(m.nodes, m.fresh) if not f]
            raise RunError(f"cycle {k}: no TPDO1 from node(s) {missing} after SYNC")
        period = self.period_s
        state = m.read()
        t_s = k * period
        out = self.ctl.update(t_s, period if measured_period_s is None else measured_period_s, state)
        raws = m.write(out.effort, self._enable_words, t_bus)
        to_nm = self._to_nm
        sent = [to_nm(x) for x in raws]
        true = self._true_parameters(t_s)
        self._est.extend(out.estimates)
        self._err.extend(out.error)
        self._pos.extend(state.position)
        self._tau.extend(sent)
        self._true.extend(true)
        self.result.cycles_done = k + 1
        if self.trace is not None:
            self.trace.write(k, (t_s, *out.estimates, *out.error, *state.position, *sent, *true))
        if k % 500 == 0:
            self.progress.update(t_s)
        self.k = k + 1
        self.c += 1

    def fail(self, status: str, message: str) -> None:
        self.result.status = status
        self.result.error = message

    def close(self) -> RunResult:
        """Flush and close the outputs, and turn the records into the result's arrays."""
        self.progress.update(self.result.cycles_done * self.period_s)
        self.progress.done()
        r = self.result
        r.wall_s = time.perf_counter() - self._t_wall0
        if self.trace is not None:
            self.trace.close()
        if self.log is not None:
            self.log.stop()
        k = r.cycles_done
        n = self.setup.model.n_joints
        p = len(self.setup.names)

        def rows(a: array, width: int) -> np.ndarray:
            return np.frombuffer(a, dtype=float)[: k * width].reshape(k, width).copy()

        r.t_s = np.arange(k) * self.period_s
        r.estimates, r.true_parameters = rows(self._est, p), rows(self._true, p)
        r.error_rad, r.position_rad, r.torque_Nm = rows(self._err, n), rows(self._pos, n), rows(self._tau, n)
        r.resets = self.ctl.resets
        r.bus_frames = self.master.frame_counts()
        r.bus_frame_lengths = dict(self.master.tx + self.master.rx)
        r.bus_time_s = r.bus_frames.get("SYNC", 0) * self.period_s
        r.rx_errors = {"controller": dict(self.master.rx_errors)}
        return r
