"""CiA 402 (IEC 61800-7-201) device-control constants and CiA 301 EMCY codes.

The controlword (0x6040) carries a *command*; the statusword (0x6041) reports a
*power state*.  Both are decoded here with the standard masks so the
controller and the simulated drive agree on one state machine table.
"""

from __future__ import annotations

from enum import Enum, IntEnum
from typing import Final

from .errors import ValueRangeError

__all__ = [
    "ControlCommand",
    "Command",
    "decode_command",
    "CW_SWITCH_ON",
    "CW_ENABLE_VOLTAGE",
    "CW_QUICK_STOP",
    "CW_ENABLE_OPERATION",
    "CW_FAULT_RESET",
    "CW_HALT",
    "PowerState",
    "statusword_for",
    "state_from_statusword",
    "SW_READY_TO_SWITCH_ON",
    "SW_SWITCHED_ON",
    "SW_OPERATION_ENABLED",
    "SW_FAULT",
    "SW_VOLTAGE_ENABLED",
    "SW_QUICK_STOP",
    "SW_SWITCH_ON_DISABLED",
    "SW_WARNING",
    "SW_REMOTE",
    "SW_TARGET_REACHED",
    "SW_INTERNAL_LIMIT_ACTIVE",
    "SW_DRIVE_FOLLOWS_COMMAND",
    "OperationMode",
    "MODE_CST",
    "ErrorCode",
]

# --------------------------------------------------------------------------
# Controlword 0x6040
# --------------------------------------------------------------------------

CW_SWITCH_ON: Final = 1 << 0
CW_ENABLE_VOLTAGE: Final = 1 << 1
CW_QUICK_STOP: Final = 1 << 2  # active LOW: 0 requests a quick stop
CW_ENABLE_OPERATION: Final = 1 << 3
CW_FAULT_RESET: Final = 1 << 7  # acts on the 0 -> 1 edge (drive's business)
CW_HALT: Final = 1 << 8


class ControlCommand(IntEnum):
    """Controlword values a master writes for each device-control command.

    SWITCH_ON and DISABLE_OPERATION are the same word (0x0007); as an IntEnum
    DISABLE_OPERATION is therefore an *alias* of SWITCH_ON (same member).  It
    is the right value to send either way; to tell the two apart when decoding
    use :func:`decode_command` with the drive's current state.
    """

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007
    DISABLE_OPERATION = 0x0007  # alias of SWITCH_ON, see class docstring
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080


class Command(Enum):
    """A decoded device-control command; unlike ControlCommand, no aliases."""

    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    DISABLE_OPERATION = "disable operation"
    ENABLE_OPERATION = "enable operation"
    FAULT_RESET = "fault reset"

    # Members are singletons and compare by identity, so the identity hash is right; Enum's own
    # hashes the name in Python code, and the drives look commands and states up every cycle.
    __hash__ = object.__hash__

    @property
    def controlword(self) -> int:
        """The canonical controlword that issues this command."""
        return _CONTROLWORD_OF[self]


_CONTROLWORD_OF: Final[dict[Command, int]] = {
    Command.SHUTDOWN: ControlCommand.SHUTDOWN,
    Command.SWITCH_ON: ControlCommand.SWITCH_ON,
    Command.DISABLE_VOLTAGE: ControlCommand.DISABLE_VOLTAGE,
    Command.QUICK_STOP: ControlCommand.QUICK_STOP,
    Command.DISABLE_OPERATION: ControlCommand.DISABLE_OPERATION,
    Command.ENABLE_OPERATION: ControlCommand.ENABLE_OPERATION,
    Command.FAULT_RESET: ControlCommand.FAULT_RESET,
}


def _command_for_nibble(low: int) -> Command:
    # CiA 402 device-control table, bit 7 already known to be 0:
    #   disable voltage  xxxx xx0x   quick stop       xxxx x01x
    #   shutdown         xxxx x110   switch on        xxxx 0111
    #   enable operation xxxx 1111   (disable operation = xxxx 0111)
    if not low & CW_ENABLE_VOLTAGE:
        return Command.DISABLE_VOLTAGE
    if not low & CW_QUICK_STOP:
        return Command.QUICK_STOP
    if not low & CW_SWITCH_ON:
        return Command.SHUTDOWN
    if not low & CW_ENABLE_OPERATION:
        return Command.SWITCH_ON
    return Command.ENABLE_OPERATION


# The low nibble fully determines the command once bit 7 is clear: 16 entries.
_COMMAND_BY_NIBBLE: Final = tuple(_command_for_nibble(n) for n in range(16))


def decode_command(controlword: int, state: PowerState | None = None) -> Command:
    """Decode a controlword per the CiA 402 device-control table.

    Every u16 maps to exactly one command (bits 4..6 and 8..15 are mode/vendor
    specific and ignored).  ``xxxx 0111`` means SWITCH_ON, except in
    OPERATION_ENABLED where the same word is DISABLE_OPERATION; pass the
    drive's current ``state`` to get that distinction.  FAULT_RESET is
    reported whenever bit 7 is set; edge detection is the drive's job.
    """
    if not 0 <= controlword <= 0xFFFF:
        raise ValueRangeError(f"controlword {controlword} outside u16 [0, 65535]")
    if controlword & CW_FAULT_RESET:
        return Command.FAULT_RESET
    command = _COMMAND_BY_NIBBLE[controlword & 0x0F]
    if command is Command.SWITCH_ON and state is PowerState.OPERATION_ENABLED:
        return Command.DISABLE_OPERATION
    return command


# --------------------------------------------------------------------------
# Statusword 0x6041
# --------------------------------------------------------------------------

SW_READY_TO_SWITCH_ON: Final = 1 << 0
SW_SWITCHED_ON: Final = 1 << 1
SW_OPERATION_ENABLED: Final = 1 << 2
SW_FAULT: Final = 1 << 3
SW_VOLTAGE_ENABLED: Final = 1 << 4
SW_QUICK_STOP: Final = 1 << 5  # active LOW: 0 = quick stop active
SW_SWITCH_ON_DISABLED: Final = 1 << 6
SW_WARNING: Final = 1 << 7
SW_REMOTE: Final = 1 << 9
SW_TARGET_REACHED: Final = 1 << 10
SW_INTERNAL_LIMIT_ACTIVE: Final = 1 << 11
# Bit 12 in the cyclic synchronous modes (CSP/CSV/CST): 1 = the drive uses the
# cyclic target value as control-loop input, 0 = target ignored.
SW_DRIVE_FOLLOWS_COMMAND: Final = 1 << 12

_MASK_SHORT: Final = 0x004F  # states whose quick-stop bit 5 is "don't care"
_MASK_LONG: Final = 0x006F


class PowerState(Enum):
    """CiA 402 power drive system states."""

    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"

    __hash__ = object.__hash__  # as Command's: identity, in C


# (mask, value) per state, straight from the CiA 402 statusword table.
_STATE_PATTERN: Final[dict[PowerState, tuple[int, int]]] = {
    PowerState.NOT_READY_TO_SWITCH_ON: (_MASK_SHORT, 0x0000),  # x0xx 0000
    PowerState.SWITCH_ON_DISABLED: (_MASK_SHORT, 0x0040),  # x1xx 0000
    PowerState.READY_TO_SWITCH_ON: (_MASK_LONG, 0x0021),  # x01x 0001
    PowerState.SWITCHED_ON: (_MASK_LONG, 0x0023),  # x01x 0011
    PowerState.OPERATION_ENABLED: (_MASK_LONG, 0x0027),  # x01x 0111
    PowerState.QUICK_STOP_ACTIVE: (_MASK_LONG, 0x0007),  # x00x 0111
    PowerState.FAULT_REACTION_ACTIVE: (_MASK_SHORT, 0x000F),  # x0xx 1111
    PowerState.FAULT: (_MASK_SHORT, 0x0008),  # x0xx 1000
}


def _state_for_bits(bits: int) -> PowerState | None:
    for state, (mask, value) in _STATE_PATTERN.items():
        if bits & mask == value:
            return state
    return None


# The state depends only on bits 0..3, 5, 6: precompute all 128 combinations
# of the low 7 bits (bit 4 is masked out by both masks).
_STATE_BY_LOW7: Final = tuple(_state_for_bits(b) for b in range(128))


def state_from_statusword(statusword: int) -> PowerState:
    """The power state a statusword reports; ValueRangeError if none matches."""
    if not 0 <= statusword <= 0xFFFF:
        raise ValueRangeError(f"statusword {statusword} outside u16 [0, 65535]")
    state = _STATE_BY_LOW7[statusword & 0x7F]
    if state is None:
        raise ValueRangeError(
            f"statusword 0x{statusword:04X} matches no CiA 402 state "
            f"(bits 0..6 = 0b{statusword & 0x7F:07b})"
        )
    return state


def statusword_for(
    state: PowerState,
    *,
    voltage_enabled: bool = True,
    remote: bool = True,
    warning: bool = False,
    target_reached: bool = False,
    follows_command: bool = False,
) -> int:
    """Statusword a drive in ``state`` reports (state bits + optional flags).

    Bit 5 (quick stop, active low) is only set where the table defines it; in
    the four "don't care" states it is left 0.
    """
    word = _STATE_PATTERN[state][1]
    if voltage_enabled:
        word |= SW_VOLTAGE_ENABLED
    if remote:
        word |= SW_REMOTE
    if warning:
        word |= SW_WARNING
    if target_reached:
        word |= SW_TARGET_REACHED
    if follows_command:
        word |= SW_DRIVE_FOLLOWS_COMMAND
    return word


# --------------------------------------------------------------------------
# Modes of operation 0x6060 / display 0x6061
# --------------------------------------------------------------------------


class OperationMode(IntEnum):
    """CiA 402 modes of operation (0x6060/0x6061 values, i8)."""

    NO_MODE = 0
    PROFILE_POSITION = 1
    VELOCITY = 2
    PROFILE_VELOCITY = 3
    PROFILE_TORQUE = 4
    HOMING = 6
    INTERPOLATED_POSITION = 7
    CYCLIC_SYNC_POSITION = 8
    CYCLIC_SYNC_VELOCITY = 9
    CYCLIC_SYNC_TORQUE = 10


MODE_CST: Final = OperationMode.CYCLIC_SYNC_TORQUE  # == 10


# --------------------------------------------------------------------------
# Emergency error codes (EMCY bytes 0..1, also 0x603F)
# --------------------------------------------------------------------------


class ErrorCode(IntEnum):
    """EMCY / 0x603F error codes used by canarm.

    Sources: CiA 301 v4.2 Table 21 "Emergency error codes" (classes 0x0000 ..
    0x8250) and the drive-specific refinements of CiA 402-2 /
    IEC 61800-7-201 Annex (0x2310, 0x3210, 0x4210, 0x7305, 0x8311, 0x8400,
    0x8611, ...).  Unknown codes on the wire are legal (0xFFxx is device
    specific), so decoders keep error codes as raw ints; compare against these.
    """

    # CiA 301 generic classes
    NO_ERROR = 0x0000  # CiA 301: error reset or no error
    GENERIC = 0x1000  # CiA 301: generic error
    CURRENT = 0x2300  # CiA 301: current, device output side
    VOLTAGE = 0x3200  # CiA 301: voltage inside the device
    TEMPERATURE = 0x4200  # CiA 301: device temperature
    HARDWARE = 0x5000  # CiA 301: device hardware
    SOFTWARE = 0x6000  # CiA 301: device software
    # CiA 301 communication (monitoring) codes
    COMMUNICATION = 0x8100  # CiA 301: communication (generic)
    # CiA 301 has no dedicated "SYNC lost" code; CANopenNode reports its SYNC
    # timeout as 0x8100 too.  Alias, so ErrorCode.SYNC_LOST is COMMUNICATION.
    SYNC_LOST = 0x8100
    CAN_OVERRUN = 0x8110  # CiA 301: CAN overrun (objects lost)
    CAN_PASSIVE = 0x8120  # CiA 301: CAN in error passive mode
    HEARTBEAT = 0x8130  # CiA 301: life guard error or heartbeat error
    BUS_OFF_RECOVERED = 0x8140  # CiA 301: recovered from bus off
    CAN_ID_COLLISION = 0x8150  # CiA 301: CAN-ID collision
    PROTOCOL = 0x8200  # CiA 301: protocol error
    PDO_LENGTH = 0x8210  # CiA 301: PDO not processed due to length error
    PDO_LENGTH_EXCEEDED = 0x8220  # CiA 301: PDO length exceeded
    SYNC_LENGTH = 0x8240  # CiA 301: unexpected SYNC data length
    RPDO_TIMEOUT = 0x8250  # CiA 301: RPDO timeout
    # CiA 402 / IEC 61800-7-201 drive codes
    CONTINUOUS_OVER_CURRENT = 0x2310  # CiA 402: output continuous over current
    DC_LINK_OVER_VOLTAGE = 0x3210  # CiA 402
    DC_LINK_UNDER_VOLTAGE = 0x3220  # CiA 402
    DEVICE_OVER_TEMPERATURE = 0x4210  # CiA 402: device temperature too high
    MOTOR_BLOCKED = 0x7121  # CiA 402: motor blocked
    POSITION_SENSOR = 0x7305  # CiA 402: incremental sensor 1 fault
    SPEED_SENSOR = 0x7310  # CiA 402: sensor, speed
    TORQUE_TOO_HIGH = 0x8311  # CiA 402: excess torque
    VELOCITY_CONTROLLER = 0x8400  # CiA 402: velocity speed controller
    POSITION_CONTROLLER = 0x8500  # CiA 402: position controller
    FOLLOWING_ERROR = 0x8611  # CiA 402: positioning controller, following error
    REFERENCE_LIMIT = 0x8612  # CiA 402: positioning controller, reference limit
    SYNC_CONTROLLER = 0x8700  # CiA 402: sync controller
    EXTERNAL = 0x9000  # CiA 301: external error
    DEVICE_SPECIFIC = 0xFF00  # CiA 301: device specific
