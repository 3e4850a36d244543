"""Inverse kinematics: the four sensor positions -> the four joint angles (degrees).

The convention is that of :mod:`streamprim.kinematics.model` (``docs/kinematics.md``). Per
frame the solver finds the shoulder rotation ``R_shoulder`` and the elbow angle ``er`` that
put the model's four sensors (the calibrated :class:`~streamprim.kinematics.Anthropometry`)
closest, in least squares, to the four measured ones, and optionally the shoulder centre as
well (drift). Positions alone are used; receiver orientation is not needed.

How one frame is solved (all steps vectorised over frames, fixed iteration counts, so a frame's
result never depends on which other frames share its batch):

1. **Closed-form start.** ``|sensor_k - shoulder|`` for a forearm sensor depends on ``er``
   only (the shoulder rotation drops out), which gives ``cos(er + phi)`` in closed form and
   two candidates ``±``. For each, the whole arm is a rigid body with known sensor positions,
   pivoting about the shoulder: its rotation is the Kabsch (SVD) fit of those four points.
   The candidate with the smaller residual wins.
2. **Gauss-Newton** on ``(rotation, er)`` (and the shoulder centre when tracked): the
   rotation is updated on SO(3) (``R <- R·exp([d]x)``), never through the Euler angles, so
   the solve has no singular pose at all. Humeral rotation stays observable with the elbow
   fully extended because all four sensors sit off the bone axis (their skin offsets).
3. **Angles from the rotation** in fixed windows (see :func:`angles_from_rotation`): the
   angles are then a pure function of the pose, continuous over every humanly reachable pose
   (arm hanging, reaching forward, straight up, behind the back), with no history needed.

Singular pose: ``|saa| = 90`` (upper arm straight out to the side, or straight across the
body), where the SFE and HR axes align and only ``sfe - hr`` (``saa = +90``) or ``sfe + hr``
(``saa = -90``) is defined. Within ``1e-6`` of it (``cos saa < 1e-6``) ``sfe`` is held at
the previous frame's value and ``hr`` takes the rest of the rotation. Near it (not in the
anatomical range ``saa <= 85``) sfe and hr turn fast; a path straight through it swaps to
the other side of the chart (sfe and hr jump by 180), as any three-angle chart must somewhere.

Import names from this module (``from streamprim.kinematics.inverse import IKSolver``): the
package re-exports the function :func:`inverse`, so the attribute
``streamprim.kinematics.inverse`` is that function, not this module.

Shoulder drift (paper section 5.2: the shoulder is the origin, so its slow sway must be
removed): with tracking on, each frame also gives a measurement of the shoulder centre
(the 7-parameter fit: rotation, er, centre), weighted by how well that frame determines it;
a scalar Kalman filter (random-walk model, ``drift_cm_per_sqrt_s``) smooths these causally,
and the angles are re-solved about the filtered centre.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from streamprim.errors import KinematicsError
from streamprim.kinematics.model import Anthropometry, forward

if TYPE_CHECKING:
    from streamprim.kinematics.calibration import Calibration

FloatArray = NDArray[np.float64]

SINGULAR_COS_SAA = 1e-6
"""``cos(saa)`` below which the pose counts as singular (sfe held, hr takes the rest)."""

INIT_ITERATIONS = 2
"""Gauss-Newton iterations from the closed-form start (angles, shoulder fixed) before the
shoulder is freed: straight from the start the 7-parameter fit can slide into a wrong
minimum (measured on the corpus: a few frames with cm residuals); one is enough there."""

RETRY_RESIDUAL_CM = 1.0
"""A frame whose final fit is worse than this (RMS, cm) is solved again from a fresh
closed-form start about the filtered shoulder, and the better fit is kept."""

TRACK_ITERATIONS = 3
"""Gauss-Newton iterations of the 7-parameter fit that measures the shoulder centre."""

FINAL_ITERATIONS = 2
"""Gauss-Newton iterations about the filtered shoulder centre (warm-started)."""

BLOCK_FRAMES = 64
"""Frames of one block: each frame's solve starts from the shoulder estimate at the end of
the previous block (blocks counted from the first frame, whatever the chunking)."""


# --------------------------------------------------------------------------------------------
# small vectorised helpers


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Cross product over the last axis (explicit: exact and fast for length-3 vectors)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.float64)
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _skew(v: FloatArray) -> FloatArray:
    """``(..., 3)`` -> ``(..., 3, 3)`` cross-product matrices ``[v]x``."""
    out = np.zeros((*v.shape[:-1], 3, 3), dtype=np.float64)
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def _expmap(w: FloatArray) -> FloatArray:
    """Rotation vectors ``(n, 3)`` (rad) -> rotation matrices ``(n, 3, 3)`` (Rodrigues).

    ``R = I + a [w]x + b [w]x^2`` with ``[w]x^2 = w w^T - |w|^2 I``.
    """
    th2 = np.einsum("ni,ni->n", w, w)
    th = np.sqrt(th2)
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    # series below 1e-6 rad: exact to rounding there
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / (ths * ths))
    out = b[:, None, None] * (w[:, :, None] * w[:, None, :])
    aw = a[:, None] * w
    out[:, 0, 1] -= aw[:, 2]
    out[:, 0, 2] += aw[:, 1]
    out[:, 1, 0] += aw[:, 2]
    out[:, 1, 2] -= aw[:, 0]
    out[:, 2, 0] -= aw[:, 1]
    out[:, 2, 1] += aw[:, 0]
    d = 1.0 - b * th2
    out[:, 0, 0] += d
    out[:, 1, 1] += d
    out[:, 2, 2] += d
    return np.asarray(out, dtype=np.float64)


def _rt_apply(r: FloatArray, p: FloatArray) -> FloatArray:
    """``R^T p`` for ``r`` ``(n, 3, 3)`` and points ``p`` ``(n, k, 3)`` -> ``(n, k, 3)``."""
    return (
        p[:, :, 0:1] * r[:, None, 0, :]
        + p[:, :, 1:2] * r[:, None, 1, :]
        + p[:, :, 2:3] * r[:, None, 2, :]
    )


def _r_apply(r: FloatArray, p: FloatArray) -> FloatArray:
    """``R p`` for ``r`` ``(n, 3, 3)`` and points ``p`` ``(n, k, 3)`` -> ``(n, k, 3)``."""
    return (
        p[:, :, 0:1] * r[:, None, :, 0]
        + p[:, :, 1:2] * r[:, None, :, 1]
        + p[:, :, 2:3] * r[:, None, :, 2]
    )


# --------------------------------------------------------------------------------------------
# the arm as the solver sees it


@dataclass(frozen=True)
class ArmGeometry:
    """The calibrated arm as the solver uses it (cm).

    ``o1`` ``(3,)`` sensor 1 in the upper-arm frame; ``upper`` the upper-arm length;
    ``fore`` ``(3, 3)`` sensors 2, 3, 4 in the forearm frame (origin at the elbow).
    """

    o1: FloatArray
    upper: float
    fore: FloatArray

    @classmethod
    def from_anthropometry(cls, anth: Anthropometry) -> ArmGeometry:
        offs = anth.offsets_array()
        return cls(o1=offs[0].copy(), upper=float(anth.upper_arm_cm), fore=offs[1:].copy())

    def model_points(self, er: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Sensors in the upper-arm frame for elbow angles ``er`` ``(n,)`` (rad).

        Returns ``m`` ``(n, 4, 3)`` (cm) and ``g = dm/d(er)`` ``(n, 4, 3)`` (cm/rad).
        """
        n = er.shape[0]
        c = np.cos(er)[:, None]
        s = np.sin(er)[:, None]
        ox, oy, oz = self.fore[:, 0][None, :], self.fore[:, 1][None, :], self.fore[:, 2][None, :]
        m = np.empty((n, 4, 3), dtype=np.float64)
        g = np.zeros((n, 4, 3), dtype=np.float64)
        m[:, 0, :] = self.o1
        # Ry(er) o = (c ox + s oz, oy, -s ox + c oz), then shifted down the upper arm
        m[:, 1:, 0] = c * ox + s * oz
        m[:, 1:, 1] = oy
        m[:, 1:, 2] = self.upper + (c * oz - s * ox)
        g[:, 1:, 0] = c * oz - s * ox
        g[:, 1:, 2] = -(c * ox + s * oz)
        return m, g


def kabsch_pivot(m: FloatArray, p: FloatArray) -> FloatArray:
    """Rotations ``(n, 3, 3)`` minimising ``sum_k |R m_k - p_k|^2`` about a fixed pivot.

    ``m``, ``p``: ``(n, k, 3)`` model and measured points relative to the pivot.
    """
    h = np.einsum("nki,nkj->nij", p, m)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    d = np.where(d == 0.0, 1.0, d)
    u = u.copy()
    u[:, :, 2] *= d[:, None]
    return np.asarray(u @ vt, dtype=np.float64)


def _initial_pose(p: FloatArray, geom: ArmGeometry) -> tuple[FloatArray, FloatArray]:
    """Closed-form start: ``p`` ``(n, 4, 3)`` sensors relative to the shoulder (body axes).

    Returns ``(R (n, 3, 3), er (n,) rad)``.
    """
    n = p.shape[0]
    ox, oz = geom.fore[:, 0], geom.fore[:, 2]
    lu = geom.upper
    # |p_k|^2 = lu^2 + |o_k|^2 + 2 lu (oz cos er - ox sin er): sum over the forearm sensors
    d2 = np.sum(p[:, 1:, :] ** 2, axis=-1)
    beta = np.sum(d2 - lu * lu - np.sum(geom.fore**2, axis=1)[None, :], axis=1) / (2.0 * lu)
    a_c, a_s = float(np.sum(oz)), float(np.sum(ox))
    rho = math.hypot(a_c, a_s)
    phi = math.atan2(a_s, a_c)
    base = np.arccos(np.clip(beta / rho, -1.0, 1.0))
    best_r = np.empty((n, 3, 3))
    best_er = np.empty(n)
    best_cost = np.full(n, np.inf)
    for sign in (1.0, -1.0):
        er = sign * base - phi
        m, _ = geom.model_points(er)
        r = kabsch_pivot(m, p)
        cost = np.sum((_r_apply(r, m) - p) ** 2, axis=(1, 2))
        better = cost < best_cost
        best_cost = np.where(better, cost, best_cost)
        best_er = np.where(better, er, best_er)
        best_r = np.where(better[:, None, None], r, best_r)
    return best_r, best_er


def _normal_equations(
    m: FloatArray, g: FloatArray, e: FloatArray, tracked: bool
) -> tuple[FloatArray, FloatArray]:
    """Gauss-Newton normal equations ``H (n, k, k)``, ``J^T e (n, k)`` for residuals
    ``e = m - R^T p`` (upper-arm frame) with the right perturbation ``R <- R exp([d]x)``:
    ``J_i = [-[m_i]x, dm_i/d(er)]`` (``k = 4``), plus ``I`` for a shoulder increment given in
    the upper-arm frame (``k = 7``)."""
    n = m.shape[0]
    k = 7 if tracked else 4
    jac = np.zeros((n, 4, 3, k))
    jac[:, :, 0, 1] = m[:, :, 2]
    jac[:, :, 0, 2] = -m[:, :, 1]
    jac[:, :, 1, 0] = -m[:, :, 2]
    jac[:, :, 1, 2] = m[:, :, 0]
    jac[:, :, 2, 0] = m[:, :, 1]
    jac[:, :, 2, 1] = -m[:, :, 0]
    jac[:, :, :, 3] = g
    if tracked:
        jac[:, :, 0, 4] = 1.0
        jac[:, :, 1, 5] = 1.0
        jac[:, :, 2, 6] = 1.0
    j2 = jac.reshape(n, 12, k)
    h = np.einsum("nki,nkj->nij", j2, j2)
    b = np.einsum("nki,nk->ni", j2, e.reshape(n, 12))
    return h, b


def _gn_step_fixed(
    p: FloatArray, r: FloatArray, er: FloatArray, geom: ArmGeometry
) -> tuple[FloatArray, FloatArray]:
    """One Gauss-Newton step on (rotation, er) with the shoulder fixed at the origin."""
    m, g = geom.model_points(er)
    h, b = _normal_equations(m, g, m - _rt_apply(r, p), tracked=False)
    x = np.asarray(np.linalg.solve(h, -b[:, :, None])[:, :, 0], dtype=np.float64)
    return r @ _expmap(x[:, :3]), er + x[:, 3]


def _gn_step_tracked(
    p: FloatArray,
    s: FloatArray,
    r: FloatArray,
    er: FloatArray,
    geom: ArmGeometry,
    info: bool = False,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray | None]:
    """One Gauss-Newton step on (rotation, er, shoulder centre ``s`` (n, 3)).

    ``p`` are the sensors in body axes (not shoulder-relative). Returns the updated
    ``(s, R, er)`` and, with ``info``, the shoulder's information (Schur complement of the
    normal equations, per unit noise variance, ``(n, 3, 3)`` body axes) at the
    linearisation point.
    """
    m, g = geom.model_points(er)
    h, b = _normal_equations(m, g, m - _rt_apply(r, p - s[:, None, :]), tracked=True)
    x = np.asarray(np.linalg.solve(h, -b[:, :, None])[:, :, 0], dtype=np.float64)
    out_info: FloatArray | None = None
    if info:
        # H_ss - H_sx H_xx^-1 H_xs, then back to body axes: R H R^T
        hxs = h[:, :4, 4:]
        schur = h[:, 4:, 4:] - np.einsum("nji,njk->nik", hxs, np.linalg.solve(h[:, :4, :4], hxs))
        out_info = np.asarray(r @ schur @ np.swapaxes(r, 1, 2), dtype=np.float64)
    ds = _r_apply(r, x[:, None, 4:])[:, 0, :]
    return s + ds, r @ _expmap(x[:, :3]), er + x[:, 3], out_info


def fit_residual_cm(p: FloatArray, r: FloatArray, er: FloatArray, geom: ArmGeometry) -> FloatArray:
    """RMS distance (cm) between model and measured sensors, per frame ``(n,)``.

    ``p``: sensors relative to the shoulder, body axes, ``(n, 4, 3)``.
    """
    m, _ = geom.model_points(er)
    return np.asarray(np.sqrt(np.mean(np.sum((_r_apply(r, m) - p) ** 2, axis=-1), axis=1)))


def solve_fixed(
    p: FloatArray,
    geom: ArmGeometry,
    iterations: int = INIT_ITERATIONS,
) -> tuple[FloatArray, FloatArray]:
    """Pose of every frame about a known shoulder: ``p`` ``(n, 4, 3)`` shoulder-relative.

    Returns ``(R_shoulder (n, 3, 3), er (n,) rad)``.
    """
    r, er = _initial_pose(p, geom)
    for _ in range(iterations):
        r, er = _gn_step_fixed(p, r, er, geom)
    return r, er


# --------------------------------------------------------------------------------------------
# angles from the rotation


def _wrap(a: FloatArray, low: float) -> FloatArray:
    """Wrap degrees into ``[low, low + 360)``."""
    return np.asarray((a - low) % 360.0 + low)


def angles_from_rotation(
    r: FloatArray, er_rad: FloatArray, previous_sfe: float | None = None
) -> tuple[FloatArray, float | None]:
    """Joint angles ``(n, 4)`` degrees from shoulder rotations ``(n, 3, 3)`` and ``er`` (rad).

    ``R = Ry(sfe)·Rx(-saa)·Rz(hr)``: ``R[:,2] = (sin sfe cos saa, sin saa, cos sfe cos saa)``
    and the second row is ``(cos saa sin hr, cos saa cos hr, sin saa)``. Windows:
    sfe in ``[-90, 270)`` (the cut is the arm pointing straight backward, beyond any
    shoulder's extension), saa in ``[-90, 90]``, hr in ``[-180, 180)``, er in ``[-180, 180)``.
    In a singular pose (``cos saa < 1e-6``) ``sfe`` is held at the previous frame's value
    (``previous_sfe``, 0 for the very first frame) and ``hr`` takes the rest. Returns the
    angles and the last frame's sfe (state for the next call).
    """
    n = r.shape[0]
    out = np.empty((n, 4))
    cos_saa = np.hypot(r[:, 1, 0], r[:, 1, 1])
    out[:, 0] = _wrap(np.degrees(np.arctan2(r[:, 0, 2], r[:, 2, 2])), -90.0)
    out[:, 1] = np.degrees(np.arctan2(r[:, 1, 2], cos_saa))
    out[:, 2] = _wrap(np.degrees(np.arctan2(r[:, 1, 0], r[:, 1, 1])), -180.0)
    out[:, 3] = _wrap(np.degrees(er_rad), -180.0)
    singular = np.flatnonzero(cos_saa < SINGULAR_COS_SAA)
    last = previous_sfe
    prev_i = -1
    for i in singular:
        if i - 1 != prev_i and i > 0:
            last = float(out[i - 1, 0])
        sfe = 0.0 if last is None else last
        saa = math.copysign(90.0, float(r[i, 1, 2]))
        # Rz(hr) = (Ry(sfe) Rx(-saa))^T R
        head = _rot_y(sfe) @ _rot_x(-saa)
        rz_ = head.T @ r[i]
        out[i, 0] = sfe
        out[i, 1] = saa
        out[i, 2] = float(_wrap(np.array(math.degrees(math.atan2(rz_[1, 0], rz_[0, 0]))), -180.0))
        last = sfe
        prev_i = int(i)
    new_last = float(out[-1, 0]) if n else previous_sfe
    return out, new_last


def _rot_y(deg: float) -> FloatArray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_x(deg: float) -> FloatArray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


# --------------------------------------------------------------------------------------------
# the solver's own algebra: every quantity one array per component, (n, 1) per frame or
# (n, 4) per frame and sensor, written out with elementwise operations. Every frame's result
# depends on that frame alone (no reduction runs across frames), so it is the same whatever
# the batch, and a batch of one costs few operations.

_Rot = tuple[
    FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray,
    FloatArray, FloatArray, FloatArray,
]  # fmt: skip
"""A rotation per frame as its nine entries ``(r00, r01, ..., r22)``, each ``(n, 1)``."""

_Vec = tuple[FloatArray, FloatArray, FloatArray]
"""Points per frame and sensor as ``(x, y, z)``, each ``(n, 4)`` (cm), or per frame ``(n, 1)``."""


def _s4(a: FloatArray) -> FloatArray:
    """Sum over the four sensors: ``(n, 4)`` -> ``(n, 1)``, in a fixed order."""
    return a[:, 0:1] + a[:, 1:2] + a[:, 2:3] + a[:, 3:4]


class _Arm:
    """:class:`ArmGeometry` laid out for the component algebra."""

    def __init__(self, geom: ArmGeometry) -> None:
        self.upper = float(geom.upper)
        self.o1 = [float(v) for v in geom.o1]
        self.ox = geom.fore[:, 0].copy()
        self.oy = geom.fore[:, 1].copy()
        self.oz = geom.fore[:, 2].copy()
        self.my = np.array([self.o1[1], *self.oy.tolist()])  # (4,) y does not depend on er
        self.my_l: list[float] = self.my.tolist()
        self.my_sum = float(np.sum(self.my))
        self.xz = list(zip(self.ox.tolist(), self.oz.tolist(), strict=True))
        # the closed-form start (see _initial_pose)
        self.beta0 = float(np.sum(self.upper**2 + np.sum(geom.fore**2, axis=1)))
        a_c, a_s = float(np.sum(self.oz)), float(np.sum(self.ox))
        self.rho = math.hypot(a_c, a_s)
        self.phi = math.atan2(a_s, a_c)

    def model(self, er: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Sensors in the upper-arm frame for ``er`` ``(n, 1)`` rad: ``mx``, ``mz`` ``(n, 4)``
        and ``dm/d(er)`` ``gx``, ``gz`` ``(n, 4)`` (``my`` is :attr:`my`, ``gy`` is 0)."""
        n = er.shape[0]
        c = np.cos(er)
        s = np.sin(er)
        t1 = c * self.ox + s * self.oz  # (n, 3)
        t2 = c * self.oz - s * self.ox
        mx = np.empty((n, 4))
        mz = np.empty((n, 4))
        gx = np.zeros((n, 4))
        gz = np.zeros((n, 4))
        mx[:, 0] = self.o1[0]
        mz[:, 0] = self.o1[2]
        mx[:, 1:] = t1
        mz[:, 1:] = t2 + self.upper
        gx[:, 1:] = t2
        gz[:, 1:] = -t1
        return mx, mz, gx, gz


def _rt_p(r: _Rot, p: _Vec) -> _Vec:
    """``R^T p`` per frame and sensor."""
    px, py, pz = p
    return (
        r[0] * px + r[3] * py + r[6] * pz,
        r[1] * px + r[4] * py + r[7] * pz,
        r[2] * px + r[5] * py + r[8] * pz,
    )


def _chol4(
    a00: FloatArray, a01: FloatArray, a02: FloatArray, a03: FloatArray,
    a11: FloatArray, a12: FloatArray, a13: FloatArray,
    a22: FloatArray, a23: FloatArray, a33: FloatArray,
) -> tuple[FloatArray, ...]:  # fmt: skip
    """Cholesky factor of symmetric positive definite 4x4 matrices (entries ``(n, 1)``):
    ``(l00, l10, l20, l30, l11, l21, l31, l22, l32, l33)``."""
    tiny = 1e-300  # J^T J is positive definite here; the floor only keeps NaN out
    l00 = np.sqrt(np.maximum(a00, tiny))
    l10 = a01 / l00
    l20 = a02 / l00
    l30 = a03 / l00
    l11 = np.sqrt(np.maximum(a11 - l10 * l10, tiny))
    l21 = (a12 - l20 * l10) / l11
    l31 = (a13 - l30 * l10) / l11
    l22 = np.sqrt(np.maximum(a22 - l20 * l20 - l21 * l21, tiny))
    l32 = (a23 - l30 * l20 - l31 * l21) / l22
    l33 = np.sqrt(np.maximum(a33 - l30 * l30 - l31 * l31 - l32 * l32, tiny))
    return l00, l10, l20, l30, l11, l21, l31, l22, l32, l33


def _chol4_solve(
    lf: tuple[FloatArray, ...], b0: FloatArray, b1: FloatArray, b2: FloatArray, b3: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Solve ``L L^T x = b`` with the factor of :func:`_chol4`."""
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


def _rot_exp(r: _Rot, wx: FloatArray, wy: FloatArray, wz: FloatArray) -> _Rot:
    """``R exp([w]x)`` (Rodrigues, series below 1e-6 rad), ``w`` ``(n, 1)`` rad."""
    th2 = wx * wx + wy * wy + wz * wz
    th = np.sqrt(th2)
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / (ths * ths))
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


def _gn(
    arm: _Arm, p: _Vec, r: _Rot, er: FloatArray, s: _Vec | None, info: bool = False
) -> tuple[_Rot, FloatArray, _Vec | None, tuple[FloatArray, ...] | None]:
    """One Gauss-Newton step, residuals ``e = m - R^T (p - s)`` (upper-arm frame), the right
    perturbation ``R <- R exp([d]x)``, Jacobian ``[-[m]x, dm/d(er)]`` and, with the shoulder
    free (``s`` given), ``I`` for its increment in the upper-arm frame.

    ``p``: sensors ``(n, 4)`` per component, relative to the shoulder when ``s`` is None,
    else in body axes. Returns the new ``(R, er, s)`` and, with ``info``, the shoulder's
    information at the linearisation point (Schur complement of the normal equations, per
    unit noise variance, body axes) as ``(i00, i01, i02, i11, i12, i22)``.
    """
    mx, mz, gx, gz = arm.model(er)
    my = arm.my
    q = _rt_p(r, p) if s is None else _rt_p(r, (p[0] - s[0], p[1] - s[1], p[2] - s[2]))
    ex, ey, ez = mx - q[0], my - q[1], mz - q[2]
    # H = sum_i J_i^T J_i: the rotation block is sum(|m|^2 I - m m^T)
    mxx, myy, mzz = mx * mx, my * my, mz * mz
    h00 = _s4(myy + mzz)
    h11 = _s4(mxx + mzz)
    h22 = _s4(mxx + myy)
    h01 = -_s4(mx * my)
    h02 = -_s4(mx * mz)
    h12 = -_s4(my * mz)
    h03 = _s4(my * gz)
    h13 = _s4(mz * gx - mx * gz)
    h23 = -_s4(my * gx)
    h33 = _s4(gx * gx + gz * gz)
    b0 = _s4(my * ez - mz * ey)
    b1 = _s4(mz * ex - mx * ez)
    b2 = _s4(mx * ey - my * ex)
    b3 = _s4(gx * ex + gz * ez)
    out_info: tuple[FloatArray, ...] | None = None
    if s is None:
        lf = _chol4(h00, h01, h02, h03, h11, h12, h13, h22, h23, h33)
        x0, x1, x2, x3 = _chol4_solve(lf, -b0, -b1, -b2, -b3)
        s_new = None
    else:
        # the shoulder block is 4 I: eliminate it (rows of H_xs: [M]x and (Gx, 0, Gz))
        mx_, my_, mz_ = _s4(mx), arm.my_sum, _s4(mz)
        gx_, gz_ = _s4(gx), _s4(gz)
        ex_, ey_, ez_ = _s4(ex), _s4(ey), _s4(ez)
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
        # shoulder increment (upper-arm frame): -(E + H_sx x) / 4
        dx = -0.25 * (ex_ + mz_ * x1 - my_ * x2 + gx_ * x3)
        dy = -0.25 * (ey_ - mz_ * x0 + mx_ * x2)
        dz = -0.25 * (ez_ + my_ * x0 - mx_ * x1 + gz_ * x3)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
        s_new = (
            s[0] + (r00 * dx + r01 * dy + r02 * dz),
            s[1] + (r10 * dx + r11 * dy + r12 * dz),
            s[2] + (r20 * dx + r21 * dy + r22 * dz),
        )
        if info:
            # 4 I - H_sx H_xx^-1 H_xs, with H_xx the rotation/er block alone
            lx = _chol4(h00, h01, h02, h03, h11, h12, h13, h22, h23, h33)
            zero = np.zeros_like(mx_)
            ya = _chol4_solve(lx, zero, mz_, -my_ + zero, gx_)  # column x of H_xs
            yb = _chol4_solve(lx, -mz_, zero, mx_, zero)  # column y
            yc = _chol4_solve(lx, my_ + zero, -mx_, zero, gz_)  # column z
            s00 = 4.0 - (mz_ * ya[1] - my_ * ya[2] + gx_ * ya[3])
            s01 = -(mz_ * yb[1] - my_ * yb[2] + gx_ * yb[3])
            s02 = -(mz_ * yc[1] - my_ * yc[2] + gx_ * yc[3])
            s11 = 4.0 - (-mz_ * yb[0] + mx_ * yb[2])
            s12 = -(-mz_ * yc[0] + mx_ * yc[2])
            s22 = 4.0 - (my_ * yc[0] - mx_ * yc[1] + gz_ * yc[3])
            # body axes: R S R^T
            t00 = r00 * s00 + r01 * s01 + r02 * s02
            t01 = r00 * s01 + r01 * s11 + r02 * s12
            t02 = r00 * s02 + r01 * s12 + r02 * s22
            t10 = r10 * s00 + r11 * s01 + r12 * s02
            t11 = r10 * s01 + r11 * s11 + r12 * s12
            t12 = r10 * s02 + r11 * s12 + r12 * s22
            t20 = r20 * s00 + r21 * s01 + r22 * s02
            t21 = r20 * s01 + r21 * s11 + r22 * s12
            t22 = r20 * s02 + r21 * s12 + r22 * s22
            out_info = (
                t00 * r00 + t01 * r01 + t02 * r02,
                t00 * r10 + t01 * r11 + t02 * r12,
                t00 * r20 + t01 * r21 + t02 * r22,
                t10 * r10 + t11 * r11 + t12 * r12,
                t10 * r20 + t11 * r21 + t12 * r22,
                t20 * r20 + t21 * r21 + t22 * r22,
            )
    return _rot_exp(r, x0, x1, x2), er + x3, s_new, out_info


def _resid(arm: _Arm, p: _Vec, r: _Rot, er: FloatArray) -> FloatArray:
    """RMS model-to-sensor distance (cm) ``(n, 1)``; ``p`` shoulder-relative."""
    mx, mz, _, _ = arm.model(er)
    q = _rt_p(r, p)
    ex, ey, ez = mx - q[0], arm.my - q[1], mz - q[2]
    return np.asarray(np.sqrt(_s4(ex * ex + ey * ey + ez * ez) * 0.25))


def _start(arm: _Arm, geom: ArmGeometry, p: _Vec) -> tuple[_Rot, FloatArray]:
    """Closed-form start (see :func:`_initial_pose`) from shoulder-relative sensors."""
    px, py, pz = p
    n = px.shape[0]
    d2 = px[:, 1:] ** 2 + py[:, 1:] ** 2 + pz[:, 1:] ** 2
    beta = ((d2[:, 0:1] + d2[:, 1:2] + d2[:, 2:3]) - arm.beta0) / (2.0 * arm.upper)
    base = np.arccos(np.clip(beta / arm.rho, -1.0, 1.0))
    best_r = np.empty((n, 3, 3))
    best_er = np.empty((n, 1))
    best_cost = np.full((n, 1), np.inf)
    my = arm.my
    for sign in (1.0, -1.0):
        er = sign * base - arm.phi
        mx, mz, _, _ = arm.model(er)
        h = np.empty((n, 3, 3))
        for i, pi in enumerate(p):
            h[:, i, 0] = _s4(pi * mx)[:, 0]
            h[:, i, 1] = _s4(pi * my)[:, 0]
            h[:, i, 2] = _s4(pi * mz)[:, 0]
        u, _, vt = np.linalg.svd(h)
        d = np.sign(np.linalg.det(u) * np.linalg.det(vt))
        d = np.where(d == 0.0, 1.0, d)
        u[:, :, 2] *= d[:, None]
        rm = u @ vt
        rr = tuple(rm[:, i, j : j + 1] for i in range(3) for j in range(3))
        q = _rt_p(rr, p)
        cost = _s4((mx - q[0]) ** 2 + (my - q[1]) ** 2 + (mz - q[2]) ** 2)
        better = cost < best_cost
        best_cost = np.where(better, cost, best_cost)
        best_er = np.where(better, er, best_er)
        best_r = np.where(better[:, :, None], rm, best_r)
    del geom
    return tuple(best_r[:, i, j : j + 1].copy() for i in range(3) for j in range(3)), best_er  # type: ignore[return-value]


def _solve_soa(arm: _Arm, geom: ArmGeometry, p: _Vec, iterations: int) -> tuple[_Rot, FloatArray]:
    """:func:`solve_fixed` in the component algebra: shoulder-relative ``p``."""
    r, er = _start(arm, geom, p)
    for _ in range(iterations):
        r, er, _, _ = _gn(arm, p, r, er, None)
    return r, er


# --------------------------------------------------------------------------------------------
# one frame (the live case): the same operations as the component algebra above, in the
# same order, on Python floats (IEEE double like numpy's elementwise loops; math.sin,
# math.cos and math.sqrt give numpy's values), so the result is bit for bit the same


def _model1(arm: _Arm, er: float) -> tuple[list[float], list[float], list[float], list[float]]:
    c = math.cos(er)
    s = math.sin(er)
    mx = [arm.o1[0]]
    mz = [arm.o1[2]]
    gx = [0.0]
    gz = [0.0]
    for ox, oz in arm.xz:
        t1 = c * ox + s * oz
        t2 = c * oz - s * ox
        mx.append(t1)
        mz.append(t2 + arm.upper)
        gx.append(t2)
        gz.append(-t1)
    return mx, mz, gx, gz


def _chol4_1(
    a00: float, a01: float, a02: float, a03: float, a11: float,
    a12: float, a13: float, a22: float, a23: float, a33: float,
) -> tuple[float, ...]:  # fmt: skip
    tiny = 1e-300
    l00 = math.sqrt(max(a00, tiny))
    l10 = a01 / l00
    l20 = a02 / l00
    l30 = a03 / l00
    l11 = math.sqrt(max(a11 - l10 * l10, tiny))
    l21 = (a12 - l20 * l10) / l11
    l31 = (a13 - l30 * l10) / l11
    l22 = math.sqrt(max(a22 - l20 * l20 - l21 * l21, tiny))
    l32 = (a23 - l30 * l20 - l31 * l21) / l22
    l33 = math.sqrt(max(a33 - l30 * l30 - l31 * l31 - l32 * l32, tiny))
    return l00, l10, l20, l30, l11, l21, l31, l22, l32, l33


def _chol4_solve1(
    lf: tuple[float, ...], b0: float, b1: float, b2: float, b3: float
) -> tuple[float, float, float, float]:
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


def _rot_exp1(r: tuple[float, ...], wx: float, wy: float, wz: float) -> tuple[float, ...]:
    th2 = wx * wx + wy * wy + wz * wz
    th = math.sqrt(th2)
    if th < 1e-6:
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
    else:
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / (th * th)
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


def _s4_1(v: list[float]) -> float:
    return v[0] + v[1] + v[2] + v[3]


def _gn1(
    arm: _Arm,
    p: tuple[list[float], list[float], list[float]],
    r: tuple[float, ...],
    er: float,
    s: tuple[float, float, float] | None,
    info: bool = False,
) -> tuple[tuple[float, ...], float, tuple[float, float, float] | None, tuple[float, ...] | None]:
    """:func:`_gn` for one frame (written out per sensor: sums in the order of :func:`_s4`)."""
    mx, mz, gx, gz = _model1(arm, er)
    mx0, mx1, mx2, mx3 = mx
    mz0, mz1, mz2, mz3 = mz
    gx0, gx1, gx2, gx3 = gx
    gz0, gz1, gz2, gz3 = gz
    my0, my1, my2, my3 = arm.my_l
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    px, py, pz = p
    if s is not None:
        s0, s1, s2 = s
        px = [v - s0 for v in px]
        py = [v - s1 for v in py]
        pz = [v - s2 for v in pz]
    px0, px1, px2, px3 = px
    py0, py1, py2, py3 = py
    pz0, pz1, pz2, pz3 = pz
    ex0 = mx0 - (r00 * px0 + r10 * py0 + r20 * pz0)
    ey0 = my0 - (r01 * px0 + r11 * py0 + r21 * pz0)
    ez0 = mz0 - (r02 * px0 + r12 * py0 + r22 * pz0)
    mxx0, myy0, mzz0 = mx0 * mx0, my0 * my0, mz0 * mz0
    ex1 = mx1 - (r00 * px1 + r10 * py1 + r20 * pz1)
    ey1 = my1 - (r01 * px1 + r11 * py1 + r21 * pz1)
    ez1 = mz1 - (r02 * px1 + r12 * py1 + r22 * pz1)
    mxx1, myy1, mzz1 = mx1 * mx1, my1 * my1, mz1 * mz1
    ex2 = mx2 - (r00 * px2 + r10 * py2 + r20 * pz2)
    ey2 = my2 - (r01 * px2 + r11 * py2 + r21 * pz2)
    ez2 = mz2 - (r02 * px2 + r12 * py2 + r22 * pz2)
    mxx2, myy2, mzz2 = mx2 * mx2, my2 * my2, mz2 * mz2
    ex3 = mx3 - (r00 * px3 + r10 * py3 + r20 * pz3)
    ey3 = my3 - (r01 * px3 + r11 * py3 + r21 * pz3)
    ez3 = mz3 - (r02 * px3 + r12 * py3 + r22 * pz3)
    mxx3, myy3, mzz3 = mx3 * mx3, my3 * my3, mz3 * mz3
    h00 = (myy0 + mzz0) + (myy1 + mzz1) + (myy2 + mzz2) + (myy3 + mzz3)
    h11 = (mxx0 + mzz0) + (mxx1 + mzz1) + (mxx2 + mzz2) + (mxx3 + mzz3)
    h22 = (mxx0 + myy0) + (mxx1 + myy1) + (mxx2 + myy2) + (mxx3 + myy3)
    h01 = -((mx0 * my0) + (mx1 * my1) + (mx2 * my2) + (mx3 * my3))
    h02 = -((mx0 * mz0) + (mx1 * mz1) + (mx2 * mz2) + (mx3 * mz3))
    h12 = -((my0 * mz0) + (my1 * mz1) + (my2 * mz2) + (my3 * mz3))
    h03 = (my0 * gz0) + (my1 * gz1) + (my2 * gz2) + (my3 * gz3)
    h13 = (
        (mz0 * gx0 - mx0 * gz0)
        + (mz1 * gx1 - mx1 * gz1)
        + (mz2 * gx2 - mx2 * gz2)
        + (mz3 * gx3 - mx3 * gz3)
    )
    h23 = -((my0 * gx0) + (my1 * gx1) + (my2 * gx2) + (my3 * gx3))
    h33 = (
        (gx0 * gx0 + gz0 * gz0)
        + (gx1 * gx1 + gz1 * gz1)
        + (gx2 * gx2 + gz2 * gz2)
        + (gx3 * gx3 + gz3 * gz3)
    )
    b0 = (
        (my0 * ez0 - mz0 * ey0)
        + (my1 * ez1 - mz1 * ey1)
        + (my2 * ez2 - mz2 * ey2)
        + (my3 * ez3 - mz3 * ey3)
    )
    b1 = (
        (mz0 * ex0 - mx0 * ez0)
        + (mz1 * ex1 - mx1 * ez1)
        + (mz2 * ex2 - mx2 * ez2)
        + (mz3 * ex3 - mx3 * ez3)
    )
    b2 = (
        (mx0 * ey0 - my0 * ex0)
        + (mx1 * ey1 - my1 * ex1)
        + (mx2 * ey2 - my2 * ex2)
        + (mx3 * ey3 - my3 * ex3)
    )
    b3 = (
        (gx0 * ex0 + gz0 * ez0)
        + (gx1 * ex1 + gz1 * ez1)
        + (gx2 * ex2 + gz2 * ez2)
        + (gx3 * ex3 + gz3 * ez3)
    )
    out_info: tuple[float, ...] | None = None
    if s is None:
        lf = _chol4_1(h00, h01, h02, h03, h11, h12, h13, h22, h23, h33)
        x0, x1, x2, x3 = _chol4_solve1(lf, -b0, -b1, -b2, -b3)
        s_new = None
    else:
        mx_, my_, mz_ = (mx0) + (mx1) + (mx2) + (mx3), arm.my_sum, (mz0) + (mz1) + (mz2) + (mz3)
        gx_, gz_ = (gx0) + (gx1) + (gx2) + (gx3), (gz0) + (gz1) + (gz2) + (gz3)
        ex_, ey_, ez_ = (
            (ex0) + (ex1) + (ex2) + (ex3),
            (ey0) + (ey1) + (ey2) + (ey3),
            (ez0) + (ez1) + (ez2) + (ez3),
        )
        lf = _chol4_1(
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
        x0, x1, x2, x3 = _chol4_solve1(
            lf,
            -(b0 - 0.25 * (my_ * ez_ - mz_ * ey_)),
            -(b1 - 0.25 * (mz_ * ex_ - mx_ * ez_)),
            -(b2 - 0.25 * (mx_ * ey_ - my_ * ex_)),
            -(b3 - 0.25 * (gx_ * ex_ + gz_ * ez_)),
        )
        dx = -0.25 * (ex_ + mz_ * x1 - my_ * x2 + gx_ * x3)
        dy = -0.25 * (ey_ - mz_ * x0 + mx_ * x2)
        dz = -0.25 * (ez_ + my_ * x0 - mx_ * x1 + gz_ * x3)
        s_new = (
            s[0] + (r00 * dx + r01 * dy + r02 * dz),
            s[1] + (r10 * dx + r11 * dy + r12 * dz),
            s[2] + (r20 * dx + r21 * dy + r22 * dz),
        )
        if info:
            lx = _chol4_1(h00, h01, h02, h03, h11, h12, h13, h22, h23, h33)
            ya = _chol4_solve1(lx, 0.0, mz_, -my_ + 0.0, gx_)
            yb = _chol4_solve1(lx, -mz_, 0.0, mx_, 0.0)
            yc = _chol4_solve1(lx, my_ + 0.0, -mx_, 0.0, gz_)
            s00 = 4.0 - (mz_ * ya[1] - my_ * ya[2] + gx_ * ya[3])
            s01 = -(mz_ * yb[1] - my_ * yb[2] + gx_ * yb[3])
            s02 = -(mz_ * yc[1] - my_ * yc[2] + gx_ * yc[3])
            s11 = 4.0 - (-mz_ * yb[0] + mx_ * yb[2])
            s12 = -(-mz_ * yc[0] + mx_ * yc[2])
            s22 = 4.0 - (my_ * yc[0] - mx_ * yc[1] + gz_ * yc[3])
            t00 = r00 * s00 + r01 * s01 + r02 * s02
            t01 = r00 * s01 + r01 * s11 + r02 * s12
            t02 = r00 * s02 + r01 * s12 + r02 * s22
            t10 = r10 * s00 + r11 * s01 + r12 * s02
            t11 = r10 * s01 + r11 * s11 + r12 * s12
            t12 = r10 * s02 + r11 * s12 + r12 * s22
            t20 = r20 * s00 + r21 * s01 + r22 * s02
            t21 = r20 * s01 + r21 * s11 + r22 * s12
            t22 = r20 * s02 + r21 * s12 + r22 * s22
            out_info = (
                t00 * r00 + t01 * r01 + t02 * r02,
                t00 * r10 + t01 * r11 + t02 * r12,
                t00 * r20 + t01 * r21 + t02 * r22,
                t10 * r10 + t11 * r11 + t12 * r12,
                t10 * r20 + t11 * r21 + t12 * r22,
                t20 * r20 + t21 * r21 + t22 * r22,
            )
    return _rot_exp1(r, x0, x1, x2), er + x3, s_new, out_info


def _start1(
    arm: _Arm, p: tuple[list[float], list[float], list[float]]
) -> tuple[tuple[float, ...], float]:
    """:func:`_start` for one frame (numpy's arccos and SVD, as there)."""
    px, py, pz = p
    d2 = [px[k] * px[k] + py[k] * py[k] + pz[k] * pz[k] for k in (1, 2, 3)]
    beta = ((d2[0] + d2[1] + d2[2]) - arm.beta0) / (2.0 * arm.upper)
    base = float(np.arccos(np.clip(np.array([beta / arm.rho]), -1.0, 1.0))[0])
    best: tuple[tuple[float, ...], float] | None = None
    best_cost = math.inf
    my = arm.my_l
    hs = []
    ers = []
    ms = []
    for sign in (1.0, -1.0):
        er = sign * base - arm.phi
        mx, mz, _, _ = _model1(arm, er)
        for pi in p:
            hs.append(_s4_1([pi[k] * mx[k] for k in range(4)]))
            hs.append(_s4_1([pi[k] * my[k] for k in range(4)]))
            hs.append(_s4_1([pi[k] * mz[k] for k in range(4)]))
        ers.append(er)
        ms.append((mx, mz))
    # both candidates in one call: each matrix is decomposed on its own
    u, _, vt = np.linalg.svd(np.array(hs).reshape(2, 3, 3))
    d = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    d = np.where(d == 0.0, 1.0, d)
    u[:, :, 2] *= d[:, None]
    rms = (u @ vt).reshape(2, 9).tolist()
    for c in range(2):
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rms[c]
        mx, mz = ms[c]
        acc = []
        for k in range(4):
            e0 = mx[k] - (r00 * px[k] + r10 * py[k] + r20 * pz[k])
            e1 = my[k] - (r01 * px[k] + r11 * py[k] + r21 * pz[k])
            e2 = mz[k] - (r02 * px[k] + r12 * py[k] + r22 * pz[k])
            acc.append(e0 * e0 + e1 * e1 + e2 * e2)
        cost = _s4_1(acc)
        if cost < best_cost:
            best_cost = cost
            best = (tuple(rms[c]), ers[c])
    if best is None:  # not finite: as the array path, keep the first candidate's rotation
        best = (tuple(rms[0]), ers[0])
    return best


def _resid1(
    arm: _Arm, p: tuple[list[float], list[float], list[float]], r: tuple[float, ...], er: float
) -> float:
    mx, mz, _, _ = _model1(arm, er)
    my = arm.my_l
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    px, py, pz = p
    acc = []
    for k in range(4):
        ex = mx[k] - (r00 * px[k] + r10 * py[k] + r20 * pz[k])
        ey = my[k] - (r01 * px[k] + r11 * py[k] + r21 * pz[k])
        ez = mz[k] - (r02 * px[k] + r12 * py[k] + r22 * pz[k])
        acc.append(ex * ex + ey * ey + ez * ez)
    return math.sqrt(_s4_1(acc) * 0.25)


# --------------------------------------------------------------------------------------------
# the stateful solver


@dataclass
class IKResult:
    """What the solver gives for ``n`` frames.

    ``angles`` ``(n, 4)`` degrees [sfe, saa, hr, er]; ``shoulder_cm`` ``(n, 3)`` the shoulder
    centre used (transmitter frame, cm); ``residual_cm`` ``(n,)`` RMS model-to-sensor
    distance of the final fit (cm): large values flag a slipped sensor or a bad calibration.
    """

    angles: FloatArray
    shoulder_cm: FloatArray
    residual_cm: FloatArray

    @classmethod
    def empty(cls) -> IKResult:
        return cls(np.empty((0, 4)), np.empty((0, 3)), np.empty(0))

    @staticmethod
    def concatenate(parts: list[IKResult]) -> IKResult:
        if not parts:
            return IKResult.empty()
        return IKResult(
            np.concatenate([p.angles for p in parts]),
            np.concatenate([p.shoulder_cm for p in parts]),
            np.concatenate([p.residual_cm for p in parts]),
        )


def _check_sensors(sensors_cm: ArrayLike) -> FloatArray:
    p = np.asarray(sensors_cm, dtype=np.float64)
    if p.ndim == 2 and p.shape == (4, 3):
        p = p[None]
    if p.ndim != 3 or p.shape[1:] != (4, 3):
        raise KinematicsError(
            f"sensor positions must have shape (n, 4, 3) cm (stations 1..4, x y z); "
            f"got shape {np.shape(sensors_cm)}"
        )
    if not np.all(np.isfinite(p)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(p), axis=(1, 2)))[0])
        raise KinematicsError(f"sensor positions of frame {bad} are not finite: {p[bad].tolist()}")
    return p


@dataclass
class IKSolver:
    """Inverse kinematics for a stream of frames, with explicit state.

    ``calibration`` fixes the arm, the shoulder centre at the start and the body axes. State:
    the shoulder filter (centre ``shoulder_`` in body axes, covariance ``variance_`` cm^2 as
    the upper triangle ``(xx, xy, xz, yy, yz, zz)``, time
    ``last_t_`` of the last frame) and the last sfe (for singular poses). Feeding frames whole,
    in chunks or one at a time gives identical results.
    """

    calibration: Calibration
    shoulder_: FloatArray = field(init=False, repr=False)
    variance_: tuple[float, float, float, float, float, float] = field(init=False, repr=False)
    last_t_: float | None = field(init=False, repr=False)
    last_sfe_: float | None = field(init=False, repr=False)
    frames_: int = field(init=False, repr=False)
    block_shoulder_: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._geom = ArmGeometry.from_anthropometry(self.calibration.anthropometry)
        self._arm = _Arm(self._geom)
        self._body = np.asarray(self.calibration.body_rotation, dtype=np.float64)
        self._body_l: list[float] = self._body.reshape(9).tolist()
        self.reset()

    def reset(self) -> None:
        """Back to the state right after construction."""
        self.shoulder_ = self._body @ np.asarray(self.calibration.shoulder_cm, dtype=np.float64)
        v0 = float(self.calibration.tracking.initial_sd_cm) ** 2
        self.variance_ = (v0, 0.0, 0.0, v0, 0.0, v0)
        self.last_t_ = None
        self.last_sfe_ = None
        self.frames_ = 0
        self.block_shoulder_ = self.shoulder_.copy()

    def clone(self) -> IKSolver:
        """A fresh solver with the same calibration (state reset)."""
        return IKSolver(self.calibration)

    def solve(self, sensors_cm: ArrayLike, t: ArrayLike | None = None) -> IKResult:
        """Angles for ``sensors_cm`` ``(n, 4, 3)`` (transmitter frame, cm) at times ``t`` (n,) s.

        Without ``t`` frames are taken ``1 / calibration.tracking.nominal_rate_hz`` apart.
        """
        p_tr = _check_sensors(sensors_cm)
        n = p_tr.shape[0]
        if n == 0:
            return IKResult.empty()
        tt: FloatArray | None = None
        if t is not None:
            tt = np.asarray(t, dtype=np.float64).reshape(-1)
            if tt.shape[0] != n:
                raise KinematicsError(f"t must have shape ({n},) s; got {np.shape(t)}")
        if n == 1 and self.calibration.tracking.enabled:
            return self._solve_one(p_tr, tt)
        # body axes (rotation only; the shoulder is subtracted below)
        b = self._body_l
        qx, qy, qz = p_tr[:, :, 0], p_tr[:, :, 1], p_tr[:, :, 2]
        p: _Vec = (
            b[0] * qx + b[1] * qy + b[2] * qz,
            b[3] * qx + b[4] * qy + b[5] * qz,
            b[6] * qx + b[7] * qy + b[8] * qz,
        )
        arm, geom = self._arm, self._geom
        if not self.calibration.tracking.enabled:
            sh = np.broadcast_to(self.shoulder_, (n, 3))
        else:
            # the shoulder measurement and filter go block by block: blocks are cut at
            # boundaries counted from the first frame ever, and each frame's measurement
            # starts from the filtered centre at the last block boundary (drift within a
            # block is a fraction of a mm; starting from the calibrated centre instead can
            # be cm off late in a recording and land in the wrong minimum), so every frame
            # starts from the same estimate however the stream was chunked
            first = (-self.frames_) % BLOCK_FRAMES
            cuts = [0, *range(first if first else BLOCK_FRAMES, n, BLOCK_FRAMES), n]
            parts = []
            for i0, i1 in itertools.pairwise(cuts):
                if i1 > i0:
                    pb: _Vec = (p[0][i0:i1], p[1][i0:i1], p[2][i0:i1])
                    parts.append(self._measure_block(pb, None if tt is None else tt[i0:i1]))
            if len(parts) == 1:
                sh, r_m, er_m = parts[0]
            else:
                sh = np.concatenate([q[0] for q in parts])
                r_m = tuple(np.concatenate([q[1][j] for q in parts]) for j in range(9))  # type: ignore[assignment]
                er_m = np.concatenate([q[2] for q in parts])
        # the angles about the filtered centre: every frame on its own, so all at once
        sx, sy, sz = sh[:, 0:1], sh[:, 1:2], sh[:, 2:3]
        rel: _Vec = (p[0] - sx, p[1] - sy, p[2] - sz)
        if not self.calibration.tracking.enabled:
            self.frames_ += n
            r, er = _start(arm, geom, rel)
            iterations = INIT_ITERATIONS + FINAL_ITERATIONS
        else:
            r, er = r_m, er_m
            iterations = FINAL_ITERATIONS
        for _ in range(iterations):
            r, er, _, _ = _gn(arm, rel, r, er, None)
        resid = _resid(arm, rel, r, er)[:, 0]
        rm = np.concatenate(r, axis=1).reshape(n, 3, 3)
        er_f = er[:, 0].copy()
        bad = np.flatnonzero(resid > RETRY_RESIDUAL_CM)
        if bad.size:
            # a wrong minimum (or a glitch): start that frame afresh and keep the better fit
            pr: _Vec = (rel[0][bad], rel[1][bad], rel[2][bad])
            r2, er2 = _solve_soa(arm, geom, pr, INIT_ITERATIONS + FINAL_ITERATIONS)
            resid2 = _resid(arm, pr, r2, er2)[:, 0]
            better = resid2 < resid[bad]
            idx = bad[better]
            rm2 = np.concatenate(r2, axis=1).reshape(-1, 3, 3)
            rm[idx], er_f[idx], resid[idx] = rm2[better], er2[better, 0], resid2[better]
        angles, self.last_sfe_ = angles_from_rotation(rm, er_f, self.last_sfe_)
        shoulder_tr = sh @ self._body  # back to the transmitter frame: B^T s
        return IKResult(angles=angles, shoulder_cm=shoulder_tr, residual_cm=resid)

    def _solve_one(self, p_tr: FloatArray, tt: FloatArray | None) -> IKResult:
        """:meth:`solve` for one frame with shoulder tracking: the same operations on
        Python floats (bit for bit the same result, a fraction of the cost)."""
        arm = self._arm
        b = self._body_l
        qx, qy, qz = p_tr[0, :, 0].tolist(), p_tr[0, :, 1].tolist(), p_tr[0, :, 2].tolist()
        k4 = range(4)
        p = (
            [b[0] * qx[k] + b[1] * qy[k] + b[2] * qz[k] for k in k4],
            [b[3] * qx[k] + b[4] * qy[k] + b[5] * qz[k] for k in k4],
            [b[6] * qx[k] + b[7] * qy[k] + b[8] * qz[k] for k in k4],
        )
        # the shoulder measurement (one frame is within one block)
        b0, b1, b2 = self.block_shoulder_.tolist()
        rel0 = ([v - b0 for v in p[0]], [v - b1 for v in p[1]], [v - b2 for v in p[2]])
        r, er = _start1(arm, rel0)
        for _ in range(INIT_ITERATIONS):
            r, er, _, _ = _gn1(arm, rel0, r, er, None)
        s_meas: tuple[float, float, float] = (b0, b1, b2)
        info: tuple[float, ...] | None = None
        for it in range(TRACK_ITERATIONS):
            r, er, s_new, info = _gn1(arm, p, r, er, s_meas, info=it == TRACK_ITERATIONS - 1)
            assert s_new is not None
            s_meas = s_new
        assert info is not None
        m0, m1, m2 = s_meas
        resid_m = _resid1(
            arm, ([v - m0 for v in p[0]], [v - m1 for v in p[1]], [v - m2 for v in p[2]]), r, er
        )
        sx, sy, sz = self._filter1(s_meas, info, resid_m, None if tt is None else float(tt[0]))
        self.frames_ += 1
        if self.frames_ % BLOCK_FRAMES == 0:
            self.block_shoulder_ = self.shoulder_.copy()
        # the angles about the filtered centre
        sh = np.array([[sx, sy, sz]])
        rel = ([v - sx for v in p[0]], [v - sy for v in p[1]], [v - sz for v in p[2]])
        for _ in range(FINAL_ITERATIONS):
            r, er, _, _ = _gn1(arm, rel, r, er, None)
        res = _resid1(arm, rel, r, er)
        rm = np.array(r).reshape(1, 3, 3)
        er_f = np.array([er])
        resid = np.array([res])
        if res > RETRY_RESIDUAL_CM:
            pr: _Vec = (np.array([rel[0]]), np.array([rel[1]]), np.array([rel[2]]))
            r2, er2 = _solve_soa(arm, self._geom, pr, INIT_ITERATIONS + FINAL_ITERATIONS)
            resid2 = _resid(arm, pr, r2, er2)[:, 0]
            if resid2[0] < res:
                rm = np.concatenate(r2, axis=1).reshape(1, 3, 3)
                er_f, resid = er2[:, 0].copy(), resid2
        angles, self.last_sfe_ = angles_from_rotation(rm, er_f, self.last_sfe_)
        return IKResult(angles=angles, shoulder_cm=sh @ self._body, residual_cm=resid)

    def _measure_block(self, p: _Vec, t: FloatArray | None) -> tuple[FloatArray, _Rot, FloatArray]:
        """Shoulder measurements and filter for frames ``p`` (body axes, ``(n, 4)`` per
        component) that lie within one block: the filtered centres ``(n, 3)``, and the pose
        of the measuring fit (the start of the final one)."""
        n = p[0].shape[0]
        arm = self._arm
        b0, b1, b2 = self.block_shoulder_.tolist()
        r, er = _solve_soa(arm, self._geom, (p[0] - b0, p[1] - b1, p[2] - b2), INIT_ITERATIONS)
        s_meas: _Vec = (np.full((n, 1), b0), np.full((n, 1), b1), np.full((n, 1), b2))
        info: tuple[FloatArray, ...] | None = None
        for it in range(TRACK_ITERATIONS):
            last = it == TRACK_ITERATIONS - 1
            r, er, s_new, info = _gn(arm, p, r, er, s_meas, info=last)
            assert s_new is not None
            s_meas = s_new
        assert info is not None
        resid_m = _resid(arm, (p[0] - s_meas[0], p[1] - s_meas[1], p[2] - s_meas[2]), r, er)
        s_f = self._filter(s_meas, info, resid_m, t, n)
        self.frames_ += n
        if self.frames_ % BLOCK_FRAMES == 0:
            self.block_shoulder_ = self.shoulder_.copy()
        return s_f, r, er

    def _filter1(
        self, s_meas: tuple[float, ...], info: tuple[float, ...], resid: float, t: float | None
    ) -> tuple[float, float, float]:
        """:meth:`_filter` for one frame, on Python floats (the same operations)."""
        tracking = self.calibration.tracking
        tt = self.frames_ / tracking.nominal_rate_hz if t is None else t
        prev = tt if self.last_t_ is None else self.last_t_
        dt = tt - prev
        qdt = tracking.drift_cm_per_sqrt_s**2 * (dt if dt > 0.0 else 0.0)
        noise_var = tracking.sensor_noise_cm**2
        gate = 3.0 * tracking.sensor_noise_cm
        q = resid / gate
        w = 1.0 / (noise_var * (1.0 + q * q))
        l00, l01, l02, l11, l12, l22 = (v * w for v in info)
        zx, zy, zz = s_meas
        lz = (
            l00 * zx + l01 * zy + l02 * zz,
            l01 * zx + l11 * zy + l12 * zz,
            l02 * zx + l12 * zy + l22 * zz,
            l00,
            l01,
            l02,
            l11,
            l12,
            l22,
        )
        sx, sy, sz = self.shoulder_.tolist()
        p = self.variance_
        # predict: P + q dt I (isotropic random walk; P kept as a full matrix below)
        a00, a01, a02, a11, a12, a22 = p
        w_ = qdt
        a00 += w_
        a11 += w_
        a22 += w_
        # information form: P' = (P^-1 + L)^-1, s' = P' (P^-1 s + L z)
        c00 = a11 * a22 - a12 * a12
        c01 = a02 * a12 - a01 * a22
        c02 = a01 * a12 - a02 * a11
        c11 = a00 * a22 - a02 * a02
        c12 = a01 * a02 - a00 * a12
        c22 = a00 * a11 - a01 * a01
        det = a00 * c00 + a01 * c01 + a02 * c02
        z0, z1, z2, m00, m01, m02, m11, m12, m22 = lz
        i00 = c00 / det + m00
        i01 = c01 / det + m01
        i02 = c02 / det + m02
        i11 = c11 / det + m11
        i12 = c12 / det + m12
        i22 = c22 / det + m22
        v0 = (c00 * sx + c01 * sy + c02 * sz) / det + z0
        v1 = (c01 * sx + c11 * sy + c12 * sz) / det + z1
        v2 = (c02 * sx + c12 * sy + c22 * sz) / det + z2
        d00 = i11 * i22 - i12 * i12
        d01 = i02 * i12 - i01 * i22
        d02 = i01 * i12 - i02 * i11
        d11 = i00 * i22 - i02 * i02
        d12 = i01 * i02 - i00 * i12
        d22 = i00 * i11 - i01 * i01
        det2 = i00 * d00 + i01 * d01 + i02 * d02
        p = (d00 / det2, d01 / det2, d02 / det2, d11 / det2, d12 / det2, d22 / det2)
        sx = p[0] * v0 + p[1] * v1 + p[2] * v2
        sy = p[1] * v0 + p[3] * v1 + p[4] * v2
        sz = p[2] * v0 + p[4] * v1 + p[5] * v2
        self.shoulder_ = np.array([sx, sy, sz])
        self.variance_ = p
        self.last_t_ = float(tt)
        return sx, sy, sz

    def _filter(
        self,
        s_meas: _Vec,
        info: tuple[FloatArray, ...],
        resid: FloatArray,
        t: FloatArray | None,
        n: int,
    ) -> FloatArray:
        """Causal Kalman filter of the shoulder centre (random walk), frame by frame.

        ``s_meas`` per-frame centres (x, y, z each ``(n, 1)``), ``info`` their information
        (per unit noise variance, body axes: ``(i00, i01, i02, i11, i12, i22)`` each
        ``(n, 1)``), ``resid`` ``(n, 1)`` their fit residual (cm). Returns the filtered
        centres ``(n, 3)``.
        """
        tracking = self.calibration.tracking
        if t is None:
            # frame k of the stream at k / rate: the same times however it is chunked
            tt = (self.frames_ + np.arange(n, dtype=np.float64)) / tracking.nominal_rate_hz
        else:
            tt = t
        prev = np.concatenate([[tt[0] if self.last_t_ is None else self.last_t_], tt[:-1]])
        qdt = (tracking.drift_cm_per_sqrt_s**2 * np.maximum(tt - prev, 0.0)).tolist()
        noise_var = tracking.sensor_noise_cm**2
        # frames that fit badly (slipped band, glitch) say little about the shoulder
        gate = 3.0 * tracking.sensor_noise_cm
        w = 1.0 / (noise_var * (1.0 + (resid / gate) ** 2))
        l00, l01, l02, l11, l12, l22 = (v * w for v in info)
        zx, zy, zz = s_meas
        # information-weighted measurement lam @ z, computed vectorised
        lz = np.concatenate(
            [
                l00 * zx + l01 * zy + l02 * zz,
                l01 * zx + l11 * zy + l12 * zz,
                l02 * zx + l12 * zy + l22 * zz,
                l00,
                l01,
                l02,
                l11,
                l12,
                l22,
            ],
            axis=1,
        ).tolist()
        sx, sy, sz = (float(v) for v in self.shoulder_)
        p = self.variance_
        out = np.empty((n, 3))
        for i in range(n):
            # predict: P + q dt I (isotropic random walk; P kept as a full matrix below)
            a00, a01, a02, a11, a12, a22 = p
            w_ = qdt[i]
            a00 += w_
            a11 += w_
            a22 += w_
            # information form: P' = (P^-1 + L)^-1, s' = P' (P^-1 s + L z)
            c00 = a11 * a22 - a12 * a12
            c01 = a02 * a12 - a01 * a22
            c02 = a01 * a12 - a02 * a11
            c11 = a00 * a22 - a02 * a02
            c12 = a01 * a02 - a00 * a12
            c22 = a00 * a11 - a01 * a01
            det = a00 * c00 + a01 * c01 + a02 * c02
            z0, z1, z2, m00, m01, m02, m11, m12, m22 = lz[i]
            i00 = c00 / det + m00
            i01 = c01 / det + m01
            i02 = c02 / det + m02
            i11 = c11 / det + m11
            i12 = c12 / det + m12
            i22 = c22 / det + m22
            v0 = (c00 * sx + c01 * sy + c02 * sz) / det + z0
            v1 = (c01 * sx + c11 * sy + c12 * sz) / det + z1
            v2 = (c02 * sx + c12 * sy + c22 * sz) / det + z2
            d00 = i11 * i22 - i12 * i12
            d01 = i02 * i12 - i01 * i22
            d02 = i01 * i12 - i02 * i11
            d11 = i00 * i22 - i02 * i02
            d12 = i01 * i02 - i00 * i12
            d22 = i00 * i11 - i01 * i01
            det2 = i00 * d00 + i01 * d01 + i02 * d02
            p = (d00 / det2, d01 / det2, d02 / det2, d11 / det2, d12 / det2, d22 / det2)
            sx = p[0] * v0 + p[1] * v1 + p[2] * v2
            sy = p[1] * v0 + p[3] * v1 + p[4] * v2
            sz = p[2] * v0 + p[4] * v1 + p[5] * v2
            out[i, 0], out[i, 1], out[i, 2] = sx, sy, sz
        self.shoulder_ = np.array([sx, sy, sz])
        self.variance_ = p
        self.last_t_ = float(tt[-1])
        return out


def inverse(sensors_cm: ArrayLike, calib: Calibration, t: ArrayLike | None = None) -> FloatArray:
    """Joint angles ``(n, 4)`` degrees [sfe, saa, hr, er] from sensors ``(n, 4, 3)`` cm.

    ``sensors_cm`` are stations 1..4 in the transmitter frame; ``calib`` the arm and shoulder
    (:func:`~streamprim.kinematics.calibrate` or :meth:`Calibration.load`); ``t`` ``(n,)`` s
    the frame times (used by the shoulder-drift filter; default: the nominal frame rate).
    The frames are taken as one stream, in order. Raises :class:`KinematicsError` on a wrong
    shape or non-finite positions.
    """
    return IKSolver(calib).solve(sensors_cm, t).angles


def joint_positions(
    angles_deg: ArrayLike, calib: Calibration, shoulder_cm: ArrayLike | None = None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Shoulder, elbow and wrist ``(n, 3)`` each, cm, in the calibrated body frame.

    The body frame has its origin at the calibrated shoulder centre and the calibration's
    body axes; ``shoulder_cm`` ``(n, 3)`` (transmitter frame, e.g. ``IKResult.shoulder_cm``)
    places the drifting shoulder in it (default: the calibrated centre, i.e. the origin).
    """
    body = np.asarray(calib.body_rotation, dtype=np.float64)
    a = np.asarray(angles_deg, dtype=np.float64)
    if shoulder_cm is None:
        sh = np.zeros((a.shape[0], 3))
    else:
        rel = np.asarray(shoulder_cm, dtype=np.float64) - np.asarray(calib.shoulder_cm)
        sh = rel @ body.T
    pose = forward(a, calib.anthropometry, shoulder=sh)
    return pose.shoulder, pose.elbow, pose.wrist


__all__ = [
    "SINGULAR_COS_SAA",
    "ArmGeometry",
    "IKResult",
    "IKSolver",
    "angles_from_rotation",
    "fit_residual_cm",
    "inverse",
    "joint_positions",
    "kabsch_pivot",
    "solve_fixed",
]
