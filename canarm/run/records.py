"""What a run keeps: full-rate records in flat arrays, ``trace.csv`` streamed, and the
`RunResult` the report is built from."""

from __future__ import annotations

from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence, TextIO

import numpy as np

from ..scenario.schema import Output, Timing
from .setup import RunSetup


class RunError(RuntimeError):
    """A run that could not complete."""


class BringupError(RunError):
    """A drive that does not answer during bring-up: the user's set-up, reported as exit 2."""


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
    #: per cycle and joint: 0, or which limit clamped the torque (controller.node CLAMP_*)
    clamped: np.ndarray = field(default_factory=lambda: np.empty((0, 0), dtype=np.int8))
    true_parameters: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))  # (cycles, r)
    cycles_done: int = 0
    bringup_cycles: int = 0
    syncless_cycles: int = 0  # bus cycles before the first SYNC (boot-up and commissioning)
    commissioning_s: dict = field(default_factory=dict)  # node -> bus seconds its commissioning took
    drive_scaling: dict = field(default_factory=dict)  # node -> the scaling the master read from the drive
    drives_found: dict = field(default_factory=dict)  # node -> how bring-up found it (bringup.Discovery)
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
    events: list[dict] = field(default_factory=list)  # faults and reactions, in time order
    lost_frames: int = 0  # frames sent that never reached the bus (fault injection)
    projections: int = 0  # consistency projections of adapted bodies (n-joint law)
    inconsistent_cycles: int = 0  # cycles that ended with an adapted body inconsistent (must be 0)
    #: several buses: per bus {channel, nodes, frames, frame_lengths, seconds}
    buses: list[dict] = field(default_factory=list)
    #: per joint, what the master knew of its torque limit at the end (report `saturation`)
    limits: list[dict] = field(default_factory=list)
    frozen_updates: int = 0  # updates skipped by controller.saturation = freeze
    #: node -> what its commissioning found and wrote (also when bring-up stopped after it)
    commissioned: dict = field(default_factory=dict)
    limit_warnings: list[str] = field(default_factory=list)  # the master's limit above a drive's 0x6072
    feasibility: dict = field(default_factory=dict)  # the torque the trajectory needs, per joint (feasibility)


class TraceWriter:
    """``trace.csv``, streamed: estimates and position errors, then measured positions, the
    torques sent, the true parameters, and per joint the limit that clamped its torque (``sat<j>``:
    0 none, 1 the master's own, 2 the drive's 0x6072); every ``every``-th cycle. Shortest-repr
    floats, so a value read back is the value computed, bit for bit."""

    def __init__(self, path: Path, names: tuple[str, ...], n_joints: int, every: int) -> None:
        j = range(1, n_joints + 1)
        header = ["t_s", *names, *(f"e{i}" for i in j), *(f"q{i}" for i in j), *(f"tau{i}" for i in j),
                  *(f"true_{p}" for p in names), *(f"sat{i}" for i in j)]
        self.file: TextIO = open(path, "w", newline="")
        self.file.write(",".join(header) + "\n")
        self.every = every

    def write(self, k: int, row: tuple[float, ...]) -> None:
        if k % self.every == 0:
            # float(): a numpy float's repr is "np.float64(...)"; float's is the shortest round trip
            self.file.write(",".join(map(repr, map(float, row))) + "\n")

    def close(self) -> None:
        self.file.close()


def trace_every(timing: Timing, output: Output) -> int:
    """Cycles between trace rows for ``output.trace_rate_hz`` (never less than one row a cycle)."""
    return max(1, int(timing.rate_hz // output.trace_rate_hz))


class Records:
    """One row per trajectory cycle, ``(t, estimates, errors, positions, torques, true
    parameters, clamp codes)`` appended to one flat C array (one ``extend`` a cycle: several times cheaper
    than a numpy row write, and than one array per quantity); `into` cuts it into the result's
    (cycles, width) arrays at the end.  The trace gets the same row every ``every``-th cycle."""

    def __init__(self, trace: TraceWriter | None) -> None:
        self.trace = trace
        self.flat = array("d")
        self.rows = 0

    def append(self, k: int, t_s: float, estimates: Sequence[float], error: Sequence[float],
               position: Sequence[float], torque: Sequence[float], true: Sequence[float],
               clamped: Sequence[int]) -> None:
        row = (t_s, *estimates, *error, *position, *torque, *true, *clamped)
        self.flat.extend(row)
        self.rows += 1
        trace = self.trace
        if trace is not None and k % trace.every == 0:
            trace.write(k, row)

    def close(self) -> None:
        if self.trace is not None:
            self.trace.close()

    def into(self, r: RunResult, n_joints: int, n_parameters: int) -> None:
        k, n, p = self.rows, n_joints, n_parameters
        width = 1 + 2 * p + 4 * n
        table = np.frombuffer(self.flat, dtype=float)[: k * width].reshape(k, width)
        cols = np.cumsum([0, 1, p, n, n, n, p, n])
        _, est, err, pos, tau, true, clamped = (table[:, a:b].copy() for a, b in zip(cols[:-1], cols[1:]))
        r.t_s = table[:, 0].copy()
        r.estimates, r.error_rad, r.position_rad, r.torque_Nm, r.true_parameters = est, err, pos, tau, true
        r.clamped = clamped.astype(np.int8)
