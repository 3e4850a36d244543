"""The primitive model: eigenmovements (PCA) and their k-means clusters.

:class:`PrimitiveModel` follows the estimator conventions: the constructor only stores its
parameters, :meth:`PrimitiveModel.fit` sets the learned attributes (names ending in ``_``),
and using the model before ``fit`` raises :class:`~streamprim.errors.NotFittedError`.

Notation (paper sections 5.4-6): a segment vector ``s`` has ``d = 4 * points`` elements
(degrees, DOF-major, see :mod:`streamprim.primitives.vectors`); ``E_f`` holds the ``f``
eigenvectors with the largest eigenvalues; the projection is ``p = E_f^T (s - mean)`` and
the reconstruction ``s = E_f p + mean``. The paper's equations 4 and 5 omit the mean: they
only hold for data centred first, which the paper computes (eq. 2) and so do we.

Position correction (the "Position Correction" block of the paper's figure 10): with
``position_correction != "none"`` a segment is split into *where* it happens and its
*shape*; the model (PCA and clusters) sees only the shape, and the position is put back
from the segment's own start and end poses, which every segment message carries
(``start_angles``, ``end_angles``). Two variants:

* ``"midpoint"``: the position is the centre of the stroke, ``(start + end) / 2`` per DOF,
  a constant subtracted from each DOF's block;
* ``"endpoints"``: the position is the straight line in joint space from the start pose to
  the end pose (over normalised time); the model sees the deviation from it, and every
  reconstruction passes exactly through the segment's start and end poses.

The known/unknown threshold (a distance to the nearest centroid, degrees) is set in
``fit``; see :meth:`PrimitiveModel.fit` for the rule.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from streamprim.errors import ModelError, NotFittedError
from streamprim.primitives.pca import fit_kmeans, fit_pca
from streamprim.primitives.vectors import DEFAULT_POINTS, N_DOF

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
PositionCorrection = Literal["none", "midpoint", "endpoints"]
POSITION_CORRECTIONS: tuple[str, ...] = ("none", "midpoint", "endpoints")
KnownRule = Literal["auto", "youden", "quantile", "fixed"]

DEFAULT_COMPONENTS = 30
DEFAULT_CLUSTERS = 100


@dataclass(frozen=True)
class OnlineSettings:
    """What the online path must run to feed this model: the stream rate, the filter and
    the segmenter, exactly as in training.

    ``filter_cutoff`` is a fraction of the Nyquist frequency (scipy's convention: 0.25 at
    30 Hz is 3.75 Hz). ``segmenter_params`` are the segmenter's resolved keyword
    parameters (numbers in their documented units, e.g. the SEG-2 threshold in
    (deg/s)^2), so that the live detector cuts what training cut.
    """

    fs_hz: float = 30.0
    filter_order: int = 10
    filter_cutoff: float = 0.25
    filter_causal: bool = True
    segmenter: str = "seg2"
    segmenter_params: Mapping[str, Any] = field(default_factory=dict)
    threshold_rule: str = "default"
    """How the SEG-2 threshold was chosen: "given", "calibrate", "auto" or "default"."""

    def sos(self) -> FloatArray:
        """The filter as second-order sections (``(ceil(order / 2), 6)``)."""
        from streamprim.primitives.filtering import butterworth_sos

        return butterworth_sos(self.filter_order, self.filter_cutoff)

    def segmenter_object(self) -> Any:
        """The segmenter's parameters as :class:`~streamprim.primitives.segmentation.Seg2Params`
        or :class:`~streamprim.primitives.segmentation.Seg1Params`."""
        from streamprim.errors import SegmentationError
        from streamprim.primitives.segmentation import Seg1Params, Seg2Params

        cls = Seg2Params if self.segmenter == "seg2" else Seg1Params
        try:
            return cls(**dict(self.segmenter_params))
        except (TypeError, SegmentationError) as exc:
            raise ModelError(
                f"segmenter {self.segmenter!r} parameters {dict(self.segmenter_params)!r} "
                f"are invalid: {exc}"
            ) from exc

    def to_dict(self) -> dict[str, Any]:
        return {
            "fs_hz": float(self.fs_hz),
            "filter": {
                "kind": "butterworth",
                "form": "sos",
                "order": int(self.filter_order),
                "cutoff": float(self.filter_cutoff),
                "cutoff_unit": "fraction of Nyquist",
                "causal": bool(self.filter_causal),
            },
            "segmenter": {
                "name": self.segmenter,
                "params": dict(self.segmenter_params),
                "threshold_rule": self.threshold_rule,
            },
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> OnlineSettings:
        try:
            flt = d["filter"]
            seg = d["segmenter"]
            out = cls(
                fs_hz=float(d["fs_hz"]),
                filter_order=int(flt["order"]),
                filter_cutoff=float(flt["cutoff"]),
                filter_causal=bool(flt["causal"]),
                segmenter=str(seg["name"]),
                segmenter_params=dict(seg["params"]),
                threshold_rule=str(seg.get("threshold_rule", "default")),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"metadata 'online': missing or invalid entry ({exc!r})") from exc
        if not (math.isfinite(out.fs_hz) and out.fs_hz > 0):
            raise ModelError(f"metadata 'online.fs_hz': expected > 0, got {out.fs_hz!r}")
        if out.segmenter not in ("seg1", "seg2"):
            raise ModelError(
                f"metadata 'online.segmenter.name': expected 'seg1' or 'seg2', "
                f"got {out.segmenter!r}"
            )
        if not 0 < out.filter_cutoff < 1 or out.filter_order < 1:
            raise ModelError(
                f"metadata 'online.filter': order {out.filter_order}, cutoff "
                f"{out.filter_cutoff}: expected order >= 1 and 0 < cutoff < 1"
            )
        out.segmenter_object()  # validates the parameters
        return out


def _as_2d(x: ArrayLike, width: int, what: str) -> tuple[FloatArray, bool]:
    a = np.asarray(x, dtype=np.float64)
    single = a.ndim == 1
    if single:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != width:
        raise ModelError(f"{what} have shape {np.shape(x)}, expected ({width},) or (N, {width})")
    return a, single


def position_offsets(start: ArrayLike, end: ArrayLike, points: int, mode: str) -> FloatArray:
    """The position part of segment vectors, from their start and end poses.

    Args:
        start, end: ``(4,)`` or ``(N, 4)`` poses in degrees.
        points: samples per DOF.
        mode: one of :data:`POSITION_CORRECTIONS`.

    Returns:
        ``(N, 4 * points)`` (``N = 1`` for single poses), all zeros for ``"none"``.
    """
    s, _ = _as_2d(start, N_DOF, "start poses")
    e, _ = _as_2d(end, N_DOF, "end poses")
    if s.shape != e.shape:
        raise ModelError(f"start poses {s.shape} and end poses {e.shape} differ in shape")
    n = s.shape[0]
    if mode == "none":
        return np.zeros((n, N_DOF * points))
    if mode == "midpoint":
        return np.repeat((s + e) / 2.0, points, axis=1)
    if mode == "endpoints":
        u = np.linspace(0.0, 1.0, points)
        ramp = s[:, :, None] + (e - s)[:, :, None] * u[None, None, :]
        return ramp.reshape(n, N_DOF * points)
    raise ModelError(f"position correction {mode!r}: expected one of {POSITION_CORRECTIONS}")


def vector_endpoints(vectors: ArrayLike, points: int) -> tuple[FloatArray, FloatArray]:
    """Start and end poses ``(N, 4)`` of segment vectors ``(N, 4 * points)``.

    :func:`~streamprim.primitives.vectors.vectorise` keeps a segment's first and last
    samples exactly, so these are the segment's own start and end poses.
    """
    v, _ = _as_2d(vectors, N_DOF * points, "vectors")
    blocks = v.reshape(v.shape[0], N_DOF, points)
    return blocks[:, :, 0].copy(), blocks[:, :, -1].copy()


@dataclass(frozen=True)
class _Fitted:
    mean: FloatArray
    eigenvalues: FloatArray
    components: FloatArray  # (f, d)
    centroids: FloatArray  # (k, f)
    labels: IntArray
    inertia: float


class PrimitiveModel:
    """Eigenmovements and movement primitives (clusters) learned from segment vectors.

    Parameters (stored as given; see :meth:`fit` for what is learned):
        components: ``f``, eigenvectors kept (paper: 30).
        clusters: ``k``, k-means clusters in the ``f``-D space (paper: 100).
        points: samples per DOF in a segment vector (paper: 100).
        position_correction: ``"none"`` (the paper's method), ``"midpoint"`` or
            ``"endpoints"``; see the module docstring.
        seed: seeds k-means++ and the calibration split.
        n_init: k-means restarts (the best inertia is kept).
        known_rule: how ``fit`` sets the known/unknown threshold: ``"youden"``,
            ``"quantile"``, ``"fixed"`` (use ``known_threshold``) or ``"auto"`` (``"fixed"``
            when ``known_threshold`` is given, else ``"youden"`` when stimulus labels with
            enough distinct values are given, else ``"quantile"``).
        known_quantile: for ``"quantile"``: the fraction of held-out known segments that
            must be accepted as known.
        unknown_stimuli: for ``"youden"``: how many stimuli are held out as unknown.
        known_threshold: a fixed threshold (degrees) for ``known_rule="fixed"``.
        settings: the online path's settings used in training (:class:`OnlineSettings`).
        description: free text stored in the model file.
    """

    # learned in fit() (or read by load())
    mean_: FloatArray
    eigenvalues_: FloatArray
    components_: FloatArray
    centroids_: FloatArray
    cluster_sizes_: IntArray
    labels_: IntArray
    inertia_: float
    n_segments_: int
    known_threshold_: float
    known_rule_: dict[str, Any]
    libraries_: dict[str, str]
    loaded_model_id_: str | None = None
    source_path_: Path | None = None

    def __init__(
        self,
        components: int = DEFAULT_COMPONENTS,
        clusters: int = DEFAULT_CLUSTERS,
        points: int = DEFAULT_POINTS,
        *,
        position_correction: str = "none",
        seed: int = 0,
        n_init: int = 10,
        known_rule: str = "auto",
        known_quantile: float = 0.95,
        unknown_stimuli: int = 3,
        known_threshold: float | None = None,
        settings: OnlineSettings | None = None,
        description: str = "",
    ) -> None:
        self.components = components
        self.clusters = clusters
        self.points = points
        self.position_correction = position_correction
        self.seed = seed
        self.n_init = n_init
        self.known_rule = known_rule
        self.known_quantile = known_quantile
        self.unknown_stimuli = unknown_stimuli
        self.known_threshold_param = known_threshold
        self.settings = settings if settings is not None else OnlineSettings()
        self.description = description
        # provenance, filled by the training pipeline (streamprim.primitives.training)
        self.training_set: dict[str, Any] = {}
        self.training_metrics: dict[str, Any] = {}

    # -- parameters -------------------------------------------------------------------

    def get_params(self) -> dict[str, Any]:
        """The constructor parameters (what :meth:`clone` copies)."""
        return {
            "components": self.components,
            "clusters": self.clusters,
            "points": self.points,
            "position_correction": self.position_correction,
            "seed": self.seed,
            "n_init": self.n_init,
            "known_rule": self.known_rule,
            "known_quantile": self.known_quantile,
            "unknown_stimuli": self.unknown_stimuli,
            "known_threshold": self.known_threshold_param,
            "settings": self.settings,
            "description": self.description,
        }

    def clone(self, **overrides: Any) -> PrimitiveModel:
        """A fresh, unfitted model with the same parameters (``overrides`` replace some)."""
        params = self.get_params()
        unknown = set(overrides) - set(params)
        if unknown:
            raise ModelError(f"unknown model parameters {sorted(unknown)}")
        params.update(overrides)
        return PrimitiveModel(**params)

    @property
    def dim(self) -> int:
        """``d = 4 * points``, the length of a segment vector."""
        return N_DOF * self.points

    def _check_params(self, n: int) -> None:
        if self.position_correction not in POSITION_CORRECTIONS:
            raise ModelError(
                f"position_correction {self.position_correction!r}: expected one of "
                f"{POSITION_CORRECTIONS}"
            )
        if not 1 <= self.components <= self.dim:
            raise ModelError(f"components f={self.components}: expected 1 <= f <= d={self.dim}")
        if self.clusters < 1:
            raise ModelError(f"clusters k={self.clusters}: expected >= 1")
        if self.clusters > n:
            raise ModelError(
                f"clusters k={self.clusters} exceeds the number of training segments N={n}; "
                f"use fewer clusters or more recordings"
            )
        if self.known_rule not in ("auto", "youden", "quantile", "fixed"):
            raise ModelError(
                f"known_rule {self.known_rule!r}: expected auto, youden, quantile or fixed"
            )
        if not 0 < self.known_quantile <= 1:
            raise ModelError(f"known_quantile {self.known_quantile}: expected 0 < q <= 1")

    # -- fitting ----------------------------------------------------------------------

    def _shape_vectors(self, x: FloatArray) -> FloatArray:
        if self.position_correction == "none":
            return x
        s, e = vector_endpoints(x, self.points)
        return x - position_offsets(s, e, self.points, self.position_correction)

    def _fit_arrays(self, shapes: FloatArray, k: int) -> _Fitted:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1):  # reproducible to the last bit
            pca = fit_pca(shapes)
        f = self.components
        comps = np.ascontiguousarray(pca.eigenvectors[:, :f].T)
        coeffs = (shapes - pca.mean) @ comps.T
        km = fit_kmeans(coeffs, k, seed=self.seed, n_init=self.n_init)
        return _Fitted(pca.mean, pca.eigenvalues, comps, km.centroids, km.labels, km.inertia)

    def fit(
        self,
        vectors: ArrayLike,
        *,
        groups: ArrayLike | None = None,
        labels: ArrayLike | None = None,
    ) -> PrimitiveModel:
        """Learn the eigenmovements, the clusters and the known/unknown threshold.

        Args:
            vectors: ``(N, 4 * points)`` training segment vectors (degrees).
            groups: optional ``(N,)`` recording of each segment; calibration splits by
                recording so that held-out segments come from recordings the calibration
                model has not seen (segments of one recording are not independent).
            labels: optional ``(N,)`` stimulus (movement class) of each segment; enables
                the ``"youden"`` threshold rule.

        Sets ``mean_`` (d,), ``eigenvalues_`` (d,) all of them, descending, ``components_``
        (f, d) the kept eigenvectors as rows, ``centroids_`` (k, f), ``labels_`` (N,),
        ``inertia_`` (sum of squared distances to the nearest centroid), ``n_segments_``,
        ``known_threshold_`` (degrees) and ``known_rule_`` (how it was set, with the
        calibration's figures).

        The known/unknown threshold rule. A *calibration model* with the same parameters
        is fitted on part of the data and asked about segments it has not seen; its k is
        scaled by the fraction of segments it is fitted on, so that it has as many
        segments per cluster as the final model and its distances are comparable.

        * ``"youden"`` (labels given): ``unknown_stimuli`` stimuli (chosen with ``seed``)
          are left out; the other stimuli's recordings are split 75/25 by recording
          (seeded); the calibration model is fitted on the 75 %; the distances of the
          held-out 25 % (known, label 0) and of every segment of the left-out stimuli
          (unknown, label 1) give an ROC curve, and the threshold is the one that
          maximises Youden's J = TPR - FPR (midway between the two distances it
          separates). Its ROC AUC is stored with it.
        * ``"quantile"``: recordings are split 75/25 (seeded); the threshold is the
          ``known_quantile`` quantile of the held-out segments' distances (so that this
          fraction of new, known movements is accepted).
        """
        x = np.asarray(vectors, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ModelError(
                f"training vectors have shape {x.shape}, expected (N, {self.dim}) "
                f"for points={self.points}"
            )
        if not np.all(np.isfinite(x)):
            raise ModelError("training vectors contain NaN or infinity")
        n = x.shape[0]
        self._check_params(n)
        g = np.arange(n) if groups is None else np.asarray(groups)
        if g.shape != (n,):
            raise ModelError(f"groups have shape {g.shape}, expected ({n},)")
        lab = None if labels is None else np.asarray(labels)
        if lab is not None and lab.shape != (n,):
            raise ModelError(f"labels have shape {lab.shape}, expected ({n},)")

        shapes = self._shape_vectors(x)
        fitted = self._fit_arrays(shapes, self.clusters)
        self.mean_ = fitted.mean
        self.eigenvalues_ = fitted.eigenvalues
        self.components_ = fitted.components
        self.centroids_ = fitted.centroids
        self.labels_ = fitted.labels
        self.cluster_sizes_ = np.bincount(fitted.labels, minlength=self.clusters).astype(np.int64)
        self.inertia_ = fitted.inertia
        self.n_segments_ = n
        self.libraries_ = library_versions()
        threshold, rule = self._calibrate(shapes, g, lab)
        self.known_threshold_ = float(threshold)
        self.known_rule_ = rule
        return self

    def _calibrate(
        self, shapes: FloatArray, groups: NDArray[Any], labels: NDArray[Any] | None
    ) -> tuple[float, dict[str, Any]]:
        from streamprim.primitives.evaluation import split_groups, youden_threshold

        rule = self.known_rule
        if rule == "auto":
            if self.known_threshold_param is not None:
                rule = "fixed"
            elif labels is not None and len(np.unique(labels)) >= self.unknown_stimuli + 2:
                rule = "youden"
            else:
                rule = "quantile"
        if rule == "fixed":
            if self.known_threshold_param is None or not self.known_threshold_param >= 0:
                raise ModelError(
                    f"known_rule 'fixed' needs known_threshold >= 0, got "
                    f"{self.known_threshold_param!r}"
                )
            return float(self.known_threshold_param), {"rule": "fixed"}
        rng = np.random.default_rng(self.seed)
        n = shapes.shape[0]
        if rule == "youden":
            if labels is None:
                raise ModelError("known_rule 'youden' needs stimulus labels")
            stimuli = np.unique(labels)
            if len(stimuli) < self.unknown_stimuli + 2:
                raise ModelError(
                    f"known_rule 'youden' needs at least {self.unknown_stimuli + 2} distinct "
                    f"stimuli, got {len(stimuli)}"
                )
            unknown = np.sort(rng.choice(stimuli, self.unknown_stimuli, replace=False))
            is_unknown = np.isin(labels, unknown)
        else:
            unknown = np.array([])
            is_unknown = np.zeros(n, dtype=bool)
        known_idx = np.flatnonzero(~is_unknown)
        fit_mask_known = split_groups(groups[known_idx], 0.75, rng)
        fit_idx = known_idx[fit_mask_known]
        held_idx = known_idx[~fit_mask_known]
        if len(held_idx) == 0 or len(fit_idx) < 2:
            raise ModelError(
                f"cannot calibrate the known/unknown threshold: {len(fit_idx)} segments to "
                f"fit and {len(held_idx)} held out; give more recordings or a fixed "
                f"known_threshold"
            )
        k_cal = int(min(len(fit_idx), max(1, round(self.clusters * len(fit_idx) / n))))
        cal = self._fit_arrays(shapes[fit_idx], k_cal)

        def dist(idx: IntArray) -> FloatArray:
            from scipy.spatial.distance import cdist

            p = (shapes[idx] - cal.mean) @ cal.components.T
            d: FloatArray = np.sqrt(cdist(p, cal.centroids, "sqeuclidean").min(axis=1))
            return d

        d_known = dist(held_idx)
        info: dict[str, Any] = {
            "rule": rule,
            "calibration_segments": len(fit_idx),
            "calibration_clusters": k_cal,
            "held_out_known_segments": len(held_idx),
        }
        if rule == "quantile":
            thr = float(np.quantile(d_known, self.known_quantile))
            info["quantile"] = float(self.known_quantile)
            return thr, info
        unk_idx = np.flatnonzero(is_unknown)
        d_unknown = dist(unk_idx)
        thr, stats = youden_threshold(d_known, d_unknown)
        info.update(
            {
                "unknown_stimuli": [_jsonable(u) for u in unknown.tolist()],
                "unknown_segments": len(unk_idx),
                **stats,
            }
        )
        return thr, info

    # -- use --------------------------------------------------------------------------

    def _check_fitted(self) -> None:
        if not hasattr(self, "components_"):
            raise NotFittedError(
                "this PrimitiveModel is not fitted yet: call fit(vectors) or load a model file"
            )

    @property
    def known_threshold(self) -> float:
        """Distance to the nearest centroid (degrees) up to which a segment is known."""
        self._check_fitted()
        return self.known_threshold_

    @property
    def n_components_(self) -> int:
        self._check_fitted()
        return int(self.components_.shape[0])

    @property
    def n_clusters_(self) -> int:
        self._check_fitted()
        return int(self.centroids_.shape[0])

    def offsets(self, vectors: ArrayLike) -> FloatArray:
        """The position part (``(N, d)``, zeros without position correction) of vectors."""
        self._check_fitted()
        x, _ = _as_2d(vectors, self.dim, "vectors")
        s, e = vector_endpoints(x, self.points)
        return position_offsets(s, e, self.points, self.position_correction)

    def project(self, vectors: ArrayLike) -> FloatArray:
        """``p = E_f^T (s - offset - mean)``: ``(d,)`` -> ``(f,)``, ``(N, d)`` -> ``(N, f)``."""
        self._check_fitted()
        x, single = _as_2d(vectors, self.dim, "vectors")
        p = (self._shape_vectors(x) - self.mean_) @ self.components_.T
        return p[0] if single else p

    def reconstruct(
        self,
        coeffs: ArrayLike,
        start: ArrayLike | None = None,
        end: ArrayLike | None = None,
    ) -> FloatArray:
        """``s = E_f p + mean (+ offset)``: ``(f,)`` -> ``(d,)``, ``(N, f)`` -> ``(N, d)``.

        ``start`` and ``end`` (``(4,)`` or ``(N, 4)`` degrees) are the segments' start and
        end poses; they are needed (and only used) with position correction.
        """
        self._check_fitted()
        p, single = _as_2d(coeffs, self.n_components_, "coefficients")
        s = p @ self.components_ + self.mean_
        if self.position_correction != "none":
            if start is None or end is None:
                raise ModelError(
                    f"this model uses position correction {self.position_correction!r}: "
                    f"reconstruct needs the segments' start and end poses"
                )
            off = position_offsets(start, end, self.points, self.position_correction)
            if off.shape[0] not in (1, s.shape[0]):
                raise ModelError(
                    f"{off.shape[0]} start/end poses for {s.shape[0]} coefficient vectors"
                )
            s = s + off
        return s[0] if single else s

    def nearest(self, coeffs: ArrayLike) -> tuple[Any, Any]:
        """Nearest centroid and the Euclidean distance to it in the ``f``-D space.

        ``(f,)`` -> ``(int, float)``; ``(N, f)`` -> ``((N,) int64, (N,) float64)``.
        """
        self._check_fitted()
        p, single = _as_2d(coeffs, self.n_components_, "coefficients")
        d2 = (
            (p * p).sum(axis=1)[:, None]
            - 2.0 * p @ self.centroids_.T
            + (self.centroids_ * self.centroids_).sum(axis=1)[None, :]
        )
        idx = np.argmin(d2, axis=1).astype(np.int64)
        dist = np.linalg.norm(p - self.centroids_[idx], axis=1)
        if single:
            return int(idx[0]), float(dist[0])
        return idx, dist

    # -- files ------------------------------------------------------------------------

    @property
    def model_id(self) -> str:
        """Content-derived id (``"sp-"`` + the first 12 hex digits of the checksum)."""
        from streamprim.primitives.modelfile import model_checksum

        self._check_fitted()
        stored = getattr(self, "loaded_model_id_", None)
        if stored is not None:
            return str(stored)
        return "sp-" + model_checksum(self)[:12]

    def save(self, path: str | Path) -> Path:
        """Write the model file (see :mod:`streamprim.primitives.modelfile`)."""
        from streamprim.primitives.modelfile import save_model

        return save_model(self, path)

    @classmethod
    def load(cls, path: str | Path) -> PrimitiveModel:
        """Read and validate a model file; raises :class:`~streamprim.errors.ModelError`."""
        from streamprim.primitives.modelfile import load_model

        return load_model(path)

    def __repr__(self) -> str:
        fitted = hasattr(self, "components_")
        return (
            f"PrimitiveModel(components={self.components}, clusters={self.clusters}, "
            f"points={self.points}, position_correction={self.position_correction!r}"
            f"{', fitted' if fitted else ''})"
        )


def library_versions() -> dict[str, str]:
    """Versions of the libraries that shape a fitted model.

    Stored in the model file as information, outside its checksum and model id: a release
    that computes the same numbers leaves the model what it was (and one that does not
    changes the arrays, hence the id).
    """
    import platform

    import scipy
    import sklearn

    from streamprim import __version__

    return {
        "streamprim": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "scikit-learn": sklearn.__version__,
    }


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    return cast(Any, v)
