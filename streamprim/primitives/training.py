"""Training: recordings -> the online path's segments -> a :class:`PrimitiveModel`.

The model is used online, so it is trained on what the online path sees (see "The online
path" in docs/development.md): joint angles exactly as :func:`streamprim.kinematics.
recording_angles` computes them, the **causal** Butterworth filter (not the zero-phase
one), then the batch segmenter, which cuts the same segments as the live detector.

Steps:

1. per recording (in parallel with joblib): IK, causal filter (:func:`online_angles`);
2. the SEG-2 threshold, when not given, from all training recordings together:
   calibrated as the paper did when every recording's repetition count is known (corpus
   recordings), else set automatically (Otsu on log z; see
   :mod:`streamprim.primitives.segmentation`);
3. segmentation of each recording and vectorising of each segment;
4. :meth:`PrimitiveModel.fit` (PCA, k-means, the known/unknown threshold), then the
   paper's tables on the training set, stored in the model file.

Everything is deterministic: recordings are processed in name order, whatever order they
were given in, and every random choice takes the seed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import re
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from streamprim.errors import ModelError, RecordingError, SegmentationError, StreamprimError
from streamprim.primitives.model import OnlineSettings, PrimitiveModel
from streamprim.primitives.vectors import DEFAULT_POINTS, MIN_SEGMENT_SAMPLES, vectorise

if TYPE_CHECKING:
    from streamprim.primitives.segmentation import Segment
    from streamprim.recordings import Recording

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class TrainingInput:
    """One recording to train or evaluate on, with what is known about it.

    ``stimulus``, ``subject`` and ``repetitions`` come from the corpus (or the recording's
    ``# stimulus=``, ``# subject=``, ``# repetitions=`` metadata lines); ``boundaries`` are the
    true stroke ``(start, end)`` times in seconds, when known.
    """

    name: str
    recording: Recording
    stimulus: int | None = None
    subject: int | None = None
    repetitions: int | None = None
    boundaries: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True, eq=False)
class ProcessedRecording:
    """A recording after the online path's IK and causal filter, and its segments.

    ``t`` ``(n,)`` s; ``raw`` ``(n, 4)`` IK angles (deg); ``angles`` ``(n, 4)`` causally
    filtered angles (deg); ``segments`` sample ranges into them.
    """

    source: TrainingInput
    t: FloatArray
    raw: FloatArray
    angles: FloatArray
    fs_hz: float
    segments: tuple[Segment, ...] = ()
    error: str | None = None
    """Why the online path failed on this recording (it then has no samples)."""

    @property
    def name(self) -> str:
        return self.source.name


@dataclass(frozen=True, eq=False)
class SegmentSet:
    """Segments of several recordings, vectorised.

    ``vectors`` ``(N, 4 * points)``; ``t[i]`` ``(m_i,)`` and ``angles[i]`` ``(m_i, 4)`` the
    i-th segment's samples; ``recording``, ``stimulus``, ``subject`` per segment (``-1``
    where unknown).
    """

    vectors: FloatArray
    t: list[FloatArray] = field(default_factory=list)
    angles: list[FloatArray] = field(default_factory=list)
    recording: NDArray[np.str_] = field(default_factory=lambda: np.array([], dtype=str))
    stimulus: NDArray[np.int64] = field(default_factory=lambda: np.array([], dtype=np.int64))
    subject: NDArray[np.int64] = field(default_factory=lambda: np.array([], dtype=np.int64))

    def __len__(self) -> int:
        return int(self.vectors.shape[0])

    def subset(self, mask: NDArray[np.bool_]) -> SegmentSet:
        idx = np.flatnonzero(mask)
        return SegmentSet(
            vectors=self.vectors[idx],
            t=[self.t[i] for i in idx],
            angles=[self.angles[i] for i in idx],
            recording=self.recording[idx],
            stimulus=self.stimulus[idx],
            subject=self.subject[idx],
        )

    @property
    def has_stimuli(self) -> bool:
        return len(self) > 0 and bool(np.all(self.stimulus >= 0))


# -- inputs ------------------------------------------------------------------------------


def _meta_int(meta: dict[str, str], key: str) -> int | None:
    """An integer metadata value; a letter prefix is allowed (``m07`` -> 7, ``s01`` -> 1)."""
    v = meta.get(key)
    if v is None:
        return None
    m = re.fullmatch(r"\s*[A-Za-z_-]*(\d+)\s*", v)
    return int(m.group(1)) if m else None


def input_from_recording(name: str, rec: Recording) -> TrainingInput:
    """Wrap a recording; stimulus, subject and repetitions from its metadata if present."""
    return TrainingInput(
        name=name,
        recording=rec,
        stimulus=_meta_int(rec.metadata, "stimulus"),
        subject=_meta_int(rec.metadata, "subject"),
        repetitions=_meta_int(rec.metadata, "repetitions"),
    )


def input_from_corpus_item(item: Any) -> TrainingInput:
    """Wrap a :class:`streamprim.corpus.CorpusItem`."""
    return TrainingInput(
        name=str(item.name),
        recording=item.recording,
        stimulus=int(item.stimulus),
        subject=int(item.subject),
        repetitions=int(item.repetitions),
        boundaries=tuple((float(a), float(b)) for a, b in item.boundaries),
    )


def load_inputs(paths: Iterable[str | Path], *, skip_bad: bool = False) -> list[TrainingInput]:
    """Recordings from CSV files and corpus directories, sorted by name.

    A directory is read as a corpus (:func:`streamprim.corpus.load_corpus`: stimulus,
    subject, repetitions and true boundaries come with each recording). A file is a CSV
    recording (:func:`streamprim.recordings.read_recording`), named by its file name
    without the extension.

    Raises:
        RecordingError: a path that does not exist, or two recordings with one name.
    """
    from streamprim.recordings import read_recording

    out: list[TrainingInput] = []
    for p in paths:
        path = Path(p)
        if path.is_dir():
            from streamprim.corpus import load_corpus

            out.extend(input_from_corpus_item(it) for it in load_corpus(path))
        elif path.is_file():
            name = path.name[:-4] if path.name.endswith(".csv") else path.stem
            out.append(input_from_recording(name, read_recording(path, skip_bad=skip_bad)))
        else:
            raise RecordingError("no such recording file or corpus directory", path=path)
    out.sort(key=lambda i: i.name)
    names = [i.name for i in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise RecordingError(f"recordings given twice (same name): {', '.join(dup[:5])}")
    return out


def split_inputs(
    inputs: Sequence[TrainingInput], test_fraction: float = 0.25, seed: int = 0
) -> tuple[list[TrainingInput], list[TrainingInput]]:
    """Split recordings into (train, test) at random by recording, seeded.

    ``round(test_fraction * n)`` recordings go to the test set (at least one when
    ``0 < test_fraction`` and there are two or more recordings).
    """
    from streamprim.primitives.evaluation import split_groups

    names = np.array([i.name for i in inputs])
    train_mask = split_groups(names, 1.0 - test_fraction, np.random.default_rng(seed))
    train = [i for i, m in zip(inputs, train_mask, strict=True) if m]
    test = [i for i, m in zip(inputs, train_mask, strict=True) if not m]
    return train, test


def training_set_hash(inputs: Sequence[TrainingInput]) -> str:
    """SHA-256 over the recordings' names and contents (times, stations, positions,
    orientations), in name order: the same recordings give the same hash wherever they
    are stored."""
    h = hashlib.sha256()
    for inp in sorted(inputs, key=lambda i: i.name):
        r = inp.recording
        h.update(f"{inp.name}|{len(r)}|{r.orientation_kind}|".encode())
        for a in (r.t, r.station, r.xyz, r.orientation):
            if a is not None:
                h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


# -- the online path, batch --------------------------------------------------------------


def stream_rate(t: FloatArray) -> float:
    """The stream's sample rate (Hz) from its sample times: 1 / median interval."""
    if t.shape[0] < 2:
        raise RecordingError(f"a recording needs at least 2 frames, got {t.shape[0]}")
    dt = float(np.median(np.diff(t)))
    if not dt > 0:
        raise RecordingError("frame times do not increase")
    return 1.0 / dt


def online_angles(
    rec: Recording, settings: OnlineSettings | None = None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """IK and the causal filter, as the online path: ``(t (n,), raw (n, 4), filtered (n, 4))``."""
    from streamprim.kinematics import recording_angles
    from streamprim.primitives.filtering import causal, zero_phase

    s = settings if settings is not None else OnlineSettings()
    t, raw = recording_angles(rec)
    t = np.asarray(t, dtype=np.float64)
    raw = np.asarray(raw, dtype=np.float64)
    if raw.shape[0] == 0:
        return t, raw, raw.copy()
    filtered = causal(raw, s.sos()) if s.filter_causal else zero_phase(raw, s.sos())
    return t, raw, filtered


def cut_segments(angles: FloatArray, settings: OnlineSettings) -> list[Segment]:
    """The batch segmenter named in ``settings`` on filtered angles ``(n, 4)``."""
    from streamprim.primitives.segmentation import seg1, seg2

    params = settings.segmenter_object()
    if settings.segmenter == "seg2":
        return seg2(angles, settings.fs_hz, params)
    return seg1(angles, settings.fs_hz, params)


def _ik_filter(inp: TrainingInput, settings: OnlineSettings) -> ProcessedRecording:
    try:
        t, raw, filt = online_angles(inp.recording, settings)
        fs = stream_rate(t) if t.shape[0] >= 2 else settings.fs_hz
    except StreamprimError as exc:
        empty = np.zeros((0, 4))
        return ProcessedRecording(
            source=inp,
            t=np.zeros(0),
            raw=empty,
            angles=empty,
            fs_hz=settings.fs_hz,
            error=f"{type(exc).__name__}: {exc}",
        )
    return ProcessedRecording(source=inp, t=t, raw=raw, angles=filt, fs_hz=fs)


def _progress(it: Iterable[Any], total: int, desc: str, enabled: bool) -> Iterable[Any]:
    if not enabled:
        return it
    from tqdm import tqdm

    bar: Iterable[Any] = tqdm(it, total=total, desc=desc, unit="rec", leave=False, file=sys.stderr)
    return bar


MIN_RECORDINGS_FOR_WORKERS = 8
"""Fewer recordings are processed in this process whatever ``n_jobs``: a worker process
starts by importing streamprim and loading the compiled kernels (about 7 s on a loaded
2-core machine), more than the IK of a few recordings takes (under a second each)."""


def process_recordings(
    inputs: Sequence[TrainingInput],
    settings: OnlineSettings,
    *,
    n_jobs: int = 1,
    progress: bool = False,
    strict: bool = False,
) -> list[ProcessedRecording]:
    """IK and the causal filter for every recording (joblib processes when ``n_jobs != 1``
    and there are at least :data:`MIN_RECORDINGS_FOR_WORKERS` recordings).

    The result is in the order of ``inputs`` and identical for any ``n_jobs``. A recording
    whose IK fails (e.g. a calibration that the first seconds cannot support) is kept with
    its ``error`` set and no samples, and a warning names it; with ``strict`` the first
    failure is raised instead.
    """
    if n_jobs == 1 or len(inputs) < MIN_RECORDINGS_FOR_WORKERS:
        out = [
            _ik_filter(i, settings) for i in _progress(inputs, len(inputs), "IK + filter", progress)
        ]
    else:
        from joblib import Parallel, delayed

        par = Parallel(n_jobs=n_jobs, return_as="generator", batch_size=4)
        gen = par(delayed(_ik_filter)(i, settings) for i in inputs)
        out = list(_progress(gen, len(inputs), "IK + filter", progress))
    for p in out:
        if p.error is not None:
            if strict:
                raise RecordingError(f"recording {p.name!r}: {p.error}")
            log.warning("skipping recording %r: %s", p.name, p.error)
    return out


def resolve_settings(
    processed: Sequence[ProcessedRecording],
    *,
    segmenter: str = "seg2",
    threshold: float | str | None = None,
    segmenter_params: dict[str, Any] | None = None,
    base: OnlineSettings | None = None,
) -> OnlineSettings:
    """The online settings for training: stream rate from the recordings, and the
    segmenter's parameters with the SEG-2 threshold resolved to a number.

    ``threshold``: a number ((deg/s)^2); ``"calibrate"`` (the paper's rule: as many segments
    as repetitions; every recording needs its repetition count); ``"auto"`` (Otsu on log z,
    no ground truth); or None: ``"calibrate"`` when every recording's repetition count is
    known, else ``"auto"``. Ignored for SEG-1 (its parameters are given or default).
    """
    from streamprim.primitives.segmentation import (
        Seg1Params,
        Seg2Params,
        auto_seg2_threshold,
        calibrate_seg2_threshold,
    )

    b = base if base is not None else OnlineSettings()
    if not processed:
        raise ModelError("no recordings to train on")
    ok = [p for p in processed if p.error is None]
    if not ok:
        raise ModelError(
            f"the online path failed on all {len(processed)} recordings "
            f"(first: {processed[0].name}: {processed[0].error})"
        )
    fs = float(np.median([p.fs_hz for p in ok]))
    fs = round(fs, 6)  # a stable number for the model file, not the jitter of one median
    extra = dict(segmenter_params or {})
    if segmenter == "seg1":
        params = asdict(Seg1Params(**extra))
        return OnlineSettings(
            fs, b.filter_order, b.filter_cutoff, b.filter_causal, "seg1", params, "given"
        )
    if segmenter != "seg2":
        raise SegmentationError(f"segmenter {segmenter!r}: expected 'seg1' or 'seg2'")
    extra.pop("threshold", None)
    durations = Seg2Params(**extra)
    usable = [p for p in processed if p.angles.shape[0] >= 3]
    if threshold is None:
        threshold = (
            "calibrate"
            if usable and all(p.source.repetitions is not None for p in usable)
            else "auto"
        )
    if threshold == "calibrate":
        reps = [p.source.repetitions for p in usable]
        if not usable or any(r is None for r in reps):
            raise SegmentationError(
                "SEG-2 threshold 'calibrate' needs the repetition count of every recording "
                "(a corpus directory, or '# repetitions=' in each recording); use 'auto' or a "
                "number instead"
            )
        value = calibrate_seg2_threshold(
            [p.angles for p in usable], [int(r) for r in reps if r is not None], fs, durations
        )
        how = "calibrate"
    elif threshold == "auto":
        value = auto_seg2_threshold([p.angles for p in usable], fs)
        how = "auto"
    else:
        try:
            value = float(threshold)
        except (TypeError, ValueError) as exc:
            raise SegmentationError(
                f"SEG-2 threshold {threshold!r}: expected a number, 'calibrate' or 'auto'"
            ) from exc
        how = "given"
    params2 = asdict(dataclasses.replace(durations, threshold=value))
    log.info("SEG-2 threshold %.6g (deg/s)^2 (%s)", value, how)
    return OnlineSettings(
        fs, b.filter_order, b.filter_cutoff, b.filter_causal, "seg2", params2, how
    )


def segment_recordings(
    processed: Sequence[ProcessedRecording], settings: OnlineSettings
) -> list[ProcessedRecording]:
    """Cut each processed recording with the settings' segmenter."""
    out = []
    for p in processed:
        segs = cut_segments(p.angles, settings) if p.angles.shape[0] >= 3 else []
        segs = [s for s in segs if s.length >= MIN_SEGMENT_SAMPLES]
        out.append(
            ProcessedRecording(
                source=p.source,
                t=p.t,
                raw=p.raw,
                angles=p.angles,
                fs_hz=p.fs_hz,
                segments=tuple(segs),
                error=p.error,
            )
        )
    return out


def segment_set(
    processed: Sequence[ProcessedRecording], points: int = DEFAULT_POINTS
) -> SegmentSet:
    """Vectorise every segment of every recording (:func:`vectorise` with sample times)."""
    ts: list[FloatArray] = []
    angs: list[FloatArray] = []
    rec: list[str] = []
    stim: list[int] = []
    subj: list[int] = []
    for p in processed:
        for s in p.segments:
            ts.append(p.t[s.start : s.end])
            angs.append(p.angles[s.start : s.end])
            rec.append(p.name)
            stim.append(-1 if p.source.stimulus is None else p.source.stimulus)
            subj.append(-1 if p.source.subject is None else p.source.subject)
    vecs = np.empty((len(ts), 4 * points))
    for i, (t, a) in enumerate(zip(ts, angs, strict=True)):
        vecs[i] = vectorise(a, points, t=t)
    return SegmentSet(
        vectors=vecs,
        t=ts,
        angles=angs,
        recording=np.array(rec, dtype=str),
        stimulus=np.array(stim, dtype=np.int64),
        subject=np.array(subj, dtype=np.int64),
    )


def prepare(
    inputs: Sequence[TrainingInput],
    settings: OnlineSettings,
    *,
    points: int = DEFAULT_POINTS,
    n_jobs: int = 1,
    progress: bool = False,
) -> tuple[list[ProcessedRecording], SegmentSet]:
    """IK, filter, segment and vectorise recordings with fixed (resolved) settings."""
    processed = segment_recordings(
        process_recordings(inputs, settings, n_jobs=n_jobs, progress=progress), settings
    )
    return processed, segment_set(processed, points)


@dataclass(frozen=True, eq=False)
class TrainingResult:
    """What :func:`train` produced: the model, and the data it was fitted on."""

    model: PrimitiveModel
    processed: list[ProcessedRecording]
    segments: SegmentSet


def train(
    inputs: Sequence[TrainingInput],
    *,
    components: int = 30,
    clusters: int = 100,
    points: int = DEFAULT_POINTS,
    segmenter: str = "seg2",
    threshold: float | str | None = None,
    segmenter_params: dict[str, Any] | None = None,
    position_correction: str = "none",
    seed: int = 0,
    known_rule: str = "auto",
    known_threshold: float | None = None,
    description: str = "",
    tables: bool = True,
    n_jobs: int = 1,
    progress: bool = False,
    strict: bool = False,
    on_step: Callable[[str], None] | None = None,
) -> TrainingResult:
    """Train a model on recordings through the online path (see the module docstring).

    Args:
        inputs: the training recordings (:func:`load_inputs`).
        components, clusters, points, position_correction, seed, known_rule,
            known_threshold: see :class:`PrimitiveModel`.
        segmenter: ``"seg2"`` (the online path's) or ``"seg1"``.
        threshold: the SEG-2 threshold, see :func:`resolve_settings`.
        segmenter_params: other segmenter parameters (durations; SEG-1's).
        description: free text stored in the model file.
        tables: compute the paper's tables on the training set and store them.
        n_jobs: joblib workers for the per-recording work (-1: all cores).
        progress: show a progress bar (stderr).
        strict: stop at a recording the online path fails on, instead of leaving it out
            (with a warning; the model lists what was left out).
        on_step: called with a short description before each step (for logging).

    Raises:
        ModelError: too few segments for the requested clusters, and the like.
    """
    step = on_step or (lambda s: log.info("%s", s))
    ordered = sorted(inputs, key=lambda i: i.name)
    if not ordered:
        raise ModelError("no recordings to train on")
    step(f"IK and causal filter on {len(ordered)} recordings")
    filtered = process_recordings(
        ordered, OnlineSettings(), n_jobs=n_jobs, progress=progress, strict=strict
    )
    settings = resolve_settings(
        filtered, segmenter=segmenter, threshold=threshold, segmenter_params=segmenter_params
    )
    step(f"segmenting ({settings.segmenter})")
    processed = segment_recordings(filtered, settings)
    segs = segment_set(processed, points)
    if len(segs) < 2:
        raise ModelError(
            f"only {len(segs)} segments in {len(ordered)} recordings: nothing to learn from "
            f"(check the segmenter threshold)"
        )
    step(f"fitting PCA (f={components}) and k-means (k={clusters}) on {len(segs)} segments")
    model = PrimitiveModel(
        components=components,
        clusters=clusters,
        points=points,
        position_correction=position_correction,
        seed=seed,
        known_rule=known_rule,
        known_threshold=known_threshold,
        settings=settings,
        description=description,
    )
    model.fit(
        segs.vectors,
        groups=segs.recording,
        labels=segs.stimulus if segs.has_stimuli else None,
    )
    names = [i.name for i in ordered]
    model.training_set = {
        "recordings": len(ordered),
        "names": names,
        "left_out": [{"name": p.name, "reason": p.error} for p in filtered if p.error is not None],
        "sha256": training_set_hash(ordered),
        "description": describe_inputs(ordered),
    }
    if tables:
        from streamprim.primitives.evaluation import training_tables

        step("computing the paper's tables on the training set")
        model.training_metrics = training_tables(model, segs)
    return TrainingResult(model=model, processed=processed, segments=segs)


def describe_inputs(inputs: Sequence[TrainingInput]) -> str:
    """A one-line description of a set of recordings (counts of subjects and stimuli)."""
    n = len(inputs)
    subj = {i.subject for i in inputs if i.subject is not None}
    stim = {i.stimulus for i in inputs if i.stimulus is not None}
    parts = [f"{n} recording{'s' if n != 1 else ''}"]
    if subj:
        parts.append(f"{len(subj)} subjects")
    if stim:
        parts.append(f"{len(stim)} stimuli")
    return ", ".join(parts)
