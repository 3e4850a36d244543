"""Side by side on REAL movement: the shared motion capture, through the live path.

The recordings: the Bandai Namco clips of ``../shared/data/mocap`` (7 contents x 7 styles x
takes 002-004, professional actors) imported as ``streamprim import`` does (sensors on the
skin, seed 0) into a temporary folder, read back as any user's recordings, and solved by the
live path twice: with the receivers' attitudes as recorded (the headline) and with them
stripped (positions only, the paper's setting). The label is the clip's content
(``# content=``). The two CMU trials (one walk, one run, another skeleton) are left out: two
recordings of two contents cannot be split by take or style.

Per split (always by recording, so no recording is on both sides):

* ``take``: takes 002-003 train, take 004 tests;
* ``style-N``: 5 styles train, the other 2 test, rotated (full: 4 rotations, so that every
  style is tested once).

Nothing is fitted on a test recording: the SEG-2 threshold is set automatically
(``resolve_settings(threshold="auto")``, Otsu on log z) from the training recordings of the
split alone, and every recording of the split is cut with it; PCA, k-means, the cluster
labels, the known/unknown threshold, the DTW training set, all come from the training
segments. Every method then sees the same segments (400-D vectors; DTW the same as
``(100, 4)`` series).

* ``peers_real_classification``: content accuracy, ARI and NMI (prediction against
  content) of streamprim's nearest primitive (each cluster labelled by the majority
  content of its training segments), of its nearest content centroid, of scikit-learn's
  PCA + KMeans (labelled the same way) and of tslearn DTW 1-NN with a Sakoe-Chiba window
  (radius :data:`DTW_RADIUS` of 100 points) and LB_Keogh pruning (:class:`PrunedDtw1NN`:
  exact 1-NN, only fewer DTW evaluations); ARI/NMI of the raw clusters against content;
  time per classification (one segment per call) on the take split.
* ``peers_real_representation``: take split. Median RMS (degrees, over the 400 resampled
  values) of the test segments reconstructed from their projection on f = 10/20/30/40
  eigenmovements and from the nearest primitive for k = 10/20/30 (as the training segments
  allow), beside ProMP weights and a DCT basis with the same number of parameters; the
  paper's tables 1-3 on the training segments.
* ``peers_real_rejection``: take split, each content left out of training in turn: the
  threshold, the model and the peers fitted on the other contents' training recordings;
  ROC AUC of telling the left-out content's test segments from the known contents' test
  segments, per score, and the mean over the left-out contents.
* ``peers_real_verdict``: the issue's targets against what was measured.

Sizes: smoke 3 contents x 2 styles x 3 takes (18 clips, one style rotation), quick all
contents x 4 styles (84 clips, 2 rotations), full all 147 clips (4 rotations). One process,
one thread (threadpoolctl), so the times compare like with like.
"""

from __future__ import annotations

import logging
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._data import CorpusSegments, begin, pick, source_hash
from benchmarks._peers_common import dct_reconstruct, promp_reconstruct
from benchmarks._timing import measure
from benchmarks.bench_ik_real import MOCAP, _strip
from benchmarks.bench_peers import _clusters, _fit_sklearn, _Fitted, _rms

F = 30
DTW_RADIUS = 10
"""Sakoe-Chiba radius, in the 100 resampled points (10 %): a fixed setting, not tuned."""
DTW_FIRST = 4
"""Exact DTW first on this many candidates of lowest lower bound; the rest only if their
bound is below the best distance found."""
TRAIN_TAKES = ("002", "003")
TEST_TAKE = "004"
GRID_F = (10, 20, 30, 40)
GRID_K = (10, 20, 30)
MODES = ("with attitudes", "positions only")
SMOKE_CONTENTS = ("raise-up-right-hand", "wave-both-hands", "walk")
SMOKE_STYLES = ("active", "normal")
QUICK_STYLES = ("active", "elderly", "normal", "youthful")

SP_CLUSTERS = "streamprim: nearest primitive (cluster -> majority content)"
SP_CENTROIDS = "streamprim: nearest content centroid (projection)"
SK = "scikit-learn PCA + KMeans (cluster -> majority content)"
DTW = f"tslearn DTW 1-NN, Sakoe-Chiba r={DTW_RADIUS}, LB_Keogh pruning"
_DONE: dict[str, dict[str, Any]] = {}


# ------------------------------------------------------------------------ recordings


@dataclass(frozen=True, eq=False)
class RealRecordings:
    """The imported clips after the live path's IK and causal filter, in both modes.

    ``processed[mode]``: :class:`ProcessedRecording` per clip, in name order; ``content``,
    ``style``, ``take`` per clip, from each recording's own metadata.
    """

    names: tuple[str, ...]
    content: tuple[str, ...]
    style: tuple[str, ...]
    take: tuple[str, ...]
    processed: dict[str, list[Any]]
    contents: tuple[str, ...]
    styles: tuple[str, ...]
    timings: dict[str, float]


def clip_files(size: str) -> list[Path]:
    """The Bandai clips of a size (CMU left out: see the module docstring)."""
    if not MOCAP.is_dir():
        raise FileNotFoundError(
            f"the shared motion capture is not at {MOCAP} (it lives in ../shared beside the "
            "checkout)"
        )
    files = sorted((MOCAP / "bandai-namco-2").glob("dataset-2_*.bvh"))
    if not files:
        raise FileNotFoundError(f"no Bandai Namco BVH files in {MOCAP / 'bandai-namco-2'}")

    def parts(p: Path) -> tuple[str, str, str]:
        _, content, style, take = p.stem.split("_")
        return content, style, take

    if size == "smoke":
        return [p for p in files if parts(p)[0] in SMOKE_CONTENTS and parts(p)[1] in SMOKE_STYLES]
    if size == "quick":
        return [p for p in files if parts(p)[1] in QUICK_STYLES]
    return files


_MEMO: dict[str, RealRecordings] = {}


def real_recordings(size: str) -> RealRecordings:
    """Import the clips of ``size`` into a temporary folder, read them back and run the live
    path's IK and causal filter on them, with and without the attitudes (memoised)."""
    if size in _MEMO:
        return _MEMO[size]
    from streamprim.mocap.importer import ImportOptions, import_files
    from streamprim.primitives.training import (
        OnlineSettings,
        input_from_recording,
        load_inputs,
        process_recordings,
    )

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="peers-real-") as tmp:
        items = import_files(clip_files(size), tmp, ImportOptions(on_axis=False, seed=0))
        t1 = time.perf_counter()
        inputs = load_inputs([Path(tmp) / f"{it.name}.csv" for it in items])
    t2 = time.perf_counter()
    meta = [i.recording.metadata for i in inputs]
    for i, m in zip(inputs, meta, strict=True):
        for key in ("content", "style", "take"):
            if not m.get(key):
                raise RuntimeError(f"recording {i.name}: no '# {key}=' in its metadata")
    stripped = [input_from_recording(i.name, _strip(i.recording)) for i in inputs]
    processed: dict[str, list[Any]] = {}
    quiet = logging.getLogger("streamprim")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # "the shoulder is located only to 1.4 cm": per clip, known
    try:
        ik_s = {}
        for mode, ins in zip(MODES, (inputs, stripped), strict=True):
            t = time.perf_counter()
            processed[mode] = process_recordings(ins, OnlineSettings())
            ik_s[mode] = time.perf_counter() - t
    finally:
        quiet.setLevel(level)
    rr = RealRecordings(
        names=tuple(i.name for i in inputs),
        content=tuple(m["content"] for m in meta),
        style=tuple(m["style"] for m in meta),
        take=tuple(m["take"] for m in meta),
        processed=processed,
        contents=tuple(sorted({m["content"] for m in meta})),
        styles=tuple(sorted({m["style"] for m in meta})),
        timings={
            "import_s": t1 - t0,
            "read_s": t2 - t1,
            **{f"ik_filter_s {m}": v for m, v in ik_s.items()},
        },
    )
    _MEMO[size] = rr
    return rr


@dataclass(frozen=True)
class Split:
    """Which recordings train and which test (names)."""

    name: str
    train: tuple[str, ...]
    test: tuple[str, ...]
    detail: str


def splits(rr: RealRecordings, rotations: int) -> list[Split]:
    """The take split and ``rotations`` style splits (2 test styles each, fewer when there
    are too few styles; consecutive pairs of the sorted styles, wrapping)."""
    names = np.array(rr.names)
    take = np.array(rr.take)
    style = np.array(rr.style)
    out = [
        Split(
            "take",
            tuple(names[np.isin(take, TRAIN_TAKES)]),
            tuple(names[take == TEST_TAKE]),
            f"train takes {'-'.join(TRAIN_TAKES)}, test take {TEST_TAKE}",
        )
    ]
    n = len(rr.styles)
    n_test = min(2, n - 1)
    for r in range(rotations):
        test_styles = [rr.styles[(n_test * r + j) % n] for j in range(n_test)]
        te = np.isin(style, test_styles)
        out.append(
            Split(
                f"style-{r + 1}",
                tuple(names[~te]),
                tuple(names[te]),
                f"test styles {'+'.join(test_styles)}, train the other {n - n_test}",
            )
        )
    return out


@dataclass(frozen=True, eq=False)
class SplitSegments:
    """The segments of one split and mode: ``train`` and ``test`` (content as the
    stimulus number: its index in ``contents``), and the settings fitted on ``train``."""

    train: CorpusSegments
    test: CorpusSegments
    threshold: float
    settings: dict[str, Any]
    left_out: tuple[str, ...]


def _corpus_segments(
    ss: Any, settings: dict[str, Any], rr: RealRecordings, recs: int, frames: int
) -> CorpusSegments:
    style_of = dict(zip(rr.names, rr.style, strict=True))
    return CorpusSegments(
        vectors=ss.vectors,
        duration_s=np.array([float(t[-1] - t[0]) for t in ss.t]),
        stimulus=ss.stimulus,
        subject=np.array([rr.styles.index(style_of[str(r)]) for r in ss.recording], dtype=int),
        recording=ss.recording,
        subjects=len(rr.styles),
        stimuli=len(rr.contents),
        recordings=recs,
        frames=frames,
        settings=settings,
        timings={},
        cached=False,
    )


def split_segments(
    rr: RealRecordings, mode: str, split: Split, contents: Sequence[str] | None = None
) -> SplitSegments:
    """Cut the split's recordings with the SEG-2 threshold fitted on its training
    recordings only (``contents``: keep only recordings of these contents, on both sides).
    """
    from streamprim.primitives.training import (
        ProcessedRecording,
        TrainingInput,
        resolve_settings,
        segment_recordings,
        segment_set,
    )

    if set(split.train) & set(split.test):
        raise RuntimeError(f"split {split.name}: a recording is in both train and test")
    keep = set(rr.contents if contents is None else contents)
    content_of = dict(zip(rr.names, rr.content, strict=True))
    by_name = {p.name: p for p in rr.processed[mode]}

    def labelled(names: Sequence[str]) -> list[ProcessedRecording]:
        out = []
        for n in names:
            if content_of[n] not in keep:
                continue
            p = by_name[n]
            src = TrainingInput(
                name=p.name, recording=p.source.recording, stimulus=rr.contents.index(content_of[n])
            )
            out.append(
                ProcessedRecording(
                    source=src, t=p.t, raw=p.raw, angles=p.angles, fs_hz=p.fs_hz, error=p.error
                )
            )
        return out

    train_p, test_p = labelled(split.train), labelled(split.test)
    settings = resolve_settings(train_p, threshold="auto")  # the training recordings only
    sd = settings.to_dict()
    parts = []
    for group in (train_p, test_p):
        seg = segment_recordings(group, settings)
        parts.append(
            _corpus_segments(
                segment_set(seg),
                sd,
                rr,
                sum(p.error is None for p in seg),
                sum(int(p.t.shape[0]) for p in seg),
            )
        )
    left = tuple(p.name for p in (*train_p, *test_p) if p.error is not None)
    return SplitSegments(
        parts[0], parts[1], float(settings.segmenter_params["threshold"]), sd, left
    )


# ------------------------------------------------------------------------ DTW 1-NN


def envelopes(series: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """LB_Keogh envelopes ``(lower, upper)`` ``(n, T, d)`` of ``(n, T, d)`` series: the
    min and max of each DOF over ``[i - radius, i + radius]`` (what tslearn's
    ``lb_envelope`` gives, for many series at once)."""
    pad_lo = np.pad(series, ((0, 0), (radius, radius), (0, 0)), mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(pad_lo, 2 * radius + 1, axis=1)
    return win.min(axis=-1), win.max(axis=-1)


class PrunedDtw1NN:
    """Exact 1-nearest-neighbour under tslearn's DTW with a Sakoe-Chiba band, with
    LB_Keogh pruning.

    The lower bound of the DTW distance (tslearn's: the square root of the smallest sum of
    squared Euclidean distances along a warping path) between a query ``q`` and a training
    series ``c``: every sample ``q_i`` is matched to some ``c_j`` with ``|i - j| <= r``, and
    ``||q_i - c_j||^2`` is at least the squared distance of ``q_i`` to the box spanned by the
    envelope of ``c`` at ``i``, DOF by DOF. Candidates are taken in order of their bound;
    the first :data:`DTW_FIRST` are measured exactly (one ``cdist_dtw`` call), then every
    remaining one whose bound is below the best distance so far (a second call). The answer
    is the brute force's.
    """

    def __init__(self, radius: int = DTW_RADIUS) -> None:
        self.radius = radius
        self.evaluated = 0
        self.queries = 0

    def fit(self, series: np.ndarray, labels: np.ndarray) -> PrunedDtw1NN:
        self.x = np.ascontiguousarray(series, dtype=np.float64)
        self.y = np.asarray(labels)
        self.lo, self.hi = envelopes(self.x, self.radius)
        return self

    def _cdist(self, q: np.ndarray, idx: np.ndarray) -> np.ndarray:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            from tslearn.metrics import cdist_dtw

        d = cdist_dtw(
            q[None],
            self.x[idx],
            global_constraint="sakoe_chiba",
            sakoe_chiba_radius=self.radius,
        )
        return np.asarray(d[0], dtype=np.float64)

    def lower_bounds(self, q: np.ndarray) -> np.ndarray:
        over = np.maximum(q[None] - self.hi, 0.0) + np.maximum(self.lo - q[None], 0.0)
        return np.sqrt(np.einsum("nij,nij->n", over, over))

    def nearest(self, q: np.ndarray) -> tuple[int, float]:
        """Index of the nearest training series and its DTW distance."""
        lb = self.lower_bounds(q)
        order = np.argsort(lb, kind="stable")
        first = order[:DTW_FIRST]
        d = self._cdist(q, first)
        j = int(np.argmin(d))
        best, best_i = float(d[j]), int(first[j])
        rest = order[DTW_FIRST:]
        rest = rest[lb[rest] < best]
        n_eval = first.size + rest.size
        if rest.size:
            d2 = self._cdist(q, rest)
            j2 = int(np.argmin(d2))
            if d2[j2] < best:
                best, best_i = float(d2[j2]), int(rest[j2])
        self.evaluated += n_eval
        self.queries += 1
        return best_i, best

    def predict_one(self, q: np.ndarray) -> Any:
        return self.y[self.nearest(q)[0]]

    def distances(self, qs: np.ndarray) -> np.ndarray:
        return np.array([self.nearest(q)[1] for q in qs])

    @property
    def evaluated_share(self) -> float:
        """Share of the training series measured exactly, over the queries so far."""
        return self.evaluated / max(1, self.queries * self.x.shape[0])


# -------------------------------------------------------------------- the methods


def _fit_model(train: CorpusSegments, f: int, k: int) -> Any:
    from streamprim.primitives.model import OnlineSettings, PrimitiveModel

    model = PrimitiveModel(
        components=min(f, len(train) - 1),
        clusters=min(k, len(train)),
        settings=OnlineSettings.from_dict(train.settings),
    )
    return model.fit(train.vectors, groups=train.recording, labels=train.stimulus)


class _Methods(_Fitted):
    """streamprim (two variants), scikit-learn and DTW 1-NN fitted on one training set: the
    corpus benchmark's, with this benchmark's f and the windowed, pruned DTW."""

    def _fit_model(self, train: CorpusSegments, k: int) -> Any:
        return _fit_model(train, F, k)

    def _fit_dtw(self, train: CorpusSegments) -> Any:
        return PrunedDtw1NN().fit(train.series(), train.stimulus)

    def predict_all(self, test: CorpusSegments) -> dict[str, np.ndarray]:
        vecs = [np.ascontiguousarray(v) for v in test.vectors]
        return {
            SP_CLUSTERS: np.array([self.sp_one(v) for v in vecs]),
            SP_CENTROIDS: np.array([self.sp_cent_one(v) for v in vecs]),
            SK: self.sk_lab[self.km.predict(self.pca.transform(test.vectors))],
            DTW: np.array([self.dtw.predict_one(q) for q in test.series()]),
        }

    def trained_on(self) -> dict[str, int]:
        """How many training segments each method was fitted on."""
        return {
            SP_CLUSTERS: int(self.model.n_segments_),
            SP_CENTROIDS: int(self.model.n_segments_),
            SK: int(self.km.labels_.size),
            DTW: int(self.dtw.x.shape[0]),
        }

    def clusters(self, test: CorpusSegments) -> dict[str, np.ndarray]:
        return {
            SP_CLUSTERS: np.asarray(self.model.nearest(self.model.project(test.vectors))[0]),
            SK: self.km.predict(self.pca.transform(test.vectors)),
        }


def vectors_hash(segs: CorpusSegments) -> str:
    """SHA-256 (16 hex digits) of a segment set's vectors: which segments a split gave."""
    import hashlib

    return hashlib.sha256(np.ascontiguousarray(segs.vectors).tobytes()).hexdigest()[:16]


def _agreement(y: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    from sklearn.metrics import adjusted_rand_score, normalized_mutual_info_score

    return {
        "accuracy": float(np.mean(pred == y)) if y.size else float("nan"),
        "ari": float(adjusted_rand_score(y, pred)),
        "nmi": float(normalized_mutual_info_score(y, pred)),
    }


def _skipped() -> dict[str, Any] | None:
    """The result of a benchmark that cannot run here: no shared motion capture, outside
    CI (under CI the benchmark runs and fails, naming the missing folder)."""
    import os

    if MOCAP.is_dir() or os.environ.get("CI", "").strip().lower() not in ("", "0", "false"):
        return None
    return {"skipped": True, "summary": f"Skipped: no shared motion capture at {MOCAP}."}


def _sizes() -> tuple[str, int]:
    size = pick("smoke", "quick", "full")
    return size, pick(1, 2, 4)


def _single_thread(fn: Any, *args: Any) -> Any:
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        return fn(*args)


# -------------------------------------------------------------------- classification


def bench_peers_real_classification(quick: bool, out: Path) -> dict[str, Any]:
    begin(quick)
    return _skipped() or dict(_single_thread(_classification))


def _classification() -> dict[str, Any]:
    size, rotations = _sizes()
    rr = real_recordings(size)
    rows: list[dict[str, Any]] = []
    detail: dict[str, Any] = {}
    times: dict[str, dict[str, float]] = {}
    for mode in MODES:
        for sp in splits(rr, rotations):
            seg = split_segments(rr, mode, sp)
            tr, te = seg.train, seg.test
            k = _clusters(len(tr), len(rr.contents))
            m = _Methods(tr, k)
            preds = m.predict_all(te)
            scores = {n: _agreement(te.stimulus, p) for n, p in preds.items()}
            for n, c in m.clusters(te).items():
                a = _agreement(te.stimulus, c)
                scores[n]["cluster_ari"], scores[n]["cluster_nmi"] = a["ari"], a["nmi"]
            scores[DTW]["dtw_evaluated_share"] = m.dtw.evaluated_share
            for n, c in m.trained_on().items():  # what each method saw: the same segments
                scores[n]["train_segments"] = c
                scores[n]["test_segments"] = int(preds[n].size)
            if sp.name == "take":
                times[mode] = _times(m, te)
            per_content = {
                n: {
                    c: float(np.mean(p[te.stimulus == i] == i))
                    for i, c in enumerate(rr.contents)
                    if np.any(te.stimulus == i)
                }
                for n, p in preds.items()
            }
            confusion = {n: _confusion(te.stimulus, p, len(rr.contents)) for n, p in preds.items()}
            key = f"{mode} / {sp.name}"
            detail[key] = {
                "split": sp.detail,
                "recordings": {"train": tr.recordings, "test": te.recordings},
                "segments": {"train": len(tr), "test": len(te)},
                "seg2_threshold": seg.threshold,
                "left_out_recordings": list(seg.left_out),
                "f": m.model.n_components_,
                "k": k,
                "methods": scores,
                "accuracy_per_content": per_content,
                "confusion_true_rows_predicted_columns": confusion,
                "vectors_sha256": {"train": vectors_hash(tr), "test": vectors_hash(te)},
                "test_recordings": sorted(set(te.recording.tolist())),
                "train_recordings": sorted(set(tr.recording.tolist())),
            }
            for name, s in scores.items():
                rows.append(
                    {
                        "ik": mode,
                        "split": sp.name,
                        "method": name,
                        "accuracy": s["accuracy"],
                        "ARI": s["ari"],
                        "NMI": s["nmi"],
                        "cluster_ARI": s.get("cluster_ari"),
                        "train_test_segments": f"{len(tr)}/{len(te)}",
                        "k": k if name in (SP_CLUSTERS, SK) else None,
                        "us_per_classification": times.get(mode, {}).get(name)
                        if sp.name == "take"
                        else None,
                    }
                )
    # the style rotations' mean, per method and mode
    for mode in MODES:
        for name in (SP_CLUSTERS, SP_CENTROIDS, SK, DTW):
            rs = [
                r
                for r in rows
                if r["ik"] == mode and r["method"] == name and r["split"].startswith("style-")
            ]
            if len(rs) > 1:
                rows.append(
                    {
                        "ik": mode,
                        "split": f"style, mean of {len(rs)}",
                        "method": name,
                        "accuracy": float(np.mean([r["accuracy"] for r in rs])),
                        "ARI": float(np.mean([r["ARI"] for r in rs])),
                        "NMI": float(np.mean([r["NMI"] for r in rs])),
                        "cluster_ARI": None,
                        "train_test_segments": None,
                        "k": None,
                        "us_per_classification": None,
                    }
                )
    res: dict[str, Any] = {
        "size": size,
        "clips": len(rr.names),
        "contents": list(rr.contents),
        "styles": list(rr.styles),
        "timings": rr.timings,
        # the figures measure whatever IK and segmentation are current: this names the code
        "segment_code_sha256": source_hash(),
        "splits": detail,
        "times_us": times,
        "table": rows,
    }
    res["summary"] = _classification_summary(res)
    _DONE["classification"] = res
    return res


def _confusion(y: np.ndarray, pred: np.ndarray, n: int) -> list[list[int]]:
    c = np.zeros((n, n), dtype=np.int64)
    np.add.at(c, (y.astype(np.int64), np.asarray(pred, dtype=np.int64)), 1)
    return [[int(v) for v in row] for row in c]


def _times(m: _Methods, te: CorpusSegments) -> dict[str, float]:
    """Microseconds per classification, one segment per call (DTW on a few segments)."""
    vecs = [np.ascontiguousarray(v) for v in te.vectors]
    rows2d = [v[None, :] for v in te.vectors]
    series = te.series()[: pick(2, 10, 20)]
    repeat = pick(1, 3, 5)
    m.dtw.predict_one(series[0])  # numba compiles tslearn's DTW here
    t = {
        SP_CLUSTERS: (measure(lambda: [m.sp_one(v) for v in vecs], repeat=repeat), len(vecs)),
        SP_CENTROIDS: (
            measure(lambda: [m.sp_cent_one(v) for v in vecs], repeat=repeat),
            len(vecs),
        ),
        SK: (measure(lambda: [m.sk_one(r) for r in rows2d], repeat=repeat), len(vecs)),
        DTW: (
            measure(lambda: [m.dtw.predict_one(q) for q in series], repeat=pick(1, 2, 3)),
            len(series),
        ),
    }
    return {n: tm["median_s"] / max(1, c) * 1e6 for n, (tm, c) in t.items()}


def _classification_summary(res: dict[str, Any]) -> str:
    parts = []
    for mode in MODES:
        d = res["splits"][f"{mode} / take"]
        ms = d["methods"]
        style = [v for k, v in res["splits"].items() if k.startswith(mode) and "style-" in k]
        sty = {n: float(np.mean([s["methods"][n]["accuracy"] for s in style])) for n in ms}
        parts.append(
            f"{mode}: by take ({d['segments']['train']} training / {d['segments']['test']} test "
            f"segments, k = {d['k']}, SEG-2 threshold {d['seg2_threshold']:.0f} (deg/s)^2 "
            f"from the training recordings) accuracy streamprim "
            f"{ms[SP_CLUSTERS]['accuracy']:.3f} (clusters) / {ms[SP_CENTROIDS]['accuracy']:.3f}"
            f" (centroids), scikit-learn {ms[SK]['accuracy']:.3f}, DTW 1-NN "
            f"{ms[DTW]['accuracy']:.3f}; by style (mean of {len(style)}) "
            f"{sty[SP_CLUSTERS]:.3f} / {sty[SP_CENTROIDS]:.3f}, {sty[SK]:.3f}, {sty[DTW]:.3f}"
        )
    t = res["times_us"][MODES[0]]
    head = res["splits"][f"{MODES[0]} / take"]
    pc = head["accuracy_per_content"]
    per = ", ".join(
        f"{c} {pc[SP_CLUSTERS][c]:.2f}/{pc[DTW][c]:.2f}" for c in res["contents"] if c in pc[DTW]
    )
    left = sorted({n for d in res["splits"].values() for n in d["left_out_recordings"]})
    return (
        f"{res['clips']} real clips ({len(res['contents'])} contents x {len(res['styles'])} "
        f"styles x 3 takes), split by recording; {len(left)} recordings left out because the "
        "live path's self-calibration could not locate the shoulder in them (the right arm "
        "barely moves: "
        + ", ".join(n.removeprefix("dataset-2_") for n in left[:8])
        + ("..." if len(left) > 8 else "")
        + "). "
        + "; ".join(parts)
        + f". Per content, with attitudes, by take (streamprim clusters / DTW 1-NN): {per}. "
        f"DTW measured {head['methods'][DTW]['dtw_evaluated_share']:.0%} of the training "
        "series exactly (the rest pruned by LB_Keogh)"
        + f". Time per classification (with attitudes, one segment per call): streamprim "
        f"{t[SP_CLUSTERS]:.1f} us, scikit-learn {t[SK]:.0f} us, DTW 1-NN "
        f"{t[DTW] / 1e3:.2f} ms ({t[DTW] / t[SP_CLUSTERS]:,.0f}x streamprim)."
    )


# -------------------------------------------------------------------- representation


def bench_peers_real_representation(quick: bool, out: Path) -> dict[str, Any]:
    begin(quick)
    return _skipped() or dict(_single_thread(_representation))


def _representation() -> dict[str, Any]:
    from streamprim.primitives.evaluation import paper_tables

    size, _ = _sizes()
    rr = real_recordings(size)
    sp = splits(rr, 0)[0]
    rows: list[dict[str, Any]] = []
    tables: dict[str, Any] = {}
    medians: dict[str, dict[str, float]] = {}
    for mode in MODES:
        seg = split_segments(rr, mode, sp)
        tr, te = seg.train, seg.test
        x = te.vectors
        y = te.series()
        med: dict[str, float] = {}
        for f in GRID_F:
            if f > len(tr) - 1:
                continue
            for k in GRID_K:
                if k > len(tr):
                    continue
                model = _fit_model(tr, f, k)
                p = model.project(x)
                if f"projection f={f}" not in med:
                    rms_p = _rms(model.reconstruct(p), x)
                    med[f"projection f={f}"] = float(np.median(rms_p))
                    rows.append(_rep_row(mode, "streamprim: projection", f, None, rms_p, len(tr)))
                idx, _ = model.nearest(p)
                rms_c = _rms(model.reconstruct(model.centroids_[idx]), x)
                med[f"nearest primitive f={f} k={k}"] = float(np.median(rms_c))
                rows.append(_rep_row(mode, "streamprim: nearest primitive", f, k, rms_c, len(tr)))
            rec_dct = dct_reconstruct(y, f // 4)
            rows.append(_rep_row(mode, "DCT basis (scipy.fft)", f, None, _rms(rec_dct, y), 0))
            rec_pm = promp_reconstruct(y, f // 4)
            rows.append(
                _rep_row(mode, "ProMP weights (movement_primitives)", f, None, _rms(rec_pm, y), 0)
            )
            med[f"DCT f={f}"] = rows[-2]["median_rms_deg"]
            med[f"ProMP f={f}"] = rows[-1]["median_rms_deg"]
        medians[mode] = med
        fs = [f for f in GRID_F if f <= len(tr) - 1]
        ks = [k for k in GRID_K if k <= len(tr)]
        tables[mode] = paper_tables(tr.vectors, f=min(F, len(tr) - 1), fs=fs, ks=ks)
    res: dict[str, Any] = {
        "size": size,
        "split": sp.detail,
        "median_rms_deg": medians,
        "paper_tables_on_training_segments": tables,
        "table": rows,
    }
    h = medians[MODES[0]]
    pos = medians[MODES[1]]
    both = [
        int(k.split("=")[1]) for k in h if k.startswith("projection") and k in pos
    ]  # the f that both modes' training sets allow
    f_ref = 30 if 30 in both else max(both)
    near = [v for k, v in h.items() if k.startswith(f"nearest primitive f={f_ref} ")]
    res["summary"] = (
        f"Test take {TEST_TAKE}, model on takes {'-'.join(TRAIN_TAKES)}; median RMS (deg, "
        f"over the 400 resampled values) of the test segments. With attitudes, f = {f_ref}: "
        f"projection {h[f'projection f={f_ref}']:.2f}, nearest primitive "
        f"{min(near):.2f}-{max(near):.2f} (k = {', '.join(map(str, GRID_K))} as the data "
        f"allows), DCT {h[f'DCT f={f_ref}']:.2f}, ProMP {h[f'ProMP f={f_ref}']:.2f}; positions "
        f"only: projection {pos[f'projection f={f_ref}']:.2f}. The PCA basis is learned on the "
        "training segments (400 x f shared, not counted per segment); DCT and ProMP are generic."
        + _tables_text(tables[MODES[0]])
    )
    _DONE["representation"] = res
    return res


def _tables_text(t: dict[str, Any]) -> str:
    """The paper's tables 1 and 3 on the training segments, in a sentence."""
    t1 = ", ".join(f"f={r['f']} {r['mse_p']:.0f}" for r in t["table1"] if r["mse_p"] is not None)
    t3 = ", ".join(
        f"k={r['k']} {r['theta_deg']:.1f} deg" for r in t["table3"] if r["theta_deg"] is not None
    )
    return (
        f" The paper's tables on the {t['segments']} training segments (with attitudes): "
        f"MSE_p (table 1) {t1}; theta = sqrt((MSE_p + MSE_c) / 400) at f = {t['f']} "
        f"(table 3) {t3}."
    )


def _rep_row(
    mode: str, name: str, f: int, k: int | None, e: np.ndarray, n_train: int
) -> dict[str, Any]:
    return {
        "ik": mode,
        "representation": name,
        "f_params_per_segment": f,
        "k": k,
        "median_rms_deg": float(np.median(e)),
        "mean_rms_deg": float(np.mean(e)),
        "p90_rms_deg": float(np.quantile(e, 0.9)),
        "test_segments": int(e.size),
    }


# ------------------------------------------------------------------------- rejection


SC_SP = "streamprim: distance to nearest centroid"
SC_SUB = "streamprim: distance from the PCA subspace"
SC_SK = "scikit-learn PCA + KMeans: distance to nearest centroid"
SC_DTW = "tslearn DTW 1-NN (windowed, pruned): distance to nearest training segment"


def bench_peers_real_rejection(quick: bool, out: Path) -> dict[str, Any]:
    begin(quick)
    return _skipped() or dict(_single_thread(_rejection))


def _rejection() -> dict[str, Any]:
    from sklearn.metrics import roc_auc_score

    size, _ = _sizes()
    rr = real_recordings(size)
    sp = splits(rr, 0)[0]
    rows: list[dict[str, Any]] = []
    per: dict[str, Any] = {}
    for mode in MODES:
        folds: dict[str, Any] = {}
        for left in rr.contents:
            known = [c for c in rr.contents if c != left]
            seg = split_segments(rr, mode, sp, known)  # threshold from known training only
            tr, te_known = seg.train, seg.test
            # the left-out content's test recordings, cut with the same (training) threshold
            unk = _cut_with(rr, mode, sp.test, left, seg.settings)
            if len(unk) == 0 or len(te_known) == 0:
                continue
            k = _clusters(len(tr), len(known))
            model = _fit_model(tr, F, k)
            probe = np.concatenate([te_known.vectors, unk.vectors])
            truth = np.r_[np.zeros(len(te_known)), np.ones(len(unk))]
            p = model.project(probe)
            pca, km = _fit_sklearn(tr, k)
            dtw = PrunedDtw1NN().fit(tr.series(), tr.stimulus)
            n = probe.shape[0]
            pr_series = np.ascontiguousarray(probe.reshape(n, 4, -1).transpose(0, 2, 1))
            scores = {
                SC_SP: np.asarray(model.nearest(p)[1]),
                SC_SUB: _rms(model.reconstruct(p), probe),
                SC_SK: km.transform(pca.transform(probe)).min(axis=1),
                SC_DTW: dtw.distances(pr_series),
            }
            d = scores[SC_SP]
            thr = float(model.known_threshold)
            folds[left] = {
                "auc": {s: float(roc_auc_score(truth, v)) for s, v in scores.items()},
                "known_test_segments": len(te_known),
                "unknown_segments": len(unk),
                "train_segments": len(tr),
                "k": k,
                "seg2_threshold": seg.threshold,
                "model_threshold_deg": thr,
                "unknown_rejected": float(np.mean(d[truth == 1] > thr)),
                "known_rejected": float(np.mean(d[truth == 0] > thr)),
            }
        per[mode] = folds
        for s in (SC_SP, SC_SUB, SC_SK, SC_DTW):
            aucs = [f["auc"][s] for f in folds.values()]
            row = {
                "ik": mode,
                "score": s,
                "mean_roc_auc": float(np.mean(aucs)),
                "min_roc_auc": float(np.min(aucs)),
                "left_out_contents": len(aucs),
            }
            if s == SC_SP:
                row["unknown_rejected_at_model_threshold"] = float(
                    np.mean([f["unknown_rejected"] for f in folds.values()])
                )
                row["known_rejected_at_model_threshold"] = float(
                    np.mean([f["known_rejected"] for f in folds.values()])
                )
            rows.append(row)
    res: dict[str, Any] = {"size": size, "split": sp.detail, "folds": per, "table": rows}
    auc = {(r["ik"], r["score"]): r["mean_roc_auc"] for r in rows}
    res["mean_auc"] = {f"{a} / {b}": v for (a, b), v in auc.items()}
    sp_row = next(r for r in rows if r["ik"] == MODES[0] and r["score"] == SC_SP)
    res["summary"] = (
        f"Split by take; each of the {len(rr.contents)} contents left out of training in "
        "turn (SEG-2 threshold, model and peers fitted on the other contents' training "
        "recordings), its test segments against the known contents' test segments. Mean "
        "ROC AUC, with attitudes: "
        + ", ".join(f"{s.split(':')[0]} {auc[(MODES[0], s)]:.3f}" for s in (SC_SP, SC_SK, SC_DTW))
        + f" (subspace distance {auc[(MODES[0], SC_SUB)]:.3f}); positions only: "
        + ", ".join(f"{s.split(':')[0]} {auc[(MODES[1], s)]:.3f}" for s in (SC_SP, SC_SK, SC_DTW))
        + f". At each model's own threshold streamprim rejects "
        f"{sp_row['unknown_rejected_at_model_threshold']:.0%} of the unknown and "
        f"{sp_row['known_rejected_at_model_threshold']:.0%} of the known test segments "
        "(mean over the left-out contents, with attitudes)."
    )
    _DONE["rejection"] = res
    return res


def _cut_with(
    rr: RealRecordings, mode: str, names: Sequence[str], content: str, sd: dict[str, Any]
) -> CorpusSegments:
    """The segments of the recordings ``names`` of ``content``, cut with settings ``sd``."""
    from streamprim.primitives.model import OnlineSettings
    from streamprim.primitives.training import (
        ProcessedRecording,
        TrainingInput,
        segment_recordings,
        segment_set,
    )

    settings = OnlineSettings.from_dict(sd)
    content_of = dict(zip(rr.names, rr.content, strict=True))
    want = {n for n in names if content_of[n] == content}
    ps = [
        ProcessedRecording(
            source=TrainingInput(
                name=p.name, recording=p.source.recording, stimulus=rr.contents.index(content)
            ),
            t=p.t,
            raw=p.raw,
            angles=p.angles,
            fs_hz=p.fs_hz,
            error=p.error,
        )
        for p in rr.processed[mode]
        if p.name in want
    ]
    seg = segment_recordings(ps, settings)
    return _corpus_segments(segment_set(seg), sd, rr, len(ps), 0)


# --------------------------------------------------------------------------- verdict


def verdict(cls: dict[str, Any], rep: dict[str, Any], rej: dict[str, Any]) -> list[dict[str, Any]]:
    """The issue's targets against the measured figures (with attitudes, the headline)."""
    mode = MODES[0]
    take = cls["splits"][f"{mode} / take"]["methods"]
    style = [v["methods"] for k, v in cls["splits"].items() if k.startswith(mode) and "style-" in k]
    sty_sp = float(np.mean([s[SP_CLUSTERS]["accuracy"] for s in style]))
    sty_dtw = float(np.mean([s[DTW]["accuracy"] for s in style]))
    auc = rej["mean_auc"]
    a_sp, a_dtw = auc[f"{mode} / {SC_SP}"], auc[f"{mode} / {SC_DTW}"]
    med = rep["median_rms_deg"][mode]
    proj30 = med.get("projection f=30")
    near30 = [v for k, v in med.items() if k.startswith("nearest primitive f=30 ")]
    t = cls["times_us"][mode]
    speed = t[DTW] / t[SP_CLUSTERS]

    def row(figure: str, goal: str, measured: str, met: bool | None) -> dict[str, Any]:
        return {
            "figure (with attitudes)": figure,
            "goal": goal,
            "measured": measured,
            "met": None if met is None else ("yes" if met else "no"),
        }

    sp_acc, dtw_acc = take[SP_CLUSTERS]["accuracy"], take[DTW]["accuracy"]
    return [
        row(
            "content accuracy, nearest primitive, by take",
            ">= 0.95 and >= DTW 1-NN",
            f"{sp_acc:.3f} (DTW 1-NN {dtw_acc:.3f}; centroids "
            f"{take[SP_CENTROIDS]['accuracy']:.3f})",
            sp_acc >= 0.95 and sp_acc >= dtw_acc,
        ),
        row(
            "same, by style (mean of rotations)",
            ">= 0.90",
            f"{sty_sp:.3f} (DTW 1-NN {sty_dtw:.3f})",
            sty_sp >= 0.90,
        ),
        row(
            "unknown-content rejection ROC AUC, mean over left-out contents",
            ">= 0.95 and >= DTW 1-NN",
            f"{a_sp:.3f} (DTW 1-NN {a_dtw:.3f})",
            a_sp >= 0.95 and a_sp >= a_dtw,
        ),
        row(
            "median reconstruction RMS, projection f = 30",
            "<= 1.0 deg",
            "n/a" if proj30 is None else f"{proj30:.2f} deg",
            None if proj30 is None else proj30 <= 1.0,
        ),
        row(
            "median reconstruction RMS, nearest primitive (f = 30, best k of the grid)",
            "<= 8 deg",
            "n/a" if not near30 else f"{min(near30):.2f} deg",
            None if not near30 else min(near30) <= 8.0,
        ),
        row(
            "classification time vs windowed DTW 1-NN",
            ">= 1,000x faster",
            f"{speed:,.0f}x ({t[SP_CLUSTERS]:.1f} us against {t[DTW] / 1e3:.2f} ms)",
            speed >= 1000.0,
        ),
    ]


def bench_peers_real_verdict(quick: bool, out: Path) -> dict[str, Any]:
    begin(quick)
    skip = _skipped()
    if skip:
        return skip
    cls = _DONE.get("classification") or bench_peers_real_classification(quick, out)
    rep = _DONE.get("representation") or bench_peers_real_representation(quick, out)
    rej = _DONE.get("rejection") or bench_peers_real_rejection(quick, out)
    rows = verdict(cls, rep, rej)
    missed = [r["figure (with attitudes)"] for r in rows if r["met"] == "no"]
    return {
        "table": rows,
        "summary": "Targets of the real-motion benchmark (split by recording; figures with "
        "the receivers' attitudes). "
        + (f"Not met: {'; '.join(missed)}." if missed else "All met."),
    }


BENCHMARKS = {
    "peers_real_classification": bench_peers_real_classification,
    "peers_real_representation": bench_peers_real_representation,
    "peers_real_rejection": bench_peers_real_rejection,
    "peers_real_verdict": bench_peers_real_verdict,
}
