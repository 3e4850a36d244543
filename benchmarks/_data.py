"""Shared benchmark data: corpus segments through the online path, and the suite's mode.

Every benchmark that needs segments takes them from :func:`corpus_segments`, so that the
stage timings, the training-scaling study and the side-by-side comparisons of
``bench_peers`` all work on the SAME segments: synthetic-corpus recordings -> IK
(:func:`streamprim.kinematics.recording_angles`) -> causal Butterworth -> SEG-2 with the
threshold calibrated as ``streamprim train`` does -> 400-D vectors.

The IK of a corpus is the slow part (a functional calibration per recording, ~0.3 s), so the
result is cached twice: in memory for the run, and on disk under ``<out>/.cache/`` as a
plain ``.npz`` (no pickle) keyed by the corpus size, its seed and a hash of the source of
the stages that make the segments (:data:`SEGMENT_SOURCES`), so that a change to that code
recomputes it. ``python -m benchmarks --fresh``
ignores the disk cache.

Sizes by mode (``STREAMPRIM_BENCH_MODE``, set by the runner):

========  ==================================  ==================================
mode      corpus (subjects x stimuli)          meaning
========  ==================================  ==================================
smoke     2 x 6                                only checks that everything runs
quick     2 x 20                               ``--quick``: under two minutes
full      11 x 20 (the default corpus)         the figures in ``benchmarks/README.md``
========  ==================================  ==================================
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
MODE_ENV = "STREAMPRIM_BENCH_MODE"
FRESH_ENV = "STREAMPRIM_BENCH_FRESH"

CORPUS_SIZES = {"smoke": (2, 6), "quick": (2, 20), "full": (11, 20)}
CORPUS_SEED = 0


def mode() -> str:
    """``"smoke"``, ``"quick"`` or ``"full"`` (the runner sets it; full by default)."""
    m = os.environ.get(MODE_ENV, "full")
    return m if m in CORPUS_SIZES else "full"


def smoke() -> bool:
    """True in ``--smoke`` mode (the test suite's: tiny sizes, figures meaningless)."""
    return mode() == "smoke"


_SIZE: list[str] = []  # the size the running benchmark asked for (see begin)


def begin(quick: bool) -> str:
    """Called first by each benchmark with its ``quick`` argument: sets the size that
    :func:`pick` and :func:`corpus_segments` use (smoke when the runner says so, else quick
    or full as asked, so that a benchmark function called directly honours ``quick``)."""
    size = "smoke" if smoke() else ("quick" if quick else "full")
    _SIZE[:] = [size]
    return size


def size() -> str:
    """The current size: the last :func:`begin`'s, else the runner's mode."""
    return _SIZE[0] if _SIZE else mode()


def pick(smoke: Any, quick: Any, full: Any) -> Any:
    """The value for the current size (:func:`size`)."""
    return {"smoke": smoke, "quick": quick, "full": full}[size()]


@dataclass(frozen=True, eq=False)
class CorpusSegments:
    """Segments of a corpus, vectorised, with their labels.

    ``vectors`` ``(N, 400)`` degrees, DOF-major (``[sfe x 100, saa x 100, hr x 100,
    er x 100]``); ``duration_s`` ``(N,)``; ``stimulus``, ``subject`` ``(N,)`` int;
    ``recording`` ``(N,)`` str. ``settings`` is the resolved online settings
    (:meth:`OnlineSettings.to_dict`), ``timings`` what building it cost (s) and
    ``cached`` whether it came from the disk cache (the timings are then those of the
    run that built it).
    """

    vectors: np.ndarray
    duration_s: np.ndarray
    stimulus: np.ndarray
    subject: np.ndarray
    recording: np.ndarray
    subjects: int
    stimuli: int
    recordings: int
    frames: int
    settings: dict[str, Any]
    timings: dict[str, float]
    cached: bool

    def __len__(self) -> int:
        return int(self.vectors.shape[0])

    def subset(self, mask: np.ndarray) -> CorpusSegments:
        idx = np.flatnonzero(mask)
        return CorpusSegments(
            self.vectors[idx],
            self.duration_s[idx],
            self.stimulus[idx],
            self.subject[idx],
            self.recording[idx],
            self.subjects,
            self.stimuli,
            len(np.unique(self.recording[idx])),
            self.frames,
            self.settings,
            self.timings,
            self.cached,
        )

    def series(self) -> np.ndarray:
        """The vectors as time series ``(N, 100, 4)`` (what DTW compares)."""
        n = self.vectors.shape[0]
        return np.ascontiguousarray(self.vectors.reshape(n, 4, -1).transpose(0, 2, 1))


SEGMENT_SOURCES = (
    "streamprim/corpus.py",
    "streamprim/recordings.py",
    "streamprim/kinematics",
    "streamprim/stages",
    "streamprim/primitives",
)
"""The code that makes the corpus segments (what the cache key hashes)."""


def source_hash() -> str:
    """SHA-256 (16 hex digits) of :data:`SEGMENT_SOURCES`: a cache key that changes with
    any change to the code that produces the segments."""
    h = hashlib.sha256()
    for rel in SEGMENT_SOURCES:
        base = ROOT / rel
        for p in sorted([base] if base.is_file() else base.rglob("*.py")):
            h.update(str(p.relative_to(ROOT)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


_MEMO: dict[tuple[int, int, int], CorpusSegments] = {}
_ITEMS: dict[tuple[int, int, int], list[Any]] = {}


def corpus_items(subjects: int, stimuli: int, seed: int = CORPUS_SEED) -> list[Any]:
    """The synthetic corpus in memory (:func:`streamprim.corpus.generate`), memoised."""
    key = (subjects, stimuli, seed)
    if key not in _ITEMS:
        from streamprim.corpus import generate

        _ITEMS[key] = generate(None, subjects=subjects, stimuli=stimuli, seed=seed)
    return _ITEMS[key]


def corpus_segments(
    out: Path | None = None,
    subjects: int | None = None,
    stimuli: int | None = None,
    seed: int = CORPUS_SEED,
) -> CorpusSegments:
    """The corpus's segments through the online path (see the module docstring).

    ``subjects``/``stimuli`` default to the mode's corpus size; ``out`` is where the disk
    cache lives (``<out>/.cache``; no disk cache when None).
    """
    if subjects is None or stimuli is None:
        subjects, stimuli = CORPUS_SIZES[size()]
    key = (subjects, stimuli, seed)
    if key in _MEMO:
        return _MEMO[key]
    cache = None
    if out is not None:
        cache = out / ".cache" / f"segments-{subjects}x{stimuli}-seed{seed}-{source_hash()}.npz"
        if cache.is_file() and not os.environ.get(FRESH_ENV):
            segs = _load(cache)
            _MEMO[key] = segs
            return segs
    segs = _build(subjects, stimuli, seed)
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        _save(cache, segs)
    _MEMO[key] = segs
    return segs


def _build(subjects: int, stimuli: int, seed: int) -> CorpusSegments:
    from streamprim.primitives.training import (
        OnlineSettings,
        input_from_corpus_item,
        process_recordings,
        resolve_settings,
        segment_recordings,
        segment_set,
    )

    t0 = time.perf_counter()
    items = corpus_items(subjects, stimuli, seed)
    t1 = time.perf_counter()
    inputs = sorted((input_from_corpus_item(i) for i in items), key=lambda i: i.name)
    # a joblib worker pool costs seconds to start: worth it for the full corpus only
    jobs = min(2, os.cpu_count() or 1) if len(inputs) > 60 else 1
    filtered = process_recordings(inputs, OnlineSettings(), n_jobs=jobs)
    t2 = time.perf_counter()
    settings = resolve_settings(filtered)  # threshold: calibrated, as `streamprim train`
    processed = segment_recordings(filtered, settings)
    ss = segment_set(processed)
    t3 = time.perf_counter()
    frames = sum(int(p.t.shape[0]) for p in processed)
    return CorpusSegments(
        vectors=ss.vectors,
        duration_s=np.array([float(t[-1] - t[0]) for t in ss.t]),
        stimulus=ss.stimulus,
        subject=ss.subject,
        recording=ss.recording,
        subjects=subjects,
        stimuli=stimuli,
        recordings=len(inputs),
        frames=frames,
        settings=settings.to_dict(),
        timings={
            "generate_s": t1 - t0,
            "ik_filter_s": t2 - t1,
            "ik_filter_jobs": float(jobs),
            "segment_vectorise_s": t3 - t2,
            "left_out_recordings": float(sum(p.error is not None for p in filtered)),
        },
        cached=False,
    )


def _save(path: Path, s: CorpusSegments) -> None:
    meta = {
        "subjects": s.subjects,
        "stimuli": s.stimuli,
        "recordings": s.recordings,
        "frames": s.frames,
        "settings": s.settings,
        "timings": s.timings,
        "built": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    tmp = path.with_suffix(".tmp.npz")
    np.savez(
        tmp,
        vectors=s.vectors,
        duration_s=s.duration_s,
        stimulus=s.stimulus,
        subject=s.subject,
        recording=s.recording.astype(str),
        meta=np.array(json.dumps(meta)),
    )
    os.replace(tmp, path)


def _load(path: Path) -> CorpusSegments:
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        return CorpusSegments(
            vectors=z["vectors"],
            duration_s=z["duration_s"],
            stimulus=z["stimulus"],
            subject=z["subject"],
            recording=z["recording"],
            subjects=int(meta["subjects"]),
            stimuli=int(meta["stimuli"]),
            recordings=int(meta["recordings"]),
            frames=int(meta["frames"]),
            settings=meta["settings"],
            timings=meta["timings"],
            cached=True,
        )


def split_by_recording(
    segs: CorpusSegments, train_fraction: float = 0.75, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Boolean masks ``(train, test)`` over the segments: 75/25 by recording, seeded, as
    :func:`streamprim.primitives.training.split_inputs` (segments of one recording are
    not independent, so they stay on one side)."""
    from streamprim.primitives.evaluation import split_groups

    train = split_groups(segs.recording, train_fraction, np.random.default_rng(seed))
    return train, ~train
