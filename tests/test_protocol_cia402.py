"""CiA 402 device control: controlword commands, statusword states, codes."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocol import (
    MODE_CST,
    Command,
    ControlCommand,
    ErrorCode,
    OperationMode,
    PowerState,
    ProtocolError,
    ValueRangeError,
    decode_command,
    state_from_statusword,
    statusword_for,
)
from protocol import cia402


@pytest.mark.parametrize("word,state,expected", [
    (0x0006, None, Command.SHUTDOWN),
    (0x0007, None, Command.SWITCH_ON),
    (0x0007, PowerState.SWITCHED_ON, Command.SWITCH_ON),
    (0x0007, PowerState.OPERATION_ENABLED, Command.DISABLE_OPERATION),
    (0x0000, None, Command.DISABLE_VOLTAGE),
    (0x0002, None, Command.QUICK_STOP),
    (0x000F, None, Command.ENABLE_OPERATION),
    (0x0080, None, Command.FAULT_RESET),
    # don't-care bits per the table
    (0x000D, None, Command.DISABLE_VOLTAGE),   # xxxx xx0x
    (0x000B, None, Command.QUICK_STOP),        # xxxx x01x
    (0x000E, None, Command.SHUTDOWN),          # xxxx x110
    (0x008F, None, Command.FAULT_RESET),       # bit 7 wins
    (0x010F, None, Command.ENABLE_OPERATION),  # halt / mode bits ignored
    (0xFF7F, None, Command.ENABLE_OPERATION),
])
def test_decode_command(word: int, state: PowerState | None, expected: Command) -> None:
    assert decode_command(word, state) is expected


def test_control_command_values() -> None:
    assert ControlCommand.SHUTDOWN == 0x0006
    assert ControlCommand.SWITCH_ON == 0x0007
    assert ControlCommand.DISABLE_VOLTAGE == 0x0000
    assert ControlCommand.QUICK_STOP == 0x0002
    assert ControlCommand.DISABLE_OPERATION == 0x0007
    assert ControlCommand.DISABLE_OPERATION is ControlCommand.SWITCH_ON  # documented alias
    assert ControlCommand.ENABLE_OPERATION == 0x000F
    assert ControlCommand.FAULT_RESET == 0x0080
    assert (cia402.CW_SWITCH_ON, cia402.CW_ENABLE_VOLTAGE, cia402.CW_QUICK_STOP,
            cia402.CW_ENABLE_OPERATION, cia402.CW_FAULT_RESET) == (1, 2, 4, 8, 0x80)


@pytest.mark.parametrize("command", list(Command))
def test_command_controlword_round_trip(command: Command) -> None:
    state = PowerState.OPERATION_ENABLED if command is Command.DISABLE_OPERATION else None
    assert decode_command(command.controlword, state) is command


def test_decode_command_is_total_on_u16() -> None:
    for word in range(0x10000):
        assert isinstance(decode_command(word), Command)
    for bad in (-1, 0x10000):
        with pytest.raises(ValueRangeError):
            decode_command(bad)


@pytest.mark.parametrize("state", list(PowerState))
def test_statusword_round_trip(state: PowerState) -> None:
    for voltage in (False, True):
        for remote in (False, True):
            word = statusword_for(state, voltage_enabled=voltage, remote=remote)
            assert state_from_statusword(word) is state
            assert bool(word & cia402.SW_VOLTAGE_ENABLED) is voltage
            assert bool(word & cia402.SW_REMOTE) is remote


@given(st.sampled_from(list(PowerState)), st.booleans(), st.booleans(), st.booleans(),
       st.booleans(), st.booleans())
def test_statusword_flags_never_change_state(state: PowerState, v: bool, r: bool, w: bool,
                                             t: bool, f: bool) -> None:
    word = statusword_for(state, voltage_enabled=v, remote=r, warning=w,
                          target_reached=t, follows_command=f)
    assert 0 <= word <= 0xFFFF
    assert state_from_statusword(word) is state


@pytest.mark.parametrize("word,state", [
    (0x0000, PowerState.NOT_READY_TO_SWITCH_ON),
    (0x0250, PowerState.SWITCH_ON_DISABLED),
    (0x0270, PowerState.SWITCH_ON_DISABLED),
    (0x0231, PowerState.READY_TO_SWITCH_ON),
    (0x0233, PowerState.SWITCHED_ON),
    (0x1637, PowerState.OPERATION_ENABLED),
    (0x0217, PowerState.QUICK_STOP_ACTIVE),
    (0x021F, PowerState.FAULT_REACTION_ACTIVE),
    (0x0218, PowerState.FAULT),
    (0x0238, PowerState.FAULT),
])
def test_typical_statuswords(word: int, state: PowerState) -> None:
    assert state_from_statusword(word) is state


def test_statusword_table_exhaustive() -> None:
    patterns = {
        PowerState.NOT_READY_TO_SWITCH_ON: (0x4F, 0x00),
        PowerState.SWITCH_ON_DISABLED: (0x4F, 0x40),
        PowerState.READY_TO_SWITCH_ON: (0x6F, 0x21),
        PowerState.SWITCHED_ON: (0x6F, 0x23),
        PowerState.OPERATION_ENABLED: (0x6F, 0x27),
        PowerState.QUICK_STOP_ACTIVE: (0x6F, 0x07),
        PowerState.FAULT_REACTION_ACTIVE: (0x4F, 0x0F),
        PowerState.FAULT: (0x4F, 0x08),
    }
    for word in range(0x10000):
        matches = [s for s, (mask, value) in patterns.items() if word & mask == value]
        assert len(matches) <= 1
        if matches:
            assert state_from_statusword(word) is matches[0]
        else:
            with pytest.raises(ProtocolError, match="matches no CiA 402 state"):
                state_from_statusword(word)


def test_mode_and_error_codes() -> None:
    assert MODE_CST == 10 == OperationMode.CYCLIC_SYNC_TORQUE
    assert ErrorCode.NO_ERROR == 0x0000
    assert ErrorCode.GENERIC == 0x1000
    assert ErrorCode.CURRENT == 0x2300
    assert ErrorCode.VOLTAGE == 0x3200
    assert ErrorCode.TEMPERATURE == 0x4200
    assert ErrorCode.COMMUNICATION == 0x8100
    assert ErrorCode.CAN_OVERRUN == 0x8110
    assert ErrorCode.CAN_PASSIVE == 0x8120
    assert ErrorCode.HEARTBEAT == 0x8130
    assert ErrorCode.BUS_OFF_RECOVERED == 0x8140
    assert ErrorCode.PDO_LENGTH == 0x8210
    assert ErrorCode.PDO_LENGTH_EXCEEDED == 0x8220
    assert ErrorCode.SYNC_LENGTH == 0x8240
    assert ErrorCode.RPDO_TIMEOUT == 0x8250
    assert ErrorCode.SYNC_LOST is ErrorCode.COMMUNICATION  # documented alias
    assert ErrorCode.FOLLOWING_ERROR == 0x8611
    assert ErrorCode.POSITION_SENSOR == 0x7305
