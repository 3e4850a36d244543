"""The online IK's per-frame solve, compiled (numba).

The same algorithm as the vectorised solver in :mod:`streamprim.kinematics.inverse` (read it
there: the start, the shoulder measurement and its retry, the filter, the final fit and its
retry), written frame by frame with the same floating-point operations in the same order, so
the results are the same to the bit (tested on the corpus). Compiled and cached as
:mod:`streamprim.jit` says; a call costs a few microseconds plus about 2 per frame, so one
frame, a long chunk and a batch of many trackers' frames are all cheap.

Nothing here reads a global of another module: the iteration counts and thresholds come in
``cfg`` (numba would freeze another module's globals into its cache).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from streamprim.jit import jit

# one solver's row (inverse.IKSolver._row): the arm (inverse._Arm.row), the calibrated
# shoulder centre, the filter's noise variance and gate, the body axes
_UPPER, _O1, _OX, _OY, _OZ, _MYS, _MYSUM, _BETA0, _RHO, _PHI, _FC, _PHIW = (
    0, 1, 4, 7, 10, 13, 17, 18, 19, 20, 21, 24,
)  # fmt: skip
_S0, _NVAR, _GATE, _BODY = 25, 28, 29, 30
ROW = 39

# cfg: the constants of inverse.py, in this order
CFG_FIELDS = (
    "INIT_ITERATIONS", "TRACK_ITERATIONS", "RETRY_MEASURE_CM", "RETRY_TRACK_ITERATIONS",
    "SHOULDER_GATE_CM", "FILTER_BLOCK_FRAMES", "FINAL_ITERATIONS", "RETRY_RESIDUAL_CM",
    "FRESH_ITERATIONS", "SINGULAR_COS_SAA", "BRANCH_ER_MIN_RAD", "BRANCH_TOLERANCE_CM",
    "BRANCH_ITERATIONS",
)  # fmt: skip

# state per solver (inverse.IKSolver): block variance (6), block centre (3), block time
# (NaN: none yet), block information so far (9), then the frame count
STATE = 19

A = NDArray[Any]
T3 = tuple[float, float, float]
T4 = tuple[float, float, float, float]
T = tuple[float, ...]


@jit
def _s4(a: float, b: float, c: float, d: float) -> float:
    return a + b + c + d


@jit
def _model(a: A, er: float) -> tuple[T4, T4, T4, T4]:
    """Sensors in the upper-arm frame and their er-derivative (inverse._Arm.model)."""
    c = math.cos(er)
    s = math.sin(er)
    up = a[_UPPER]
    ox1, ox2, ox3 = a[_OX], a[_OX + 1], a[_OX + 2]
    oz1, oz2, oz3 = a[_OZ], a[_OZ + 1], a[_OZ + 2]
    t11, t12, t13 = c * ox1 + s * oz1, c * ox2 + s * oz2, c * ox3 + s * oz3
    t21, t22, t23 = c * oz1 - s * ox1, c * oz2 - s * ox2, c * oz3 - s * ox3
    mx = (a[_O1], t11, t12, t13)
    mz = (a[_O1 + 2], t21 + up, t22 + up, t23 + up)
    gx = (0.0, t21, t22, t23)
    gz = (0.0, -t11, -t12, -t13)
    return mx, mz, gx, gz


@jit
def _floor(x: float, tiny: float) -> float:
    # Python's max(x, tiny): x unless tiny is larger (a NaN x stays NaN)
    return tiny if tiny > x else x


@jit
def _chol4(
    a00: float, a01: float, a02: float, a03: float, a11: float,
    a12: float, a13: float, a22: float, a23: float, a33: float,
) -> T:  # fmt: skip
    tiny = 1e-300
    l00 = math.sqrt(_floor(a00, tiny))
    l10 = a01 / l00
    l20 = a02 / l00
    l30 = a03 / l00
    l11 = math.sqrt(_floor(a11 - l10 * l10, tiny))
    l21 = (a12 - l20 * l10) / l11
    l31 = (a13 - l30 * l10) / l11
    l22 = math.sqrt(_floor(a22 - l20 * l20 - l21 * l21, tiny))
    l32 = (a23 - l30 * l20 - l31 * l21) / l22
    l33 = math.sqrt(_floor(a33 - l30 * l30 - l31 * l31 - l32 * l32, tiny))
    return l00, l10, l20, l30, l11, l21, l31, l22, l32, l33


@jit
def _chol4_solve(lf: T, b0: float, b1: float, b2: float, b3: float) -> T4:
    l00, l10, l20, l30, l11, l21, l31, l22, l32, l33 = lf
    y0 = b0 / l00
    y1 = (b1 - l10 * y0) / l11
    y2 = (b2 - l20 * y0 - l21 * y1) / l22
    y3 = (b3 - l30 * y0 - l31 * y1 - l32 * y2) / l33
    x3 = y3 / l33
    x2 = (y2 - l32 * x3) / l22
    x1 = (y1 - l21 * x2 - l31 * x3) / l11
    x0 = (y0 - l10 * x1 - l20 * x2 - l30 * x3) / l00
    return x0, x1, x2, x3


@jit
def _rodrigues(r: T, a: float, b: float, th2: float, wx: float, wy: float, wz: float) -> T:
    d = 1.0 - b * th2
    bxy, bxz, byz = b * wx * wy, b * wx * wz, b * wy * wz
    ax, ay, az = a * wx, a * wy, a * wz
    e00, e01, e02 = d + b * wx * wx, bxy - az, bxz + ay
    e10, e11, e12 = bxy + az, d + b * wy * wy, byz - ax
    e20, e21, e22 = bxz - ay, byz + ax, d + b * wz * wz
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    return (
        r00 * e00 + r01 * e10 + r02 * e20,
        r00 * e01 + r01 * e11 + r02 * e21,
        r00 * e02 + r01 * e12 + r02 * e22,
        r10 * e00 + r11 * e10 + r12 * e20,
        r10 * e01 + r11 * e11 + r12 * e21,
        r10 * e02 + r11 * e12 + r12 * e22,
        r20 * e00 + r21 * e10 + r22 * e20,
        r20 * e01 + r21 * e11 + r22 * e21,
        r20 * e02 + r21 * e12 + r22 * e22,
    )


@jit
def _rot_exp(r: T, wx: float, wy: float, wz: float) -> T:
    th2 = wx * wx + wy * wy + wz * wz
    th = math.sqrt(th2)
    if th < 1e-6:
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
    else:
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / (th * th)
    return _rodrigues(r, a, b, th2, wx, wy, wz)


@jit
def _gn(
    a: A, px: T4, py: T4, pz: T4, r: T, er: float, s: T3, free: bool, info: bool
) -> tuple[T, float, T3, T]:
    """One Gauss-Newton step (inverse._gn): ``p`` shoulder-relative (``free`` False) or in
    body axes with the centre ``s`` free. Returns ``(R, er, s, info)`` (``s`` unchanged and
    ``info`` zeros where not asked for)."""
    mx, mz, gx, gz = _model(a, er)
    mx0, mx1, mx2, mx3 = mx
    mz0, mz1, mz2, mz3 = mz
    gx0, gx1, gx2, gx3 = gx
    gz0, gz1, gz2, gz3 = gz
    my0, my1, my2, my3 = a[_MYS], a[_MYS + 1], a[_MYS + 2], a[_MYS + 3]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    px0, px1, px2, px3 = px
    py0, py1, py2, py3 = py
    pz0, pz1, pz2, pz3 = pz
    if free:
        s0, s1, s2 = s
        px0, px1, px2, px3 = px0 - s0, px1 - s0, px2 - s0, px3 - s0
        py0, py1, py2, py3 = py0 - s1, py1 - s1, py2 - s1, py3 - s1
        pz0, pz1, pz2, pz3 = pz0 - s2, pz1 - s2, pz2 - s2, pz3 - s2
    ex0 = mx0 - (r00 * px0 + r10 * py0 + r20 * pz0)
    ey0 = my0 - (r01 * px0 + r11 * py0 + r21 * pz0)
    ez0 = mz0 - (r02 * px0 + r12 * py0 + r22 * pz0)
    ex1 = mx1 - (r00 * px1 + r10 * py1 + r20 * pz1)
    ey1 = my1 - (r01 * px1 + r11 * py1 + r21 * pz1)
    ez1 = mz1 - (r02 * px1 + r12 * py1 + r22 * pz1)
    ex2 = mx2 - (r00 * px2 + r10 * py2 + r20 * pz2)
    ey2 = my2 - (r01 * px2 + r11 * py2 + r21 * pz2)
    ez2 = mz2 - (r02 * px2 + r12 * py2 + r22 * pz2)
    ex3 = mx3 - (r00 * px3 + r10 * py3 + r20 * pz3)
    ey3 = my3 - (r01 * px3 + r11 * py3 + r21 * pz3)
    ez3 = mz3 - (r02 * px3 + r12 * py3 + r22 * pz3)
    mxx0, myy0, mzz0 = mx0 * mx0, my0 * my0, mz0 * mz0
    mxx1, myy1, mzz1 = mx1 * mx1, my1 * my1, mz1 * mz1
    mxx2, myy2, mzz2 = mx2 * mx2, my2 * my2, mz2 * mz2
    mxx3, myy3, mzz3 = mx3 * mx3, my3 * my3, mz3 * mz3
    h00 = _s4(myy0 + mzz0, myy1 + mzz1, myy2 + mzz2, myy3 + mzz3)
    h11 = _s4(mxx0 + mzz0, mxx1 + mzz1, mxx2 + mzz2, mxx3 + mzz3)
    h22 = _s4(mxx0 + myy0, mxx1 + myy1, mxx2 + myy2, mxx3 + myy3)
    h01 = -_s4(mx0 * my0, mx1 * my1, mx2 * my2, mx3 * my3)
    h02 = -_s4(mx0 * mz0, mx1 * mz1, mx2 * mz2, mx3 * mz3)
    h12 = -_s4(my0 * mz0, my1 * mz1, my2 * mz2, my3 * mz3)
    h03 = _s4(my0 * gz0, my1 * gz1, my2 * gz2, my3 * gz3)
    h13 = _s4(
        mz0 * gx0 - mx0 * gz0, mz1 * gx1 - mx1 * gz1, mz2 * gx2 - mx2 * gz2, mz3 * gx3 - mx3 * gz3
    )
    h23 = -_s4(my0 * gx0, my1 * gx1, my2 * gx2, my3 * gx3)
    h33 = _s4(
        gx0 * gx0 + gz0 * gz0, gx1 * gx1 + gz1 * gz1, gx2 * gx2 + gz2 * gz2, gx3 * gx3 + gz3 * gz3
    )
    b0 = _s4(
        my0 * ez0 - mz0 * ey0, my1 * ez1 - mz1 * ey1, my2 * ez2 - mz2 * ey2, my3 * ez3 - mz3 * ey3
    )
    b1 = _s4(
        mz0 * ex0 - mx0 * ez0, mz1 * ex1 - mx1 * ez1, mz2 * ex2 - mx2 * ez2, mz3 * ex3 - mx3 * ez3
    )
    b2 = _s4(
        mx0 * ey0 - my0 * ex0, mx1 * ey1 - my1 * ex1, mx2 * ey2 - my2 * ex2, mx3 * ey3 - my3 * ex3
    )
    b3 = _s4(
        gx0 * ex0 + gz0 * ez0, gx1 * ex1 + gz1 * ez1, gx2 * ex2 + gz2 * ez2, gx3 * ex3 + gz3 * ez3
    )
    no_info = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if not free:
        lf = _chol4(h00, h01, h02, h03, h11, h12, h13, h22, h23, h33)
        x0, x1, x2, x3 = _chol4_solve(lf, -b0, -b1, -b2, -b3)
        return _rot_exp(r, x0, x1, x2), er + x3, s, no_info
    # the shoulder block is 4 I: eliminated in closed form (inverse._gn_solve)
    mx_ = _s4(mx0, mx1, mx2, mx3)
    my_ = a[_MYSUM]
    mz_ = _s4(mz0, mz1, mz2, mz3)
    gx_ = _s4(gx0, gx1, gx2, gx3)
    gz_ = _s4(gz0, gz1, gz2, gz3)
    ex_ = _s4(ex0, ex1, ex2, ex3)
    ey_ = _s4(ey0, ey1, ey2, ey3)
    ez_ = _s4(ez0, ez1, ez2, ez3)
    lf = _chol4(
        h00 - 0.25 * (mz_ * mz_ + my_ * my_),
        h01 + 0.25 * (my_ * mx_),
        h02 + 0.25 * (mz_ * mx_),
        h03 - 0.25 * (my_ * gz_),
        h11 - 0.25 * (mz_ * mz_ + mx_ * mx_),
        h12 + 0.25 * (mz_ * my_),
        h13 - 0.25 * (mz_ * gx_ - mx_ * gz_),
        h22 - 0.25 * (my_ * my_ + mx_ * mx_),
        h23 + 0.25 * (my_ * gx_),
        h33 - 0.25 * (gx_ * gx_ + gz_ * gz_),
    )
    x0, x1, x2, x3 = _chol4_solve(
        lf,
        -(b0 - 0.25 * (my_ * ez_ - mz_ * ey_)),
        -(b1 - 0.25 * (mz_ * ex_ - mx_ * ez_)),
        -(b2 - 0.25 * (mx_ * ey_ - my_ * ex_)),
        -(b3 - 0.25 * (gx_ * ex_ + gz_ * ez_)),
    )
    dx = -0.25 * (ex_ + mz_ * x1 - my_ * x2 + gx_ * x3)
    dy = -0.25 * (ey_ - mz_ * x0 + mx_ * x2)
    dz = -0.25 * (ez_ + my_ * x0 - mx_ * x1 + gz_ * x3)
    s0, s1, s2 = s
    s_new = (
        s0 + (r00 * dx + r01 * dy + r02 * dz),
        s1 + (r10 * dx + r11 * dy + r12 * dz),
        s2 + (r20 * dx + r21 * dy + r22 * dz),
    )
    out_info = no_info
    if info:
        lx = _chol4(h00, h01, h02, h03, h11, h12, h13, h22, h23, h33)
        ya = _chol4_solve(lx, 0.0, mz_, -my_ + 0.0, gx_)
        yb = _chol4_solve(lx, -mz_, 0.0, mx_, 0.0)
        yc = _chol4_solve(lx, my_ + 0.0, -mx_, 0.0, gz_)
        q00 = 4.0 - (mz_ * ya[1] - my_ * ya[2] + gx_ * ya[3])
        q01 = -(mz_ * yb[1] - my_ * yb[2] + gx_ * yb[3])
        q02 = -(mz_ * yc[1] - my_ * yc[2] + gx_ * yc[3])
        q11 = 4.0 - (-mz_ * yb[0] + mx_ * yb[2])
        q12 = -(-mz_ * yc[0] + mx_ * yc[2])
        q22 = 4.0 - (my_ * yc[0] - mx_ * yc[1] + gz_ * yc[3])
        t00 = r00 * q00 + r01 * q01 + r02 * q02
        t01 = r00 * q01 + r01 * q11 + r02 * q12
        t02 = r00 * q02 + r01 * q12 + r02 * q22
        t10 = r10 * q00 + r11 * q01 + r12 * q02
        t11 = r10 * q01 + r11 * q11 + r12 * q12
        t12 = r10 * q02 + r11 * q12 + r12 * q22
        t20 = r20 * q00 + r21 * q01 + r22 * q02
        t21 = r20 * q01 + r21 * q11 + r22 * q12
        t22 = r20 * q02 + r21 * q12 + r22 * q22
        out_info = (
            t00 * r00 + t01 * r01 + t02 * r02,
            t00 * r10 + t01 * r11 + t02 * r12,
            t00 * r20 + t01 * r21 + t02 * r22,
            t10 * r10 + t11 * r11 + t12 * r12,
            t10 * r20 + t11 * r21 + t12 * r22,
            t20 * r20 + t21 * r21 + t22 * r22,
        )
    return _rot_exp(r, x0, x1, x2), er + x3, s_new, out_info


@jit
def _sq_misfit(a: A, px: T4, py: T4, pz: T4, r: T, mx: T4, mz: T4) -> float:
    """Sum over the sensors of ``|m_k - R^T p_k|^2`` (cm^2), model points ``(mx, my, mz)``."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    acc = 0.0
    for k in range(4):
        ex = mx[k] - (r00 * px[k] + r10 * py[k] + r20 * pz[k])
        ey = a[_MYS + k] - (r01 * px[k] + r11 * py[k] + r21 * pz[k])
        ez = mz[k] - (r02 * px[k] + r12 * py[k] + r22 * pz[k])
        v = ex * ex + ey * ey + ez * ez
        acc = v if k == 0 else acc + v
    return acc


@jit
def _resid(a: A, px: T4, py: T4, pz: T4, r: T, er: float) -> float:
    """RMS model-to-sensor distance (cm); ``p`` shoulder-relative (inverse._resid)."""
    mx, mz, _, _ = _model(a, er)
    return math.sqrt(_sq_misfit(a, px, py, pz, r, mx, mz) * 0.25)


@jit
def _triad(ax: float, ay: float, az: float, bx: float, by: float, bz: float) -> tuple[T3, T3, T3]:
    na = math.sqrt(ax * ax + ay * ay + az * az)
    e1 = (ax / na, ay / na, az / na)
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    nc = math.sqrt(cx * cx + cy * cy + cz * cz)
    e2 = (cx / nc, cy / nc, cz / nc)
    e3 = (
        e1[1] * e2[2] - e1[2] * e2[1],
        e1[2] * e2[0] - e1[0] * e2[2],
        e1[0] * e2[1] - e1[1] * e2[0],
    )
    return e1, e2, e3


@jit
def _start(a: A, px: T4, py: T4, pz: T4) -> tuple[T, float]:
    """Closed-form start from shoulder-relative ``p`` (inverse._start)."""
    d0 = px[1] * px[1] + py[1] * py[1] + pz[1] * pz[1]
    d1 = px[2] * px[2] + py[2] * py[2] + pz[2] * pz[2]
    d2 = px[3] * px[3] + py[3] * py[3] + pz[3] * pz[3]
    beta = ((d0 + d1 + d2) - a[_BETA0]) / (2.0 * a[_UPPER])
    v = beta / a[_RHO]
    if v < -1.0:
        v = -1.0
    elif v > 1.0:
        v = 1.0
    base = math.acos(v)
    ep1, ep2, ep3 = _triad(
        _s4(px[0], px[1], px[2], px[3]),
        _s4(py[0], py[1], py[2], py[3]),
        _s4(pz[0], pz[1], pz[2], pz[3]),
        px[0], py[0], pz[0],
    )  # fmt: skip
    nan = math.nan
    best_r = (nan, nan, nan, nan, nan, nan, nan, nan, nan)
    best_er = nan
    best_cost = math.nan
    for c in range(2):
        sign = 1.0 if c == 0 else -1.0
        er = sign * base - a[_PHI]
        mx, mz, _, _ = _model(a, er)
        em1, em2, em3 = _triad(
            _s4(mx[0], mx[1], mx[2], mx[3]), a[_MYSUM], _s4(mz[0], mz[1], mz[2], mz[3]),
            a[_O1], a[_O1 + 1], a[_O1 + 2],
        )  # fmt: skip
        rr = (
            ep1[0] * em1[0] + ep2[0] * em2[0] + ep3[0] * em3[0],
            ep1[0] * em1[1] + ep2[0] * em2[1] + ep3[0] * em3[1],
            ep1[0] * em1[2] + ep2[0] * em2[2] + ep3[0] * em3[2],
            ep1[1] * em1[0] + ep2[1] * em2[0] + ep3[1] * em3[0],
            ep1[1] * em1[1] + ep2[1] * em2[1] + ep3[1] * em3[1],
            ep1[1] * em1[2] + ep2[1] * em2[2] + ep3[1] * em3[2],
            ep1[2] * em1[0] + ep2[2] * em2[0] + ep3[2] * em3[0],
            ep1[2] * em1[1] + ep2[2] * em2[1] + ep3[2] * em3[1],
            ep1[2] * em1[2] + ep2[2] * em2[2] + ep3[2] * em3[2],
        )
        cost = _sq_misfit(a, px, py, pz, rr, mx, mz)
        if c == 0 or cost < best_cost:  # NaN never wins: the first candidate stays
            best_r, best_er, best_cost = rr, er, cost
    return best_r, best_er


@jit
def _solve_soa(a: A, px: T4, py: T4, pz: T4, iterations: int) -> tuple[T, float]:
    r, er = _start(a, px, py, pz)
    for _ in range(iterations):
        r, er, _, _ = _gn(a, px, py, pz, r, er, (0.0, 0.0, 0.0), False, False)
    return r, er


@jit
def _forearm_start(a: A, px: T4, py: T4, pz: T4) -> tuple[T, float, T3]:
    """A start that needs no shoulder centre (inverse._forearm_start); ``p`` body axes."""
    third = 1.0 / 3.0
    pc = (
        (px[1] + px[2] + px[3]) * third,
        (py[1] + py[2] + py[3]) * third,
        (pz[1] + pz[2] + pz[3]) * third,
    )
    oc = (a[_FC], a[_FC + 1], a[_FC + 2])
    h = np.empty((3, 3))
    for i in range(3):
        pi = px if i == 0 else (py if i == 1 else pz)
        for j in range(3):
            oj = _OX if j == 0 else (_OY if j == 1 else _OZ)
            d0 = (pi[1] - pc[i]) * (a[oj] - oc[j])
            d1 = (pi[2] - pc[i]) * (a[oj + 1] - oc[j])
            d2 = (pi[3] - pc[i]) * (a[oj + 2] - oc[j])
            h[i, j] = d0 + d1 + d2
    u, _, vt = np.linalg.svd(h)
    sg = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    w = 1.0 if sg == 0.0 else sg
    for i in range(3):
        u[i, 2] *= w
    rf = u @ vt
    f0, f1, f2 = rf[0, 0], rf[0, 1], rf[0, 2]
    f3, f4, f5 = rf[1, 0], rf[1, 1], rf[1, 2]
    f6, f7, f8 = rf[2, 0], rf[2, 1], rf[2, 2]
    ocx, ocy, ocz = oc
    ex = pc[0] - (f0 * ocx + f1 * ocy + f2 * ocz)
    ey = pc[1] - (f3 * ocx + f4 * ocy + f5 * ocz)
    ez = pc[2] - (f6 * ocx + f7 * ocy + f8 * ocz)
    qx, qy, qz = px[0] - ex, py[0] - ey, pz[0] - ez
    vx = f0 * qx + f3 * qy + f6 * qz
    vz = f2 * qx + f5 * qy + f8 * qz
    er = a[_PHIW] - math.atan2(vx, vz)
    c, s = math.cos(er), -math.sin(er)
    r = (
        f0 * c - f2 * s, f1, f0 * s + f2 * c,
        f3 * c - f5 * s, f4, f3 * s + f5 * c,
        f6 * c - f8 * s, f7, f6 * s + f8 * c,
    )  # fmt: skip
    up = a[_UPPER]
    return r, er, (ex - r[2] * up, ey - r[5] * up, ez - r[8] * up)


@jit
def _track(
    a: A, px: T4, py: T4, pz: T4, r: T, er: float, s: T3, iterations: int
) -> tuple[T, float, T3, T, float]:
    """The 7-parameter fit (inverse._track): pose, centre, its information, residual."""
    info: T = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for it in range(iterations):
        r, er, s, info = _gn(a, px, py, pz, r, er, s, True, it == iterations - 1)
    s0, s1, s2 = s
    res = _resid(
        a,
        (px[0] - s0, px[1] - s0, px[2] - s0, px[3] - s0),
        (py[0] - s1, py[1] - s1, py[2] - s1, py[3] - s1),
        (pz[0] - s2, pz[1] - s2, pz[2] - s2, pz[3] - s2),
        r,
        er,
    )
    return r, er, s, info, res


@jit
def _inv3(a00: float, a01: float, a02: float, a11: float, a12: float, a22: float) -> T:
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    return c00 / det, c01 / det, c02 / det, c11 / det, c12 / det, c22 / det


@jit
def _rel(px: T4, py: T4, pz: T4, s: T3) -> tuple[T4, T4, T4]:
    s0, s1, s2 = s
    return (
        (px[0] - s0, px[1] - s0, px[2] - s0, px[3] - s0),
        (py[0] - s1, py[1] - s1, py[2] - s1, py[3] - s1),
        (pz[0] - s2, pz[1] - s2, pz[2] - s2, pz[3] - s2),
    )


@jit
def _filter(st: A, x: T, z: T3, t: float, q: float, gate_cm: float, block: int) -> T3:
    """The shoulder filter for one frame (inverse.IKSolver._filter_one); ``st`` a solver's
    state (see STATE), updated in place. Returns the filtered centre."""
    sb0, sb1, sb2 = st[6], st[7], st[8]
    dx, dy, dz = z[0] - sb0, z[1] - sb1, z[2] - sb2
    u = math.sqrt(dx * dx + dy * dy + dz * dz) / gate_cm
    u2 = u * u
    g = 1.0 / (1.0 + u2 * u2)
    acc = np.empty(9)
    for k in range(9):
        acc[k] = st[10 + k] + x[k] * g
    if math.isnan(st[9]):
        st[9] = t
    dt = t - st[9]
    qdt = q * (dt if dt > 0.0 else 0.0)
    ia = _inv3(st[0] + qdt, st[1], st[2], st[3] + qdt, st[4], st[5] + qdt)
    pn = _inv3(
        ia[0] + acc[0], ia[1] + acc[1], ia[2] + acc[2],
        ia[3] + acc[3], ia[4] + acc[4], ia[5] + acc[5],
    )  # fmt: skip
    v0 = ia[0] * sb0 + ia[1] * sb1 + ia[2] * sb2 + acc[6]
    v1 = ia[1] * sb0 + ia[3] * sb1 + ia[4] * sb2 + acc[7]
    v2 = ia[2] * sb0 + ia[4] * sb1 + ia[5] * sb2 + acc[8]
    s = (
        pn[0] * v0 + pn[1] * v1 + pn[2] * v2,
        pn[1] * v0 + pn[3] * v1 + pn[4] * v2,
        pn[2] * v0 + pn[4] * v1 + pn[5] * v2,
    )
    st[STATE] += 1.0
    if int(st[STATE]) % block == 0:
        for k in range(6):
            st[k] = pn[k]
        st[6], st[7], st[8] = s
        st[9] = t
        for k in range(9):
            st[10 + k] = 0.0
    else:
        for k in range(9):
            st[10 + k] = acc[k]
    return s


@jit
def _wrap(a: float, low: float) -> float:
    return (a - low) % 360.0 + low


@jit
def solve(
    rows: A, q: A, tracked: A, state: A, seg: A, p_tr: A, tt: A, cfg: A,
    rm: A, er_out: A, ang: A, resid_out: A, sh_out: A, singular: A,
) -> None:  # fmt: skip
    """Solve the frames of ``m`` solvers: solver ``j`` owns frames ``seg[j]:seg[j+1]`` of
    ``p_tr`` ``(n, 4, 3)`` (transmitter frame, cm) at times ``tt`` ``(n,)`` s, with its row
    ``rows[j]`` (see ROW), random-walk rate ``q[j]`` (cm^2/s), ``tracked[j]`` (shoulder
    tracking on) and state ``state[j]`` ``(STATE + 1,)``, advanced in place. Writes the
    shoulder rotations ``rm`` ``(n, 9)`` and ``er`` (rad), the angles ``ang`` ``(n, 4)`` degrees
    (inverse.angles_from_rotation, except in a singular pose: ``singular[j]`` says that
    solver had one), the final residuals (cm) and the centres used ``sh`` ``(n, 3)``
    (transmitter frame, cm)."""
    init_it, track_it = int(cfg[0]), int(cfg[1])
    retry_measure, retry_it = cfg[2], int(cfg[3])
    gate_cm, block = cfg[4], int(cfg[5])
    final_it, retry_resid, fresh_it = int(cfg[6]), cfg[7], int(cfg[8])
    singular_cos = cfg[9]
    er_min, branch_tol, branch_it = cfg[10], cfg[11], int(cfg[12])
    zero3 = (0.0, 0.0, 0.0)
    for j in range(rows.shape[0]):
        a = rows[j]
        b = a[_BODY : _BODY + 9]
        s0 = (a[_S0], a[_S0 + 1], a[_S0 + 2])
        st = state[j]
        singular[j] = False
        for i in range(seg[j], seg[j + 1]):
            qp = p_tr[i]
            # body axes
            px = (
                b[0] * qp[0, 0] + b[1] * qp[0, 1] + b[2] * qp[0, 2],
                b[0] * qp[1, 0] + b[1] * qp[1, 1] + b[2] * qp[1, 2],
                b[0] * qp[2, 0] + b[1] * qp[2, 1] + b[2] * qp[2, 2],
                b[0] * qp[3, 0] + b[1] * qp[3, 1] + b[2] * qp[3, 2],
            )
            py = (
                b[3] * qp[0, 0] + b[4] * qp[0, 1] + b[5] * qp[0, 2],
                b[3] * qp[1, 0] + b[4] * qp[1, 1] + b[5] * qp[1, 2],
                b[3] * qp[2, 0] + b[4] * qp[2, 1] + b[5] * qp[2, 2],
                b[3] * qp[3, 0] + b[4] * qp[3, 1] + b[5] * qp[3, 2],
            )
            pz = (
                b[6] * qp[0, 0] + b[7] * qp[0, 1] + b[8] * qp[0, 2],
                b[6] * qp[1, 0] + b[7] * qp[1, 1] + b[8] * qp[1, 2],
                b[6] * qp[2, 0] + b[7] * qp[2, 1] + b[8] * qp[2, 2],
                b[6] * qp[3, 0] + b[7] * qp[3, 1] + b[8] * qp[3, 2],
            )
            if tracked[j]:
                # the shoulder measurement, from the calibrated centre (inverse._measure)
                rx, ry, rz = _rel(px, py, pz, s0)
                r, er = _start(a, rx, ry, rz)
                for _ in range(init_it):
                    r, er, _, _ = _gn(a, rx, ry, rz, r, er, zero3, False, False)
                r, er, sm, info, res_m = _track(a, px, py, pz, r, er, s0, track_it)
                if res_m > retry_measure:
                    r2, er2, s2 = _forearm_start(a, px, py, pz)
                    r2, er2, s2, info2, res2 = _track(a, px, py, pz, r2, er2, s2, retry_it)
                    if res2 < res_m:
                        r, er, sm, info, res_m = r2, er2, s2, info2, res2
                # its weight (inverse._weighted), then the filter
                qq = res_m / a[_GATE]
                w = 1.0 / (a[_NVAR] * (1.0 + qq * qq))
                l00, l01, l02 = info[0] * w, info[1] * w, info[2] * w
                l11, l12, l22 = info[3] * w, info[4] * w, info[5] * w
                zx, zy, zz = sm
                x = (
                    l00, l01, l02, l11, l12, l22,
                    l00 * zx + l01 * zy + l02 * zz,
                    l01 * zx + l11 * zy + l12 * zz,
                    l02 * zx + l12 * zy + l22 * zz,
                )  # fmt: skip
                sh = _filter(st, x, sm, tt[i], q[j], gate_cm, block)
                # the angles about the filtered centre
                rx, ry, rz = _rel(px, py, pz, sh)
                for _ in range(final_it):
                    r, er, _, _ = _gn(a, rx, ry, rz, r, er, zero3, False, False)
            else:
                st[STATE] += 1.0
                sh = s0
                rx, ry, rz = _rel(px, py, pz, sh)
                r, er = _solve_soa(a, rx, ry, rz, fresh_it)
            res = _resid(a, rx, ry, rz, r, er)
            if res > retry_resid:
                # a wrong minimum (or a glitch): start afresh, keep the better fit
                r2, er2 = _solve_soa(a, rx, ry, rz, fresh_it)
                res2 = _resid(a, rx, ry, rz, r2, er2)
                if res2 < res:
                    r, er, res = r2, er2, res2
            er_w = (er + math.pi) % (2.0 * math.pi) - math.pi
            if er_w < er_min:
                # the elbow bent backwards: the mirror pose (inverse._anatomical)
                r2 = (-r[0], -r[1], r[2], -r[3], -r[4], r[5], -r[6], -r[7], r[8])
                er2 = -er_w
                for _ in range(branch_it):
                    r2, er2, _, _ = _gn(a, rx, ry, rz, r2, er2, zero3, False, False)
                res2 = _resid(a, rx, ry, rz, r2, er2)
                if er2 > er_w and res2 < res + branch_tol:
                    r, er, res = r2, er2, res2
            for k in range(9):
                rm[i, k] = r[k]
            er_out[i] = er
            _, _, r02, r10, r11, r12, _, _, r22 = r
            cos_saa = math.hypot(r10, r11)
            ang[i, 0] = _wrap(math.degrees(math.atan2(r02, r22)), -90.0)
            ang[i, 1] = math.degrees(math.atan2(r12, cos_saa))
            ang[i, 2] = _wrap(math.degrees(math.atan2(r10, r11)), -180.0)
            ang[i, 3] = _wrap(math.degrees(er), -180.0)
            if cos_saa < singular_cos:
                singular[j] = True
            resid_out[i] = res
            # the centre back in the transmitter frame: B^T s (inverse._to_transmitter)
            sx, sy, sz = sh
            sh_out[i, 0] = b[0] * sx + b[3] * sy + b[6] * sz
            sh_out[i, 1] = b[1] * sx + b[4] * sy + b[7] * sz
            sh_out[i, 2] = b[2] * sx + b[5] * sy + b[8] * sz
