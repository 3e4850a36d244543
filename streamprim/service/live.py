"""``streamprim run``: the live daemon, one task per tracker, until SIGINT/SIGTERM."""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

from streamprim.primitives.model import PrimitiveModel
from streamprim.publish.spool import SeqCounter
from streamprim.service.config import ServiceConfig, describe
from streamprim.service.daemon import TrackerJob, serve, stop_on_signals
from streamprim.service.listeners import (
    LslListener,
    PrinterListener,
    PublisherListener,
    RecorderListener,
)
from streamprim.service.pipeline import Listener, TrackerPipeline, load_model

log = logging.getLogger(__name__)


def _seq_for(cfg: ServiceConfig, tracker: str) -> SeqCounter:
    spool = cfg.publish.spool_dir
    if spool is None:
        return SeqCounter()
    spool.mkdir(parents=True, exist_ok=True)
    return SeqCounter(path=spool / f"{tracker}.seq")


async def run_live(
    cfg: ServiceConfig,
    *,
    lsl: bool = False,
    print_segments: bool = False,
    json_lines: bool = False,
    stop: asyncio.Event | None = None,
) -> int:
    """Run every configured tracker until ``stop`` (SIGINT/SIGTERM); return 0."""
    from streamprim.service.replay import _calibration
    from streamprim.service.sources import open_live_source

    log.info("starting: %s", describe(cfg))
    # everything that can be checked before a port is opened is checked first: the model
    # files, the calibration files, the broker's answer to our credentials
    models: dict[str, PrimitiveModel] = {}
    for t in cfg.trackers:
        if t.model not in models:
            models[t.model] = load_model(t.model)
            log.info("model %s loaded from %s", models[t.model].model_id, t.model)
    jobs: list[TrackerJob] = []
    for t in cfg.trackers:
        source = open_live_source(t)
        pipeline = TrackerPipeline(
            t.id,
            models[t.model],
            stations=t.stations,
            orientation_kind=source.orientation_kind,
            calibration=_calibration(t.calibration),
            seq=_seq_for(cfg, t.id),
            source=source.description,
        )
        listeners: list[Listener] = [PublisherListener(cfg.broker, cfg.publish, pipeline.counters)]
        if cfg.record_dir is not None:
            listeners.append(
                RecorderListener(Path(cfg.record_dir) / f"{t.id}.csv", stations=t.stations)
            )
        if print_segments:
            listeners.append(PrinterListener(json_lines=json_lines))
        if lsl:
            listeners.append(LslListener())
        jobs.append(TrackerJob(source, pipeline, listeners))
    stop = stop if stop is not None else asyncio.Event()
    with stop_on_signals(stop):
        await serve(jobs, stop)
    log.info("stopped")
    return 0
