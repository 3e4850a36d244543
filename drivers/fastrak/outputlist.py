"""Output lists, data formats and units: what a data record contains and how long it is.

A FASTRAK data record is a 3-byte header (``0``, the station digit, the error/BIT letter or a
space) followed by the items of that station's output list, in the order given to the ``O``
command, with no separators (fields can run together: ``0.5225-0.7601``). The byte size of
each item depends on the data format (``F`` ASCII, ``f`` binary IEEE-754). This module holds
the item table and :class:`OutputList`; :mod:`fastrak.codec` compiles them into decoders.

Sizes follow the Polhemus manual (OPM00PI002 Rev. G) where it is explicit; where only the
public drivers say something (stylus item 16, extended items 52-61 in binary, the 16-bit
items 18-20), the choice is documented on the item and in ``docs/fastrak.md``.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from fastrak.errors import OutputListError

CM_PER_INCH = 2.54
MAX_ITEMS = 32
"""The device accepts at most 32 items in an output list."""
MAX_RECORD_PAYLOAD = 254
"""... and at most 254 bytes of items (the 3-byte header not counted)."""
STATIONS: tuple[int, ...] = (1, 2, 3, 4)


class Format(enum.Enum):
    """The data format: ``F`` (ASCII, the power-up default) or ``f`` (binary IEEE-754)."""

    ASCII = "ascii"
    BINARY = "binary"

    @property
    def command(self) -> bytes:
        return b"F" if self is Format.ASCII else b"f"


class Units(enum.Enum):
    """Position units: ``U`` inches (the power-up default) or ``u`` centimetres."""

    INCHES = "in"
    CM = "cm"

    @property
    def command(self) -> bytes:
        return b"U" if self is Units.INCHES else b"u"

    @property
    def to_cm(self) -> float:
        """Multiply a position in these units by this to get cm."""
        return CM_PER_INCH if self is Units.INCHES else 1.0

    @classmethod
    def parse(cls, text: str) -> Units:
        t = text.strip().lower()
        if t in ("in", "inch", "inches"):
            return cls.INCHES
        if t in ("cm", "centimetre", "centimetres", "centimeter", "centimeters"):
            return cls.CM
        raise OutputListError(f"units must be 'in' or 'cm'; got {text!r}")


class FieldKind(enum.Enum):
    """How one value (or a literal item) is laid out in the record."""

    FIXED2 = "fixed2"  # ASCII %7.2f: positions, angles
    FIXED4 = "fixed4"  # ASCII %7.4f: direction cosines, quaternion
    EXT = "ext"  # ASCII extended precision: sign, d.ddddd, E, sign, dd, blank (13)
    FLOAT32 = "float32"  # binary IEEE-754 single, least-significant byte first
    BITS16 = "bits16"  # 16-bit format: 2 bytes of 7 data bits each
    STYLUS = "stylus"  # stylus switch
    SPACE = "space"  # literal b" "
    CRLF = "crlf"  # literal b"\r\n"


_WIDTH: dict[FieldKind, int] = {
    FieldKind.FIXED2: 7,
    FieldKind.FIXED4: 7,
    FieldKind.EXT: 13,
    FieldKind.FLOAT32: 4,
    FieldKind.BITS16: 2,
}


@dataclass(frozen=True)
class Item:
    """One output-list item.

    ``quantity`` is what the values mean (``position``, ``relative``, ``euler`` (azimuth,
    elevation, roll, degrees), ``x_axis``/``y_axis``/``z_axis`` (direction cosines),
    ``quaternion`` (scalar first), ``stylus``), None for the literal items 0 and 1.
    ``ascii``/``binary`` give the field kind in each format (None: not available).
    ``scale16`` is the full-scale value of the 16-bit items (value = int16 * scale / 32768).
    """

    code: int
    name: str
    quantity: str | None
    count: int
    ascii: FieldKind | None
    binary: FieldKind
    scale16: float = 0.0
    confirmed: bool = True

    def kind(self, fmt: Format) -> FieldKind:
        k = self.ascii if fmt is Format.ASCII else self.binary
        if k is None:
            raise OutputListError(
                f"output-list item {self.code} ({self.name}) exists only in binary format "
                "(send 'f' first, or drop the item)"
            )
        return k

    def size(self, fmt: Format) -> int:
        """Bytes the item takes in a record of format ``fmt``."""
        k = self.kind(fmt)
        if k is FieldKind.SPACE:
            return 1
        if k is FieldKind.CRLF:
            return 2
        if k is FieldKind.STYLUS:
            return 1 if fmt is Format.ASCII else 2
        return self.count * _WIDTH[k]


def _items() -> dict[int, Item]:
    F2, F4, EX, FL, B16 = (
        FieldKind.FIXED2,
        FieldKind.FIXED4,
        FieldKind.EXT,
        FieldKind.FLOAT32,
        FieldKind.BITS16,
    )
    table = [
        Item(0, "space", None, 0, FieldKind.SPACE, FieldKind.SPACE),
        Item(1, "crlf", None, 0, FieldKind.CRLF, FieldKind.CRLF),
        Item(2, "position", "position", 3, F2, FL),
        Item(3, "relative position", "relative", 3, F2, FL),
        Item(4, "azimuth, elevation, roll", "euler", 3, F2, FL),
        Item(5, "x direction cosines", "x_axis", 3, F4, FL),
        Item(6, "y direction cosines", "y_axis", 3, F4, FL),
        Item(7, "z direction cosines", "z_axis", 3, F4, FL),
        Item(11, "quaternion", "quaternion", 4, F4, FL),
        # ASCII width 1 (the manual's "x" field, FreeVR); binary 2 bytes, the second the
        # ASCII state (VRPN, VRUI, ATAMAI). Not verified on hardware.
        Item(16, "stylus switch", "stylus", 1, FieldKind.STYLUS, FieldKind.STYLUS, confirmed=False),
        # 16-bit format (VESS, ATAMAI, InterSense): scale from the IS-900 manual; position
        # full scale 118.11 in (300 cm). Not verified on a FASTRAK.
        Item(18, "16-bit position", "position", 3, None, B16, scale16=118.11, confirmed=False),
        Item(19, "16-bit angles", "euler", 3, None, B16, scale16=180.0, confirmed=False),
        Item(20, "16-bit quaternion", "quaternion", 4, None, B16, scale16=1.0, confirmed=False),
        Item(50, "space", None, 0, FieldKind.SPACE, FieldKind.SPACE),
        Item(51, "crlf", None, 0, FieldKind.CRLF, FieldKind.CRLF),
        # extended precision: 13 ASCII characters a value; 4-byte floats in binary (GT/JD).
        Item(52, "extended position", "position", 3, EX, FL, confirmed=False),
        Item(53, "extended relative position", "relative", 3, EX, FL, confirmed=False),
        Item(54, "extended angles", "euler", 3, EX, FL, confirmed=False),
        Item(55, "extended x direction cosines", "x_axis", 3, EX, FL, confirmed=False),
        Item(56, "extended y direction cosines", "y_axis", 3, EX, FL, confirmed=False),
        Item(57, "extended z direction cosines", "z_axis", 3, EX, FL, confirmed=False),
        Item(61, "extended quaternion", "quaternion", 4, EX, FL, confirmed=False),
    ]
    return {it.code: it for it in table}


ITEMS: Mapping[int, Item] = _items()
"""Every output-list item this driver understands, by item number."""

QUANTITY_COUNT: Mapping[str, int] = {
    "position": 3,
    "relative": 3,
    "euler": 3,
    "x_axis": 3,
    "y_axis": 3,
    "z_axis": 3,
    "quaternion": 4,
    "stylus": 1,
}


@dataclass(frozen=True)
class OutputList:
    """The items of one station's output list, in order (the ``O`` command's parameters).

    The power-up default is ``2,4,1`` (position, Euler angles, CR LF): 47 bytes in ASCII,
    29 in binary.
    """

    items: tuple[int, ...] = (2, 4, 1)

    def __post_init__(self) -> None:
        items = tuple(int(i) for i in self.items)
        object.__setattr__(self, "items", items)
        if not items:
            raise OutputListError("an output list needs at least one item")
        if len(items) > MAX_ITEMS:
            raise OutputListError(
                f"an output list holds at most {MAX_ITEMS} items; got {len(items)}"
            )
        unknown = [i for i in items if i not in ITEMS]
        if unknown:
            raise OutputListError(
                f"unknown output-list item {unknown[0]} (known: {', '.join(map(str, ITEMS))})"
            )

    @classmethod
    def parse(cls, text: str | Iterable[int]) -> OutputList:
        """``"2,4,1"`` (or ``"2 4 1"``, or a sequence of ints) to an :class:`OutputList`."""
        if not isinstance(text, str):
            return cls(tuple(int(i) for i in text))
        parts = [p for p in text.replace(",", " ").split() if p]
        try:
            items = tuple(int(p) for p in parts)
        except ValueError:
            raise OutputListError(
                f"an output list is comma-separated item numbers such as '2,4,1'; got {text!r}"
            ) from None
        return cls(items)

    def __str__(self) -> str:
        return ",".join(map(str, self.items))

    def record_length(self, fmt: Format) -> int:
        """Bytes in one data record (header included) in format ``fmt``."""
        return 3 + sum(ITEMS[i].size(fmt) for i in self.items)

    def check(self, fmt: Format) -> None:
        """Raise :class:`OutputListError` if the list cannot be used with ``fmt``."""
        payload = self.record_length(fmt) - 3
        if payload > MAX_RECORD_PAYLOAD:
            raise OutputListError(
                f"output list {self} takes {payload} bytes in {fmt.value}; "
                f"the device allows {MAX_RECORD_PAYLOAD}"
            )

    @property
    def quantities(self) -> tuple[str, ...]:
        """The quantities the list carries, in order (first occurrence)."""
        seen: list[str] = []
        for i in self.items:
            q = ITEMS[i].quantity
            if q is not None and q not in seen:
                seen.append(q)
        return tuple(seen)

    @property
    def terminated(self) -> bool:
        """True when records end in CR LF (the list ends with item 1 or 51)."""
        return self.items[-1] in (1, 51)


DEFAULT_OUTPUT_LIST = OutputList((2, 4, 1))


@dataclass(frozen=True)
class RecordFormat:
    """Everything needed to read a station's records: output list, data format, units."""

    output_list: OutputList = DEFAULT_OUTPUT_LIST
    format: Format = Format.ASCII
    units: Units = Units.INCHES
    _slices: dict[str, tuple[int, int]] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        self.output_list.check(self.format)
        for i in self.output_list.items:
            ITEMS[i].kind(self.format)  # raises for 16-bit items in ASCII
        # where each quantity's values sit in the flattened value vector (first occurrence)
        pos = 0
        for i in self.output_list.items:
            it = ITEMS[i]
            if it.quantity is not None and it.quantity not in self._slices:
                self._slices[it.quantity] = (pos, pos + it.count)
            pos += it.count

    @property
    def length(self) -> int:
        """Bytes in one record."""
        return self.output_list.record_length(self.format)

    @property
    def value_count(self) -> int:
        """Values in one record (all items, in order)."""
        return sum(ITEMS[i].count for i in self.output_list.items)

    def slice_of(self, quantity: str) -> tuple[int, int] | None:
        """``(start, stop)`` of ``quantity`` in the flattened value vector, or None."""
        return self._slices.get(quantity)


__all__ = [
    "CM_PER_INCH",
    "DEFAULT_OUTPUT_LIST",
    "ITEMS",
    "MAX_ITEMS",
    "MAX_RECORD_PAYLOAD",
    "QUANTITY_COUNT",
    "STATIONS",
    "FieldKind",
    "Format",
    "Item",
    "OutputList",
    "RecordFormat",
    "Units",
]
