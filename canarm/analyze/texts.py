"""CiA 301 / CiA 402 words for what a capture shows: EMCY error codes, NMT states and
commands.  The codes themselves are protocol's (`protocol.cia402.ErrorCode`,
`protocol.nmt.NmtState`, `NmtCommand`); this is only how a report spells them."""

from __future__ import annotations

from typing import Final

from protocol.cia402 import ErrorCode
from protocol.nmt import NmtCommand, NmtState

__all__ = ["emcy_text", "nmt_state_text", "nmt_command_text", "error_register_text"]

# CiA 301 Table 21: the classes (high byte, then high nibble) for codes canarm has no name for
_CLASS_BYTE: Final = {
    0x00: "error reset or no error", 0x10: "generic error", 0x20: "current", 0x21: "current, device input side",
    0x22: "current inside the device", 0x23: "current, device output side", 0x30: "voltage",
    0x31: "mains voltage", 0x32: "voltage inside the device", 0x33: "output voltage", 0x40: "temperature",
    0x41: "ambient temperature", 0x42: "device temperature", 0x50: "device hardware", 0x60: "device software",
    0x61: "internal software", 0x62: "user software", 0x63: "data set", 0x70: "additional modules",
    0x80: "monitoring", 0x81: "communication", 0x82: "protocol error", 0x90: "external error",
    0xF0: "additional functions", 0xFF: "device specific",
    # CiA 402 drive classes
    0x71: "motor (CiA 402)", 0x72: "measurement circuit (CiA 402)", 0x73: "sensor (CiA 402)",
    0x83: "torque control (CiA 402)", 0x84: "velocity speed controller (CiA 402)",
    0x85: "position controller (CiA 402)", 0x86: "positioning controller (CiA 402)",
    0x87: "sync controller (CiA 402)",
}
_NAMED: Final = {int(c): c.name.lower().replace("_", " ") for c in ErrorCode}
_ERROR_REGISTER_BITS: Final = ("generic", "current", "voltage", "temperature", "communication",
                               "device profile specific", "reserved", "manufacturer specific")


def emcy_text(code: int) -> str:
    """``0x8130 heartbeat (CiA 301: monitoring / communication)``-style words for a code."""
    name = _NAMED.get(code)
    cls = _CLASS_BYTE.get(code >> 8) or _CLASS_BYTE.get((code >> 8) & 0xF0) or "unknown class"
    return f"{name} ({cls})" if name else cls


def error_register_text(reg: int) -> str:
    bits = [name for i, name in enumerate(_ERROR_REGISTER_BITS) if reg >> i & 1]
    return ", ".join(bits) if bits else "none"


def nmt_state_text(state: int) -> str:
    try:
        return {NmtState.BOOTUP: "boot-up", NmtState.STOPPED: "stopped", NmtState.OPERATIONAL: "operational",
                NmtState.PRE_OPERATIONAL: "pre-operational"}[NmtState(state & 0x7F)]
    except ValueError:
        return f"unknown state 0x{state:02X}"


def nmt_command_text(cmd: int) -> str:
    try:
        return NmtCommand(cmd).name.lower().replace("_", " ")
    except ValueError:
        return f"unknown command 0x{cmd:02X}"
