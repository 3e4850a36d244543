"""Several trackers' chunks, handed over in the same turn of the event loop, as one batch.

In a process with many trackers (``streamprim run --config`` with several, the capacity
benchmark), every tracker's task hands its chunk to one :class:`StepBatcher` together with
what to do with the result (fan it out to the tracker's listeners), and goes straight back
to its source; the batcher runs all chunks that arrived in that turn through
:func:`~streamprim.service.pipeline.push_many` at the next turn, so the per-frame work of all
trackers is one vectorised pass, and delivers each result from there. No task waits for its
own chunk's result: that wait cost every tracker two more task wake-ups per frame, as much
as the frame's processing (measured at 200 trackers). A tracker alone in its process does
not use a batcher.
"""

from __future__ import annotations

import asyncio
import weakref
from collections.abc import Callable

from streamprim.errors import StreamprimError
from streamprim.kinematics.inverse import IKBank
from streamprim.service.pipeline import StepOutput, TrackerPipeline, push_many
from streamprim.service.sources import StationChunk
from streamprim.stages.filter import FilterBank
from streamprim.stages.seg2 import Seg2Bank

Deliver = Callable[[StepOutput], None]


class StepBatcher:
    """Collects ``(pipeline, chunk, deliver)`` and runs each turn's chunks together.

    ``deliver`` gets what ``pipeline.push(chunk)`` would give, in the batch's turn. What it
    would raise (or what ``deliver`` raises) is kept for the pipeline and raised by its next
    :meth:`submit` or :meth:`ready`, which ends that tracker's stream and no other. A
    pipeline has at most one chunk in the batcher: its task awaits :meth:`ready` before it
    hands over the next when the first has not run yet (a source that never waits, such as
    a replay at ``--speed max``), so chunks of one tracker keep their order and the batcher
    holds at most one chunk per tracker.
    """

    def __init__(self) -> None:
        self._pending: list[tuple[TrackerPipeline, StationChunk, Deliver]] = []
        self._holding: set[int] = set()  # id() of the pipelines with a chunk pending
        self._errors: dict[int, BaseException] = {}
        self._scheduled = False
        self._ran: asyncio.Future[None] | None = None  # resolved after the next batch
        self._members: weakref.WeakSet[TrackerPipeline] = weakref.WeakSet()  # stages banked
        self._filters: dict[tuple[int, int], FilterBank] = {}
        self._segs: dict[tuple[int, int], Seg2Bank] = {}
        self._ik = IKBank()
        self.batches = 0
        """Batches run so far (for the capacity figures)."""
        self.chunks = 0
        """Chunks run so far."""
        self.largest = 0
        """The most chunks one batch has had."""

    def holds(self, pipeline: TrackerPipeline) -> bool:
        """Whether ``pipeline`` has a chunk waiting for the next batch."""
        return id(pipeline) in self._holding

    def submit(self, pipeline: TrackerPipeline, chunk: StationChunk, deliver: Deliver) -> None:
        """Queue ``chunk`` for the next batch; ``deliver`` is called with its
        :class:`StepOutput` there.

        Raises what the pipeline's previous chunk raised (the chunk is then not queued), and
        :class:`RuntimeError` if the previous chunk has not run yet (await :meth:`ready`).
        """
        key = id(pipeline)
        err = self._errors.pop(key, None)
        if err is not None:
            raise err
        if key in self._holding:
            raise RuntimeError(
                f"tracker {pipeline.tracker}: a chunk is already waiting in the batcher; "
                f"await ready() before submitting the next"
            )
        if pipeline not in self._members:
            self._bank(pipeline)
        self._holding.add(key)
        self._pending.append((pipeline, chunk, deliver))
        if not self._scheduled:
            self._scheduled = True
            asyncio.get_running_loop().call_soon(self._run)

    def _bank(self, pipeline: TrackerPipeline) -> None:
        """Move the pipeline's IK, filter and SEG-2 state into the banks the batcher's
        trackers share, so that one compiled call steps them all (their state goes on as it
        was)."""
        f, g = pipeline.filter, pipeline.seg
        fkey = (f.channels, f.sections)
        if fkey not in self._filters:
            self._filters[fkey] = FilterBank(*fkey)
        self._filters[fkey].adopt(f)
        gkey = (g.channels, g.max_samples)
        if gkey not in self._segs:
            self._segs[gkey] = Seg2Bank(*gkey)
        self._segs[gkey].adopt(g)
        self._ik.adopt(pipeline.ik)
        self._members.add(pipeline)

    async def ready(self, pipeline: TrackerPipeline) -> None:
        """Wait until ``pipeline``'s chunk (if any) has run and been delivered; raise what
        it raised. Cancelling the wait leaves the chunk in the batch."""
        while id(pipeline) in self._holding:
            if self._ran is None:
                self._ran = asyncio.get_running_loop().create_future()
            # asyncio.wait: a cancelled waiter does not cancel the future the others wait on
            await asyncio.wait([self._ran])
        err = self._errors.pop(id(pipeline), None)
        if err is not None:
            raise err

    def _run(self) -> None:
        self._scheduled = False
        live, self._pending = self._pending, []
        ran, self._ran = self._ran, None
        try:
            if live:
                self._run_batch(live)
        finally:
            if ran is not None and not ran.done():
                ran.set_result(None)

    def _run_batch(self, live: list[tuple[TrackerPipeline, StationChunk, Deliver]]) -> None:
        self.batches += 1
        self.chunks += len(live)
        self.largest = max(self.largest, len(live))
        for p, _, _ in live:
            self._holding.discard(id(p))
        try:
            results = push_many([b[0] for b in live], [b[1] for b in live])
        except Exception as exc:  # a bug, not a bad chunk: every tracker of the batch ends
            for p, _, _ in live:
                self._errors.setdefault(id(p), exc)
            return
        for (p, _, deliver), res in zip(live, results, strict=True):
            if isinstance(res, StreamprimError):
                self._errors.setdefault(id(p), res)
                continue
            try:
                deliver(res)
            except Exception as exc:  # a listener's: that tracker ends, the others go on
                self._errors.setdefault(id(p), exc)
