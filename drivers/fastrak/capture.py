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

import datetime as _dt
import json
import math
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

from fastrak.errors import CaptureError

MAGIC = b"FASTRAK-CAPTURE 1\n"
CHUNK = struct.Struct("<dIB")
RX = 0
TX = 1


@dataclass(frozen=True)
class Chunk:
    """One read (``direction`` RX) or write (TX): monotonic time ``t`` (s, NaN if unknown)."""

    t: float
    data: bytes
    direction: int = RX


@dataclass
class Capture:
    """A capture read back: its settings and chunks."""

    metadata: dict[str, Any]
    chunks: list[Chunk] = field(default_factory=list)
    plain: bool = False
    truncated_bytes: int = 0
    path: str | None = None

    def received(self) -> Iterator[Chunk]:
        """The chunks received from the device, in order."""
        return (c for c in self.chunks if c.direction == RX)

    @property
    def rx_bytes(self) -> int:
        return sum(len(c.data) for c in self.received())


def read_capture(path: str | os.PathLike[str]) -> Capture:
    """Read a capture file (or a plain byte dump); raise :class:`CaptureError` if malformed."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise CaptureError(f"cannot read: {exc.strerror or exc}", path=str(p)) from exc
    return parse_capture(raw, path=str(p))


def parse_capture(raw: bytes, *, path: str | None = None) -> Capture:
    if not raw.startswith(MAGIC):
        return Capture(metadata={}, chunks=[Chunk(math.nan, raw, RX)], plain=True, path=path)
    end = raw.find(b"\n", len(MAGIC))
    if end < 0:
        raise CaptureError("header line (JSON) is not terminated", path=path, offset=len(MAGIC))
    try:
        meta = json.loads(raw[len(MAGIC) : end].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CaptureError(f"header line is not JSON: {exc}", path=path, offset=len(MAGIC)) from exc
    if not isinstance(meta, dict):
        raise CaptureError("header line must be a JSON object", path=path, offset=len(MAGIC))
    pos = end + 1
    chunks: list[Chunk] = []
    n = len(raw)
    while pos < n:
        if pos + CHUNK.size > n:
            break
        t, size, direction = CHUNK.unpack_from(raw, pos)
        if direction not in (RX, TX):
            raise CaptureError(
                f"chunk direction must be 0 (received) or 1 (sent); got {direction}",
                path=path,
                offset=pos + 12,
            )
        if pos + CHUNK.size + size > n:
            break
        start = pos + CHUNK.size
        chunks.append(Chunk(float(t), raw[start : start + size], direction))
        pos = start + size
    return Capture(metadata=meta, chunks=chunks, truncated_bytes=n - pos, path=path)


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


__all__ = [
    "CHUNK",
    "MAGIC",
    "RX",
    "TX",
    "Capture",
    "CaptureWriter",
    "Chunk",
    "parse_capture",
    "read_capture",
]
