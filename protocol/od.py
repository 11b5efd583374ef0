"""The object dictionary of canarm's simulated CiA 402 drive, defined once.

Modelled with python-canopen's ``ObjectDictionary`` / ``ODVariable`` / ``ODRecord`` /
``ODArray``; the EDS is an export of it (:mod:`protocol.eds`), never a second definition.
The drive's firmware serves this dictionary over SDO and the controller's master reads the
same definition (or a vendor's EDS) to commission a drive.

The scenario's ``drive.*`` values are the power-on defaults only where a vendor's EDS sets
them (:class:`DriveDefaults`): rated torque -> 0x6076 (mNm), encoder counts -> 0x608F:1,
max torque -> 0x6072 (per mille of rated), gear -> 0x6091, velocity unit -> 0x60A9,
polarity -> 0x607E, heartbeat -> 0x1017, the reaction codes.  The timing objects power up as
a CiA 301 device's do (CANopenNode's defaults): 0x1006 = 0 (no SYNC monitoring), 0x1019 = 0
(SYNC without a counter), 0x14xx:05 = 0 (no RPDO deadline), 0x1016 empty; a master that
wants them writes them while commissioning (canarm's does, from its scenario).

Units: 0x6064 is in encoder increments (0x608F:1 per 0x608F:2 motor revolutions, 0x6091:1
motor revolutions per 0x6091:2 joint revolutions, negated when 0x607E bit 7 is set, counted
from 0x607C); 0x606C in the unit 0x60A9 states (:mod:`protocol.scaling`: canarm's 1e-6 rad/s
by default, or increments/s, or motor rpm; negated when 0x607E bit 6 is set); torques are
per mille of 0x6076.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final

from canopen.objectdictionary import ODArray, ObjectDictionary, ODRecord, ODVariable
from canopen.objectdictionary import datatypes as dt

from .cia402 import MODE_CST
from .scaling import VELOCITY_UNIT_URAD_PER_S, VELOCITY_UNITS, gear_fraction

__all__ = [
    "DEVICE_TYPE", "VENDOR_ID", "PRODUCT_CODE", "REVISION", "DEVICE_NAME", "CST_SUPPORTED",
    "PDO_COUNT", "PDO_MAX_ENTRIES", "PDO_NOT_VALID", "RPDO_COMM", "RPDO_MAP", "TPDO_COMM", "TPDO_MAP",
    "STORE_SIGNATURE", "SUPPORTED_MODES", "MODE_NONE",
    "DriveDefaults", "build_dictionary", "map_entry", "split_map_entry", "interpolation_period",
    "DEFAULT_RPDO_MAPS", "DEFAULT_TPDO_MAPS",
]

#: 0x1000: CiA 402 (low 16 bits 0x0192 = 402), additional information 0x0002 = servo drive.
DEVICE_TYPE: Final = 0x0002_0192
#: 0x1018:1.  Not a CiA-assigned vendor id: canarm's simulated drive is nobody's product.
VENDOR_ID: Final = 0x0000_0CA4
PRODUCT_CODE: Final = 0x0001_0402
REVISION: Final = 0x0001_0000
DEVICE_NAME: Final = "canarm simulated CiA 402 drive"
#: 0x6502 bit (mode - 1): cyclic synchronous torque (mode 10) is bit 9.
CST_SUPPORTED: Final = 1 << (MODE_CST - 1)
MODE_NONE: Final = 0
#: Values 0x6060 accepts; anything else is refused with 0x06090030.
SUPPORTED_MODES: Final = frozenset({MODE_NONE, MODE_CST})

PDO_COUNT: Final = 4
PDO_MAX_ENTRIES: Final = 8
PDO_NOT_VALID: Final = 1 << 31
RPDO_COMM: Final = 0x1400
RPDO_MAP: Final = 0x1600
TPDO_COMM: Final = 0x1800
TPDO_MAP: Final = 0x1A00
#: 0x1010:1 "save": the CiA 301 signature that asks a device to store its parameters.
STORE_SIGNATURE: Final = 0x6576_6173

# predefined connection set: RPDOk on 0x200/0x300/0x400/0x500 + n, TPDOk on 0x180/... + n
_RPDO_BASE: Final = (0x200, 0x300, 0x400, 0x500)
_TPDO_BASE: Final = (0x180, 0x280, 0x380, 0x480)


def map_entry(index: int, sub: int, bits: int) -> int:
    """A PDO mapping entry (0x16xx/0x1Axx sub 1..8): index << 16 | sub << 8 | bit length."""
    return index << 16 | sub << 8 | bits


def split_map_entry(value: int) -> tuple[int, int, int]:
    """(index, sub, bit length) of a mapping entry."""
    return value >> 16 & 0xFFFF, value >> 8 & 0xFF, value & 0xFF


#: Today's wire as mappings (see :mod:`protocol.pdo_default`): RPDO1 controlword + target torque.
DEFAULT_RPDO_MAPS: Final[tuple[tuple[int, ...], ...]] = (
    (map_entry(0x6040, 0, 16), map_entry(0x6071, 0, 16)),
    (), (), (),
)
#: TPDO1 position + velocity; TPDO2 statusword + torque actual + error code + mode display.
DEFAULT_TPDO_MAPS: Final[tuple[tuple[int, ...], ...]] = (
    (map_entry(0x6064, 0, 32), map_entry(0x606C, 0, 32)),
    (map_entry(0x6041, 0, 16), map_entry(0x6077, 0, 16), map_entry(0x603F, 0, 16), map_entry(0x6061, 0, 8)),
    (), (),
)


def interpolation_period(period_s: float) -> tuple[int, int]:
    """0x60C2 (sub1 value u8, sub2 power of ten i8) for ``period_s``: the coarsest exact
    representation, e.g. 1 ms -> (1, -3), 2.5 ms -> (25, -4)."""
    for exponent in range(0, -10, -1):
        value = period_s / 10.0 ** exponent
        if abs(value - round(value)) < 1e-6 * max(1.0, value) and 1 <= round(value) <= 0xFF:
            return round(value), exponent
    raise ValueError(f"period {period_s!r} s has no 0x60C2 representation (u8 x 10^i8)")


def _whole(value: float, key: str, lo: int, hi: int) -> int:
    if not (math.isfinite(value) and abs(value - round(value)) < 1e-9 and lo <= round(value) <= hi):
        raise ValueError(f"{key}: {value!r} must be a whole number in {lo}..{hi}")
    return round(value)


@dataclass(frozen=True)
class DriveDefaults:
    """The power-on values of the dictionary that a deployment chooses (scenario ``drive.*``)."""

    rated_torque_mNm: int = 100_000  # 0x6076
    encoder_increments: int = 2**20  # 0x608F:1
    motor_revolutions: int = 1  # 0x608F:2
    max_torque_permille: int = 3000  # 0x6072
    heartbeat_ms: int = 100  # 0x1017
    interpolation_period_us: int = 1000  # 0x60C2 (the drive's nominal cycle; not 0x1006)
    gear_motor_revolutions: int = 1  # 0x6091:1
    gear_shaft_revolutions: int = 1  # 0x6091:2
    velocity_unit: int = VELOCITY_UNIT_URAD_PER_S  # 0x60A9
    polarity: int = 0  # 0x607E
    home_offset: int = 0  # 0x607C: 0x6064 at joint angle 0
    tpdo2_every: int = 20  # 0x1801:02
    quick_stop_option: int = 0  # 0x605A: 0 disable drive function, 2 quick-stop ramp
    fault_reaction_option: int = 0  # 0x605E: 0 disable drive function, 2 ramp
    abort_connection_option: int = 1  # 0x6007: 1 fault
    # 0x1029:1: 1 = no NMT change on a communication error: the drive's CiA 402 fault
    # reaction handles it and the master can fault-reset it over its PDOs (CiA 301's usual
    # 0 would take the node to pre-operational, where no RPDO reaches it)
    error_behaviour: int = 1

    @classmethod
    def from_scenario(cls, drive: Any, rate_hz: float, tpdo2_every: int = 20) -> "DriveDefaults":
        """From a scenario's ``drive`` section (any object with its attributes: protocol does
        not import the application's schema), ``timing.rate_hz`` and ``bus.tpdo2_every``.

        Raises ValueError naming the key when a value does not fit its object."""
        rated = float(drive.rated_torque_Nm)
        gear = gear_fraction(float(getattr(drive, "gear_ratio", 1.0)))
        return cls(
            rated_torque_mNm=_whole(rated * 1000.0, "drive.rated_torque_Nm (x1000 -> 0x6076 mNm)", 1, 0xFFFF_FFFF),
            encoder_increments=_whole(drive.encoder_counts_per_rev, "drive.encoder_counts_per_rev (0x608F:1)",
                                      1, 0xFFFF_FFFF),
            max_torque_permille=min(0x7FFF, math.floor(float(drive.max_torque_Nm) / rated * 1000.0 + 1e-9)),
            heartbeat_ms=_whole(drive.heartbeat_ms, "drive.heartbeat_ms (0x1017, whole ms)", 0, 0xFFFF),
            interpolation_period_us=_whole(1e6 / rate_hz, "timing.rate_hz (1e6 / rate -> 0x60C2, whole us)",
                                           1, 0xFFFF_FFFF),
            gear_motor_revolutions=gear[0], gear_shaft_revolutions=gear[1],
            velocity_unit=VELOCITY_UNITS[getattr(drive, "velocity_unit", "urad_per_s")],
            polarity=int(getattr(drive, "polarity", 0)),
            tpdo2_every=_whole(tpdo2_every, "bus.tpdo2_every (0x1801:02)", 1, 240),
            quick_stop_option=2 if drive.quick_stop_reaction == "ramp" else 0,
            fault_reaction_option=2 if drive.fault_reaction == "ramp" else 0,
        )


def _var(name: str, index: int, sub: int, data_type: int, access: str, default: Any, *,
         mappable: bool = False, lo: int | None = None, hi: int | None = None,
         relative: str | None = None, unit: str = "", description: str = "") -> ODVariable:
    v = ODVariable(name, index, sub)
    v.data_type = data_type
    v.access_type = access
    v.default = default
    v.pdo_mappable = mappable
    v.min, v.max = lo, hi
    v.unit = unit
    v.description = description
    if isinstance(default, int) and default < 0:
        v.default_raw = str(default)  # python-canopen's exporter would write "0x-3", which no parser reads
    if relative is not None:  # written to the EDS as "$NODEID+0x180", as vendors do
        v.default_raw = relative
        v.relative = True
    return v


def _record(od: ObjectDictionary, cls: type[ODRecord] | type[ODArray], name: str, index: int,
            subs: list[ODVariable]) -> None:
    obj = cls(name, index)
    for v in subs:
        obj.add_member(v)
    od.add_object(obj)


def build_dictionary(node: int, defaults: DriveDefaults = DriveDefaults()) -> ObjectDictionary:
    """The drive's object dictionary for node ``node`` with ``defaults`` as power-on values."""
    if not 1 <= node <= 127:
        raise ValueError(f"node {node!r} outside 1..127")
    d = defaults
    od = ObjectDictionary()
    od.node_id = node
    info = od.device_information
    info.vendor_name = "canarm"
    info.vendor_number = VENDOR_ID
    info.product_name = DEVICE_NAME
    info.product_number = PRODUCT_CODE
    info.revision_number = REVISION
    info.order_code = "canarm-sim-402"
    info.simple_boot_up_slave = True
    info.granularity = 8
    info.nr_of_RXPDO = PDO_COUNT
    info.nr_of_TXPDO = PDO_COUNT
    info.LSS_supported = False
    info.allowed_baudrates = {125_000, 250_000, 500_000, 1_000_000}
    od.comments = "Generated by canarm (protocol/od.py); regenerate with `canarm eds`."

    U8, U16, U32 = dt.UNSIGNED8, dt.UNSIGNED16, dt.UNSIGNED32
    I8, I16, I32 = dt.INTEGER8, dt.INTEGER16, dt.INTEGER32
    add = od.add_object

    # ---------------------------------------------------------------- dummy mapping
    # The data types a PDO mapping may name as a dummy entry (pad bytes), as python-canopen
    # models an EDS's [DummyUsage]: the EDS export writes DummyNNNN=1 for these, and
    # protocol.pdo accepts a dummy entry only of a type present here, at its own length.
    # BOOLEAN (0x0001) is left out: a 1-bit entry is not a whole number of bytes.
    for code in (dt.INTEGER8, dt.INTEGER16, dt.INTEGER32, dt.UNSIGNED8, dt.UNSIGNED16, dt.UNSIGNED32):
        dummy = ODVariable(f"Dummy{code:04d}", code, 0)  # exactly as python-canopen's import_od makes it
        dummy.data_type, dummy.access_type = code, "const"
        add(dummy)

    # ---------------------------------------------------------------- CiA 301 communication
    add(_var("Device type", 0x1000, 0, U32, "const", DEVICE_TYPE))
    add(_var("Error register", 0x1001, 0, U8, "ro", 0, mappable=True))
    _record(od, ODArray, "Pre-defined error field", 0x1003, [
        _var("Number of errors", 0x1003, 0, U8, "rw", 0, description="write 0 to clear the history"),
        *[_var(f"Standard error field {i}", 0x1003, i, U32, "ro", 0) for i in range(1, 9)],
    ])
    add(_var("COB-ID SYNC message", 0x1005, 0, U32, "rw", 0x80))
    add(_var("Communication cycle period", 0x1006, 0, U32, "rw", 0, unit="us",
             description="SYNC loss after 1.5 x this period once it is non-zero"))
    add(_var("Synchronous window length", 0x1007, 0, U32, "rw", 0, unit="us"))
    add(_var("Manufacturer device name", 0x1008, 0, dt.VISIBLE_STRING, "const", DEVICE_NAME))
    add(_var("Synchronous counter overflow value", 0x1019, 0, U8, "rw", 0, lo=0, hi=240,
             description="0: SYNC carries no counter (0 data bytes); 2..240: a counter (1 byte)"))
    _record(od, ODArray, "Store parameters", 0x1010, [
        _var("Highest sub-index supported", 0x1010, 0, U8, "ro", 1),
        _var("Save all parameters", 0x1010, 1, U32, "rw", 0,
             description="reads 0: a simulated drive has no non-volatile memory"),
    ])
    add(_var("COB-ID EMCY", 0x1014, 0, U32, "rw", 0x80 + node, relative="$NODEID+0x80"))
    _record(od, ODArray, "Consumer heartbeat time", 0x1016, [
        _var("Highest sub-index supported", 0x1016, 0, U8, "ro", 1),
        _var("Consumer heartbeat time 1", 0x1016, 1, U32, "rw", 0,
             description="bits 16..23 node id, bits 0..15 time in ms; 0 disables"),
    ])
    add(_var("Producer heartbeat time", 0x1017, 0, U16, "rw", d.heartbeat_ms, unit="ms"))
    _record(od, ODRecord, "Identity object", 0x1018, [
        _var("Highest sub-index supported", 0x1018, 0, U8, "ro", 4),
        _var("Vendor-ID", 0x1018, 1, U32, "ro", VENDOR_ID),
        _var("Product code", 0x1018, 2, U32, "ro", PRODUCT_CODE),
        _var("Revision number", 0x1018, 3, U32, "ro", REVISION),
        _var("Serial number", 0x1018, 4, U32, "ro", node, relative="$NODEID+0"),
    ])
    _record(od, ODArray, "Error behavior object", 0x1029, [
        _var("Highest sub-index supported", 0x1029, 0, U8, "ro", 1),
        _var("Communication error", 0x1029, 1, U8, "rw", d.error_behaviour, lo=0, hi=2,
             description="0 pre-operational, 1 no change, 2 stopped"),
    ])

    # ---------------------------------------------------------------- PDO parameters
    for k in range(PDO_COUNT):
        entries = DEFAULT_RPDO_MAPS[k]
        cob = _RPDO_BASE[k] + node
        valid = bool(entries)
        _record(od, ODRecord, f"RPDO communication parameter {k + 1}", RPDO_COMM + k, [
            _var("Highest sub-index supported", RPDO_COMM + k, 0, U8, "ro", 5),
            _var("COB-ID used by RPDO", RPDO_COMM + k, 1, U32, "rw", cob | (0 if valid else PDO_NOT_VALID),
                 relative=f"$NODEID+0x{_RPDO_BASE[k] | (0 if valid else PDO_NOT_VALID):X}"),
            _var("Transmission type", RPDO_COMM + k, 2, U8, "rw", 1),
            _var("Event timer", RPDO_COMM + k, 5, U16, "rw", 0, unit="ms",
                 description="RPDO deadline: EMCY 0x8250 when no RPDO for this long; 0 disables"),
        ])
        _mapping(od, RPDO_MAP + k, f"RPDO mapping parameter {k + 1}", entries)
    for k in range(PDO_COUNT):
        entries = DEFAULT_TPDO_MAPS[k]
        cob = _TPDO_BASE[k] + node
        valid = bool(entries)
        _record(od, ODRecord, f"TPDO communication parameter {k + 1}", TPDO_COMM + k, [
            _var("Highest sub-index supported", TPDO_COMM + k, 0, U8, "ro", 6),
            _var("COB-ID used by TPDO", TPDO_COMM + k, 1, U32, "rw", cob | (0 if valid else PDO_NOT_VALID),
                 relative=f"$NODEID+0x{_TPDO_BASE[k] | (0 if valid else PDO_NOT_VALID):X}"),
            _var("Transmission type", TPDO_COMM + k, 2, U8, "rw", d.tpdo2_every if k == 1 else 1),
            _var("Inhibit time", TPDO_COMM + k, 3, U16, "rw", 0, unit="100 us"),
            _var("Event timer", TPDO_COMM + k, 5, U16, "rw", 0, unit="ms"),
            _var("SYNC start value", TPDO_COMM + k, 6, U8, "rw", 0, lo=0, hi=240),
        ])
        _mapping(od, TPDO_MAP + k, f"TPDO mapping parameter {k + 1}", entries)

    # ---------------------------------------------------------------- CiA 402 device profile
    add(_var("Error code", 0x603F, 0, U16, "ro", 0, mappable=True))
    add(_var("Abort connection option code", 0x6007, 0, I16, "rw", d.abort_connection_option, lo=0, hi=3,
             description="0 none, 1 fault, 2 disable voltage, 3 quick stop"))
    add(_var("Controlword", 0x6040, 0, U16, "rw", 0, mappable=True))
    add(_var("Statusword", 0x6041, 0, U16, "ro", 0, mappable=True))
    add(_var("Quick stop option code", 0x605A, 0, I16, "rw", d.quick_stop_option, lo=0, hi=2,
             description="0 disable drive function, 1/2 ramp then switch on disabled"))
    add(_var("Fault reaction option code", 0x605E, 0, I16, "rw", d.fault_reaction_option, lo=0, hi=2,
             description="0 disable drive function, 1/2 ramp then fault"))
    add(_var("Modes of operation", 0x6060, 0, I8, "rw", MODE_NONE, mappable=True,
             description="0 no mode, 10 cyclic synchronous torque; others are refused"))
    add(_var("Modes of operation display", 0x6061, 0, I8, "ro", MODE_NONE, mappable=True))
    add(_var("Position actual value", 0x6064, 0, I32, "ro", 0, mappable=True, unit="inc"))
    add(_var("Velocity actual value", 0x606C, 0, I32, "ro", 0, mappable=True, unit="0x60A9"))
    add(_var("Home offset", 0x607C, 0, I32, "rw", d.home_offset, unit="inc",
             description="the joint's zero: 0x6064 reads this many increments at joint angle 0"))
    add(_var("Polarity", 0x607E, 0, U8, "rw", d.polarity,
             description="bit 7 position negated, bit 6 velocity negated"))
    add(_var("Target torque", 0x6071, 0, I16, "rw", 0, mappable=True, unit="permille of 0x6076"))
    add(_var("Max torque", 0x6072, 0, U16, "rw", d.max_torque_permille, mappable=True, lo=0, hi=0x7FFF,
             unit="permille of 0x6076"))
    add(_var("Motor rated torque", 0x6076, 0, U32, "rw", d.rated_torque_mNm, lo=1, hi=0xFFFF_FFFF, unit="mNm"))
    add(_var("Torque actual value", 0x6077, 0, I16, "ro", 0, mappable=True, unit="permille of 0x6076"))
    _record(od, ODArray, "Position encoder resolution", 0x608F, [
        _var("Highest sub-index supported", 0x608F, 0, U8, "ro", 2),
        _var("Encoder increments", 0x608F, 1, U32, "rw", d.encoder_increments, lo=1, hi=0xFFFF_FFFF),
        _var("Motor revolutions", 0x608F, 2, U32, "rw", d.motor_revolutions, lo=1, hi=0xFFFF_FFFF),
    ])
    _record(od, ODArray, "Gear ratio", 0x6091, [
        _var("Highest sub-index supported", 0x6091, 0, U8, "ro", 2),
        _var("Motor revolutions", 0x6091, 1, U32, "rw", d.gear_motor_revolutions, lo=1, hi=0xFFFF_FFFF),
        _var("Shaft revolutions", 0x6091, 2, U32, "rw", d.gear_shaft_revolutions, lo=1, hi=0xFFFF_FFFF),
    ])
    add(_var("SI unit velocity", 0x60A9, 0, U32, "rw", d.velocity_unit,
             description="CiA 402-2: prefix, numerator, denominator; 0x00B44700 rpm, 0x00B50300 inc/s, "
                         "0xFA100300 1e-6 rad/s"))
    ip_value, ip_index = interpolation_period(d.interpolation_period_us * 1e-6)
    _record(od, ODRecord, "Interpolation time period", 0x60C2, [
        _var("Highest sub-index supported", 0x60C2, 0, U8, "ro", 2),
        _var("Interpolation time period value", 0x60C2, 1, U8, "rw", ip_value),
        _var("Interpolation time index", 0x60C2, 2, I8, "rw", ip_index, lo=-128, hi=63),
    ])
    add(_var("Supported drive modes", 0x6502, 0, U32, "ro", CST_SUPPORTED))
    return od


def _mapping(od: ObjectDictionary, index: int, name: str, entries: tuple[int, ...]) -> None:
    _record(od, ODRecord, name, index, [
        _var("Number of mapped objects", index, 0, dt.UNSIGNED8, "rw", len(entries), lo=0, hi=PDO_MAX_ENTRIES),
        *[_var(f"Mapped object {i}", index, i, dt.UNSIGNED32, "rw", entries[i - 1] if i <= len(entries) else 0)
          for i in range(1, PDO_MAX_ENTRIES + 1)],
    ])
