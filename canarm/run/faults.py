"""Fault injection: a python-can bus wrapper that does to a node's outgoing frames what a bad
bus does to them.

Each side of a run (the controller, the drives) sends through its own `FaultInjector`, which
applies the scenario's ``faults:`` to the frames that side sends: drop, delay, duplicate,
reorder, corrupt (bit flips), wrong length, error frames, bus-off (the node's transmitter
silent for an interval, error frames on the bus) and a cut link (both sides silent).  One
kind is not about frames: ``reset``, a drive that resets itself at ``t_start_s`` (a watchdog
reset, a brown-out).  The drives' runner asks `FaultInjector.resets_due` each cycle and puts
those drives through the reset-node path of their firmware: nothing of it is on the bus but
the drive's boot-up message, as on a real one.  Random
choices come from a generator seeded by the scenario seed, the side and the fault's index, so
a run is as deterministic with faults as without.  Every injected event is appended to
``events`` as ``{t_s, source: "injector", node, kind, detail}``.

A fault, as written in a scenario::

    - kind: drop            # drop | delay | duplicate | reorder | corrupt | wrong_length |
                            # error_frame | bus_off | cut | reset
      frames: [TPDO1]       # frame kinds (SYNC RPDO1 TPDO1 TPDO2 NMT HEARTBEAT EMCY SDO), default all
      nodes: [2]            # node ids (SYNC and NMT have none), default all
      from: drive           # whose frames: controller | drive | both (default)
      probability: 0.01     # per matching frame (default 1)
      t_start_s: 0.0        # bus time window (seconds since the first SYNC), default the whole run
      t_end_s: null
      count: null           # at most this many injections
      delay_s: 0.002        # delay: how long a frame is held
      bits: 1               # corrupt: how many bits to flip
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import Callable, Sequence

import can

from protocol.dispatch import classify
from protocol.errors import ProtocolError
from protocol.frames import Function
from protocol.message import Frame
from protocol.nmt import Nmt, NmtCommand, encode_nmt

from ..scenario import schema  # a fault's keys, kinds and defaults: schema.Fault


def frame_kind(arbitration_id: int) -> tuple[str, int | None]:
    """Our protocol's name for a COB-ID, and its node (None for SYNC and NMT).  ``SDO`` is
    both directions of node n's default channel (0x580 + n answers, 0x600 + n requests)."""
    if 0x580 < arbitration_id < 0x600 or 0x600 < arbitration_id < 0x680:
        return "SDO", arbitration_id & 0x7F
    try:
        function, node = classify(arbitration_id)
    except ProtocolError:
        return "other", None
    if function is Function.SYNC:
        return ("SYNC", None) if node == 0 else ("EMCY", node)
    return function.name, (node or None)


@dataclass
class Fault:
    kind: str
    frames: frozenset[str] | None
    nodes: frozenset[int] | None
    side: str
    probability: float
    t_start_s: float
    t_end_s: float | None
    count: int | None
    delay_s: float
    bits: int
    injected: int = 0

    @classmethod
    def from_scenario(cls, f: schema.Fault) -> "Fault":
        return cls(
            kind=f.kind,
            frames=frozenset(f.frames) if f.frames is not None else None,
            nodes=frozenset(f.nodes) if f.nodes is not None else None,
            side=f.from_,
            probability=f.probability,
            t_start_s=f.t_start_s,
            t_end_s=f.t_end_s,
            count=f.count,
            delay_s=f.delay_s,
            bits=f.bits,
        )

    def active(self, t_s: float) -> bool:
        return self.t_start_s <= t_s and (self.t_end_s is None or t_s < self.t_end_s) and (
            self.count is None or self.injected < self.count)

    def matches(self, side: str, kind: str, node: int | None) -> bool:
        return (self.side in ("both", side) and (self.frames is None or kind in self.frames)
                and (self.nodes is None or node in self.nodes))


class FaultInjector(can.BusABC):
    """Wraps one side's python-can bus; ``send`` goes through the faults, ``recv`` is the
    wrapped bus's.  ``pump(now)`` releases delayed frames whose time has come (the runner calls
    it every cycle; `send` calls it too)."""

    def __init__(self, bus: can.BusABC, faults: Sequence[schema.Fault], side: str, seed: int,
                 clock: Callable[[], float], events: list[dict]) -> None:
        super().__init__(channel=getattr(bus, "channel_info", "fault-injector"))
        self.bus = bus
        self.side = side
        self.clock = clock
        self.events = events
        self.faults = [Fault.from_scenario(f) for f in faults]
        self._rng = [random.Random(f"canarm-faults/{seed}/{side}/{i}") for i in range(len(self.faults))]
        self._delayed: list[tuple[float, int, can.Message]] = []
        self._held: can.Message | None = None  # a frame waiting to be overtaken (reorder)
        self._seq = 0
        self._silent_until = -math.inf
        self.lost_frames = 0  # frames this side sent that never reached the bus

    @property
    def channel_info(self) -> str:  # type: ignore[override]
        return f"fault-injector({self.bus.channel_info})"

    def _event(self, t_s: float, node: int | None, kind: str, detail: str) -> None:
        self.events.append({"t_s": t_s, "source": "injector", "node": node, "kind": kind, "detail": detail})

    def _error_frame(self, t_s: float) -> None:
        self.bus.send(can.Message(is_error_frame=True, arbitration_id=0, is_extended_id=False, timestamp=t_s,
                                  channel=getattr(self, "_last_channel", None)))

    def pump(self, now_s: float) -> None:
        if self._held is not None and now_s > self._held.timestamp:
            held, self._held = self._held, None
            self.bus.send(held)
        if self._delayed:
            due = [d for d in self._delayed if d[0] <= now_s]
            if due:
                self._delayed = [d for d in self._delayed if d[0] > now_s]
                for _, _, msg in sorted(due, key=lambda d: (d[0], d[1])):
                    # a copy: the sender's frame is as it was sent (its log may hold it still)
                    late = Frame.__copy__(msg)
                    late.timestamp = max(msg.timestamp, now_s)
                    self.bus.send(late)

    def resets_due(self, now_s: float | None = None) -> list[int]:
        """The drives whose ``reset`` fault is due (each fault once), on the drives' side."""
        if self.side != "drive":
            return []
        now = self.clock() if now_s is None else now_s
        out: list[int] = []
        for f in self.faults:
            if f.kind == "reset" and f.injected == 0 and f.t_start_s <= now + 1e-12:
                f.injected = 1
                for node in sorted(f.nodes or ()):
                    out.append(node)
                    self._event(now, node, "reset", f"node {node} resets itself (a watchdog reset, a brown-out): "
                                "reset node, boot-up")
        return out

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        now = self.clock()
        self.pump(now)
        self._last_channel = msg.channel
        kind, node = frame_kind(msg.arbitration_id)
        label = f"{kind}{f' of node {node}' if node else ''} (0x{msg.arbitration_id:03X})"
        if now < self._silent_until:
            self.lost_frames += 1
            self._event(now, node, "suppressed", f"{label}: link cut / bus-off")
            return
        duplicate = False
        for f, rng in zip(self.faults, self._rng):
            if f.kind == "reset" or not (f.active(now) and f.matches(self.side, kind, node)):
                continue
            if f.kind in ("cut", "bus_off"):
                end = f.t_end_s if f.t_end_s is not None else math.inf
                f.injected += 1
                self._silent_until = end
                self._event(now, None, f.kind, f"{self.side} transmitter silent until t = {end:g} s")
                if f.kind == "bus_off":
                    self._error_frame(now)
                self.lost_frames += 1
                self._event(now, node, "suppressed", f"{label}: link cut / bus-off")
                return
            if f.probability < 1.0 and rng.random() >= f.probability:
                continue
            f.injected += 1
            if f.kind == "drop":
                self.lost_frames += 1
                self._event(now, node, "drop", label)
                return
            if f.kind == "delay":
                self._seq += 1
                self._delayed.append((now + f.delay_s, self._seq, msg))
                self._event(now, node, "delay", f"{label} held {f.delay_s * 1e3:g} ms")
                return
            if f.kind == "reorder":
                if self._held is None:
                    self._held = msg
                    self._event(now, node, "reorder", f"{label} overtaken by the next frame")
                    return
            elif f.kind == "duplicate":
                duplicate = True
                self._event(now, node, "duplicate", label)
            elif f.kind == "corrupt" and msg.dlc:
                data = bytearray(msg.data)
                flipped = []
                for _ in range(f.bits):
                    bit = rng.randrange(8 * len(data))
                    data[bit // 8] ^= 1 << (bit % 8)
                    flipped.append(f"byte {bit // 8} bit {bit % 8}")
                msg = _with_data(msg, bytes(data))
                self._event(now, node, "corrupt", f"{label}: flipped {', '.join(flipped)}")
            elif f.kind == "wrong_length":
                n0 = len(msg.data)
                shorter = n0 == 8 or (n0 > 0 and rng.random() < 0.5)
                msg = _with_data(msg, bytes(msg.data[:-1]) if shorter else bytes(msg.data) + b"\x00")
                self._event(now, node, "wrong_length", f"{label}: {len(msg.data)} data bytes instead of {n0}")
            elif f.kind == "error_frame":
                self._error_frame(now)
                self._event(now, node, "error_frame", f"error frame after {label}")
        self.bus.send(msg, timeout)
        if duplicate:
            self.bus.send(_with_data(msg, bytes(msg.data)), timeout)
        if self._held is not None and self._held is not msg:
            held, self._held = self._held, None
            self.bus.send(held, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.bus.recv(timeout), True

    def shutdown(self) -> None:
        """The wrapper only: the wrapped bus belongs to whoever opened it."""
        super().shutdown()


def _with_data(msg: can.Message, data: bytes) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=msg.is_extended_id,
                       timestamp=msg.timestamp, channel=msg.channel, is_rx=msg.is_rx)


#: What a drive that resets itself goes through: its firmware's reset-node path (CiA 301).
def reset_node_frame(node: int) -> bytes:
    return encode_nmt(Nmt(NmtCommand.RESET_NODE, node))


__all__ = ["FaultInjector", "frame_kind", "reset_node_frame"]
