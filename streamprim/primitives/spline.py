"""The not-a-knot cubic spline through a segment's samples, compiled.

What :func:`~streamprim.primitives.vectors.vectorise` resamples a segment with (the paper's
resampling of every segment to a fixed length): scipy's ``CubicSpline(x, y,
bc_type="not-a-knot")`` evaluated at ``u``, to rounding (tested against it), in a few
microseconds where building scipy's object costs some 600 (it was most of a live
segment's classification).

The slopes come from the spline's tridiagonal system, not-a-knot at both ends (the third
derivative continuous across the second and the second-to-last knot), solved by
elimination without pivoting (the interior rows are diagonally dominant; the two end rows
are eliminated first, exactly).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from streamprim.jit import jit

FloatArray = NDArray[np.float64]


@jit
def _slopes(x: FloatArray, y: FloatArray) -> FloatArray:
    """``(m, c)`` first derivatives of the not-a-knot spline at the knots (``m >= 4``)."""
    m, c = y.shape
    dx = np.empty(m - 1)
    for i in range(m - 1):
        dx[i] = x[i + 1] - x[i]
    sl = np.empty((m - 1, c))
    for i in range(m - 1):
        for k in range(c):
            sl[i, k] = (y[i + 1, k] - y[i, k]) / dx[i]
    # the tridiagonal system: lo[i] s[i-1] + di[i] s[i] + up[i] s[i+1] = b[i]
    lo = np.zeros(m)
    di = np.empty(m)
    up = np.zeros(m)
    b = np.empty((m, c))
    d0 = x[2] - x[0]
    di[0] = dx[1]
    up[0] = d0
    for k in range(c):
        b[0, k] = ((dx[0] + 2.0 * d0) * dx[1] * sl[0, k] + dx[0] * dx[0] * sl[1, k]) / d0
    for i in range(1, m - 1):
        lo[i] = dx[i]
        di[i] = 2.0 * (dx[i - 1] + dx[i])
        up[i] = dx[i - 1]
        for k in range(c):
            b[i, k] = 3.0 * (dx[i] * sl[i - 1, k] + dx[i - 1] * sl[i, k])
    d1 = x[m - 1] - x[m - 3]
    lo[m - 1] = d1
    di[m - 1] = dx[m - 3]
    for k in range(c):
        b[m - 1, k] = (
            dx[m - 2] * dx[m - 2] * sl[m - 3, k] + (2.0 * d1 + dx[m - 2]) * dx[m - 3] * sl[m - 2, k]
        ) / d1
    # forward elimination, back substitution
    for i in range(1, m):
        w = lo[i] / di[i - 1]
        di[i] -= w * up[i - 1]
        for k in range(c):
            b[i, k] -= w * b[i - 1, k]
    s = np.empty((m, c))
    for k in range(c):
        s[m - 1, k] = b[m - 1, k] / di[m - 1]
    for i in range(m - 2, -1, -1):
        for k in range(c):
            s[i, k] = (b[i, k] - up[i] * s[i + 1, k]) / di[i]
    return s


@jit
def _evaluate(x: FloatArray, y: FloatArray, s: FloatArray, u: FloatArray, out: FloatArray) -> None:
    """The cubic Hermite pieces with slopes ``s`` at ``u``: the piece ``x[j] <= u <
    x[j + 1]`` (the last one up to and beyond ``x[-1]``, the first below ``x[0]``, as scipy's
    ``PPoly`` extrapolates)."""
    m, c = y.shape
    for q in range(u.shape[0]):
        uq = u[q]
        lo, hi = 0, m - 2  # bisect for the piece
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if uq >= x[mid]:
                lo = mid
            else:
                hi = mid - 1
        j = lo
        h = x[j + 1] - x[j]
        t = uq - x[j]
        for k in range(c):
            sl = (y[j + 1, k] - y[j, k]) / h
            c2 = (3.0 * sl - 2.0 * s[j, k] - s[j + 1, k]) / h
            c3 = (s[j, k] + s[j + 1, k] - 2.0 * sl) / (h * h)
            out[q, k] = y[j, k] + t * (s[j, k] + t * (c2 + t * c3))


def not_a_knot(x: FloatArray, y: FloatArray, u: FloatArray) -> FloatArray:
    """The not-a-knot cubic spline through ``(x, y)`` (``x`` ``(m,)`` strictly increasing,
    ``m >= 4``; ``y`` ``(m, c)``) at ``u`` ``(k,)``: ``(k, c)``."""
    xx = np.ascontiguousarray(x, dtype=np.float64)
    yy = np.ascontiguousarray(y, dtype=np.float64)
    uu = np.ascontiguousarray(u, dtype=np.float64)
    out = np.empty((uu.shape[0], yy.shape[1]))
    _evaluate(xx, yy, _slopes(xx, yy), uu, out)
    return out


__all__ = ["not_a_knot"]
