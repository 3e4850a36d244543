"""Where station samples come from: a CSV recording, a raw capture, or a live FASTRAK.

Every source is an async iterator of :class:`StationChunk` (station samples with their
device times), so the pipeline downstream does not know or care which it is. Recorded
sources are paced by a :class:`~streamprim.service.clock.Pacer` (``--speed``); with
``--speed max`` they hand over large chunks and never sleep, so replay runs at numpy speed.
"""

from __future__ import annotations

import itertools
import logging
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from streamprim.recordings import OrientationKind, Recording, read_recording
from streamprim.service.clock import Pacer

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

MAX_CHUNK = 8192  # station samples per chunk at --speed max (about 68 s of 4-station data)
PACED_TICK_S = 0.01  # at --speed N, hand over what is due every ~10 ms of wall time


@dataclass(frozen=True, eq=False)
class StationChunk:
    """Consecutive station samples.

    ``t`` ``(m,)`` device seconds; ``station`` ``(m,)`` 1..4; ``xyz`` ``(m, 3)`` cm;
    ``orientation`` ``(m, 3|4)`` or None; ``arrived`` the host's ``time.perf_counter()`` when
    the last byte of the chunk's last record arrived (live sources) or was handed over
    (recorded ones), for latency measurement; ``faults`` serial faults seen since the
    previous chunk (rejected records, resyncs, reinitialisations).
    """

    t: FloatArray
    station: NDArray[np.int8]
    xyz: FloatArray
    orientation: FloatArray | None = None
    arrived: float = field(default_factory=time.perf_counter)
    faults: int = 0

    def __len__(self) -> int:
        return int(self.t.shape[0])


class Source(Protocol):
    """An async iterable of station chunks, with what a status message reports."""

    description: str
    stations: int
    orientation_kind: OrientationKind | None

    def chunks(self) -> AsyncIterator[StationChunk]: ...


def _chunk_bounds(t: FloatArray, speed: float | None, stations: int) -> list[int]:
    """Row indices where chunks start (plus the end): whole frames where possible."""
    m = t.shape[0]
    if m == 0:
        return [0]
    if speed is None:
        step = max(stations, MAX_CHUNK - MAX_CHUNK % stations)
        return [*range(0, m, step), m]
    # paced: one chunk per ~PACED_TICK_S of wall time (at least one frame's rows)
    span = speed * PACED_TICK_S
    edges = np.arange(t[0], t[-1] + span, span)
    idx = np.unique(np.searchsorted(t, edges, side="left"))
    out = [int(i) for i in idx if 0 <= i < m]
    if not out or out[0] != 0:
        out.insert(0, 0)
    return [*out, m]


class RecordingSource:
    """Replays one recording (a Recording already read, or a CSV path) through a Pacer."""

    def __init__(
        self,
        recording: Recording | Path,
        pacer: Pacer,
        *,
        skip_bad: bool = False,
        description: str | None = None,
    ) -> None:
        if isinstance(recording, Path):
            description = description or str(recording)
            # read_recording logs what it skipped (file, count)
            recording = read_recording(recording, skip_bad=skip_bad)
        self.recording = recording
        self.pacer = pacer
        self.description = description or "<recording>"
        self.stations = recording.stations
        self.orientation_kind = recording.orientation_kind

    async def chunks(self) -> AsyncIterator[StationChunk]:
        rec = self.recording
        self.pacer.reset()
        if len(rec):
            self.pacer.start(float(rec.t[0]))
        bounds = _chunk_bounds(rec.t, self.pacer.speed, self.stations)
        for a, b in itertools.pairwise(bounds):
            if b <= a:
                continue
            # the chunk is due when its last sample is (a live device would have sent it)
            await self.pacer.wait_until(float(rec.t[b - 1]))
            yield StationChunk(
                t=rec.t[a:b],
                station=rec.station[a:b],
                xyz=rec.xyz[a:b],
                orientation=None if rec.orientation is None else rec.orientation[a:b],
            )
