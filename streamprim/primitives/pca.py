"""PCA as the paper does it (section 5.4), and k-means in the reduced space (section 6).

Plain, deterministic implementations that the model and the evaluation share:

* :func:`fit_pca`: mean (eq. 2), covariance divided by N (eq. 3, not N - 1), symmetric
  eigendecomposition, eigenvalues sorted descending; each eigenvector's sign is fixed so
  that its largest-magnitude element is positive (eigenvectors are only defined up to sign;
  this makes the model reproducible).
* :func:`fit_kmeans`: scikit-learn's k-means (k-means++ initialisation, Lloyd iterations,
  fixed seed) run single-threaded: its multi-threaded centre update adds per-thread partial
  sums in whatever order the threads finish, which changes the last bits of the centroids
  from run to run and would break the byte-identical model file.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from streamprim.errors import ModelError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PCAResult:
    """``mean`` (d,), ``eigenvalues`` (d,) descending (degrees^2), ``eigenvectors`` (d, d),
    column i the i-th eigenvector (unit norm)."""

    mean: FloatArray
    eigenvalues: FloatArray
    eigenvectors: FloatArray


@dataclass(frozen=True)
class KMeansResult:
    """``centroids`` (k, f), ``labels`` (N,), ``inertia`` = sum of squared distances of the
    points to their nearest centroid (the paper's MSE_c times N)."""

    centroids: FloatArray
    labels: NDArray[np.int64]
    inertia: float


def fit_pca(vectors: FloatArray) -> PCAResult:
    """Eigen-decompose the covariance of ``vectors`` ``(N, d)`` (divided by N, as eq. 3).

    Eigenvalues below zero are rounding noise of a positive semi-definite matrix and are
    set to zero.
    """
    x = np.asarray(vectors, dtype=np.float64)
    if x.ndim != 2:
        raise ModelError(f"vectors have shape {x.shape}, expected (N, d)")
    n = x.shape[0]
    if n < 2:
        raise ModelError(f"PCA needs at least 2 segments, got {n}")
    if not np.all(np.isfinite(x)):
        raise ModelError("vectors contain NaN or infinity")
    mean = x.mean(axis=0)
    xc = x - mean
    cov = (xc.T @ xc) / n
    cov = (cov + cov.T) / 2.0  # exactly symmetric
    w, v = np.linalg.eigh(cov)
    order = np.argsort(w, kind="stable")[::-1]
    w = np.clip(w[order], 0.0, None)
    v = v[:, order]
    # fix the sign: largest-magnitude element of each eigenvector positive
    idx = np.argmax(np.abs(v), axis=0)
    signs = np.sign(v[idx, np.arange(v.shape[1])])
    signs[signs == 0] = 1.0
    v = v * signs
    return PCAResult(
        mean=np.ascontiguousarray(mean),
        eigenvalues=np.ascontiguousarray(w),
        eigenvectors=np.ascontiguousarray(v),
    )


def fit_kmeans(points: FloatArray, k: int, *, seed: int = 0, n_init: int = 10) -> KMeansResult:
    """k-means++ / Lloyd on ``points`` ``(N, f)`` with ``k`` clusters and a fixed seed.

    Centroids are renumbered by decreasing cluster size (ties by first member), so that
    cluster numbers are stable and small numbers are the common strokes.

    Raises:
        ModelError: ``k`` < 1 or ``k`` > N.
    """
    from scipy.spatial.distance import cdist
    from sklearn.cluster import KMeans
    from threadpoolctl import threadpool_limits

    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2:
        raise ModelError(f"points have shape {p.shape}, expected (N, f)")
    n = p.shape[0]
    if k < 1:
        raise ModelError(f"number of clusters must be >= 1, got {k}")
    if k > n:
        raise ModelError(f"number of clusters k={k} exceeds the number of segments N={n}")
    with threadpool_limits(limits=1):
        km = KMeans(
            n_clusters=k, init="k-means++", n_init=n_init, random_state=seed, algorithm="lloyd"
        ).fit(p)
    centroids = np.asarray(km.cluster_centers_, dtype=np.float64)
    labels = np.asarray(km.labels_, dtype=np.int64)
    # relabel by size, then by first occurrence, for stable numbering
    sizes = np.bincount(labels, minlength=k)
    first = np.full(k, n, dtype=np.int64)
    np.minimum.at(first, labels, np.arange(n))
    order = np.lexsort((first, -sizes))
    remap = np.empty(k, dtype=np.int64)
    remap[order] = np.arange(k)
    centroids = np.ascontiguousarray(centroids[order])
    labels = remap[labels]
    # recompute the assignment and inertia exactly with the final centroids
    d2 = cdist(p, centroids, "sqeuclidean")
    labels = np.argmin(d2, axis=1).astype(np.int64)
    inertia = float(d2[np.arange(n), labels].sum())
    return KMeansResult(centroids=centroids, labels=labels, inertia=inertia)
