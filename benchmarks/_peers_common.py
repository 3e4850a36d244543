"""Representations shared by the side-by-side benchmarks (``bench_peers``, on the synthetic
corpus, and ``bench_peers_real``, on real motion capture): one codec per generic basis, so
both compare streamprim's eigenmovements against exactly the same peers."""

from __future__ import annotations

import numpy as np


def dct_reconstruct(y: np.ndarray, m: int) -> np.ndarray:
    """``(n, T, d)`` series through an orthonormal DCT-II along time, keeping the first
    ``m`` coefficients of each DOF (``m * d`` parameters per series)."""
    from scipy.fft import dct, idct

    c = dct(y, type=2, norm="ortho", axis=1)
    c[:, m:, :] = 0.0
    return np.asarray(idct(c, type=2, norm="ortho", axis=1))


def promp_reconstruct(y: np.ndarray, n_weights: int, pm: object | None = None) -> np.ndarray:
    """``(n, T, d)`` series through per-series ProMP weights
    (``movement_primitives.promp.ProMP``: ``n_weights`` Gaussian basis functions per DOF,
    ridge 1e-12) over the normalised time ``[0, 1]``. ``pm``: a ProMP to reuse."""
    from movement_primitives.promp import ProMP

    tt = np.linspace(0.0, 1.0, y.shape[1])
    p = pm if pm is not None else ProMP(n_dims=y.shape[2], n_weights_per_dim=n_weights)
    assert isinstance(p, ProMP)
    return np.stack([p.trajectory_from_weights(tt, p.weights(tt, s)) for s in y])
