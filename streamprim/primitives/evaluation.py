"""The paper's evaluation (section 7), exactly, and what users ask for beyond it.

The paper's metrics, on segment vectors ``s`` (``d = 400`` elements, degrees):

* squared error of a reconstruction ``s_r`` (eq. 6): ``epsilon = (s - s_r)^T (s - s_r)``;
* projection error with ``f`` eigenvectors (eq. 10, Table 1): ``MSE_p = sum_{i > f}
  lambda_i``, the sum of the dropped eigenvalues. On the training set this equals the mean
  of ``||s - (E_f p + mean)||^2`` exactly (tested);
* clustering error with ``k`` clusters (eq. 11, Table 2): ``MSE_c = mean ||p - c_r||^2``, the
  mean squared distance of the projections to their nearest centroid (k-means inertia / N);
* total (eq. 12, Table 3): ``E = MSE_p + MSE_c`` (the two errors are orthogonal, so they
  add; tested per segment), and ``theta = sqrt(E / d)`` degrees, the RMS error per vector
  element that this total corresponds to (eq. 7 with ``N = d`` sample points).

Table 2 fits k-means afresh for each ``k`` (seeded); a ``k`` larger than the number of
segments has no value (``None``). Tables 1-3 are training-set figures, as in the paper.

Per-segment RMS angular error (figure 11): a segment's reconstruction, from its nearest
centroid (``E_f c + mean``, plus its own position with position correction) or from its own
projection (``E_f p + mean``), is stretched back to the segment's sample times by cubic
spline (:func:`~streamprim.primitives.vectors.devectorise`) and compared with the segment's
filtered angles: ``sqrt(mean over samples and DOFs of (reconstruction - original)^2)``.

Beyond the paper:

* cluster agreement with the imitated stimulus: adjusted Rand index and normalised mutual
  information (arithmetic normalisation) between cluster and stimulus per segment;
* unknown-movement rejection (:func:`unknown_rejection`): a model trained without 3 of the
  stimuli; ROC AUC of the distance to the nearest centroid for telling their segments from
  the test segments of the stimuli it knows; and the rates at the threshold its rule sets;
* position correction (:func:`position_correction_study`): the same evaluation with the
  model fitted on the stroke's shape, its position restored from the start and end poses;
* segmentation quality (boundary precision, recall, F1 against the corpus's true strokes,
  :mod:`streamprim.primitives.metrics_segmentation`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from streamprim.errors import ModelError
from streamprim.primitives.pca import fit_kmeans, fit_pca
from streamprim.primitives.vectors import devectorise

if TYPE_CHECKING:
    from streamprim.primitives.model import PrimitiveModel
    from streamprim.primitives.training import ProcessedRecording, SegmentSet

FloatArray = NDArray[np.float64]

PAPER_F: tuple[int, ...] = (10, 20, 30, 40)
"""Table 1's numbers of eigenvectors."""
PAPER_K: tuple[int, ...] = (10, 20, 30, 100, 170)
"""Tables 2 and 3's numbers of clusters."""


# -- small helpers ----------------------------------------------------------------------


def jsonable(obj: Any) -> Any:
    """``obj`` with NaN and infinities replaced by None and numpy scalars by Python ones
    (strict JSON has no NaN)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def split_groups(
    groups: Sequence[Any] | NDArray[Any], fraction: float, rng: np.random.Generator
) -> NDArray[np.bool_]:
    """Split items by group: ``True`` for items whose group falls in the first part.

    The distinct groups (sorted) are shuffled with ``rng`` and the first
    ``round(fraction * n_groups)`` form the first part, at least one group and, with two or
    more groups, at least one left for the second part.
    """
    g = np.asarray(groups)
    uniq = np.unique(g)
    n = len(uniq)
    if n == 0:
        return np.zeros(0, dtype=bool)
    n_first = round(fraction * n)
    n_first = max(1, n_first)
    if n >= 2:
        n_first = min(n - 1, n_first)
    perm = rng.permutation(n)
    first = uniq[np.sort(perm[:n_first])]
    return np.isin(g, first)


def youden_threshold(d_known: FloatArray, d_unknown: FloatArray) -> tuple[float, dict[str, Any]]:
    """The distance threshold that best separates known from unknown segments.

    ``known`` means ``distance <= threshold``. The ROC curve treats unknown as the positive
    class and the distance as its score; the threshold maximises Youden's J = TPR - FPR
    and sits midway between the two distances it separates.

    Returns:
        ``(threshold, {"auc", "youden_j", "tpr", "fpr"})``; TPR is the fraction of unknown
        segments rejected, FPR the fraction of known segments rejected.
    """
    from sklearn.metrics import roc_auc_score, roc_curve

    dk = np.asarray(d_known, dtype=np.float64)
    du = np.asarray(d_unknown, dtype=np.float64)
    if dk.size == 0 or du.size == 0:
        raise ModelError(
            f"ROC needs known and unknown segments, got {dk.size} known and {du.size} unknown"
        )
    y = np.concatenate([np.zeros(dk.size), np.ones(du.size)])
    score = np.concatenate([dk, du])
    auc = float(roc_auc_score(y, score))
    fpr, tpr, thr = roc_curve(y, score, drop_intermediate=False)
    j = tpr - fpr
    best = int(np.argmax(j))
    cut = float(thr[best])  # unknown iff score >= cut
    if not math.isfinite(cut):  # the "reject nothing" point
        threshold = float(score.max())
    else:
        below = score[score < cut]
        threshold = float((cut + below.max()) / 2.0) if below.size else cut / 2.0
    stats = rates_at(dk, du, threshold)
    stats.update({"auc": auc, "youden_j": float(stats["tpr"] - stats["fpr"])})
    return threshold, stats


def rates_at(d_known: FloatArray, d_unknown: FloatArray, threshold: float) -> dict[str, Any]:
    """TPR (unknown rejected) and FPR (known rejected) with ``known = distance <= threshold``."""
    dk = np.asarray(d_known)
    du = np.asarray(d_unknown)
    return {
        "tpr": float(np.mean(du > threshold)) if du.size else float("nan"),
        "fpr": float(np.mean(dk > threshold)) if dk.size else float("nan"),
    }


# -- the paper's tables -----------------------------------------------------------------


def projection_mse(eigenvalues: FloatArray, f: int) -> float:
    """MSE_p with ``f`` eigenvectors kept: the sum of the dropped eigenvalues (eq. 10)."""
    ev = np.asarray(eigenvalues, dtype=np.float64)
    if not 0 <= f <= ev.size:
        raise ModelError(f"f={f}: expected 0 <= f <= {ev.size}")
    return float(ev[f:].sum())


def table1(eigenvalues: FloatArray, fs: Sequence[int] = PAPER_F) -> list[dict[str, Any]]:
    """Table 1: ``[{"f": f, "mse_p": ...}, ...]`` (``None`` where f exceeds the dimension)."""
    ev = np.asarray(eigenvalues)
    return [{"f": f, "mse_p": projection_mse(ev, f) if f <= ev.size else None} for f in fs]


def clustering_mse(coeffs: FloatArray, k: int, *, seed: int = 0, n_init: int = 10) -> float | None:
    """MSE_c (eq. 11) with ``k`` clusters fitted on ``coeffs`` ``(N, f)``; None if k > N."""
    c = np.asarray(coeffs, dtype=np.float64)
    if k > c.shape[0]:
        return None
    km = fit_kmeans(c, k, seed=seed, n_init=n_init)
    return float(km.inertia / c.shape[0])


def table2(
    coeffs: FloatArray, ks: Sequence[int] = PAPER_K, *, seed: int = 0, n_init: int = 10
) -> list[dict[str, Any]]:
    """Table 2: ``[{"k": k, "mse_c": ...}, ...]`` (``None`` where k > N segments)."""
    return [{"k": k, "mse_c": clustering_mse(coeffs, k, seed=seed, n_init=n_init)} for k in ks]


def table3(mse_p: float, t2: Sequence[dict[str, Any]], d: int) -> list[dict[str, Any]]:
    """Table 3: total error ``E = MSE_p + MSE_c`` and ``theta = sqrt(E / d)`` degrees."""
    out = []
    for row in t2:
        c = row["mse_c"]
        total = None if c is None else mse_p + c
        out.append(
            {
                "k": row["k"],
                "total": total,
                "theta_deg": None if total is None else math.sqrt(total / d),
            }
        )
    return out


def paper_tables(
    shapes: FloatArray,
    *,
    f: int = 30,
    fs: Sequence[int] = PAPER_F,
    ks: Sequence[int] = PAPER_K,
    seed: int = 0,
    n_init: int = 10,
) -> dict[str, Any]:
    """Tables 1-3 for one set of (training) vectors ``(N, d)``: PCA fitted on them."""
    x = np.asarray(shapes, dtype=np.float64)
    pca = fit_pca(x)
    coeffs = (x - pca.mean) @ pca.eigenvectors[:, :f]
    t1 = table1(pca.eigenvalues, fs)
    mse_p = projection_mse(pca.eigenvalues, f)
    t2 = table2(coeffs, ks, seed=seed, n_init=n_init)
    return {
        "segments": int(x.shape[0]),
        "f": f,
        "table1": t1,
        "table2": t2,
        "table3": table3(mse_p, t2, x.shape[1]),
        "eigenvalues": [float(v) for v in pca.eigenvalues[: max(40, f)]],
    }


def training_tables(
    model: PrimitiveModel, segs: SegmentSet, ks: Sequence[int] = PAPER_K
) -> dict[str, Any]:
    """The paper's tables for a fitted model on its training segments (stored in the file).

    Table 1 comes from the model's eigenvalues; Table 2 fits k-means afresh on the model's
    projections of ``segs`` for each k (with the model's seed), so that its row at the
    model's own k is the model's clustering error.
    """
    coeffs = model.project(segs.vectors)
    t2 = table2(coeffs, ks, seed=model.seed, n_init=model.n_init)
    mse_p = projection_mse(model.eigenvalues_, model.n_components_)
    _, rms_c = segment_rms(model, segs)
    return {
        "segmenter": model.settings.segmenter,
        "segments": len(segs),
        "f": model.n_components_,
        "table1": table1(model.eigenvalues_),
        "table2": t2,
        "table3": table3(mse_p, t2, model.dim),
        "mse_p": mse_p,
        "mse_c": model.inertia_ / len(segs),
        "median_rms_deg": float(np.median(rms_c)),
    }


# -- per-segment errors -----------------------------------------------------------------


def squared_errors(model: PrimitiveModel, vectors: FloatArray) -> dict[str, FloatArray]:
    """Per-segment squared errors (eq. 6 and 9) ``(N,)`` each, in the vector space.

    ``projection``: ``||s - s_p||^2`` with ``s_p`` the reconstruction from the segment's own
    projection; ``clustering``: ``||p - c||^2`` to the nearest centroid; ``total``:
    ``||s - s_r||^2`` with ``s_r`` the nearest centroid's reconstruction. ``total`` equals
    ``projection + clustering`` (eq. 12) up to rounding.
    """
    x = np.atleast_2d(np.asarray(vectors, dtype=np.float64))
    p = model.project(x)
    idx, dist = model.nearest(p)
    off = model.offsets(x)
    s_p = p @ model.components_ + model.mean_ + off
    s_r = model.centroids_[idx] @ model.components_ + model.mean_ + off
    return {
        "projection": ((x - s_p) ** 2).sum(axis=1),
        "clustering": np.asarray(dist) ** 2,
        "total": ((x - s_r) ** 2).sum(axis=1),
    }


def _rms(a: FloatArray, b: FloatArray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


def segment_rms(model: PrimitiveModel, segs: SegmentSet) -> tuple[FloatArray, FloatArray]:
    """Per-segment RMS angular error (deg) of the reconstruction from the projection and
    from the nearest centroid, in the time domain (see the module docstring)."""
    n = len(segs)
    rms_p = np.empty(n)
    rms_c = np.empty(n)
    if n == 0:
        return rms_p, rms_c
    p = model.project(segs.vectors)
    idx, _ = model.nearest(p)
    off = model.offsets(segs.vectors)
    s_p = p @ model.components_ + model.mean_ + off
    s_r = model.centroids_[idx] @ model.components_ + model.mean_ + off
    for i in range(n):
        t = segs.t[i]
        rms_p[i] = _rms(devectorise(s_p[i], t), segs.angles[i])
        rms_c[i] = _rms(devectorise(s_r[i], t), segs.angles[i])
    return rms_p, rms_c


def cluster_agreement(
    stimulus: Sequence[int] | NDArray[Any], clusters: Sequence[int] | NDArray[Any]
) -> dict[str, float]:
    """Adjusted Rand index and NMI between the imitated stimulus and the cluster."""
    from sklearn.metrics import adjusted_rand_score, normalized_mutual_info_score

    s = np.asarray(stimulus)
    c = np.asarray(clusters)
    return {
        "ari": float(adjusted_rand_score(s, c)),
        "nmi": float(normalized_mutual_info_score(s, c)),
    }


def set_summary(model: PrimitiveModel, segs: SegmentSet, *, details: bool = True) -> dict[str, Any]:
    """Evaluation of a model on one set of segments (train or test).

    Keys: ``segments``, ``recordings``, ``median_rms_deg`` (nearest-centroid
    reconstruction, as figure 11), ``projection_median_rms_deg``, ``mean_rms_deg``,
    ``mse`` (mean squared errors in the vector space: projection, clustering, total, and
    theta = sqrt(total / d)), ``known_fraction``, ``cluster_agreement`` (when stimuli are
    known) and, with ``details``, the per-segment ``rms_deg`` and ``projection_rms_deg``
    lists (for histograms).
    """
    n = len(segs)
    out: dict[str, Any] = {"segments": n, "recordings": len(set(segs.recording.tolist()))}
    if n == 0:
        out.update({"median_rms_deg": None, "projection_median_rms_deg": None})
        return out
    rms_p, rms_c = segment_rms(model, segs)
    err = squared_errors(model, segs.vectors)
    p = model.project(segs.vectors)
    idx, dist = model.nearest(p)
    total = float(err["total"].mean())
    out.update(
        {
            "median_rms_deg": float(np.median(rms_c)),
            "projection_median_rms_deg": float(np.median(rms_p)),
            "mean_rms_deg": float(np.mean(rms_c)),
            "mse": {
                "projection": float(err["projection"].mean()),
                "clustering": float(err["clustering"].mean()),
                "total": total,
                "theta_deg": math.sqrt(total / model.dim),
            },
            "known_fraction": float(np.mean(np.asarray(dist) <= model.known_threshold)),
            "clusters_used": len(set(np.asarray(idx).tolist())),
        }
    )
    if segs.has_stimuli:
        out["cluster_agreement"] = cluster_agreement(segs.stimulus, idx)
    if details:
        out["rms_deg"] = [float(v) for v in rms_c]
        out["projection_rms_deg"] = [float(v) for v in rms_p]
    return out


# -- beyond the paper: unknown movements, position correction, segmentation ---------------


def unknown_rejection(
    model: PrimitiveModel,
    train: SegmentSet,
    test: SegmentSet,
    *,
    n_unknown: int = 3,
    seed: int | None = None,
) -> dict[str, Any]:
    """Can the distance to the nearest centroid tell movements the model never saw?

    ``n_unknown`` stimuli (drawn with ``seed``, the model's by default) are removed from
    the training segments; a model with the same parameters (k scaled by the fraction of
    segments left, so that clusters hold as many segments as the full model's) is fitted on
    the rest, its threshold set by its own rule. Known: the test segments of the other
    stimuli. Unknown: every segment (train and test) of the removed stimuli.

    Returns the ROC AUC, the rates (TPR: unknown rejected, FPR: known rejected) at the
    threshold the rule set, and the Youden-optimal threshold with its rates.
    """
    if not (train.has_stimuli and test.has_stimuli):
        return {"available": False, "reason": "stimulus labels are needed (a corpus)"}
    stimuli = np.unique(np.concatenate([train.stimulus, test.stimulus]))
    if len(stimuli) < n_unknown + 2:
        return {"available": False, "reason": f"needs >= {n_unknown + 2} stimuli"}
    rng = np.random.default_rng(model.seed if seed is None else seed)
    unknown = np.sort(rng.choice(stimuli, n_unknown, replace=False))
    tr_known = train.subset(~np.isin(train.stimulus, unknown))
    te_known = test.subset(~np.isin(test.stimulus, unknown))
    unk_vecs = np.concatenate(
        [
            train.vectors[np.isin(train.stimulus, unknown)],
            test.vectors[np.isin(test.stimulus, unknown)],
        ]
    )
    if len(te_known) == 0 or unk_vecs.shape[0] == 0:
        return {"available": False, "reason": "no known test segments or no unknown segments"}
    k = int(max(1, min(len(tr_known), round(model.clusters * len(tr_known) / len(train)))))
    m = model.clone(clusters=k).fit(
        tr_known.vectors, groups=tr_known.recording, labels=tr_known.stimulus
    )
    d_known = np.asarray(m.nearest(m.project(te_known.vectors))[1], dtype=np.float64)
    d_unknown = np.asarray(m.nearest(m.project(unk_vecs))[1], dtype=np.float64)
    best_thr, best = youden_threshold(d_known, d_unknown)
    at_rule = rates_at(d_known, d_unknown, m.known_threshold)
    return {
        "available": True,
        "unknown_stimuli": [int(s) for s in unknown],
        "clusters": k,
        "known_segments": int(d_known.size),
        "unknown_segments": int(d_unknown.size),
        "auc": best["auc"],
        "threshold": m.known_threshold,
        "threshold_rule": m.known_rule_.get("rule"),
        "tpr": at_rule["tpr"],
        "fpr": at_rule["fpr"],
        "best_threshold": best_thr,
        "best_tpr": best["tpr"],
        "best_fpr": best["fpr"],
        "known_distance_median": float(np.median(d_known)),
        "unknown_distance_median": float(np.median(d_unknown)),
        "known_distances": [float(x) for x in d_known],
        "unknown_distances": [float(x) for x in d_unknown],
    }


def position_correction_study(
    model: PrimitiveModel,
    train: SegmentSet,
    test: SegmentSet,
    *,
    modes: Sequence[str] = ("none", "midpoint", "endpoints"),
    ks: Sequence[int] | None = None,
) -> dict[str, Any]:
    """Reconstruction with and without position correction, for several k.

    For each mode and k, a model with the given model's other parameters is fitted on
    ``train``; reported: the total training MSE (eq. 12, projection + clustering), and the
    median nearest-centroid RMS error on train and test.
    """
    kk = list(ks) if ks is not None else sorted({10, 20, 30, model.clusters})
    rows = []
    for mode in modes:
        for k in kk:
            if k > len(train):
                continue
            m = model.clone(
                position_correction=mode, clusters=k, known_rule="fixed", known_threshold=0.0
            ).fit(train.vectors)
            _, rms_tr = segment_rms(m, train)
            _, rms_te = segment_rms(m, test)
            err = squared_errors(m, train.vectors)
            rows.append(
                {
                    "mode": mode,
                    "k": k,
                    "train_mse_total": float(err["total"].mean()),
                    "train_theta_deg": math.sqrt(float(err["total"].mean()) / m.dim),
                    "train_median_rms_deg": float(np.median(rms_tr)) if rms_tr.size else None,
                    "test_median_rms_deg": float(np.median(rms_te)) if rms_te.size else None,
                }
            )
    return {"model_mode": model.position_correction, "rows": rows}


def segmentation_quality(
    processed: Sequence[ProcessedRecording], tolerance_s: float | None = None
) -> dict[str, Any] | None:
    """Boundary precision, recall and F1 of the segments against the true strokes.

    None when no recording has true boundaries. The times compared are the segments'
    first and last sample times in the causally filtered signal, minus the filter's group
    delay at low frequency (the live path's segments are late by that much; the shift is
    reported as ``offset_s``).
    """
    from streamprim.primitives import metrics_segmentation as ms

    with_truth = [p for p in processed if p.source.boundaries]
    if not with_truth:
        return None
    offset = causal_delay_s(with_truth[0].fs_hz)
    tol = ms.DEFAULT_TOLERANCE_S if tolerance_s is None else tolerance_s
    predicted = [[s.times(p.t) for s in p.segments] for p in with_truth]
    truth = [list(p.source.boundaries) for p in with_truth]
    raw = _boundary_scores(ms, predicted, truth, tol, 0.0)
    shifted = _boundary_scores(ms, predicted, truth, tol, offset)
    return {
        "tolerance_s": tol,
        "offset_s": offset,
        "recordings": len(with_truth),
        "as_detected": raw,
        "delay_corrected": shifted,
    }


def _boundary_scores(
    ms: Any,
    predicted: list[list[tuple[float, float]]],
    truth: list[list[tuple[float, float]]],
    tol: float,
    offset: float,
) -> dict[str, float]:
    pooled = ms.combine(
        [
            ms.boundary_scores(pred, tru, tol, offset_s=offset)
            for pred, tru in zip(predicted, truth, strict=True)
        ]
    )
    return {
        "precision": pooled.precision,
        "recall": pooled.recall,
        "f1": pooled.f1,
        "mean_signed_error_s": pooled.mean_signed_error_s,
    }


def causal_delay_s(fs: float, order: int = 10, cutoff: float = 0.25) -> float:
    """The causal Butterworth's group delay near 0 Hz, seconds (about 0.26 s at 30 Hz)."""
    from streamprim.primitives.filtering import butterworth_sos, group_delay_s

    return float(group_delay_s(butterworth_sos(order, cutoff), [0.05], fs)[0])


# -- the whole evaluation ---------------------------------------------------------------


@dataclass(eq=False)
class EvaluationRun:
    """An evaluation's figures (``result``, JSON-ready) and the data behind them (for the
    report's figures)."""

    model: PrimitiveModel
    result: dict[str, Any]
    test_processed: list[ProcessedRecording]
    test: SegmentSet
    train_processed: list[ProcessedRecording] | None = None
    train: SegmentSet | None = None


def _shapes(model: PrimitiveModel, vectors: FloatArray) -> FloatArray:
    from streamprim.primitives.model import position_offsets, vector_endpoints

    if model.position_correction == "none" or vectors.shape[0] == 0:
        return vectors
    s, e = vector_endpoints(vectors, model.points)
    return vectors - position_offsets(s, e, model.points, model.position_correction)


def _left_out(processed: Sequence[ProcessedRecording]) -> list[dict[str, str]]:
    return [{"name": p.name, "reason": p.error} for p in processed if p.error is not None]


def model_summary(model: PrimitiveModel) -> dict[str, Any]:
    """What a reader of an evaluation needs to know about the model."""
    s = model.settings
    return {
        "id": model.model_id,
        "segmenter": s.segmenter,
        "segmenter_params": dict(s.segmenter_params),
        "threshold_rule": s.threshold_rule,
        "fs_hz": s.fs_hz,
        "f": model.n_components_,
        "k": model.n_clusters_,
        "points": model.points,
        "position_correction": model.position_correction,
        "known_threshold": model.known_threshold,
        "known_rule": dict(model.known_rule_),
        "training_segments": model.n_segments_,
        "training_recordings": model.training_set.get("recordings"),
    }


def run_evaluation(
    model: PrimitiveModel,
    test_inputs: Sequence[Any],
    train_inputs: Sequence[Any] | None = None,
    *,
    extras: bool = True,
    n_jobs: int = 1,
    progress: bool = False,
    on_step: Any = None,
) -> EvaluationRun:
    """Evaluate ``model`` on test recordings (and on its training recordings when given).

    Every recording goes through the online path with the model's settings. With
    ``train_inputs`` the paper's tables are computed for both segmenters (SEG-1 with its
    default parameters, SEG-2 with the model's threshold, or calibrated when the model
    uses SEG-1); without, the tables stored in the model file are reported (for the
    model's segmenter only). ``extras``: unknown-movement rejection and position
    correction (both need ``train_inputs``), segmentation quality (needs true
    boundaries).
    """
    from streamprim.primitives.training import (
        process_recordings,
        resolve_settings,
        segment_recordings,
        segment_set,
    )

    def step(msg: str) -> None:
        if on_step is not None:
            on_step(msg)

    settings = model.settings
    step(f"IK, filter and {settings.segmenter} on {len(test_inputs)} test recordings")
    test_f = process_recordings(test_inputs, settings, n_jobs=n_jobs, progress=progress)
    test_p = segment_recordings(test_f, settings)
    test = segment_set(test_p, model.points)
    if len(test) == 0:
        raise ModelError(
            f"no segments in the {len(test_inputs)} test recordings with the model's "
            f"{settings.segmenter} settings"
        )
    result: dict[str, Any] = {
        "schema": "streamprim.evaluation/1",
        "model": model_summary(model),
        "test": set_summary(model, test),
    }
    result["test"]["left_out"] = _left_out(test_p)
    result["test"]["input_recordings"] = len(test_p)
    train_p = train = None
    tables: dict[str, Any] = {"seg1": None, "seg2": None, "source": "model file"}
    if model.training_metrics:
        tables[settings.segmenter] = model.training_metrics
    if train_inputs:
        step(f"IK and filter on {len(train_inputs)} training recordings")
        train_f = process_recordings(train_inputs, settings, n_jobs=n_jobs, progress=progress)
        train_p = segment_recordings(train_f, settings)
        train = segment_set(train_p, model.points)
        result["train"] = set_summary(model, train)
        result["train"]["left_out"] = _left_out(train_p)
        result["train"]["input_recordings"] = len(train_p)
        tables["source"] = "training recordings"
        for seg in ("seg1", "seg2"):
            step(f"the paper's tables with {seg} on the training recordings")
            if seg == settings.segmenter:
                segs = train
            else:
                other = (
                    resolve_settings(train_f, segmenter="seg1", segmenter_params={})
                    if seg == "seg1"
                    else resolve_settings(train_f, segmenter="seg2")
                )
                segs = segment_set(segment_recordings(train_f, other), model.points)
            if len(segs) < 2:
                tables[seg] = {"segments": len(segs), "table1": None}
                continue
            f = min(model.n_components_, len(segs))
            t = paper_tables(
                _shapes(model, segs.vectors), f=f, seed=model.seed, n_init=model.n_init
            )
            t["segmenter"] = seg
            t["params"] = (
                dict(settings.segmenter_params)
                if seg == settings.segmenter
                else dict(other.segmenter_params)
            )
            tables[seg] = t
    result["tables"] = tables
    if extras:
        beyond: dict[str, Any] = {}
        if train is not None and len(train):
            step("unknown-movement rejection (3 stimuli left out)")
            beyond["unknown_rejection"] = unknown_rejection(model, train, test)
            step("position correction, with and without")
            beyond["position_correction"] = position_correction_study(model, train, test)
        seg_q = segmentation_quality(test_p)
        if seg_q is not None:
            beyond["segmentation"] = seg_q
        result["beyond"] = beyond
    return EvaluationRun(
        model=model,
        result=jsonable(result),
        test_processed=test_p,
        test=test,
        train_processed=train_p,
        train=train,
    )
