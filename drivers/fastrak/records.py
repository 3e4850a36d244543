"""What the decoder hands out: data records, reply records, and the status record.

Values stay in the device's units (``Record.format.units``); the ``*_cm`` properties
convert. Angles are degrees; the quaternion is scalar first; direction cosines are the rows
of the attitude matrix (item 5 = x components of the receiver's x, y, z axes).
"""

from __future__ import annotations

from dataclasses import dataclass

from fastrak.errors import ReplyError
from fastrak.outputlist import Format, OutputList, RecordFormat, Units

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

NO_ERROR = " "
OUT_OF_MOTION_BOX = "x"
"""The BIT letter of a receiver outside the motion box: its values must not be trusted."""

BIT_LETTERS: dict[str, str] = {
    "a": "self-calibration",
    "b": "self-calibration",
    "c": "self-calibration",
    "d": "self-calibration",
    "e": "self-calibration",
    "f": "self-calibration",
    "g": "self-calibration",
    "j": "signal saturation",
    "k": "low signal",
    "l": "maximum element zero",
    "m": "EEPROM checksum",
    "s": "position vector reset",
    "t": "compensation error",
    "u": "compensation error",
    "v": "no CRT sync",
    "w": "EEPROM write error",
    "x": "receiver out of the motion box",
    "y": "Euler angles outside the envelope",
}
"""Meaning of the lower-case BIT letters (manual p. 76); upper case are hardware faults."""


def describe_error(letter: str) -> str:
    """A short description of a record's error/BIT letter."""
    if letter == NO_ERROR:
        return "no error"
    if letter in BIT_LETTERS:
        return BIT_LETTERS[letter]
    if "A" <= letter <= "Z":
        return "hardware self-test fault"
    return "unknown BIT letter"


@dataclass(slots=True)
class Record:
    """One data record of one station (treat it as immutable).

    ``values`` holds every value of the output list, flattened in item order (items 0 and 1
    contribute none; see :meth:`RecordFormat.slice_of`). ``raw`` is the exact bytes it was
    decoded from; ``t`` the monotonic read time of its first byte in seconds (None when the
    bytes came without a time), ``offset`` that byte's position in the stream.
    """

    station: int
    error: str
    values: tuple[float, ...]
    format: RecordFormat
    raw: bytes = b""
    t: float | None = None
    offset: int = -1

    @property
    def ok(self) -> bool:
        """True when the device reported no error for this record."""
        return self.error == NO_ERROR

    @property
    def out_of_motion_box(self) -> bool:
        """True when the receiver is outside the motion box (BIT letter ``x``)."""
        return self.error == OUT_OF_MOTION_BOX

    def _get(self, quantity: str) -> tuple[float, ...] | None:
        s = self.format.slice_of(quantity)
        return None if s is None else self.values[s[0] : s[1]]

    @property
    def position(self) -> Vec3 | None:
        """x, y, z in the device's units (items 2, 52 or 18), or None."""
        v = self._get("position")
        return None if v is None else (v[0], v[1], v[2])

    @property
    def position_cm(self) -> Vec3 | None:
        """x, y, z in cm, or None."""
        v = self._get("position")
        if v is None:
            return None
        k = self.format.units.to_cm
        return (v[0] * k, v[1] * k, v[2] * k)

    @property
    def relative(self) -> Vec3 | None:
        v = self._get("relative")
        return None if v is None else (v[0], v[1], v[2])

    @property
    def euler(self) -> Vec3 | None:
        """Azimuth, elevation, roll in degrees (items 4, 54 or 19), or None."""
        v = self._get("euler")
        return None if v is None else (v[0], v[1], v[2])

    @property
    def quaternion(self) -> Quat | None:
        """q0 (scalar), q1, q2, q3 (items 11, 61 or 20), or None."""
        v = self._get("quaternion")
        return None if v is None else (v[0], v[1], v[2], v[3])

    @property
    def x_axis(self) -> Vec3 | None:
        v = self._get("x_axis")
        return None if v is None else (v[0], v[1], v[2])

    @property
    def y_axis(self) -> Vec3 | None:
        v = self._get("y_axis")
        return None if v is None else (v[0], v[1], v[2])

    @property
    def z_axis(self) -> Vec3 | None:
        v = self._get("z_axis")
        return None if v is None else (v[0], v[1], v[2])

    @property
    def stylus(self) -> int | None:
        v = self._get("stylus")
        return None if v is None else int(v[0])

    def encode(self) -> bytes:
        """The bytes the device sends for these values (see :func:`fastrak.codec.encode_record`)."""
        from fastrak.codec import encode_record

        return encode_record(self.station, self.values, self.format, error=self.error)


@dataclass(frozen=True, slots=True)
class Reply:
    """A ``2``-record: the device's answer to a command (ASCII, ends in CR LF).

    ``kind`` is the sub-type letter (``S`` status, ``O`` output list, ``l`` station state,
    ``E`` error, ...), ``station`` the station digit (None when blank), ``body`` the text
    between the 3-byte prefix and CR LF.
    """

    kind: str
    station: int | None
    body: str
    raw: bytes
    t: float | None = None
    offset: int = -1


@dataclass(frozen=True)
class StatusRecord:
    """The 55-byte reply to ``S`` (manual pp. 73-74)."""

    flags: int
    bit_error: int | None
    id_tag: str
    sensor_map: str
    firmware: str
    system_id: str
    station: int | None = None

    @property
    def binary(self) -> bool:
        return bool(self.flags & 0x1)

    @property
    def metric(self) -> bool:
        return bool(self.flags & 0x2)

    @property
    def compensation(self) -> bool:
        return bool(self.flags & 0x4)

    @property
    def continuous(self) -> bool:
        return bool(self.flags & 0x8)

    @property
    def format(self) -> Format:
        return Format.BINARY if self.binary else Format.ASCII

    @property
    def units(self) -> Units:
        return Units.CM if self.metric else Units.INCHES


STATUS_LENGTH = 55


def parse_status(reply: Reply) -> StatusRecord:
    """Parse the reply to ``S``; raise :class:`ReplyError` naming the bad field."""
    raw = reply.raw
    if reply.kind != "S":
        raise ReplyError(f"expected a status record ('2?S...'); got kind {reply.kind!r}: {raw!r}")
    if len(raw) != STATUS_LENGTH:
        raise ReplyError(f"a status record has {STATUS_LENGTH} bytes; got {len(raw)}: {raw!r}")
    text = raw.decode("ascii")
    try:
        flags = int(text[3:6], 16)
    except ValueError:
        raise ReplyError(
            f"status flags (bytes 4-6) are not hex: {text[3:6]!r} in {raw!r}"
        ) from None
    bit = text[6:9]
    if bit.strip():
        try:
            bit_error: int | None = int(bit)
        except ValueError:
            raise ReplyError(f"status BIT error (bytes 7-9) is not a number: {bit!r}") from None
    else:
        bit_error = None
    return StatusRecord(
        flags=flags,
        bit_error=bit_error,
        id_tag=text[10:12],
        sensor_map=text[12],
        firmware=text[15:21].strip(),
        system_id=text[21:53].rstrip(),
        station=reply.station,
    )


def parse_station_states(reply: Reply) -> tuple[bool, bool, bool, bool]:
    """Parse the reply to ``l<s>`` (``21l1010``): which of stations 1-4 are on."""
    flags = reply.body[:4]
    if reply.kind != "l" or len(flags) != 4 or any(c not in "01" for c in flags):
        raise ReplyError(f"expected a station-state record like '21l1010'; got {reply.raw!r}")
    return (flags[0] == "1", flags[1] == "1", flags[2] == "1", flags[3] == "1")


def parse_output_list_reply(reply: Reply) -> OutputList:
    """Parse the reply to ``O<s>`` (``21O 2 4 1``: 2-character item numbers)."""
    if reply.kind != "O":
        raise ReplyError(f"expected an output-list record like '21O 2 4 1'; got {reply.raw!r}")
    body = reply.body.rstrip()
    if len(body) % 2:
        body = " " + body
    try:
        items = tuple(int(body[i : i + 2]) for i in range(0, len(body), 2))
    except ValueError:
        raise ReplyError(f"output-list record has a non-numeric item: {reply.raw!r}") from None
    return OutputList(items)


__all__ = [
    "BIT_LETTERS",
    "NO_ERROR",
    "OUT_OF_MOTION_BOX",
    "STATUS_LENGTH",
    "Quat",
    "Record",
    "Reply",
    "StatusRecord",
    "Vec3",
    "describe_error",
    "parse_output_list_reply",
    "parse_station_states",
    "parse_status",
]
