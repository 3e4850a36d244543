"""The raw-capture format: what the device sent, byte for byte, with read times.

A capture file is::

    b"FASTRAK-CAPTURE 1\\n"                 magic line (format version 1)
    {"clock": "monotonic", ...}\\n          one line of JSON: the settings (see below)
    chunk, chunk, ...                      until the end of the file

and each chunk is a 13-byte little-endian header ``<dIB`` — ``t`` (float64, the monotonic
clock in seconds when the read returned), ``n`` (uint32, byte count), ``direction`` (0 =
received from the device, 1 = sent to it) — followed by the ``n`` bytes. Chunks are exactly
the reads the host made, so decoding a capture reproduces what the live driver saw,
including the read times.

The JSON header holds at least ``clock`` (``"monotonic"``) and ``started_utc`` (ISO 8601);
the recorder adds ``port``, ``baud``, ``format`` (``ascii``/``binary``), ``units``
(``in``/``cm``), ``stations`` and ``output_lists`` (station -> ``"2,4,1"``) so that a capture
decodes without flags.

Any file that does not start with the magic line is read as a *plain byte dump* (such as a
logger's ``rawlog.raw``): one received chunk without a time.

A capture cut short (the recorder killed mid-write) reads up to its last complete chunk;
:attr:`Capture.truncated_bytes` says how much of the tail was incomplete.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import functools
import itertools
import json
import math
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, NamedTuple

import numpy as np
from numpy.typing import NDArray

from fastrak.codec import Decoder, DecoderStats, RecordTable
from fastrak.errors import CaptureError, FastrakError
from fastrak.outputlist import Format, OutputList, RecordFormat, Units

MAGIC = b"FASTRAK-CAPTURE 1\n"
CHUNK = struct.Struct("<dIB")
RX = 0
TX = 1


class Chunk(NamedTuple):
    """One read (``direction`` RX) or write (TX): monotonic time ``t`` (s, NaN if unknown).

    A named tuple, not a dataclass: a capture holds one per read (an hour at 30 Hz is
    108,000), and a tuple is made four times faster.
    """

    t: float
    data: bytes
    direction: int = RX


@dataclass(eq=False)
class Capture:
    """A capture read back: its settings, and its chunks as columns over the file's bytes.

    Chunk ``i`` is ``raw[starts[i] : starts[i] + sizes[i]]``, read (or written) at
    ``times[i]`` in ``directions[i]``. :attr:`chunks` makes them :class:`Chunk` objects on
    first use; :meth:`received_columns` hands the received ones to a decoder without that.
    """

    metadata: dict[str, Any]
    raw: bytes
    starts: NDArray[np.int64]
    sizes: NDArray[np.int64]
    times: NDArray[np.float64]
    directions: NDArray[np.uint8]
    plain: bool = False
    truncated_bytes: int = 0
    path: str | None = None

    @functools.cached_property
    def chunks(self) -> list[Chunk]:
        """Every chunk, in order."""
        raw = self.raw
        return [
            Chunk(t, raw[s : s + n], d)
            for s, n, t, d in zip(
                self.starts.tolist(),
                self.sizes.tolist(),
                self.times.tolist(),
                self.directions.tolist(),
                strict=True,
            )
        ]

    def received_columns(self) -> tuple[bytes, NDArray[np.int64], NDArray[np.float64]]:
        """The received chunks as a decoder takes them (:meth:`Decoder.feed_table_reads`):
        their bytes one after another, their sizes, their read times."""
        rx = self.directions == RX
        starts, sizes = self.starts[rx], self.sizes[rx]
        if len(starts) == 1:
            s, n = int(starts[0]), int(sizes[0])
            data = self.raw if (s, n) == (0, len(self.raw)) else self.raw[s : s + n]
        else:
            from fastrak.capturescan import gather

            data = gather(self.raw, starts, sizes)
        return data, sizes, self.times[rx]

    @property
    def rx_bytes(self) -> int:
        return int(self.sizes[self.directions == RX].sum())


def read_capture(path: str | os.PathLike[str]) -> Capture:
    """Read a capture file (or a plain byte dump); raise :class:`CaptureError` if malformed."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise CaptureError(f"cannot read: {exc.strerror or exc}", path=str(p)) from exc
    return parse_capture(raw, path=str(p))


MAX_HEADER_BYTES = 64 << 10
"""Longest JSON header line read (a recorder writes a few hundred bytes)."""
MAX_HEADER_DEPTH = 16
"""Deepest nesting of arrays and objects accepted in the JSON header (the recorder's is 2)."""


def _nesting(text: bytes) -> int:
    """The deepest ``[``/``{`` nesting of JSON text, outside strings (an upper bound of
    what ``json.loads`` would recurse into), found without recursing."""
    depth = deepest = 0
    in_str = esc = False
    for b in text:
        if in_str:
            if esc:
                esc = False
            elif b == 0x5C:  # backslash
                esc = True
            elif b == 0x22:
                in_str = False
        elif b == 0x22:
            in_str = True
        elif b in (0x5B, 0x7B):
            depth += 1
            deepest = max(deepest, depth)
        elif b in (0x5D, 0x7D):
            depth -= 1
    return deepest


def parse_capture(raw: bytes, *, path: str | None = None) -> Capture:
    if not raw.startswith(MAGIC):
        return Capture(
            {}, raw, np.array([0], np.int64), np.array([len(raw)], np.int64), np.array([math.nan]),
            np.array([RX], np.uint8), plain=True, path=path,
        )  # fmt: skip
    end = raw.find(b"\n", len(MAGIC), len(MAGIC) + MAX_HEADER_BYTES + 1)
    if end < 0:
        if len(raw) > len(MAGIC) + MAX_HEADER_BYTES:
            raise CaptureError(
                f"header line (JSON) is longer than {MAX_HEADER_BYTES} bytes",
                path=path,
                offset=len(MAGIC),
            )
        raise CaptureError("header line (JSON) is not terminated", path=path, offset=len(MAGIC))
    text = raw[len(MAGIC) : end]
    depth = _nesting(text)
    if depth > MAX_HEADER_DEPTH:
        raise CaptureError(
            f"header line (JSON) is nested {depth} deep; at most {MAX_HEADER_DEPTH} allowed",
            path=path,
            offset=len(MAGIC),
        )
    try:
        meta = json.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise CaptureError(f"header line is not JSON: {exc}", path=path, offset=len(MAGIC)) from exc
    if not isinstance(meta, dict):
        raise CaptureError("header line must be a JSON object", path=path, offset=len(MAGIC))
    from fastrak.capturescan import chunk_heads

    heads, pos, bad = chunk_heads(raw, end + 1)
    if bad >= 0:
        raise CaptureError(
            f"chunk direction must be 0 (received) or 1 (sent); got {raw[bad + 12]}",
            path=path,
            offset=bad + 12,
        )
    # the headers' fields as columns: (chunks, 13) bytes, viewed as <d, <I and B
    head = np.frombuffer(raw, np.uint8)[heads[:, None] + np.arange(CHUNK.size)]
    times = head[:, :8].copy().view("<f8").reshape(-1).astype(np.float64, copy=False)
    sizes = head[:, 8:12].copy().view("<u4").reshape(-1).astype(np.int64)
    return Capture(
        meta,
        raw,
        heads + CHUNK.size,
        sizes,
        times,
        head[:, 12].copy(),
        truncated_bytes=len(raw) - pos,
        path=path,
    )


class CaptureWriter:
    """Append chunks to a capture file.

    ``metadata`` goes into the JSON header (``clock`` and ``started_utc`` are added). The
    file is flushed after every chunk so a killed recorder loses at most the chunk in
    progress.
    """

    def __init__(self, path: str | os.PathLike[str], metadata: dict[str, Any] | None = None):
        self.path = Path(path)
        meta = {
            "clock": "monotonic",
            "started_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds"),
        }
        meta.update(metadata or {})
        try:
            self._f: BinaryIO | None = open(self.path, "wb")  # noqa: SIM115
        except OSError as exc:
            raise CaptureError(f"cannot write: {exc.strerror or exc}", path=str(path)) from exc
        self._f.write(MAGIC)
        self._f.write(json.dumps(meta, sort_keys=True).encode("utf-8") + b"\n")
        self._f.flush()
        self.bytes_rx = 0
        self.bytes_tx = 0

    def write(self, data: bytes, t: float, direction: int = RX) -> None:
        if self._f is None:
            raise CaptureError("capture already closed", path=str(self.path))
        if not data:
            return
        self._f.write(CHUNK.pack(float(t), len(data), direction))
        self._f.write(data)
        self._f.flush()
        if direction == RX:
            self.bytes_rx += len(data)
        else:
            self.bytes_tx += len(data)

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


# -------------------------------------------------------------------------------------
# decoding a whole capture

PLAIN_DUMP_RATE_HZ = 120.0
_BATCH_BYTES = 4 << 20  # decode a capture's reads a few MB at a time


@dataclass
class DecodedCapture:
    """A capture decoded: the records as columns, the counters, the settings used.

    ``table.t`` is seconds from the first record: from the read times when the capture has
    them (``timed``), else from the 120 Hz tick count (see :func:`decode_capture`);
    ``t0`` the monotonic read time of the first record (NaN for a plain dump).
    """

    table: RecordTable
    stats: DecoderStats
    formats: dict[int, RecordFormat]
    timed: bool
    capture: Capture
    t0: float = math.nan
    phantom_stations: dict[int, int] = dataclasses.field(default_factory=dict)
    """Stations found in so few records that they are damaged station digits (station ->
    records), when the stations were inferred: those records are left out."""

    @property
    def phantom_records(self) -> int:
        return sum(self.phantom_stations.values())


MIN_BAUD, MAX_BAUD = 300, 10_000_000
"""Line rates a capture header may give (the FASTRAK's go from 300 to 115,200 baud)."""


def settings_from_metadata(meta: dict[str, Any], *, path: str | None = None) -> dict[str, Any]:
    """The decoder settings a capture's JSON header records (empty for a plain dump)."""
    out: dict[str, Any] = {}
    try:
        if "format" in meta:
            out["format"] = Format(meta["format"])
        if "units" in meta:
            out["units"] = Units.parse(str(meta["units"]))
        if "output_lists" in meta:
            out["output_lists"] = {
                int(k): OutputList.parse(str(v)) for k, v in dict(meta["output_lists"]).items()
            }
        if "stations" in meta:
            out["stations"] = tuple(int(s) for s in meta["stations"])
        if "baud" in meta:
            baud = meta["baud"]
            if (
                isinstance(baud, bool)
                or not isinstance(baud, int)
                or not MIN_BAUD <= baud <= MAX_BAUD
            ):
                raise ValueError(
                    f"baud must be an integer {MIN_BAUD}..{MAX_BAUD} (bits per second); "
                    f"got {baud!r}"
                )
            out["baud"] = baud
    except (ValueError, TypeError, OverflowError, FastrakError) as exc:
        raise CaptureError(f"capture header has an unusable setting: {exc}", path=path) from exc
    return out


def decode_capture(
    capture: Capture | str | os.PathLike[str],
    *,
    output_list: OutputList | str | None = None,
    format: Format | None = None,
    units: Units | None = None,
    stations: tuple[int, ...] | None = None,
) -> DecodedCapture:
    """Decode every received byte of a capture (or plain dump) into a :class:`RecordTable`.

    Settings given here override those in the capture's header; a plain dump without them
    is taken as the power-up defaults (ASCII, inches, ``2,4,1``). Without ``stations`` (and
    none in the header) the stations are found in a first pass and the stream decoded
    again with exactly those, so a station digit inside garbage does not count as a
    rejected record.

    Times: a capture made by :class:`CaptureWriter` has each read's time, and each record
    gets the time of its first byte (back-dated from the read by the baud rate) minus the
    first record's (made non-decreasing). A plain dump has none; then record ``i`` is put at
    tick ``k_i / 120`` s, ``k`` counting one tick per record plus, where bytes were
    discarded before a record, ``ceil(discarded / record length)`` ticks for the records
    they were, so damage leaves a gap rather than shifting what follows.
    """
    cap = capture if isinstance(capture, Capture) else read_capture(capture)
    meta = settings_from_metadata(cap.metadata, path=cap.path)
    fmt: Format = format or meta.get("format", Format.ASCII)
    un: Units = units or meta.get("units", Units.INCHES)
    lists: OutputList | dict[int, OutputList]
    if output_list is not None:
        lists = (
            output_list if isinstance(output_list, OutputList) else OutputList.parse(output_list)
        )
    else:
        lists = meta.get("output_lists", OutputList((2, 4, 1)))
    st: tuple[int, ...] | None = stations or meta.get("stations")
    baud: int = meta.get("baud", 115200)
    data, sizes, times = cap.received_columns()
    timed = bool(len(sizes)) and bool(np.isfinite(times).all())
    # the reads go to the decoder a few MB at a time: batch j, the reads starting in
    # [j, j + 1) * _BATCH_BYTES
    at = np.append(np.cumsum(sizes) - sizes, len(data))  # where each read starts, and the end
    first = at[:-1] // _BATCH_BYTES
    bounds = [0, *(np.flatnonzero(np.diff(first)) + 1).tolist(), len(sizes)]
    edges = at[bounds].tolist()  # the batches' byte ranges in data

    def run(only: tuple[int, ...] | None) -> tuple[RecordTable, DecoderStats, Decoder]:
        if isinstance(lists, dict):
            use = {s: lists[s] for s in (only or tuple(lists)) if s in lists}
            dec = Decoder(use, format=fmt, units=un, byte_time=10.0 / baud)
        else:
            dec = Decoder(lists, format=fmt, units=un, stations=only, byte_time=10.0 / baud)
        parts = [
            dec.feed_table_reads(data[b:e], sizes[lo:hi], times[lo:hi] if timed else None)
            for (lo, hi), (b, e) in zip(
                itertools.pairwise(bounds), itertools.pairwise(edges), strict=True
            )
        ]
        parts.append(dec.flush_table())
        return RecordTable.concatenate(parts, dec.units), dec.stats, dec

    table, stats, dec = run(st)
    phantom: dict[int, int] = {}
    if st is None and len(table):
        seen, phantom = infer_stations(table.station)
        if seen != tuple(dec.formats):
            table, stats, dec = run(seen)
    t0 = math.nan
    if len(table):
        if timed:
            t = np.maximum.accumulate(table.t)
            t0 = float(t[0])
            table = dataclasses.replace(table, t=t - t0)
        else:
            table = dataclasses.replace(table, t=_tick_times(table, dec))
    return DecodedCapture(table, stats, dict(dec.formats), timed, cap, t0, phantom)


PHANTOM_SHARE = 0.05
"""A station with fewer records than this share of the most frequent station's is taken for
damaged station digits (a FASTRAK reports every active station once a cycle, so the real
ones come in nearly equal numbers)."""


def infer_stations(station: NDArray[np.int8]) -> tuple[tuple[int, ...], dict[int, int]]:
    """The stations a capture really has, from its records' station digits: ``(stations,
    phantoms)``, ``phantoms`` mapping each station dropped as damage to its record count.

    A flipped station digit makes a record of a station that does not exist; a few hundred
    of them among thousands must not make every real frame look incomplete."""
    values, counts = np.unique(station, return_counts=True)
    if not len(values):
        return (), {}
    real = counts >= PHANTOM_SHARE * counts.max()
    phantoms = {int(v): int(c) for v, c in zip(values[~real], counts[~real], strict=True)}
    return tuple(int(v) for v in values[real]), phantoms


def _tick_times(table: RecordTable, dec: Decoder) -> NDArray[np.float64]:
    lengths = np.array([dec.formats[int(s)].length for s in table.station], np.int64)
    off = table.offset
    expected = np.empty_like(off)
    expected[0] = off[0]
    expected[1:] = off[:-1] + lengths[:-1]
    lost = -(-np.maximum(off - expected, 0) // lengths)  # ceil(discarded / length)
    ticks = np.cumsum(1 + lost) - 1
    out: NDArray[np.float64] = ticks / PLAIN_DUMP_RATE_HZ
    return out


__all__ = [
    "CHUNK",
    "MAGIC",
    "PLAIN_DUMP_RATE_HZ",
    "RX",
    "TX",
    "Capture",
    "CaptureWriter",
    "Chunk",
    "DecodedCapture",
    "decode_capture",
    "infer_stations",
    "parse_capture",
    "read_capture",
    "settings_from_metadata",
]
