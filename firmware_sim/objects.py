"""The drive's object values: its dictionary (protocol.od) brought to life.

:class:`DriveObjects` holds the current value of every object, starting from the
dictionary's defaults, and is the one place that decides whether a read or a write is
allowed: existence, access rights, data length, value range, the PDO configuration rules
and the device-state rules.  A refusal is an :class:`SdoAbort` carrying the CiA 301 abort
code the SDO server answers with.

Rules and where they come from:

- existence 0x06020000 / 0x06090011, access 0x06010001 / 0x06010002, length 0x06070010 /
  12 / 13 and range 0x06090031 / 32 from the dictionary (python-canopen's ``min``/``max``);
- PDO communication parameters as CANopenNode ``301/CO_PDO.c`` ``OD_write_14xx`` /
  ``OD_write_18xx``: COB-ID bits 11..29 must be zero; a valid PDO's CAN-ID cannot change;
  a PDO with no mapped object, or on a restricted CAN-ID, cannot be enabled; transmission
  types 241..253 are reserved; a TPDO's inhibit time and SYNC start value change only while
  it is disabled -- all 0x06090030;
- PDO mapping as ``OD_write_PDO_mapping``: only while the PDO is disabled, and the entries
  only while sub0 = 0 (0x06010000); sub0 above 8 or more than 8 bytes (0x06040042); an
  entry that names no mappable object (0x06040041); sub0 = n > 0 with nothing mapped
  (0x06090030);
- the SYNC and EMCY objects as CANopenNode's ``OD_write_1005`` (``CO_SYNC.c``),
  ``OD_write_1019`` and ``OD_write_1014`` (``CO_Emergency.c``): bits 11..30 (0x1014) or
  11..31 (0x1005: this drive is no SYNC producer) must be zero, no restricted CAN-ID, the
  EMCY CAN-ID cannot change while the producer is enabled -- 0x06090030; 0x1019 = 1 or
  above 240 is 0x06090030, and 0x1019 changes only while 0x1006 = 0 (0x08000022);
- the device-state rules of canarm's drive (a vendor's choice, as on real drives):
  scaling and timing objects (0x1006, 0x6076, 0x607C, 0x607E, 0x608F, 0x6091, 0x60A9, 0x60C2)
  cannot change while the power stage is on (0x08000022); 0x1010 "store parameters" is
  refused (0x08000020): a simulated drive has no non-volatile memory, its power-on values
  are the scenario's;
- an object a valid RPDO carries can be written by SDO at any time, as in CANopenNode
  (its OD variable is written at once); the drive applies it as that RPDO would
  (``firmware_sim.drive``);
- value sets: 0x6060 accepts only 0 and 10 (0x06090030); 0x1003:0 accepts only 0, which
  clears the error history; 0x1003:n above the number of errors answers 0x08000024 (no
  data), as CANopenNode's ``OD_read_1003``; 0x60A9 only the velocity units
  :mod:`protocol.scaling` converts.
"""

from __future__ import annotations

import struct
from typing import Callable, Final

from canopen.objectdictionary import ObjectDictionary, ODVariable
from canopen.objectdictionary import datatypes as dt

from protocol.od import (
    PDO_COUNT, PDO_MAX_ENTRIES, PDO_NOT_VALID, RPDO_COMM, RPDO_MAP, SUPPORTED_MODES, TPDO_COMM, TPDO_MAP,
)
from protocol.pdo import PdoMappingError, compile_pdo, struct_code
from protocol.scaling import VELOCITY_UNIT_NAMES
from protocol.sdo import SdoAbortCode

__all__ = ["SdoAbort", "DriveObjects", "restricted_can_id", "PROCESS_VALUES"]

#: The objects the drive's cycle keeps current (refreshed before an SDO read of them).
PROCESS_VALUES: Final = frozenset({0x603F, 0x6041, 0x6064, 0x606C, 0x6077})

Value = int | float | str | bytes

#: Objects whose change would rescale or retime a running drive.
_POWERED_LOCKED: Final = frozenset({0x1006, 0x6076, 0x607C, 0x607E, 0x608F, 0x6091, 0x60A9, 0x60C2})
_STRING_TYPES: Final = (dt.VISIBLE_STRING, dt.OCTET_STRING, dt.UNICODE_STRING, dt.DOMAIN)


class SdoAbort(Exception):
    """A read or write the drive refuses; ``code`` is the CiA 301 abort code."""

    def __init__(self, code: SdoAbortCode, index: int, sub: int, detail: str = "") -> None:
        super().__init__(f"0x{index:04X}:{sub}: {code.name} (0x{int(code):08X}){': ' + detail if detail else ''}")
        self.code = code
        self.index = index
        self.sub = sub


def restricted_can_id(can_id: int) -> bool:
    """CAN-IDs no PDO may use (CANopenNode ``CO_IS_RESTRICTED_CAN_ID``): NMT, SYNC/EMCY,
    TIME, SDO, heartbeat and LSS ranges."""
    return (can_id <= 0x7F or 0x101 <= can_id <= 0x180 or 0x581 <= can_id <= 0x5FF
            or 0x601 <= can_id <= 0x67F or 0x6E0 <= can_id <= 0x6FF or can_id >= 0x701)


def _pdo_of(index: int) -> tuple[str, int] | None:
    """('rpdo_comm' | 'rpdo_map' | 'tpdo_comm' | 'tpdo_map', k) for a PDO parameter index."""
    for kind, base in (("rpdo_comm", RPDO_COMM), ("rpdo_map", RPDO_MAP), ("tpdo_comm", TPDO_COMM),
                       ("tpdo_map", TPDO_MAP)):
        if base <= index < base + PDO_COUNT:
            return kind, index - base
    return None


class DriveObjects:
    """Current values of one drive's dictionary and the rules for changing them.

    ``powered()`` and ``operational()`` tell the device-state rules what the drive is
    doing; ``on_write(index, sub)`` is called after every accepted write (the drive
    recompiles its PDO codecs, rescales, re-arms timers there)."""

    def __init__(self, od: ObjectDictionary, *, powered: Callable[[], bool] = lambda: False,
                 operational: Callable[[], bool] = lambda: False,
                 on_write: Callable[[int, int], None] | None = None) -> None:
        self.od = od
        self.on_read: Callable[[], None] | None = None  # before a process value is read
        self.powered = powered
        self.operational = operational
        self.on_write = on_write
        self.values: dict[tuple[int, int], Value] = {}
        self._vars: dict[tuple[int, int], ODVariable] = {}
        self._indexes: set[int] = set()
        for obj in od.values():
            if obj.index < 0x20:  # the dummy data types ([DummyUsage]): mappable, not objects
                continue
            self._indexes.add(obj.index)
            members = [obj] if isinstance(obj, ODVariable) else list(obj.values())
            for var in members:
                self._vars[(var.index, var.subindex)] = var
                self.values[(var.index, var.subindex)] = var.default if var.default is not None else 0

    # ------------------------------------------------------------------ lookups
    def variable(self, index: int, sub: int) -> ODVariable:
        var = self._vars.get((index, sub))
        if var is None:
            code = SdoAbortCode.NO_SUBINDEX if index in self._indexes else SdoAbortCode.NO_OBJECT
            raise SdoAbort(code, index, sub)
        return var

    @property
    def variables(self) -> dict[tuple[int, int], ODVariable]:
        return self._vars

    def __getitem__(self, key: tuple[int, int]) -> Value:
        return self.values[key]

    def size(self, var: ODVariable) -> int | None:
        """Bytes of the variable's type; None for strings and domains (their value decides)."""
        if var.data_type in _STRING_TYPES:
            return None
        code = struct_code(var.data_type)
        if code is None:
            raise SdoAbort(SdoAbortCode.DEVICE_INCOMPATIBLE, var.index, var.subindex, "unsupported data type")
        return struct.calcsize("<" + code)

    def rpdo_maps(self) -> list[tuple[int, ...]]:
        return [self._mapping(RPDO_MAP + k) for k in range(PDO_COUNT)]

    def tpdo_maps(self) -> list[tuple[int, ...]]:
        return [self._mapping(TPDO_MAP + k) for k in range(PDO_COUNT)]

    def _mapping(self, index: int) -> tuple[int, ...]:
        n = int(self.values[(index, 0)])
        return tuple(int(self.values[(index, i)]) for i in range(1, n + 1))

    def pdo_valid(self, comm_index: int) -> bool:
        return not int(self.values[(comm_index, 1)]) & PDO_NOT_VALID

    # ------------------------------------------------------------------ read
    def read(self, index: int, sub: int) -> bytes:
        """The value of ``index:sub`` as it goes on the wire (SDO upload)."""
        var = self.variable(index, sub)
        if not var.readable:
            raise SdoAbort(SdoAbortCode.WRITE_ONLY, index, sub)
        if index in PROCESS_VALUES and self.on_read is not None:
            self.on_read()  # what a TPDO built now would carry
        elif index == 0x1003 and sub > int(self.values[(0x1003, 0)]):
            raise SdoAbort(SdoAbortCode.NO_DATA, index, sub, f"{self.values[(0x1003, 0)]} errors in the history")
        value = self.values[(index, sub)]
        if var.data_type in (dt.VISIBLE_STRING, dt.UNICODE_STRING):
            return str(value).encode("utf-16-le" if var.data_type == dt.UNICODE_STRING else "ascii")
        if var.data_type in _STRING_TYPES:
            return bytes(value)  # type: ignore[arg-type]
        return struct.pack("<" + str(struct_code(var.data_type)), value)

    # ------------------------------------------------------------------ write
    def check_download(self, index: int, sub: int, size: int | None) -> ODVariable:
        """What an SDO download can know before the data arrives: object, access, size."""
        var = self.variable(index, sub)
        if not var.writable:
            raise SdoAbort(SdoAbortCode.READ_ONLY, index, sub)
        expected = self.size(var)
        if size is not None and expected is not None:
            if size > expected:
                raise SdoAbort(SdoAbortCode.LENGTH_TOO_HIGH, index, sub, f"{size} bytes for a {expected}-byte object")
            if size < expected:
                raise SdoAbort(SdoAbortCode.LENGTH_TOO_LOW, index, sub, f"{size} bytes for a {expected}-byte object")
        return var

    def write(self, index: int, sub: int, data: bytes) -> None:
        """SDO download of ``data`` to ``index:sub``; SdoAbort if refused."""
        var = self.check_download(index, sub, len(data))
        value = self._decode(var, data)
        self.set(var, value)

    def _decode(self, var: ODVariable, data: bytes) -> Value:
        if var.data_type == dt.VISIBLE_STRING:
            try:
                return data.decode("ascii")
            except UnicodeDecodeError:
                raise SdoAbort(SdoAbortCode.VALUE_RANGE, var.index, var.subindex, "not ASCII") from None
        if var.data_type in _STRING_TYPES:
            return bytes(data)
        return struct.unpack("<" + str(struct_code(var.data_type)), data)[0]

    def set(self, var: ODVariable, value: Value) -> None:
        """Check ``value`` against every rule, store it, tell the drive."""
        index, sub = var.index, var.subindex
        # the object's own rules first: CANopenNode's PDO writers answer 0x06010000 for a
        # mapping change of a valid PDO before any value is looked at
        self._rules(index, sub, value)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if var.max is not None and value > var.max:
                raise SdoAbort(SdoAbortCode.VALUE_TOO_HIGH, index, sub, f"{value} > {var.max}")
            if var.min is not None and value < var.min:
                raise SdoAbort(SdoAbortCode.VALUE_TOO_LOW, index, sub, f"{value} < {var.min}")
        self.values[(index, sub)] = value
        if self.on_write is not None:
            self.on_write(index, sub)

    def _rules(self, index: int, sub: int, value: Value) -> None:
        if index == 0x1010:
            raise SdoAbort(SdoAbortCode.CANNOT_STORE, index, sub, "no non-volatile memory in a simulated drive")
        if index == 0x6060 and value not in SUPPORTED_MODES:
            raise SdoAbort(SdoAbortCode.VALUE_RANGE, index, sub, f"mode {value} not supported (0x6502)")
        if index == 0x60A9 and value not in VELOCITY_UNIT_NAMES:
            raise SdoAbort(SdoAbortCode.VALUE_RANGE, index, sub, f"velocity unit 0x{value:08X} not supported")
        if index == 0x1003 and sub == 0 and value != 0:
            raise SdoAbort(SdoAbortCode.VALUE_RANGE, index, sub, "only 0 (clear) may be written")
        if index in _POWERED_LOCKED and self.powered():
            raise SdoAbort(SdoAbortCode.DEVICE_STATE, index, sub, "power stage is on")
        if index in (0x1005, 0x1014, 0x1019):
            self._sync_emcy_rules(index, sub, int(value))  # type: ignore[arg-type]
            return
        pdo = _pdo_of(index)
        if pdo is None:
            return
        kind, k = pdo
        assert isinstance(value, int)
        if kind.endswith("comm"):
            self._comm_rules(kind, k, index, sub, value)
        else:
            self._map_rules(kind, k, index, sub, value)

    def _sync_emcy_rules(self, index: int, sub: int, value: int) -> None:
        # CANopenNode 301/CO_SYNC.c OD_write_1005 / OD_write_1019, 301/CO_Emergency.c OD_write_1014
        why = ""
        if index == 0x1019:
            if value == 1 or value > 240:
                why = f"{value}: the counter overflow value is 0 or 2..240"
            elif int(self.values[(0x1006, 0)]) != 0:
                raise SdoAbort(SdoAbortCode.DEVICE_STATE, index, sub, "set 0x1006 to 0 first")
        elif index == 0x1005:
            if value & 0xFFFF_F800:
                why = "bits 11..31 must be zero (this drive is no SYNC producer)"
            elif restricted_can_id(value & 0x7FF):
                why = f"CAN-ID 0x{value & 0x7FF:03X} is reserved"
        else:
            can_id = value & 0x7FF
            enabled = not value & PDO_NOT_VALID and can_id != 0
            current = int(self.values[(0x1014, 0)])
            was_enabled = not current & PDO_NOT_VALID and current & 0x7FF != 0
            if value & 0x7FFF_F800:
                why = "bits 11..30 must be zero"
            elif restricted_can_id(can_id):
                why = f"CAN-ID 0x{can_id:03X} is reserved"
            elif enabled and was_enabled and can_id != current & 0x7FF:
                why = "disable EMCY (bit 31) before changing its CAN-ID"
        if why:
            raise SdoAbort(SdoAbortCode.VALUE_RANGE, index, sub, why)

    def _comm_rules(self, kind: str, k: int, index: int, sub: int, value: int) -> None:
        # CANopenNode 301/CO_PDO.c OD_write_14xx / OD_write_18xx
        valid_now = self.pdo_valid(index)
        if sub == 1:
            can_id = value & 0x7FF
            valid = not value & PDO_NOT_VALID
            current = int(self.values[(index, 1)]) & 0x7FF
            map_index = (RPDO_MAP if kind == "rpdo_comm" else TPDO_MAP) + k
            why = ("bits 11..29 must be zero" if value & 0x3FFF_F800 else
                   "disable the PDO (bit 31) before changing its CAN-ID" if valid and valid_now and can_id != current
                   else f"CAN-ID 0x{can_id:03X} is reserved" if valid and restricted_can_id(can_id)
                   else "map objects before enabling the PDO" if valid and self.values[(map_index, 0)] == 0
                   else "")
            if why:
                raise SdoAbort(SdoAbortCode.VALUE_RANGE, index, sub, why)
        elif sub == 2 and 240 < value < 254:
            raise SdoAbort(SdoAbortCode.VALUE_RANGE, index, sub, f"transmission type {value} is reserved")
        elif kind == "tpdo_comm" and sub in (3, 6) and valid_now:
            raise SdoAbort(SdoAbortCode.VALUE_RANGE, index, sub, "disable the TPDO (bit 31) first")

    def _map_rules(self, kind: str, k: int, index: int, sub: int, value: int) -> None:
        # CANopenNode 301/CO_PDO.c OD_write_PDO_mapping
        comm = (RPDO_COMM if kind == "rpdo_map" else TPDO_COMM) + k
        count = int(self.values[(index, 0)])
        if self.pdo_valid(comm) or (count != 0 and sub > 0):
            raise SdoAbort(SdoAbortCode.UNSUPPORTED_ACCESS, index, sub,
                           "disable the PDO and set sub0 = 0 before changing its mapping")
        receive = kind == "rpdo_map"
        try:
            if sub == 0:
                if value > PDO_MAX_ENTRIES:
                    raise SdoAbort(SdoAbortCode.MAP_LENGTH, index, sub, f"{value} entries, at most {PDO_MAX_ENTRIES}")
                entries = [int(self.values[(index, i)]) for i in range(1, value + 1)]
                codec = compile_pdo(self.od, entries, receive=receive)
                if value > 0 and codec.length == 0:
                    raise SdoAbort(SdoAbortCode.VALUE_RANGE, index, sub, "mapped objects take no bytes")
            elif value != 0:  # 0 clears an entry
                compile_pdo(self.od, [value], receive=receive)
        except PdoMappingError as exc:
            raise SdoAbort(exc.code, index, sub, str(exc)) from None
