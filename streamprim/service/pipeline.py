"""One tracker's pipeline: station samples -> frames -> angles -> segments -> messages.

``source -> FrameAssembler -> OnlineIK -> CausalButterworth -> IncrementalSeg2 -> Classifier
-> listeners``, the same stages and settings as ``streamprim classify`` (docs/development.md,
"The online path"). :class:`TrackerPipeline` is synchronous and vectorised per chunk: a chunk
of any size goes through each stage as one numpy call, so replay at ``--speed max`` is
limited by numpy, not by Python per sample. :func:`run_tracker` drives it from a source and
fans its output out to :class:`Listener` objects (publisher, printer, recorder, LSL, mirror).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from streamprim.errors import ConfigError, KinematicsError, StreamprimError
from streamprim.messages import SegmentMessage, validate_tracker_id
from streamprim.primitives.model import PrimitiveModel
from streamprim.publish.spool import SeqCounter
from streamprim.recordings import Frames
from streamprim.service.sources import Source, StationChunk

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
RATE_FRAMES = 1024
SEND_TURNS = 6


@dataclass(frozen=True, eq=False)
class AnglesChunk:
    """Joint angles of consecutive frames: ``t`` ``(n,)`` s; ``raw`` (IK) and ``filtered``
    (causal Butterworth) ``(n, 4)`` degrees."""

    t: FloatArray
    raw: FloatArray
    filtered: FloatArray


@dataclass
class Counters:
    """What a tracker's status reports (all counts since start)."""

    samples: int = 0
    frames: int = 0
    incomplete_frames: int = 0
    segments: int = 0
    serial_faults: int = 0
    ik_failures: int = 0
    rejected_segments: int = 0

    def as_dict(self) -> dict[str, int]:
        return {
            "samples": self.samples,
            "frames": self.frames,
            "incomplete_frames": self.incomplete_frames,
            "segments": self.segments,
            "serial_faults": self.serial_faults,
            "ik_failures": self.ik_failures,
            "rejected_segments": self.rejected_segments,
        }


@dataclass(frozen=True)
class TrackerInfo:
    """Given to listeners at start: who the tracker is and what feeds it."""

    tracker: str
    source: str
    model: PrimitiveModel
    model_card: dict[str, Any]


@dataclass(frozen=True, eq=False)
class StepOutput:
    """What one chunk produced: its angles and the segments it closed (with the
    ``perf_counter`` time the closing chunk arrived, for latency)."""

    angles: AnglesChunk | None
    segments: list[SegmentMessage] = field(default_factory=list)
    arrived: float = 0.0
    frames: Any = None  # the complete frames assembled from the chunk (recordings.Frames)


class Listener:
    """Receives a tracker's stream. Override what you need; every method is optional.

    ``on_*`` are called synchronously on the pipeline's task and must not block (queue,
    buffer or write a little); ``start``/``stop`` may do I/O.
    """

    async def start(self, info: TrackerInfo) -> None:
        return None

    def on_samples(self, chunk: StationChunk) -> None:
        return None

    def on_frames(self, frames: Frames) -> None:
        """The complete frames (4 stations each) assembled from a chunk."""
        return

    def on_angles(self, angles: AnglesChunk) -> None:
        return None

    def on_segment(self, msg: SegmentMessage) -> None:
        return None

    def on_fault(self, what: str) -> None:
        """A serial fault or a recovery (one line, operator-readable)."""
        return

    async def stop(self) -> None:
        return None


def model_card(model: PrimitiveModel) -> dict[str, Any]:
    """The retained model card: id, f, k, points, threshold, and the online settings
    (sampling rate, filter, segmenter) the live path runs with."""
    return {
        "id": model.model_id,
        "f": model.n_components_,
        "k": model.n_clusters_,
        "points": model.points,
        "position_correction": model.position_correction,
        "known_threshold": float(model.known_threshold),
        **model.settings.to_dict(),
    }


def load_model(spec: str) -> PrimitiveModel:
    """``"default"`` (the shipped model) or a path to a model file."""
    from streamprim.resources import model_path

    path = model_path() if spec in ("default", "") else Path(spec)
    if not path.exists():
        raise ConfigError(f"model {spec!r}: no such file {path}")
    return PrimitiveModel.load(path)


class TrackerPipeline:
    """The stages of one tracker, with their state, a ``seq`` counter and counters.

    ``push(chunk)`` runs a chunk through every stage and returns its angles and the
    segments it closed, numbered ``seq`` = 0, 1, 2, ... (or from ``seq``'s persisted
    state). ``finish()`` ends the stream and emits the segment still open, if long enough.
    ``wall`` stamps ``detected_at`` (Unix time) on each message.
    """

    def __init__(
        self,
        tracker: str,
        model: PrimitiveModel,
        *,
        stations: int = 4,
        orientation_kind: Any = None,
        calibration: Any = None,
        seq: SeqCounter | None = None,
        source: str | None = None,
        wall: Callable[[], float] = time.time,
    ) -> None:
        from streamprim.primitives.classify import Classifier
        from streamprim.stages.filter import CausalButterworth
        from streamprim.stages.frames import FrameAssembler
        from streamprim.stages.ik import OnlineIK
        from streamprim.stages.seg2 import IncrementalSeg2

        self.tracker = validate_tracker_id(tracker)
        self.model = model
        s = model.settings
        if s.segmenter != "seg2":
            raise ConfigError(
                f"model {model.model_id} was trained with {s.segmenter}; the live path "
                f"segments with SEG-2 only (retrain with --segmenter seg2)"
            )
        self.frames = FrameAssembler(stations, orientation_kind)
        self.ik = OnlineIK(calibration=calibration) if calibration is not None else OnlineIK()
        self.filter = CausalButterworth(s.filter_order, s.filter_cutoff)
        self.seg = IncrementalSeg2(s.segmenter_object(), fs=s.fs_hz)
        self.classifier = Classifier(model)
        self.seq = seq if seq is not None else SeqCounter()
        self.source = source
        self.counters = Counters()
        self._wall = wall
        self.on_closed: Callable[[Any, SegmentMessage], None] | None = None
        """Called with each closed segment (the SEG-2 ``ClosedSegment``) and its message
        (for measurements: ``closed_at``, ``reason``)."""
        # the stream's rate for the messages' fs_hz, as batch classify measures it
        # (1 / median frame interval), from the first RATE_FRAMES frames (bounded memory)
        self._rate_t = np.empty(RATE_FRAMES + 1)
        self._rate_n = 0
        self._rate: tuple[int, float | None] = (0, None)  # (frames it is from, the rate)

    def push(self, chunk: StationChunk) -> StepOutput:
        """Run ``chunk`` through every stage (see :func:`push_many`, which this is for one)."""
        out = push_many([self], [chunk])[0]
        if isinstance(out, StreamprimError):
            raise out
        return out

    def _assemble(self, chunk: StationChunk) -> Any:
        c = self.counters
        c.samples += len(chunk)
        c.serial_faults += chunk.faults
        assembled = self.frames.push(chunk.t, chunk.station, chunk.xyz, chunk.orientation)
        c.incomplete_frames += len(assembled.incomplete)
        c.frames += len(assembled.frames)
        return assembled

    def _ik_failed(self, exc: KinematicsError) -> None:
        # e.g. the arm did not move enough to calibrate: start calibrating afresh rather
        # than stop the tracker
        self.counters.ik_failures += 1
        log.warning("tracker %s: %s; calibrating again", self.tracker, exc)
        self.ik.reset()

    def finish(self) -> StepOutput:
        """End of stream: flush the frame assembler, the IK and the segmenter."""
        assembled = self.frames.flush()
        self.counters.incomplete_frames += len(assembled.incomplete)
        flush_ik = getattr(self.ik, "flush", None)
        out_t: list[FloatArray] = []
        out_a: list[FloatArray] = []
        if flush_ik is not None:
            t, raw = self._ik_result(flush_ik())
            out_t.append(t)
            out_a.append(raw)
        t = np.concatenate(out_t) if out_t else np.zeros(0)
        raw = np.concatenate(out_a) if out_a else np.zeros((0, 4))
        step = self._downstream(t, raw, time.perf_counter())
        closed = self.seg.flush()
        msgs = step.segments + self._classify(closed)
        return StepOutput(step.angles, msgs, step.arrived)

    # -- internals
    def _ik_result(self, res: Any) -> tuple[FloatArray, FloatArray]:
        if isinstance(res, tuple):
            t, ang = res
        else:
            t, ang = res.t, res.angles
        return np.asarray(t, dtype=np.float64), np.asarray(ang, dtype=np.float64)

    @property
    def stream_rate(self) -> float | None:
        """1 / median frame interval over the first frames (Hz), None before two."""
        n, rate = self._rate
        if n == self._rate_n:  # fixed once RATE_FRAMES frames are in: computed once
            return rate
        rate = None
        if self._rate_n >= 2:
            dt = float(np.median(np.diff(self._rate_t[: self._rate_n])))
            rate = 1.0 / dt if dt > 0 else None
        self._rate = (self._rate_n, rate)
        return rate

    def _downstream(self, t: FloatArray, raw: FloatArray, arrived: float) -> StepOutput:
        if t.shape[0] == 0:
            return StepOutput(None, [], arrived)
        if self._rate_n <= RATE_FRAMES:
            k = min(t.shape[0], RATE_FRAMES + 1 - self._rate_n)
            self._rate_t[self._rate_n : self._rate_n + k] = t[:k]
            self._rate_n += k
        filtered = self.filter.process(raw)
        closed = self.seg.push(t, filtered)
        return StepOutput(AnglesChunk(t, raw, filtered), self._classify(closed), arrived)

    def _classify(self, closed: Sequence[Any]) -> list[SegmentMessage]:
        out: list[SegmentMessage] = []
        for seg in closed:
            try:
                msg = self.classifier.classify(
                    seg.t,
                    seg.angles,
                    tracker=self.tracker,
                    seq=self.seq.next,
                    source=self.source,
                    fs_hz=self.stream_rate,
                )
            except StreamprimError as exc:
                # one odd segment must not stop the tracker; it takes no seq
                self.counters.rejected_segments += 1
                log.warning(
                    "tracker %s: segment at t=%.3f s left out: %s", self.tracker, seg.t_start, exc
                )
                continue
            self.seq.take()
            msg = replace(msg, detected_at=self._wall())
            if self.on_closed is not None:
                self.on_closed(seg, msg)
            out.append(msg)
        self.counters.segments += len(out)
        return out


def warm_up() -> None:
    """Load every compiled kernel a tracker uses (from numba's cache; compiled the first time
    on a new install), each for the argument types of the live path, so that no tracker's
    frame or segment waits for one (measured: 15-40 ms stalls, once each, otherwise)."""
    import importlib

    from streamprim.csvscan import scan_rows
    from streamprim.primitives.vectors import devectorise, vectorise
    from streamprim.stages.filter import CausalButterworth
    from streamprim.stages.ik import OnlineIK

    if not importlib.import_module("streamprim.kinematics.inverse").warm_up():
        log.warning("numba could not be imported: the IK runs in numpy (same results, slower)")
    t = np.arange(6, dtype=np.float64) / 30.0
    seg = np.cumsum(np.ones((6, 4)), axis=0)
    vec = vectorise(seg, t=t)
    devectorise(vec, t)
    CausalButterworth().process(seg)
    ik = OnlineIK()
    st = np.repeat(t[:, None], 4, axis=1)
    ik._align(Frames(t=t, positions=np.zeros((6, 4, 3)), station_t=st))
    scan_rows(b"0.016666666666666666,1\n", 2)  # the CSV reader, for replays


COMPILE_NOTICE_S = 1.0
"""A :func:`warm_up` that takes longer than this is compiling (the first run after an
install, or after numba's cache was cleared): :func:`warm_up_async` says so."""


async def warm_up_async(notice: Callable[[], None] | None = None) -> float:
    """:func:`warm_up` in a worker thread, so that the event loop goes on meanwhile; calls
    ``notice`` once if it is still running after :data:`COMPILE_NOTICE_S` (it is compiling:
    about half a minute on a 2-core machine, once per install). Returns the seconds taken."""
    t0 = time.perf_counter()
    task = asyncio.ensure_future(asyncio.to_thread(warm_up))
    done, _ = await asyncio.wait({task}, timeout=COMPILE_NOTICE_S)
    if not done and notice is not None:
        notice()
    await task
    return time.perf_counter() - t0


def push_many(
    pipes: Sequence[TrackerPipeline], chunks: Sequence[StationChunk]
) -> list[StepOutput | StreamprimError]:
    """Run one chunk per pipeline (tracker) through every stage, the trackers together.

    The inverse kinematics of all of them is one vectorised call
    (:func:`~streamprim.stages.ik.process_many`): what costs a live tracker most per frame is
    shared by every tracker of the process. Each pipeline's result equals its own
    :meth:`TrackerPipeline.push`; an error in one (a bad chunk) is returned in its place and
    leaves the others alone.
    """
    from streamprim.stages.ik import process_many

    out: list[StepOutput | StreamprimError] = []
    assembled: list[Any] = []
    for pipe, chunk in zip(pipes, chunks, strict=True):
        try:
            assembled.append(pipe._assemble(chunk))
        except StreamprimError as exc:
            assembled.append(exc)
    live = [i for i, a in enumerate(assembled) if not isinstance(a, StreamprimError)]
    ik_out = process_many([pipes[i].ik for i in live], [assembled[i].frames for i in live])
    by_pipe = dict(zip(live, ik_out, strict=True))
    for i, (pipe, chunk) in enumerate(zip(pipes, chunks, strict=True)):
        a = assembled[i]
        if isinstance(a, StreamprimError):
            out.append(a)
            continue
        res = by_pipe[i]
        if isinstance(res, KinematicsError):
            pipe._ik_failed(res)
            t, raw = np.zeros(0), np.zeros((0, 4))
        else:
            t, raw = pipe._ik_result(res)
        try:
            step = pipe._downstream(t, raw, chunk.arrived)
        except StreamprimError as exc:
            out.append(exc)
            continue
        out.append(StepOutput(step.angles, step.segments, step.arrived, a.frames))
    return out


def dispatch(step: StepOutput, listeners: Sequence[Listener]) -> None:
    for lst in listeners:
        if step.frames is not None and len(step.frames):
            lst.on_frames(step.frames)
        if step.angles is not None:
            lst.on_angles(step.angles)
        for msg in step.segments:
            lst.on_segment(msg)


async def run_tracker(
    source: Source,
    pipeline: TrackerPipeline,
    listeners: Sequence[Listener],
    stop: asyncio.Event | None = None,
    batcher: Any = None,
) -> Counters:
    """Feed ``source`` through ``pipeline`` to ``listeners`` until the source ends or
    ``stop`` is set; then finish the segment in progress and stop the listeners.

    ``batcher`` (a :class:`~streamprim.service.batching.StepBatcher` shared by the trackers
    of the process): hand each chunk to it instead of running it here, so that all trackers'
    chunks of a loop turn run together.

    A :class:`StreamprimError` from the source (e.g. a bad recording line) ends the stream
    after everything before it has been delivered, and is re-raised.
    """
    stop = stop if stop is not None else asyncio.Event()
    info = TrackerInfo(
        pipeline.tracker, source.description, pipeline.model, model_card(pipeline.model)
    )
    started: list[Listener] = []
    error: BaseException | None = None
    try:
        for lst in listeners:
            await lst.start(info)
            started.append(lst)

        async def stream() -> None:
            # one task for the whole stream (not one per chunk): a stop cancels it where it
            # waits for the source; the processing of a chunk is never cut in the middle
            async for chunk in source.chunks():
                for lst in started:
                    lst.on_samples(chunk)
                    if chunk.faults:
                        lst.on_fault(f"{chunk.faults} serial faults")
                if batcher is None:
                    step = pipeline.push(chunk)
                else:
                    fut = batcher.submit(pipeline, chunk)
                    try:
                        step = await asyncio.shield(fut)
                    except asyncio.CancelledError:
                        # stopped while the batch runs: the chunk was received, deliver it
                        await asyncio.wait([fut])
                        if not fut.cancelled() and fut.exception() is None:
                            dispatch(fut.result(), started)
                        raise
                dispatch(step, started)
                if step.segments:
                    # let the publisher put the segment on the wire before the next chunk
                    # is processed (it needs a few loop turns: wake, publish, socket write)
                    for _ in range(SEND_TURNS):
                        await asyncio.sleep(0)
                if stop.is_set():
                    return

        reader = asyncio.ensure_future(stream())
        stopper = asyncio.ensure_future(stop.wait())
        try:
            await asyncio.wait({reader, stopper}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            stopper.cancel()
            if not reader.done():
                reader.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await reader
        if not reader.cancelled():
            reader.result()  # re-raise what the source or a stage raised
    except StreamprimError as exc:
        error = exc
    finally:
        # finish the segment in progress: it is real data even if the stream was cut
        try:
            dispatch(pipeline.finish(), started)
        except StreamprimError as exc:  # pragma: no cover - defensive
            log.error("tracker %s: cannot finish the last segment: %s", pipeline.tracker, exc)
        for lst in reversed(started):
            try:
                await lst.stop()
            except StreamprimError as exc:
                log.error("tracker %s: %s", pipeline.tracker, exc)
                error = error or exc
    if error is not None:
        raise error
    return pipeline.counters
