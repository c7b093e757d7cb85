"""A PDO's frame layout compiled once into a :class:`struct.Struct`.

``canopen``'s own PDO decoding (``PdoMap.on_message`` → ``PdoVariable.raw`` per variable)
costs tens of µs per frame; a driver that receives a weight frame every 50 ms of sim time
on a simulated trial's hot path cannot afford it. :class:`PdoCodec` reads the mapping ONCE
(from the object dictionary, from a ``canopen`` PDO map, or from the raw mapping entries a
device reports over SDO) and decodes/encodes a frame with one ``unpack``/``pack``.

CiA 301 facts used (§7.4.7.1, §7.1.2): PDO data is little-endian; a mapping entry (object
0x1600.. / 0x1A00.. sub 1..n) is ``index << 16 | subindex << 8 | length in bits``; a PDO
carries at most 64 bits. Integers of every CANopen width are supported (INTEGER24/40/48/56
and UNSIGNEDn the same: as bytes, converted after the unpack, so only a layout that has
one pays for it), REAL32/REAL64 and BOOLEAN. Bit-level (non byte-aligned) mappings are
rejected (:class:`~drivers.errors.Cia301Error`).
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from canopen.objectdictionary import ObjectDictionary, ODVariable, datatypes
from canopen.pdo.base import PdoMap

from drivers.errors import Cia301Error

__all__ = ["PdoCodec", "PdoEntry", "mapping_value"]

logger = logging.getLogger(__name__)

#: struct format of each CANopen type whose width struct has; the others are bytes.
_FORMATS: dict[int, str] = {
    datatypes.BOOLEAN: "?",
    datatypes.INTEGER8: "b",
    datatypes.INTEGER16: "h",
    datatypes.INTEGER32: "i",
    datatypes.INTEGER64: "q",
    datatypes.UNSIGNED8: "B",
    datatypes.UNSIGNED16: "H",
    datatypes.UNSIGNED32: "I",
    datatypes.UNSIGNED64: "Q",
    datatypes.REAL32: "f",
    datatypes.REAL64: "d",
}
#: The odd-width integers: type → (bits, signed).
_ODD: dict[int, tuple[int, bool]] = {
    datatypes.INTEGER24: (24, True),
    datatypes.INTEGER40: (40, True),
    datatypes.INTEGER48: (48, True),
    datatypes.INTEGER56: (56, True),
    datatypes.UNSIGNED24: (24, False),
    datatypes.UNSIGNED40: (40, False),
    datatypes.UNSIGNED48: (48, False),
    datatypes.UNSIGNED56: (56, False),
}
_WIDTH_BITS: dict[int, int] = {
    t: struct.calcsize("<" + f) * 8 for t, f in _FORMATS.items()
} | {t: bits for t, (bits, _) in _ODD.items()}
MAX_PDO_BITS = 64


def mapping_value(index: int, subindex: int, bits: int) -> int:
    """One PDO mapping entry as CiA 301 writes it: ``index << 16 | subindex << 8 | bits``."""
    return (index << 16) | (subindex << 8) | bits


@dataclass(frozen=True)
class PdoEntry:
    """One mapped object: where it lives in the object dictionary, its type and width."""

    index: int
    subindex: int
    data_type: int
    bits: int
    name: str = ""

    @property
    def mapping_value(self) -> int:
        return mapping_value(self.index, self.subindex, self.bits)

    @property
    def is_float(self) -> bool:
        return self.data_type in datatypes.FLOAT_TYPES

    def __str__(self) -> str:
        label = f" {self.name}" if self.name else ""
        return f"0x{self.index:04X}sub{self.subindex}{label} ({self.bits} bits)"

    @classmethod
    def of(cls, var: ODVariable, bits: int | None = None) -> PdoEntry:
        """The entry of an object-dictionary variable (``bits``: the mapping's length,
        which must be the type's width)."""
        data_type = var.data_type
        if data_type not in _WIDTH_BITS:
            raise Cia301Error(
                f"0x{var.index:04X}sub{var.subindex} {var.name!r}: data type "
                f"{data_type!r} cannot be mapped into a PDO by this codec")
        width = _WIDTH_BITS[data_type]
        if bits is not None and bits != width and not (
                data_type == datatypes.BOOLEAN and bits == 1):
            raise Cia301Error(
                f"0x{var.index:04X}sub{var.subindex} {var.name!r}: mapped with {bits} bits, "
                f"its type is {width} bits wide (bit-level mappings are not supported)")
        return cls(var.index, var.subindex, data_type, width, var.name)


def _odd_decoder(raw: Callable[[bytes | bytearray], tuple[Any, ...]],
                 odd: Sequence[tuple[int, bool]]
                 ) -> Callable[[bytes | bytearray], tuple[Any, ...]]:
    """Wrap ``raw`` (an unpack) to turn the odd-width fields (given as ``(position,
    signed)``) from bytes into ints."""
    def decode(data: bytes | bytearray) -> tuple[Any, ...]:
        values = list(raw(data))
        for pos, signed in odd:
            values[pos] = int.from_bytes(values[pos], "little", signed=signed)
        return tuple(values)
    return decode


def _odd_encoder(raw: Callable[..., bytes], odd: Sequence[tuple[int, int, bool]]
                 ) -> Callable[..., bytes]:
    """Wrap ``raw`` (a pack) to turn the odd-width fields (``(position, bytes, signed)``)
    from ints into bytes."""
    def encode(*values: Any) -> bytes:
        packed = list(values)
        for pos, width, signed in odd:
            try:
                packed[pos] = int(packed[pos]).to_bytes(width, "little", signed=signed)
            except OverflowError as exc:
                raise Cia301Error(
                    f"PDO field {pos}: {values[pos]!r} does not fit {width * 8} bits") from exc
        return raw(*packed)
    return encode


class PdoCodec:
    """The layout of one PDO, compiled once.

    ``decode(data)`` → the mapped values in mapping order (ints, floats, bools): one
    ``struct.unpack``; the caller checks ``len(data) == codec.size`` first (a wrong length
    raises :class:`struct.error`). ``encode(*values)`` → the frame's data bytes (raises
    :class:`struct.error` or :class:`~drivers.errors.Cia301Error` for a value that does
    not fit). :meth:`position` finds a mapped object's place in the tuple.
    """

    decode: Callable[[bytes | bytearray], tuple[Any, ...]]
    encode: Callable[..., bytes]

    def __init__(self, entries: Iterable[PdoEntry]) -> None:
        self.entries: tuple[PdoEntry, ...] = tuple(entries)
        bits = sum(e.bits for e in self.entries)
        if bits > MAX_PDO_BITS:
            raise Cia301Error(
                f"PDO mapping of {bits} bits exceeds {MAX_PDO_BITS}: "
                + ", ".join(str(e) for e in self.entries))
        fmt = "<"
        odd_dec: list[tuple[int, bool]] = []
        odd_enc: list[tuple[int, int, bool]] = []
        for pos, entry in enumerate(self.entries):
            if entry.data_type in _ODD:
                width, signed = _ODD[entry.data_type]
                fmt += f"{width // 8}s"
                odd_dec.append((pos, signed))
                odd_enc.append((pos, width // 8, signed))
            else:
                fmt += _FORMATS[entry.data_type]
        self.struct = struct.Struct(fmt)
        self.size: int = self.struct.size
        self._where = {(e.index, e.subindex): pos for pos, e in enumerate(self.entries)}
        # The plain case is the bound methods themselves: nothing between the frame and
        # the unpack.
        self.decode = (_odd_decoder(self.struct.unpack, odd_dec) if odd_dec
                       else self.struct.unpack)
        self.encode = _odd_encoder(self.struct.pack, odd_enc) if odd_enc else self.struct.pack

    # -- construction ------------------------------------------------------------------
    @classmethod
    def from_variables(cls, variables: Iterable[ODVariable]) -> PdoCodec:
        """The layout of these object-dictionary variables, in this order."""
        return cls(PdoEntry.of(v) for v in variables)

    @classmethod
    def from_map(cls, pdo_map: PdoMap) -> PdoCodec:
        """The layout of a ``canopen`` PDO map (after its ``read()`` or set up locally)."""
        return cls(PdoEntry.of(v.od, v.length) for v in pdo_map.map)

    @classmethod
    def from_mapping(cls, od: ObjectDictionary, values: Iterable[int]) -> PdoCodec:
        """The layout the raw mapping entries ``values`` (as read back from the device's
        0x1A00.. sub 1..n) describe, each object looked up in ``od``."""
        entries = []
        for value in values:
            index, subindex, bits = value >> 16, (value >> 8) & 0xFF, value & 0xFF
            var = od.get_variable(index, subindex)
            if var is None:
                raise Cia301Error(
                    f"PDO mapping entry 0x{value:08X}: object 0x{index:04X}sub{subindex} is "
                    "not in the object dictionary")
            entries.append(PdoEntry.of(var, bits))
        return cls(entries)

    # -- queries -----------------------------------------------------------------------
    def position(self, index: int, subindex: int = 0) -> int | None:
        """Where object ``index``/``subindex`` is in a decoded tuple, or None if unmapped."""
        return self._where.get((index, subindex))

    def entry(self, index: int, subindex: int = 0) -> PdoEntry | None:
        pos = self.position(index, subindex)
        return None if pos is None else self.entries[pos]

    def mapping_values(self) -> list[int]:
        """The raw mapping entries (0x1A00.. sub 1..n) that describe this layout."""
        return [e.mapping_value for e in self.entries]

    def __eq__(self, other: object) -> bool:
        return isinstance(other, PdoCodec) and other.entries == self.entries

    def __hash__(self) -> int:
        return hash(self.entries)

    def __repr__(self) -> str:
        return f"PdoCodec({', '.join(str(e) for e in self.entries)})"
