"""The drive's CiA 402 power state machine, as a transition table.

The table lists the device-control transitions of CiA 402 (IEC 61800-7-201, figure "state
machine"), numbered as the profile numbers them, plus the 3 + 4 shortcut from Ready to switch
on; a (state, command) pair not in the table
leaves the state unchanged, as a drive ignores a command that is not allowed in its state.
Fault reset acts on the rising edge of controlword bit 7 only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable, Final

from protocol.cia402 import CW_FAULT_RESET, Command, PowerState, decode_command, statusword_for

S = PowerState
C = Command

#: (state, command) -> (next state, CiA 402 transition number)
TRANSITIONS: Final[dict[tuple[PowerState, Command], tuple[PowerState, int]]] = {
    (S.SWITCH_ON_DISABLED, C.SHUTDOWN): (S.READY_TO_SWITCH_ON, 2),
    (S.READY_TO_SWITCH_ON, C.SWITCH_ON): (S.SWITCHED_ON, 3),
    # "Enable operation" in Ready to switch on: transitions 3 and 4 in one go, as CiA 402
    # drives do it (the state passes through Switched on); reported as 4, the last one taken
    (S.READY_TO_SWITCH_ON, C.ENABLE_OPERATION): (S.OPERATION_ENABLED, 4),
    (S.SWITCHED_ON, C.ENABLE_OPERATION): (S.OPERATION_ENABLED, 4),
    (S.OPERATION_ENABLED, C.DISABLE_OPERATION): (S.SWITCHED_ON, 5),
    (S.SWITCHED_ON, C.SHUTDOWN): (S.READY_TO_SWITCH_ON, 6),
    (S.READY_TO_SWITCH_ON, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, 7),
    (S.READY_TO_SWITCH_ON, C.QUICK_STOP): (S.SWITCH_ON_DISABLED, 7),
    (S.OPERATION_ENABLED, C.SHUTDOWN): (S.READY_TO_SWITCH_ON, 8),
    (S.OPERATION_ENABLED, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, 9),
    (S.SWITCHED_ON, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, 10),
    (S.SWITCHED_ON, C.QUICK_STOP): (S.SWITCH_ON_DISABLED, 10),
    (S.OPERATION_ENABLED, C.QUICK_STOP): (S.QUICK_STOP_ACTIVE, 11),
    (S.QUICK_STOP_ACTIVE, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, 12),
    (S.FAULT, C.FAULT_RESET): (S.SWITCH_ON_DISABLED, 15),
}

#: The controlword bits that decide the command (bit 7 and the low nibble).
_COMMAND_BITS: Final = 0x008F


@lru_cache(maxsize=None)
def _step(state: PowerState, word: int) -> tuple[Command, tuple[PowerState, int] | None]:
    """The command a word means in a state, and the transition it takes (a table lookup,
    memoized: a drive applies the same word every cycle)."""
    cmd = decode_command(word, state)
    return cmd, TRANSITIONS.get((state, cmd))


@dataclass
class PowerStateMachine:
    """One drive's state; `command` applies a controlword, `fault` the drive's own faults."""

    state: PowerState = PowerState.SWITCH_ON_DISABLED  # transitions 0-1 happen at power-up
    _last_controlword: int = field(default=0, repr=False)
    #: called after transition 15 (fault reset): the drive clears its error (EMCY 0x0000)
    on_fault_reset: Callable[[], None] | None = field(default=None, repr=False, compare=False)

    def command(self, controlword: int) -> int | None:
        """Apply a received controlword; returns the transition number taken, if any."""
        rising_reset = bool(controlword & CW_FAULT_RESET) and not self._last_controlword & CW_FAULT_RESET
        self._last_controlword = controlword
        cmd, step = _step(self.state, controlword & _COMMAND_BITS)
        if cmd is Command.FAULT_RESET and not rising_reset:
            return None
        if step is None:
            return None
        self.state = step[0]
        if step[1] == 15 and self.on_fault_reset is not None:
            self.on_fault_reset()
        return step[1]

    def fault(self) -> None:
        """Transition 13 then 14: the fault reaction (torque off) completes at once."""
        self.state = PowerState.FAULT

    @property
    def torque_enabled(self) -> bool:
        """Torque only in Operation enabled; quick stop and fault reactions are "torque off"
        (the configurable ramp reactions belong to the drive-safety work)."""
        return self.state is PowerState.OPERATION_ENABLED

    @property
    def statusword(self) -> int:
        return _STATUSWORD[self.state]


#: The statusword a drive reports in each state (bit 12: the cyclic target torque is followed).
_STATUSWORD: Final = {st: statusword_for(st, follows_command=st is PowerState.OPERATION_ENABLED) for st in PowerState}
