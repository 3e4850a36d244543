"""Segments as fixed-length vectors (paper section 5.4) and back (section 5.5).

A segment of ``n`` samples of the four joint angles becomes one vector of ``4 * points``
elements, DOF-major: ``[sfe x points, saa x points, hr x points, er x points]`` (degrees).

How the resampling is done
--------------------------
Each DOF is interpolated by a **cubic spline over normalised time** ``u in [0, 1]``:

* the segment's samples sit at ``u_i = (t_i - t_0) / (t_{n-1} - t_0)`` when their times are
  given, else at ``u_i = i / (n - 1)`` (a uniformly sampled stream);
* the spline has *not-a-knot* end conditions (the same as MATLAB's ``spline``, which the
  paper's era used, and scipy's ``CubicSpline`` default): it passes through every sample and
  has no artificial zero-slope or zero-curvature assumption at the ends, where a stroke may
  still be moving (computed by :mod:`streamprim.primitives.spline`, compiled: scipy's
  values to rounding, some 40 times faster);
* it is evaluated at ``points`` equally spaced values of ``u`` from 0 to 1 inclusive, so the
  first and last elements of each DOF's block are the segment's first and last samples
  (set exactly, not left to rounding).

Going back (:func:`devectorise`) is the same construction in the other direction: a spline
through the ``points`` values at ``u = linspace(0, 1, points)``, evaluated at the normalised
times of the wanted samples. A segment needs at least :data:`MIN_SEGMENT_SAMPLES` samples:
with fewer, a cubic is not determined by the data and the shape in between is invented.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from streamprim.errors import SegmentationError
from streamprim.primitives.spline import not_a_knot

N_DOF = 4
DEFAULT_POINTS = 100
MIN_SEGMENT_SAMPLES = 4
"""Fewest samples a segment may have to be resampled (a cubic needs four points)."""

FloatArray = NDArray[np.float64]


@functools.lru_cache(maxsize=16)
def _grid(n: int) -> FloatArray:
    """``linspace(0, 1, n)``, made once per ``n`` (read-only: shared)."""
    g = np.linspace(0.0, 1.0, n)
    g.flags.writeable = False
    return g


def _normalised_time(t: ArrayLike | None, n: int, what: str) -> FloatArray:
    if t is None:
        return np.linspace(0.0, 1.0, n)
    tt = np.asarray(t, dtype=np.float64)
    if tt.shape != (n,):
        raise SegmentationError(f"{what}: times have shape {tt.shape}, expected ({n},)")
    if not np.isfinite(tt).all():
        raise SegmentationError(f"{what}: times contain NaN or infinity")
    span = tt[-1] - tt[0]
    if not (tt[1:] > tt[:-1]).all() or not span > 0:
        raise SegmentationError(f"{what}: times must be strictly increasing")
    u: FloatArray = (tt - tt[0]) / span
    u[-1] = 1.0  # exact, whatever the rounding of the division
    return u


def vectorise(
    angles_segment: ArrayLike, points: int = DEFAULT_POINTS, *, t: ArrayLike | None = None
) -> FloatArray:
    """Resample one segment to ``points`` samples per DOF and concatenate the DOFs.

    Args:
        angles_segment: ``(n, 4)`` joint angles in degrees, ``n >= MIN_SEGMENT_SAMPLES``.
        points: samples per DOF in the vector (the paper uses 100).
        t: optional ``(n,)`` sample times in seconds (strictly increasing); without them the
            samples are taken as equally spaced.

    Returns:
        ``(4 * points,)`` float64, DOF-major, degrees.

    Raises:
        SegmentationError: wrong shape, non-finite values, or too few samples.
    """
    a = np.asarray(angles_segment, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != N_DOF:
        raise SegmentationError(f"segment angles have shape {a.shape}, expected (n, {N_DOF})")
    n = a.shape[0]
    if n < MIN_SEGMENT_SAMPLES:
        raise SegmentationError(
            f"segment of {n} samples is too short to resample: need at least {MIN_SEGMENT_SAMPLES}"
        )
    if points < 2:
        raise SegmentationError(f"points must be >= 2, got {points}")
    if not np.isfinite(a).all():
        raise SegmentationError("segment angles contain NaN or infinity")
    u = _normalised_time(t, n, "segment")
    out = not_a_knot(u, a, _grid(points))  # (points, 4)
    out[0] = a[0]
    out[-1] = a[-1]
    return np.ascontiguousarray(out.T, dtype=np.float64).reshape(N_DOF * points)


def vectorise_many(
    segments: Sequence[ArrayLike],
    points: int = DEFAULT_POINTS,
    *,
    times: Sequence[ArrayLike | None] | None = None,
) -> FloatArray:
    """:func:`vectorise` each segment; returns ``(N, 4 * points)`` (``(0, 4 * points)`` if none)."""
    out = np.empty((len(segments), N_DOF * points), dtype=np.float64)
    for i, seg in enumerate(segments):
        out[i] = vectorise(seg, points, t=None if times is None else times[i])
    return out


def devectorise(vec: ArrayLike, n_or_times: int | ArrayLike) -> FloatArray:
    """Split a ``(4 * points,)`` vector into its DOFs and stretch it to the segment's duration.

    Args:
        vec: ``(4 * points,)`` DOF-major vector, degrees.
        n_or_times: either the number of samples ``n >= 2`` wanted, equally spaced from the
            segment's start to its end, or the ``(n,)`` times (seconds, strictly increasing)
            at which the segment was sampled; only their relative spacing matters.

    Returns:
        ``(n, 4)`` joint angles in degrees.
    """
    v = np.asarray(vec, dtype=np.float64)
    if v.ndim != 1 or v.size % N_DOF or v.size < 2 * N_DOF:
        raise SegmentationError(
            f"vector has shape {v.shape}, expected (4 * points,) with points >= 2"
        )
    points = v.size // N_DOF
    if isinstance(n_or_times, int | np.integer):
        n = int(n_or_times)
        if n < 2:
            raise SegmentationError(f"cannot stretch a segment to {n} samples: need >= 2")
        u = np.linspace(0.0, 1.0, n)
    else:
        tt = np.asarray(n_or_times, dtype=np.float64)
        if tt.ndim != 1 or tt.size < 2:
            raise SegmentationError(f"times have shape {tt.shape}, expected (n,) with n >= 2")
        u = _normalised_time(tt, tt.size, "reconstruction")
    out = devectorise_at(v, u)
    blocks = v.reshape(N_DOF, points)
    out[0] = blocks[:, 0]
    out[-1] = blocks[:, -1]
    return out


def devectorise_at(vec: ArrayLike, u: ArrayLike) -> FloatArray:
    """Evaluate a ``(4 * points,)`` vector's spline at normalised times ``u`` ``(n,)``.

    ``u = 0`` is the segment's start and ``u = 1`` its end; returns ``(n, 4)`` degrees.
    """
    v = np.asarray(vec, dtype=np.float64)
    if v.ndim != 1 or v.size % N_DOF or v.size < 2 * N_DOF:
        raise SegmentationError(
            f"vector has shape {v.shape}, expected (4 * points,) with points >= 2"
        )
    points = v.size // N_DOF
    uu = np.asarray(u, dtype=np.float64)
    if uu.ndim != 1 or not np.isfinite(uu).all():
        raise SegmentationError(f"normalised times must be a finite (n,) array, got {uu.shape}")
    return not_a_knot(_grid(points), v.reshape(N_DOF, points).T, uu)
