"""PDO codecs (CiA 301 7.2.2) compiled from the mapping in force (0x16xx / 0x1Axx), one ``struct.Struct`` each.

A mapping entry names an object (index, sub) and its length in bits; the codec of a PDO is
the little-endian concatenation of its entries' types, so packing and unpacking a PDO is one
precompiled struct call whatever the mapping.  The default mapping
(:data:`protocol.od.DEFAULT_RPDO_MAPS` / ``DEFAULT_TPDO_MAPS``) compiles to exactly the
layouts of :mod:`protocol.pdo_default` (a test checks it byte for byte).

The mapping rules are CANopenNode's (``301/CO_PDO.c``, ``PDOconfigMap`` and
``OD_write_PDO_mapping``), so a drive and a master that check a mapping agree:

- an entry must name an existing object (0x06020000) and sub-index (0x06090011);
- the object must be PDO-mappable in that direction -- writable for an RPDO, readable for
  a TPDO -- and the length a whole number of bytes (0x06040041);
- the mapped objects together fit in 8 bytes, and there are at most 8 of them (0x06040042);
- index < 0x20 with sub 0 is a dummy entry ("skip / pad these bytes"), accepted for the
  data types the dictionary lists as dummies (its EDS's ``[DummyUsage]``, python-canopen's
  ``DummyNNNN`` variables) at that type's length.

canarm maps only whole objects (an entry's length equals its type's); CANopenNode also
allows a shorter length that truncates, which no CiA 402 drive we know of uses.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Final, Iterable, Sequence

from canopen.objectdictionary import ObjectDictionary, ODVariable
from canopen.objectdictionary import datatypes as dt

from .errors import ProtocolError
from .od import PDO_MAX_ENTRIES, split_map_entry
from .sdo import SdoAbortCode

__all__ = ["PDO_MAX_BYTES", "PdoMappingError", "PdoCodec", "compile_pdo", "struct_code", "dictionary_variable"]

PDO_MAX_BYTES: Final = 8

# (data type) -> struct code; only types a PDO of a CiA 402 drive carries
_CODES: Final[dict[int, str]] = {
    dt.BOOLEAN: "?", dt.INTEGER8: "b", dt.UNSIGNED8: "B", dt.INTEGER16: "h", dt.UNSIGNED16: "H",
    dt.INTEGER32: "i", dt.UNSIGNED32: "I", dt.INTEGER64: "q", dt.UNSIGNED64: "Q",
    dt.REAL32: "f", dt.REAL64: "d",
}


class PdoMappingError(ProtocolError):
    """A mapping that cannot be compiled; ``code`` is the SDO abort a drive answers with."""

    def __init__(self, code: SdoAbortCode, message: str) -> None:
        super().__init__(message)
        self.code = code


def struct_code(data_type: int) -> str | None:
    """The struct code of a CANopen data type, or None if a PDO cannot carry it."""
    return _CODES.get(data_type)


def dictionary_variable(od: ObjectDictionary, index: int, sub: int) -> ODVariable:
    """The variable ``index:sub`` of ``od``; PdoMappingError (0x06020000 / 0x06090011) if absent."""
    obj = od.get(index) if isinstance(index, int) else None
    if obj is None:
        raise PdoMappingError(SdoAbortCode.NO_OBJECT, f"0x{index:04X} does not exist")
    if isinstance(obj, ODVariable):
        if sub != 0:
            raise PdoMappingError(SdoAbortCode.NO_SUBINDEX, f"0x{index:04X} has no sub-index {sub}")
        return obj
    var = obj.subindices.get(sub)
    if var is None:
        raise PdoMappingError(SdoAbortCode.NO_SUBINDEX, f"0x{index:04X} has no sub-index {sub}")
    return var


@dataclass(frozen=True)
class PdoCodec:
    """The compiled layout of one PDO.

    ``objects`` are the mapped (index, sub) in wire order without the dummy entries;
    ``pack(*values)`` and ``unpack(data)`` take and give their raw values in that order.
    """

    entries: tuple[int, ...]
    objects: tuple[tuple[int, int], ...]
    length: int
    codec: struct.Struct = field(repr=False, compare=False)

    def pack(self, *values: int) -> bytes:
        return self.codec.pack(*values)

    def unpack(self, data: bytes | bytearray | memoryview) -> tuple[int, ...]:
        return self.codec.unpack(data)


def _dummies(od: ObjectDictionary) -> str:
    return ", ".join(f"0x{i:04X}" for i in range(1, 0x20) if isinstance(od.get(i), ODVariable))


def compile_pdo(od: ObjectDictionary, entries: Iterable[int], *, receive: bool) -> PdoCodec:
    """The codec of a PDO whose mapping is ``entries`` (raw 0x16xx/0x1Axx values).

    ``receive``: an RPDO (the drive receives it, so each object must be writable).
    PdoMappingError carries the abort code a drive answers such a mapping with."""
    entries = tuple(entries)
    if len(entries) > PDO_MAX_ENTRIES:
        raise PdoMappingError(SdoAbortCode.MAP_LENGTH, f"{len(entries)} entries, at most {PDO_MAX_ENTRIES}")
    fmt = ["<"]
    objects: list[tuple[int, int]] = []
    for entry in entries:
        index, sub, bits = split_map_entry(entry)
        if bits == 0 or bits % 8:
            raise PdoMappingError(SdoAbortCode.NOT_MAPPABLE,
                                  f"0x{index:04X}:{sub}: {bits} bits is not a whole number of bytes")
        if bits > 8 * PDO_MAX_BYTES:
            raise PdoMappingError(SdoAbortCode.MAP_LENGTH, f"0x{index:04X}:{sub}: {bits} bits exceed a PDO")
        if index < 0x20 and sub == 0:  # dummy entry: pad bytes (CO_PDO.c PDOconfigMap)
            dummy = od.get(index)
            size = struct.calcsize("<" + (struct_code(dummy.data_type) or "")) * 8 \
                if isinstance(dummy, ODVariable) and dummy.data_type is not None else 0
            if not size or size != bits:
                raise PdoMappingError(SdoAbortCode.NOT_MAPPABLE,
                                      f"dummy 0x{index:04X} as {bits} bits: the dummies are "
                                      f"{_dummies(od) or 'none'} ([DummyUsage])")
            fmt.append(f"{bits // 8}x")
            continue
        var = dictionary_variable(od, index, sub)
        code = struct_code(var.data_type) if var.data_type is not None else None
        allowed = var.writable if receive else var.readable
        if not var.pdo_mappable or not allowed or code is None:
            why = "not PDO-mappable" if not var.pdo_mappable else (
                "not writable" if receive else "not readable") if not allowed else "of a type no PDO carries"
            raise PdoMappingError(SdoAbortCode.NOT_MAPPABLE, f"0x{index:04X}:{sub} ({var.name}) is {why}")
        if struct.calcsize("<" + code) * 8 != bits:
            raise PdoMappingError(SdoAbortCode.NOT_MAPPABLE,
                                  f"0x{index:04X}:{sub} ({var.name}) is {struct.calcsize(code) * 8} bits, "
                                  f"mapped as {bits}")
        fmt.append(code)
        objects.append((index, sub))
    codec = struct.Struct("".join(fmt))
    if codec.size > PDO_MAX_BYTES:
        raise PdoMappingError(SdoAbortCode.MAP_LENGTH, f"mapped objects take {codec.size} bytes, a PDO has 8")
    return PdoCodec(entries, tuple(objects), codec.size, codec)


def compile_all(od: ObjectDictionary, maps: Sequence[Sequence[int]], *, receive: bool) -> tuple[PdoCodec, ...]:
    """Codecs for PDOs 1..n from their mappings."""
    return tuple(compile_pdo(od, m, receive=receive) for m in maps)


__all__.append("compile_all")


# ---------------------------------------------------------------------------- PDOs as frames (the DBC)

def _snake(name: str) -> str:
    out = "".join(c if c.isalnum() else "_" for c in name.lower())
    while "__" in out:
        out = out.replace("__", "_")
    return out.strip("_")


_TYPE_CODE: Final[dict[int, str]] = {
    dt.INTEGER8: "i8", dt.UNSIGNED8: "u8", dt.INTEGER16: "i16", dt.UNSIGNED16: "u16",
    dt.INTEGER32: "i32", dt.UNSIGNED32: "u32",
}


@dataclass(frozen=True)
class PdoFrame:
    """A mapped PDO as the DBC sees it: the duck type of :class:`protocol.frames.FrameDef`
    that :mod:`protocol.dbc` needs (name, signals, offsets, length, COB-ID)."""

    name: str
    cob: int
    signals: tuple
    offsets: tuple[int, ...]
    length: int
    comment: str = ""
    per_node: bool = True

    def cob_id(self, node: int = 0) -> int:
        return self.cob


def pdo_frame(od: ObjectDictionary, codec: PdoCodec, *, receive: bool, number: int, cob_id: int) -> PdoFrame:
    """The frame of a PDO compiled from a mapping: each mapped object becomes the signal that
    :data:`protocol.dispatch.FRAMES` defines for its index (units, scale), or one named after
    the dictionary's entry."""
    from .dispatch import FRAMES
    from .frames import Signal

    known = {sig.index: sig for f in FRAMES for sig in f.signals if sig.index is not None}
    signals, offsets, pos = [], [], 0
    for entry in codec.entries:
        index, sub, bits = split_map_entry(entry)
        if not (index < 0x20 and sub == 0):
            sig = known.get(index) if sub == 0 else None
            if sig is None:
                var = dictionary_variable(od, index, sub)
                sig = Signal(_snake(var.name), _TYPE_CODE.get(var.data_type, f"bytes{bits // 8}"), index=index,
                             comment=var.name)
            signals.append(sig)
            offsets.append(pos)
        pos += bits // 8
    kind = "RPDO" if receive else "TPDO"
    direction = "controller -> drive" if receive else "drive -> controller"
    return PdoFrame(f"{kind}{number}", cob_id, tuple(signals), tuple(offsets), codec.length,
                    f"{kind}{number} as mapped by the master, {direction}")


__all__ += ["PdoFrame", "pdo_frame"]
