"""Several trackers' chunks, handed over in the same turn of the event loop, as one batch.

In a process with many trackers (``streamprim run --config`` with several, the capacity
benchmark), every tracker's task hands its chunk to one :class:`StepBatcher` and awaits the
result (:func:`~streamprim.service.pipeline.run_tracker`); the batcher runs all chunks that
arrived in that turn through :func:`~streamprim.service.pipeline.push_many` at the next
turn, so the per-frame inverse kinematics of all trackers is one vectorised call. The wait
is one loop turn (microseconds); a tracker alone in its process does not use a batcher.
"""

from __future__ import annotations

import asyncio

from streamprim.errors import StreamprimError
from streamprim.service.pipeline import StepOutput, TrackerPipeline, push_many
from streamprim.service.sources import StationChunk


class StepBatcher:
    """Collects ``(pipeline, chunk)`` pairs and runs each turn's pairs together.

    The future of :meth:`submit` gets what ``pipeline.push(chunk)`` would give (or raise). A
    pipeline must not hand over a second chunk before its first is done (each tracker's task
    awaits its result), so chunks of one tracker keep their order.
    """

    def __init__(self) -> None:
        self._pending: list[tuple[TrackerPipeline, StationChunk, asyncio.Future[StepOutput]]] = []
        self._scheduled = False
        self.batches = 0
        """Batches run so far (for the capacity figures)."""
        self.chunks = 0
        """Chunks run so far."""
        self.largest = 0
        """The most chunks one batch has had."""

    def submit(self, pipeline: TrackerPipeline, chunk: StationChunk) -> asyncio.Future[StepOutput]:
        """Queue ``chunk`` for the next batch; the future gets its :class:`StepOutput` (or
        the error ``pipeline.push(chunk)`` would raise)."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[StepOutput] = loop.create_future()
        self._pending.append((pipeline, chunk, fut))
        if not self._scheduled:
            self._scheduled = True
            loop.call_soon(self._run)
        return fut

    def _run(self) -> None:
        self._scheduled = False
        live, self._pending = self._pending, []
        if not live:
            return
        self.batches += 1
        self.chunks += len(live)
        self.largest = max(self.largest, len(live))
        try:
            results = push_many([b[0] for b in live], [b[1] for b in live])
        except BaseException as exc:
            for _, _, fut in live:
                if not fut.done():
                    fut.set_exception(exc)
            if not isinstance(exc, Exception):
                raise
            return
        for (_, _, fut), res in zip(live, results, strict=True):
            if fut.done():
                continue
            if isinstance(res, StreamprimError):
                fut.set_exception(res)
            else:
                fut.set_result(res)
