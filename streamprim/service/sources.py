"""Where station samples come from: a CSV recording, a raw capture, or a live FASTRAK.

Every source is an async iterator of :class:`StationChunk` (station samples with their
device times), so the pipeline downstream does not know or care which it is. Recorded
sources are paced by a :class:`~streamprim.service.clock.Pacer` (``--speed``); with
``--speed max`` they hand over large chunks and never sleep, so replay runs at numpy speed.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from streamprim.publish.ratelimit import RateLimitedLog
from streamprim.recordings import OrientationKind, Recording, read_recording
from streamprim.service.clock import Pacer
from streamprim.stages.frames import JumpFilter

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


class CaptureSource(RecordingSource):
    """Replays a raw capture (``streamprim record``'s format, or a plain byte dump).

    The bytes are decoded with the fastrak codec exactly as ``streamprim decode`` does
    (flagged records and incomplete frames left out, positions in cm, the read times kept),
    then paced like a recording.
    """

    def __init__(self, path: Path, pacer: Pacer, *, stations: int | None = None) -> None:
        from streamprim.captures import read_capture

        rec, left, dec = read_capture(path)
        self.rejected = dec.stats.rejected_total
        if self.rejected or any(left.values()):
            log.warning(
                "%s: %d damaged records rejected, %d flagged and %d rows of incomplete frames "
                "left out",
                path,
                self.rejected,
                left.get("flagged", 0),
                left.get("incomplete_frames", 0),
            )
        super().__init__(rec, pacer, description=str(path))


def write_capture_of(rec: Recording, path: Path, *, chunk_records: int = 4) -> None:
    """Write ``rec`` as a raw capture of ASCII ``2,1`` records in cm (what the live
    transport asks the device for), ``chunk_records`` records per read (benchmarks)."""
    from fastrak.capture import CaptureWriter
    from fastrak.codec import encode_record
    from fastrak.outputlist import Format, OutputList, RecordFormat, Units

    fmt = RecordFormat(OutputList((2, 1)), Format.ASCII, Units.CM)
    stations = rec.stations
    with CaptureWriter(
        path,
        {
            "format": "ascii",
            "units": "cm",
            "stations": list(range(1, stations + 1)),
            "output_lists": {str(s): "2,1" for s in range(1, stations + 1)},
        },
    ) as w:
        xyz = rec.xyz
        for a in range(0, len(rec), chunk_records):
            b = min(a + chunk_records, len(rec))
            data = b"".join(
                encode_record(int(rec.station[i]), tuple(float(v) for v in xyz[i]), fmt)
                for i in range(a, b)
            )
            w.write(data, float(rec.t[b - 1]))


_RETIME_GAP_S = 1e-4
"""How far past the previous record a record read with an earlier or equal time goes (s)."""


class LiveSource:
    """A FASTRAK on a serial port (or ``fastrak-sim://`` URL), through the async transport.

    Each read's records become one chunk (station samples in cm, with each record's read
    time as its time). Records the device flags (an error or BIT letter, e.g. a receiver out
    of the motion box) are left out and counted as faults, as are records the decoder
    rejects and every transport fault (watchdog, lost port). Faults and recoveries are
    logged one by one: flagged and rejected records at most 10 lines per 10 s (what is
    held back is counted in the next line), transport faults always. An unreachable port
    at start is a :class:`DeviceError`; a port lost later is reopened with backoff by the
    transport, and the stream goes on.

    With ``attitudes`` (the default) the device is asked for each receiver's position and
    attitude (output list 2,11,1: position, quaternion, CR/LF), and the chunks carry the
    quaternions: the IK then takes its angles from the attitudes, as it does for a
    recording that has them. ``attitudes=False`` asks for positions only (2,1).
    """

    def __init__(
        self,
        port: str,
        *,
        baud: int = 115200,
        stations: int = 4,
        watchdog_s: float = 2.0,
        tracker: str = "",
        attitudes: bool = True,
    ) -> None:
        self.port = port
        self.baud = baud
        self.stations = stations
        self.watchdog_s = watchdog_s
        self.tracker = tracker
        self.description = port
        self.attitudes = bool(attitudes)
        self.orientation_kind: OrientationKind | None = "quaternion" if attitudes else None
        self.flagged = 0
        self.retimed = 0
        self._faults = 0
        self._rejected_seen = 0
        self._last_t = -math.inf
        self._retimed_logged = -math.inf
        self._jumps = JumpFilter()
        self._rejected_by_reason: dict[str, int] = {}
        self._fault_log = RateLimitedLog(log)

    def _on_event(self, ev: object) -> None:
        kind = getattr(ev, "kind", "")
        detail = getattr(ev, "detail", "")
        who = f"tracker {self.tracker}: " if self.tracker else ""
        if kind in ("watchdog", "port-lost", "reopen-failed", "init-failed"):
            self._faults += 1
            log.warning("%s%s on %s: %s", who, kind, self.port, detail)
        elif kind in ("reopened", "initialised"):
            log.info("%s%s %s %s", who, kind, self.port, detail)
        elif kind == "opened":
            log.info("%sopened %s at %d baud", who, self.port, self.baud)

    def _log_flagged(self, recs: list[Any]) -> None:
        who = f"tracker {self.tracker}: " if self.tracker else ""
        for r in recs:
            what = (
                f"error/BIT letter {r.error!r}"
                + (" (out of the motion box)" if r.out_of_motion_box else "")
                if not r.ok
                else "no read time"
            )
            self._fault_log(
                "%sserial fault on %s: record of station %s flagged by the device: %s; left out",
                who,
                self.port,
                getattr(r, "station", "?"),
                what,
            )

    def _log_rejected(self, by_reason: dict[str, int]) -> None:
        who = f"tracker {self.tracker}: " if self.tracker else ""
        for reason, n in by_reason.items():
            new = n - self._rejected_by_reason.get(reason, 0)
            for _ in range(min(new, 10)):  # the log holds back what exceeds its rate anyway
                self._fault_log(
                    "%sserial fault on %s: record rejected by the decoder (%s)",
                    who,
                    self.port,
                    reason,
                )
            if new > 10:
                self._fault_log.hold(new - 10)
            self._rejected_by_reason[reason] = n

    def _in_time_order(self, recs: list[Any]) -> list[Any]:
        # The stages need strictly increasing sample times. The transport back-dates each
        # record to its first byte but never before what came already, so a burst read late
        # can carry the previous record's time. The record itself is intact: it is kept and
        # its time nudged just past the previous one (counted, logged once a minute), since
        # dropping good data for a host-timing artefact would lose samples.
        out = []
        for r in recs:
            if r.t <= self._last_t:
                self.retimed += 1
                now = time.monotonic()
                if now - self._retimed_logged > 60:
                    self._retimed_logged = now
                    log.info(
                        "tracker %s: record of station %d read %.1f ms before (or with) the "
                        "previous one; retimed %.1f ms after it (%d so far)",
                        self.tracker,
                        r.station,
                        (self._last_t - r.t) * 1e3,
                        _RETIME_GAP_S * 1e3,
                        self.retimed,
                    )
                r = replace(r, t=self._last_t + _RETIME_GAP_S)
            self._last_t = r.t
            out.append(r)
        return out

    async def chunks(self) -> AsyncIterator[StationChunk]:
        from fastrak.errors import FastrakError
        from fastrak.outputlist import OutputList
        from fastrak.transport import AsyncFastrak, FastrakConfig

        from streamprim.errors import DeviceError

        try:
            cfg = FastrakConfig(
                self.port,
                baudrate=self.baud,
                stations=tuple(range(1, self.stations + 1)),
                watchdog_s=self.watchdog_s,
                output_list=OutputList((2, 11, 1) if self.attitudes else (2, 1)),
            )
            trk = AsyncFastrak(cfg, on_event=self._on_event)
            await trk.open()
        except FastrakError as exc:
            raise DeviceError(f"tracker on {self.port}: {exc}") from exc
        try:
            while True:
                try:
                    recs = await trk.read()
                except FastrakError as exc:
                    raise DeviceError(f"tracker on {self.port}: {exc}") from exc
                arrived = time.perf_counter()
                good = [r for r in recs if r.ok and r.t is not None]
                if len(good) != len(recs):
                    self.flagged += len(recs) - len(good)
                    self._faults += len(recs) - len(good)
                    self._log_flagged([r for r in recs if not (r.ok and r.t is not None)])
                good = self._in_time_order(good)
                rejected = trk.decoder.stats.rejected_total
                if rejected != self._rejected_seen:
                    self._log_rejected(trk.decoder.stats.rejected)
                faults = self._faults + (rejected - self._rejected_seen)
                self._rejected_seen = rejected
                self._faults = 0
                if not good and not faults:
                    continue
                t = np.fromiter((r.t for r in good), np.float64, len(good))
                st = np.fromiter((r.station for r in good), np.int8, len(good))
                xyz = np.array([r.position_cm for r in good], dtype=np.float64).reshape(-1, 3)
                ori = None
                if self.attitudes:
                    ori = np.array([r.quaternion for r in good], dtype=np.float64).reshape(-1, 4)
                # a well-formed record whose position jumps further than an arm moves is
                # damage (a flipped digit): left out and counted as a fault
                keep = self._jumps.keep(t, st, xyz)
                if not keep.all():
                    faults += int((~keep).sum())
                    t, st, xyz = t[keep], st[keep], xyz[keep]
                    ori = None if ori is None else ori[keep]
                yield StationChunk(t, st, xyz, ori, arrived=arrived, faults=faults)
        finally:
            await trk.close()


def open_live_source(tracker: object) -> LiveSource:
    """The live source of a :class:`~streamprim.service.config.TrackerConfig`."""
    return LiveSource(
        tracker.port,  # type: ignore[attr-defined]
        baud=tracker.baud,  # type: ignore[attr-defined]
        stations=tracker.stations,  # type: ignore[attr-defined]
        watchdog_s=tracker.watchdog_s,  # type: ignore[attr-defined]
        tracker=tracker.id,  # type: ignore[attr-defined]
    )
