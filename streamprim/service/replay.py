"""``streamprim replay``: recordings through the live pipeline, paced by an injected clock."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Sequence
from pathlib import Path

from streamprim.errors import RecordingError
from streamprim.service.clock import Clock, Pacer
from streamprim.service.config import ServiceConfig
from streamprim.service.daemon import TrackerJob, serve, stop_on_signals
from streamprim.service.listeners import (
    LslListener,
    PrinterListener,
    PublisherListener,
)
from streamprim.service.pipeline import Listener, TrackerPipeline, load_model
from streamprim.service.sources import RecordingSource, Source, StationChunk

log = logging.getLogger(__name__)


def open_recording(
    path: Path, pacer: Pacer, *, skip_bad: bool = False, stations: int | None = None
) -> Source:
    """A source for a CSV recording (``.csv``) or a raw capture (anything else)."""
    if not path.exists():
        raise RecordingError("no such file", path=path)
    if path.suffix.lower() == ".csv":
        return RecordingSource(path, pacer, skip_bad=skip_bad)
    from streamprim.service.sources import CaptureSource

    return CaptureSource(path, pacer, stations=stations)


class _Sequential:
    """Several sources, one after another, as one source (the stages continue)."""

    def __init__(self, sources: Sequence[Source]) -> None:
        self.sources = list(sources)
        self.description = ", ".join(s.description for s in sources)
        self.stations = sources[0].stations
        self.orientation_kind = sources[0].orientation_kind

    async def chunks(self):  # type: ignore[no-untyped-def]
        for s in self.sources:
            async for c in s.chunks():
                yield c


async def replay(
    cfg: ServiceConfig,
    recordings: Sequence[str | Path],
    *,
    speed: float | None,
    publish: bool,
    print_segments: bool,
    json_lines: bool = False,
    skip_bad: bool = False,
    parallel: bool = False,
    lsl: bool = False,
    clock: Clock | None = None,
    extra_listeners: Sequence[Listener] = (),
) -> int:
    """Replay ``recordings``; return the exit status (0)."""
    model = load_model(cfg.model)
    tracker = cfg.trackers[0]
    paths = [Path(p) for p in recordings]
    # read and validate everything before anything is published: a bad line is an error
    # with nothing half-sent (or, with skip_bad, a logged count)
    groups: list[tuple[str, list[Source]]] = []
    if parallel:
        for i, p in enumerate(paths, 1):
            groups.append(
                (
                    f"{tracker.id}-{i}",
                    [
                        open_recording(
                            p, Pacer(speed, clock), skip_bad=skip_bad, stations=tracker.stations
                        )
                    ],
                )
            )
    else:
        pacer = Pacer(speed, clock)
        groups.append(
            (
                tracker.id,
                [
                    open_recording(p, pacer, skip_bad=skip_bad, stations=tracker.stations)
                    for p in paths
                ],
            )
        )
    jobs: list[TrackerJob] = []
    for tid, sources in groups:
        src: Source = sources[0] if len(sources) == 1 else _Sequential(sources)
        pipeline = TrackerPipeline(
            tid,
            model,
            stations=src.stations,
            orientation_kind=src.orientation_kind,
            calibration=_calibration(tracker.calibration),
            source=src.description,
        )
        listeners: list[Listener] = list(extra_listeners)
        if publish:
            listeners.append(
                PublisherListener(
                    cfg.broker, cfg.publish, pipeline.counters, require_connection=True
                )
            )
        if print_segments:
            listeners.append(PrinterListener(json_lines=json_lines))
        if lsl:
            listeners.append(LslListener())
        jobs.append(TrackerJob(src, pipeline, listeners))
    stop = asyncio.Event()
    with stop_on_signals(stop):
        results = await serve(jobs, stop)
    for tid, c in results.items():
        log.info("replayed %s: %d frames, %d segments", tid, c.frames, c.segments)
    return 0


def _calibration(path: Path | None) -> object | None:
    if path is None:
        return None
    from streamprim.kinematics.calibration import Calibration

    return Calibration.load(path)


__all__ = ["StationChunk", "open_recording", "replay"]
