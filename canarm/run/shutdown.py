"""Safe shutdown (end of run, a stop, Ctrl-C / SIGTERM): the last torque ramped to zero over
``shutdown_ramp_s``, then Shutdown (the drives apply it at the next SYNC), then NMT stop once
they have left Operation enabled."""

from __future__ import annotations

from typing import Callable

from controller.node import CanMaster
from protocol.cia402 import ControlCommand, PowerState
from protocol.nmt import NmtCommand

EventFn = Callable[[float, "int | None", str, str], None]


class Shutdown:
    def __init__(self, master: CanMaster, ramp_cycles: int, event: EventFn) -> None:
        self.master = master
        self.ramp_cycles = ramp_cycles
        self.event = event
        self.i = 0
        n = len(master.nodes)
        self._zeros = [0.0] * n
        self._shutdown_words = [ControlCommand.SHUTDOWN] * n

    def step(self, t_bus: float, last_torque: list[float], started: bool, reason: str | None) -> bool:
        """One cycle of the shutdown; True once NMT stop has been sent.  ``started``: the
        trajectory ran (so there is a torque to ramp down)."""
        m = self.master
        i = self.i = self.i + 1
        n = self.ramp_cycles
        enabled = [st is PowerState.OPERATION_ENABLED for st in m.states]
        if i <= n and any(enabled) and started:
            scale = (n - i) / n
            m.write([t * scale for t in last_torque],
                    [ControlCommand.ENABLE_OPERATION if e else ControlCommand.SHUTDOWN for e in enabled], t_bus)
            return False
        if any(enabled) and i <= n + 3:  # Shutdown acts at the next SYNC; allow it a few cycles
            m.write(self._zeros, self._shutdown_words, t_bus)
            if i == n + 1 or not started:
                self.event(t_bus, None, "drives_disabled", "Shutdown controlword with zero torque")
            return False
        m.send_nmt(NmtCommand.STOP, t_bus)
        self.event(t_bus, None, "nmt_stop", reason or "end of run")
        return True
