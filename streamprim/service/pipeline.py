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
from dataclasses import dataclass, replace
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


class StepOutput:
    """What one chunk produced: its angles and the segments it closed (with the
    ``perf_counter`` time the closing chunk arrived, for latency), and the complete frames
    assembled from it (:class:`~streamprim.recordings.Frames`).

    ``rows``: ``(t, raw, filtered, j)``, row j of a batch's arrays, for angles made only
    when asked for (most listeners never look at a live frame's angles).
    """

    __slots__ = ("_angles", "_frame_rows", "_frames", "_rows", "arrived", "segments")

    def __init__(
        self,
        angles: AnglesChunk | None,
        segments: list[SegmentMessage] | None = None,
        arrived: float = 0.0,
        frames: Any = None,
        *,
        rows: tuple[FloatArray, FloatArray, FloatArray, int] | None = None,
        frame_rows: tuple[FloatArray, FloatArray, int] | None = None,
    ) -> None:
        self._angles = angles
        self._rows = rows
        self._frames = frames
        self._frame_rows = frame_rows
        self.segments: list[SegmentMessage] = [] if segments is None else segments
        self.arrived = arrived

    @property
    def frames(self) -> Any:
        """The complete frames assembled from the chunk (``frame_rows``: ``(station_t
        (b, s), positions (b, s, 3), j)``, row j of a batch's, made when asked for)."""
        if self._frames is None and self._frame_rows is not None:
            st, pos, j = self._frame_rows
            self._frames = Frames(
                t=st[j, :1].copy(), positions=pos[j : j + 1], station_t=st[j : j + 1]
            )
            self._frame_rows = None
        return self._frames

    @property
    def angles(self) -> AnglesChunk | None:
        if self._angles is None and self._rows is not None:
            t, raw, filtered, j = self._rows
            self._angles = AnglesChunk(t[j : j + 1], raw[j : j + 1], filtered[j : j + 1])
            self._rows = None
        return self._angles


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

    def wants(self, event: str) -> bool:
        """Whether this listener takes ``event`` (``"samples"``, ``"frames"``,
        ``"angles"``): by default whether its class overrides ``on_<event>``. The pipeline
        asks once, at start."""
        name = f"on_{event}"
        return getattr(type(self), name) is not getattr(Listener, name)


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
        assembled = self.frames.push(chunk.t, chunk.station, chunk.xyz, chunk.orientation)
        self._count(chunk, len(assembled.frames), len(assembled.incomplete))
        return assembled

    def _count(self, chunk: StationChunk, frames: int, incomplete: int = 0) -> None:
        """Count a chunk taken in: its samples and serial faults, the frames it completed."""
        c = self.counters
        c.samples += len(chunk)
        c.serial_faults += chunk.faults
        c.incomplete_frames += incomplete
        c.frames += frames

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

    def _note_rate(self, t: FloatArray) -> None:
        if self._rate_n <= RATE_FRAMES:
            k = min(t.shape[0], RATE_FRAMES + 1 - self._rate_n)
            self._rate_t[self._rate_n : self._rate_n + k] = t[:k]
            self._rate_n += k

    def _downstream(self, t: FloatArray, raw: FloatArray, arrived: float) -> StepOutput:
        if t.shape[0] == 0:
            return StepOutput(None, [], arrived)
        self._note_rate(t)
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
    from streamprim.kinematics.inverse import kernel_cfg
    from streamprim.primitives.segmentation import Seg2Params
    from streamprim.primitives.vectors import devectorise, vectorise
    from streamprim.stages.filter import CausalButterworth, process_slots
    from streamprim.stages.ik import OnlineIK, _align_slots
    from streamprim.stages.live import step_rows
    from streamprim.stages.seg2 import IncrementalSeg2

    if not importlib.import_module("streamprim.kinematics.inverse").warm_up():
        log.warning("numba could not be imported: the IK runs in numpy (same results, slower)")
    t = np.arange(6, dtype=np.float64) / 30.0
    seg = np.cumsum(np.ones((6, 4)), axis=0)
    vec = vectorise(seg, t=t)
    devectorise(vec, t)
    filt = CausalButterworth()
    filt.process(seg)
    process_slots(filt._bank, np.zeros(1, dtype=np.int64), seg[:1].copy())
    IncrementalSeg2(Seg2Params(), fs=30.0).push(t, seg)
    ik = OnlineIK()
    st = np.repeat(t[:, None], 4, axis=1)
    ik._align(Frames(t=t, positions=np.zeros((6, 4, 3)), station_t=st))
    _align_slots(
        t[:1], np.zeros((1, 4, 3)), st[:1], ik._bank.prev_pos, ik._bank.prev_st,
        np.zeros(1, dtype=np.int64), 0.2, np.empty((1, 4, 3)),
    )  # fmt: skip
    # the fused live step, on fresh banks (stations out of order: it returns at once)
    ikb, fb, sb = ik._bank, filt._bank, IncrementalSeg2(Seg2Params(), fs=30.0)._bank
    slot = np.zeros(1, dtype=np.int64)
    step_rows(
        st[:1], np.zeros((1, 4, 3)), np.zeros((1, 4), dtype=np.int8), slot, slot, slot,
        ikb.row, ikb.q, ikb.tracked, ikb.state, ikb.sfe, ikb.prev_pos, ikb.prev_st,
        ikb.has_prev, kernel_cfg(), 0.2, fb.coef, fb.state, fb.ready,
        sb.si, sb.sf, sb.lx, sb.bt, sb.bx, sb.bz,
    )  # fmt: skip
    scan_rows(b"0.016666666666666666,1\n", 2)  # the CSV reader, for replays


COMPILE_NOTICE_S = 1.0
"""A :func:`warm_up` that takes longer than this is compiling (the first run after an
install, or after numba's cache was cleared): :func:`warm_up_async` says so."""


async def warm_up_async(notice: Callable[[], None] | None = None) -> float:
    """:func:`warm_up` in a worker thread, so that the event loop goes on meanwhile; calls
    ``notice`` once if it is still running after :data:`COMPILE_NOTICE_S` (it is compiling:
    about a minute on a 2-core machine, once per install). Returns the seconds taken."""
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
    """Run one chunk per pipeline (tracker; each pipeline once) through every stage, the
    trackers together.

    The live case (the trackers whose chunk is one whole frame, for a calibrated IK, their
    stages in the banks of a :class:`~streamprim.service.batching.StepBatcher`, or a lone
    pipeline's own) is one pass over the trackers and one compiled call through every
    per-frame stage, indexing the banks by slot (:func:`_banked_rows`); the rest take
    :func:`_push_each`. What costs
    a live tracker per frame is thus shared by every tracker of the process. Each
    pipeline's result equals its own :meth:`TrackerPipeline.push`, bit for bit; an error in
    one (a bad chunk) is returned in its place and leaves the others alone.
    """
    m = len(pipes)
    out: list[StepOutput | StreamprimError | None] = [None] * m
    rest = _banked_rows(pipes, chunks, out) if m else []
    if rest:
        if len(rest) == m:
            return _push_each(pipes, chunks)
        for i, res in zip(
            rest, _push_each([pipes[i] for i in rest], [chunks[i] for i in rest]), strict=True
        ):
            out[i] = res
    done: list[StepOutput | StreamprimError] = []
    for o in out:
        assert o is not None  # every tracker has its result or its error
        done.append(o)
    return done


_STATIONS_1_TO_4 = np.arange(1, 5)


def _four_samples(c: StationChunk) -> bool:
    """Whether ``c`` is four plain station samples (float times and positions, integer
    stations, no orientation): a candidate for a live row."""
    t, st, xyz = c.t, c.station, c.xyz
    return (
        t.shape == (4,)
        and st.shape == (4,)
        and xyz.shape == (4, 3)
        and c.orientation is None
        and t.dtype.kind == "f"
        and xyz.dtype.kind == "f"
        and st.dtype.kind in "iu"
    )


def _banked_rows(
    pipes: Sequence[TrackerPipeline],
    chunks: Sequence[StationChunk],
    out: list[StepOutput | StreamprimError | None],
) -> list[int]:
    """The live step of a batch: the trackers whose chunk is four plain station samples 1..4
    (one whole frame), for a frame assembler with nothing in progress, an IK calibrated and
    past its first frame, a filter past its first sample and a detector not flushed, all in
    the banks of the first tracker's stages. For them: one pass to check and gather their
    slots, one compiled call through alignment, IK, filter and SEG-2
    (:func:`~streamprim.stages.live.step_rows`), and one pass to count and classify what
    closed; their results go into ``out``. Where that call stops short (a station out of
    order or a stage at its first frame: those rows are left out; a singular pose or
    angles that are not finite) the stages' own calls finish
    (:func:`~streamprim.stages.ik.solve_slots`,
    :func:`~streamprim.stages.filter.process_slots`,
    :func:`~streamprim.stages.seg2.push_slots`). Returns the other trackers (for
    :func:`_push_each`), with every tracker whose frame turns out not to be finite, its
    state untouched."""
    from streamprim.kinematics.inverse import hold_singular, kernel_cfg
    from streamprim.stages import live as live_step
    from streamprim.stages.filter import process_slots
    from streamprim.stages.ik import MAX_ALIGN_GAP_S, solve_slots
    from streamprim.stages.seg2 import emit_closed, push_slots

    first = pipes[0]
    ikb, fb, sb = first.ik._bank, first.filter._bank, first.seg._bank
    live: list[int] = []
    rest: list[int] = []
    ik_s: list[int] = []
    f_s: list[int] = []
    s_s: list[int] = []
    for i, (pipe, c) in enumerate(zip(pipes, chunks, strict=True)):
        ik, fa, flt, seg = pipe.ik, pipe.frames, pipe.filter, pipe.seg
        if (
            _four_samples(c)
            and fa.stations == 4
            and not fa._k
            and not fa._pt
            and ik._bank is ikb
            and ik._solver is not None
            and ik.align_stations
            and flt._bank is fb
            and seg._bank is sb
            and not seg._flushed
        ):
            live.append(i)
            ik_s.append(ik._slot)
            f_s.append(flt._slot)
            s_s.append(seg._slot)
        else:
            rest.append(i)
    if not live:
        return rest
    b = len(live)
    ik_slots = np.array(ik_s, dtype=np.int64)
    f_slots = np.array(f_s, dtype=np.int64)
    s_slots = np.array(s_s, dtype=np.int64)
    station = np.concatenate([chunks[i].station for i in live]).reshape(b, 4)
    st_t = np.concatenate([chunks[i].t for i in live]).astype(np.float64).reshape(b, 4)
    pos = np.concatenate([chunks[i].xyz for i in live]).astype(np.float64).reshape(b, 4, 3)
    status, raw, filtered, singular, code, length, rm, er = live_step.step_rows(
        st_t, pos, station, ik_slots, f_slots, s_slots,
        ikb.row, ikb.q, ikb.tracked, ikb.state, ikb.sfe, ikb.prev_pos, ikb.prev_st, ikb.has_prev,
        kernel_cfg(), MAX_ALIGN_GAP_S, fb.coef, fb.state, fb.ready,
        sb.si, sb.sf, sb.lx, sb.bt, sb.bx, sb.bz,
    )  # fmt: skip
    if status == live_step.NOT_FINITE:  # the IK tracker by tracker names the bad frame
        return sorted(rest + live)
    if status == live_step.NOT_PLAIN:
        # a station out of order, or a stage at its first frame or sample: those rows go
        # tracker by tracker, the others through the stages' own calls
        ok = (station == _STATIONS_1_TO_4).all(axis=1) & ikb.has_prev[ik_slots] & fb.ready[f_slots]
        keep = np.flatnonzero(ok).tolist()
        rest.extend(live[j] for j in np.flatnonzero(~ok).tolist())
        live = [live[j] for j in keep]
        if not live:
            return sorted(rest)
        ik_slots, f_slots, s_slots = ik_slots[keep], f_slots[keep], s_slots[keep]
        st_t, pos = st_t[keep], pos[keep]
    t = st_t[:, 0].copy()
    if status == live_step.NOT_PLAIN:
        solved = solve_slots(ikb, ik_slots, t, pos, st_t)
        if solved is None:  # a frame that is not finite: the IK tracker by tracker names it
            return sorted(rest + live)
        raw = solved
    elif status == live_step.SOLVED and singular.any():
        hold_singular(ikb, ik_slots, raw, rm, er, singular)
    # from here on each live tracker has taken its frame
    for i in live:
        pipe = pipes[i]
        counts = pipe.counters
        counts.samples += 4
        counts.serial_faults += chunks[i].faults
        counts.frames += 1
        pipe.frames.frames_out += 1
    dets = [pipes[i].seg for i in live]
    if status == live_step.DONE:
        closed = emit_closed(dets, code, length) if code.any() else {}
    else:
        if not np.isfinite(raw).all():
            # angles that are not finite fail on their own tracker's stages, with their error
            _downstream_rows(pipes, chunks, [None] * len(pipes), live, t, raw, out, (st_t, pos))
            return sorted(rest)
        solved_f = process_slots(fb, f_slots, raw)
        assert solved_f is not None  # a stable filter of finite angles gives finite angles
        filtered = solved_f
        closed = push_slots(sb, s_slots, dets, t, filtered)
    rows = (t, raw, filtered)
    times = t.tolist()
    for j, i in enumerate(live):
        pipe = pipes[i]
        pipe.filter.samples_seen += 1
        if pipe._rate_n <= RATE_FRAMES:  # the stream's rate, from its first frames
            pipe._rate_t[pipe._rate_n] = times[j]
            pipe._rate_n += 1
        segs = closed.get(j)
        out[i] = StepOutput(
            None,
            pipe._classify(segs) if segs else [],
            chunks[i].arrived,
            None,
            rows=(*rows, j),
            frame_rows=(st_t, pos, j),
        )
    return sorted(rest)


def _push_each(
    pipes: Sequence[TrackerPipeline], chunks: Sequence[StationChunk]
) -> list[StepOutput | StreamprimError]:
    """:func:`push_many` for the chunks the banked live step leaves: trackers still
    calibrating, chunks of another shape, a frame that is not finite. The live rows among
    them (one whole frame for a calibrated IK) still go through each stage together, one
    compiled call per stage (:func:`~streamprim.stages.frames.take_whole_frames`,
    :func:`~streamprim.stages.ik.solve_rows`, :func:`~streamprim.stages.filter.process_rows`,
    :func:`~streamprim.stages.seg2.push_rows`); the others are assembled tracker by tracker
    and their inverse kinematics is one vectorised call
    (:func:`~streamprim.stages.ik.process_many`).
    """
    from streamprim.stages.ik import process_many

    m = len(pipes)
    out: list[StepOutput | StreamprimError | None] = [None] * m
    frames: list[Any] = [None] * m  # each tracker's Frames, or None for a live row
    one: list[int] = []  # trackers with exactly one new frame of angles
    one_t: list[FloatArray] = []
    one_raw: list[FloatArray] = []
    rows: tuple[FloatArray, FloatArray] | None = None
    slow, live = _live_rows(pipes, chunks, frames)
    if live is not None:
        one, (t, raw), rows = live
        one_t, one_raw = [t], [raw]
    for i in slow:
        if frames[i] is not None:
            continue  # a live row assembled already, back for the tracker-by-tracker IK
        try:
            assembled = pipes[i]._assemble(chunks[i])
        except StreamprimError as exc:
            out[i] = exc
            continue
        frames[i] = assembled.frames
    slow = [i for i in slow if out[i] is None]
    # (nothing left in the usual live batch: no call, it costs ~10 us even empty)
    ik_out = process_many([pipes[i].ik for i in slow], [frames[i] for i in slow]) if slow else []
    for i, res in zip(slow, ik_out, strict=True):
        pipe = pipes[i]
        if isinstance(res, KinematicsError):
            pipe._ik_failed(res)
            t, raw = np.zeros(0), np.zeros((0, 4))
        else:
            t, raw = pipe._ik_result(res)
        if t.shape[0] == 1 and not pipe.seg.flushed:
            one.append(i)
            one_t.append(t)
            one_raw.append(raw)
            continue
        try:
            step = pipe._downstream(t, raw, chunks[i].arrived)
        except StreamprimError as exc:
            out[i] = exc
            continue
        out[i] = StepOutput(step.angles, step.segments, step.arrived, frames[i])
    if one:
        _downstream_rows(
            pipes,
            chunks,
            frames,
            one,
            np.concatenate(one_t),
            np.concatenate(one_raw),
            out,
            rows,
        )
    done: list[StepOutput | StreamprimError] = []
    for o in out:
        assert o is not None  # every tracker has its result or its error
        done.append(o)
    return done


def _live_rows(
    pipes: Sequence[TrackerPipeline], chunks: Sequence[StationChunk], frames: list[Any]
) -> tuple[
    list[int],
    tuple[list[int], tuple[FloatArray, FloatArray], tuple[FloatArray, FloatArray]] | None,
]:
    """Assemble and solve the live rows of a batch together: the trackers whose chunk is
    four plain station samples, for a calibrated IK. Returns the trackers left for the
    tracker-by-tracker path, and for the live ones their indices, ``(t (b,), angles
    (b, 4))`` and ``(station_t (b, 4), positions (b, 4, 3))``. A live row whose frame
    cannot be solved together (not finite) gets its Frames in ``frames`` and goes back to
    the tracker-by-tracker IK, already assembled."""
    from streamprim.stages.frames import take_whole_frames
    from streamprim.stages.ik import can_solve_rows, solve_rows

    cand: list[int] = []
    slow: list[int] = []
    for i, (pipe, c) in enumerate(zip(pipes, chunks, strict=True)):
        if _four_samples(c) and can_solve_rows(pipe.ik) and not pipe.seg.flushed:
            cand.append(i)
        else:
            slow.append(i)
    if not cand:
        return slow, None
    station = np.concatenate([chunks[i].station for i in cand]).reshape(-1, 4)
    taken = take_whole_frames([pipes[i].frames for i in cand], station)
    live: list[int] = []
    for j, i in enumerate(cand):
        if not taken[j]:
            slow.append(i)
            continue
        pipes[i]._count(chunks[i], 1)
        live.append(i)
    if not live:
        return sorted(slow), None
    st_t = np.concatenate([chunks[i].t for i in live]).astype(np.float64).reshape(-1, 4)
    pos = np.concatenate([chunks[i].xyz for i in live]).astype(np.float64).reshape(-1, 4, 3)
    t = st_t[:, 0].copy()
    angles = solve_rows([pipes[i].ik for i in live], t, pos, st_t)
    if angles is None:  # a frame that is not finite: the IK tracker by tracker names it
        for j, i in enumerate(live):
            frames[i] = Frames(t=t[j : j + 1], positions=pos[j : j + 1], station_t=st_t[j : j + 1])
        return sorted(slow + live), None
    return sorted(slow), (live, (t, angles), (st_t, pos))


def _downstream_rows(
    pipes: Sequence[TrackerPipeline],
    chunks: Sequence[StationChunk],
    frames: list[Any],
    idx: list[int],
    t: FloatArray,
    raw: FloatArray,
    out: list[StepOutput | StreamprimError | None],
    rows: tuple[FloatArray, FloatArray] | None = None,
) -> None:
    """The filter and SEG-2 for trackers ``idx`` with one frame of angles each (``t``
    ``(b,)``, ``raw`` ``(b, 4)``, finite or not), together; results into ``out``.
    ``frames[i]``: tracker i's Frames; the first ``len(rows[0])`` of ``idx`` have None
    there, their frames being the rows of ``rows`` (``(station_t, positions)``)."""
    from streamprim.stages.filter import process_rows
    from streamprim.stages.seg2 import push_rows

    n_rows = 0 if rows is None else rows[0].shape[0]
    at = list(range(len(idx)))  # each tracker's place in the arguments (and in rows)

    def step(
        k: int,
        i: int,
        angles: AnglesChunk | None,
        segments: list[SegmentMessage],
        angle_rows: tuple[FloatArray, FloatArray, FloatArray, int] | None = None,
    ) -> StepOutput:
        frame_rows = (rows[0], rows[1], k) if rows is not None and k < n_rows else None
        return StepOutput(
            angles, segments, chunks[i].arrived, frames[i], rows=angle_rows, frame_rows=frame_rows
        )

    finite = np.isfinite(raw).all(axis=1) & np.isfinite(t)
    if not finite.all():
        # a frame that is not finite fails on its own tracker's stages, with their error
        for j in np.flatnonzero(~finite).tolist():
            i = idx[j]
            try:
                alone = pipes[i]._downstream(t[j : j + 1], raw[j : j + 1], chunks[i].arrived)
            except StreamprimError as exc:
                out[i] = exc
            else:
                out[i] = step(j, i, alone.angles, alone.segments)
        keep = np.flatnonzero(finite).tolist()
        if not keep:
            return
        idx, at = [idx[j] for j in keep], keep
        t, raw = t[keep], np.ascontiguousarray(raw[keep])
    # a stable filter of finite angles gives finite angles: SEG-2 needs no other check
    filtered = process_rows([pipes[i].filter for i in idx], raw)
    closed = push_rows([pipes[i].seg for i in idx], t, filtered)
    for j, i in enumerate(idx):
        pipe = pipes[i]
        pipe._note_rate(t[j : j + 1])
        segs = closed[j]
        out[i] = step(at[j], i, None, pipe._classify(segs) if segs else [], (t, raw, filtered, j))


def dispatch(step: StepOutput, listeners: Sequence[Listener]) -> None:
    """Hand ``step`` to each listener (in order: frames, angles, segments)."""
    Fanout(listeners)(step)


class Fanout:
    """Hands a tracker's steps to its listeners, each only what it takes
    (:meth:`Listener.wants`), decided once: a live tracker makes a step per frame, and most
    listeners take its segments only."""

    def __init__(self, listeners: Sequence[Listener]) -> None:
        self.listeners = list(listeners)
        self._plan = [(lst, lst.wants("frames"), lst.wants("angles")) for lst in listeners]
        self._segments_only = not any(f or a for _, f, a in self._plan)

    def __call__(self, step: StepOutput) -> None:
        if self._segments_only:
            if step.segments:
                for lst in self.listeners:
                    for msg in step.segments:
                        lst.on_segment(msg)
            return
        # listener by listener, in the order frames, angles, segments
        for lst, frames, angles in self._plan:
            if frames and step.frames is not None and len(step.frames):
                lst.on_frames(step.frames)
            if angles:
                a = step.angles
                if a is not None:
                    lst.on_angles(a)
            for msg in step.segments:
                lst.on_segment(msg)


async def run_tracker(
    source: Source,
    pipeline: TrackerPipeline,
    listeners: Sequence[Listener],
    stop: asyncio.Event | None = None,
    batcher: Any = None,
    on_started: Callable[[], None] | None = None,
) -> Counters:
    """Feed ``source`` through ``pipeline`` to ``listeners`` until the source ends or
    ``stop`` is set; then finish the segment in progress and stop the listeners.

    ``batcher`` (a :class:`~streamprim.service.batching.StepBatcher` shared by the trackers
    of the process): hand each chunk to it instead of running it here, so that all trackers'
    chunks of a loop turn run together; the batch delivers the results to the listeners.
    ``on_started``: called once the listeners have started, before the first chunk.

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
        if on_started is not None:
            on_started()

        deliver = Fanout(started)
        sampled = [lst for lst in started if lst.wants("samples")]

        async def stream() -> None:
            # one task for the whole stream (not one per chunk): a stop cancels it where it
            # waits for the source; the processing of a chunk is never cut in the middle
            async for chunk in source.chunks():
                for lst in sampled:
                    lst.on_samples(chunk)
                if chunk.faults:
                    for lst in started:
                        lst.on_fault(f"{chunk.faults} serial faults")
                if batcher is not None:
                    # the batch delivers the result; a chunk still waiting (a source that
                    # never waits) is run first, so that this tracker has one at most
                    if batcher.holds(pipeline):
                        await batcher.ready(pipeline)
                    batcher.submit(pipeline, chunk, deliver)
                else:
                    step = pipeline.push(chunk)
                    deliver(step)
                    if step.segments:
                        # let the publisher put the segment on the wire before the next
                        # chunk is processed (it needs a few loop turns: wake, publish,
                        # socket write)
                        for _ in range(SEND_TURNS):
                            await asyncio.sleep(0)
                if stop.is_set():
                    break
            if batcher is not None:
                await batcher.ready(pipeline)  # the last chunk delivered, or its error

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
        if batcher is not None:
            # stopped while its last chunk waits in the batch: it was received, deliver it
            # (and raise what it raised)
            try:
                await batcher.ready(pipeline)
            except Exception as exc:
                error = error or exc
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
