"""Run several trackers in one process until the sources end or a signal arrives.

Each tracker has its own source, pipeline (stage state, ``seq``) and listeners, and runs as
one task of an :class:`asyncio.TaskGroup`; with several, their chunks go through one
:class:`~streamprim.service.batching.StepBatcher`, so the inverse kinematics of all trackers
runs as one vectorised call per loop turn. SIGINT/SIGTERM set a stop event: every tracker
stops reading, finishes the segment in progress (``flush``), its publisher delivers the
queue and publishes ``offline``, and :func:`serve` returns. A tracker that fails (its port
cannot be opened, its recording is bad) is logged and does not stop the others; the first
such error is raised once all have ended, so the command exits non-zero.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import signal
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

from streamprim.errors import StreamprimError
from streamprim.service.batching import StepBatcher
from streamprim.service.pipeline import (
    COMPILE_NOTICE_S,
    Counters,
    Listener,
    TrackerPipeline,
    run_tracker,
    warm_up_async,
)
from streamprim.service.sources import Source

log = logging.getLogger(__name__)


@dataclass
class TrackerJob:
    """What one tracker runs: where the samples come from, its stages, its listeners."""

    source: Source
    pipeline: TrackerPipeline
    listeners: Sequence[Listener]


@contextlib.contextmanager
def stop_on_signals(stop: asyncio.Event) -> Iterator[None]:
    """SIGINT and SIGTERM set ``stop`` (a second one interrupts at once)."""
    loop = asyncio.get_running_loop()
    installed: list[signal.Signals] = []

    def handler(sig: signal.Signals) -> None:
        if stop.is_set():
            log.warning("second %s: stopping without finishing", sig.name)
            raise KeyboardInterrupt
        log.info(
            "%s received: finishing the segment in progress, flushing, going offline", sig.name
        )
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, handler, sig)
            installed.append(sig)
        except (NotImplementedError, RuntimeError):  # not the main thread
            pass
    try:
        yield
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)


async def serve(
    jobs: Sequence[TrackerJob], stop: asyncio.Event, batcher: StepBatcher | None = None
) -> dict[str, Counters]:
    """Run every job to its end (or until ``stop``); return each tracker's counters.

    ``batcher``: the one the trackers share (default: a new one when there are several).
    """
    results: dict[str, Counters] = {}
    errors: list[StreamprimError] = []
    if batcher is None and len(jobs) > 1:
        batcher = StepBatcher()

    unsettled = {id(job) for job in jobs}

    def settled(job: TrackerJob) -> None:
        # once every tracker streams (or has failed), what their start built (clients,
        # connections, tasks: ~170 objects a tracker) lives as long as the service: keep it
        # out of the collector's full passes too, which would otherwise scan it every
        # ~10 s (measured at 200 trackers: 10-15 ms pauses, the largest of the p99)
        if id(job) in unsettled:
            unsettled.discard(id(job))
            if not unsettled:
                gc.collect()
                gc.freeze()

    async def one(job: TrackerJob) -> None:
        tid = job.pipeline.tracker
        try:
            results[tid] = await run_tracker(
                job.source,
                job.pipeline,
                job.listeners,
                stop,
                batcher=batcher,
                on_started=lambda: settled(job),
            )
            c = results[tid]
            log.info(
                "tracker %s: done: %d frames, %d segments, %d serial faults",
                tid,
                c.frames,
                c.segments,
                c.serial_faults,
            )
        except StreamprimError as exc:
            log.error("tracker %s: %s", tid, exc)
            results[tid] = job.pipeline.counters
            errors.append(exc)
        finally:
            settled(job)

    # the compiled kernels load (or compile, once per install) now, not on a tracker's
    # first frame or segment
    took = await warm_up_async(
        lambda: log.info("compiling the per-frame kernels (once per install: about a minute) ...")
    )
    if took > COMPILE_NOTICE_S:
        log.info("per-frame kernels ready after %.0f s", took)
    # what exists now (modules, the model, the stages) lives as long as the service: keep it
    # out of the garbage collector's full passes, which would scan it all and stall every
    # tracker (measured: 100 ms pauses with 30 trackers, the cause of the p99 latency)
    gc.collect()
    gc.freeze()
    try:
        async with asyncio.TaskGroup() as tg:
            for job in jobs:
                tg.create_task(one(job), name=f"tracker-{job.pipeline.tracker}")
    finally:
        gc.unfreeze()
    if errors:
        raise errors[0]
    return results
