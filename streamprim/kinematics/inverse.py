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
   pivoting about the shoulder: its rotation starts from aligning the model's and the
   measured sensors by their sum and by sensor 1 (TRIAD). The candidate with the smaller
   residual wins.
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
(the 7-parameter fit: rotation, er, centre, from the calibrated centre, or from the
forearm's own fit where that lands in a wrong minimum), weighted by how well that frame
determines it; a Kalman filter (random-walk model, ``drift_cm_per_sqrt_s``) fuses these
causally, 16 frames per step, and the angles are re-solved about the filtered centre. Every
frame's measurement is its own, so a chunk is solved at once, and so are the frames of
several trackers (:func:`solve_many`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from streamprim.errors import KinematicsError
from streamprim.kinematics.model import Anthropometry, forward
from streamprim.stages.bank import SlotBank

if TYPE_CHECKING:
    from streamprim.kinematics.calibration import Calibration

FloatArray = NDArray[np.float64]

SINGULAR_COS_SAA = 1e-6
"""``cos(saa)`` below which the pose counts as singular (sfe held, hr takes the rest)."""

INIT_ITERATIONS = 1
"""Gauss-Newton iterations from the closed-form start (angles, shoulder fixed) before the
shoulder is freed: straight from the start the 7-parameter fit can slide into a wrong
minimum (measured on the corpus: a few frames with cm residuals); one is enough there."""

TRACK_ITERATIONS = 3
"""Gauss-Newton iterations of the 7-parameter fit that measures the shoulder centre."""

RETRY_MEASURE_CM = 0.25
"""A frame whose shoulder-measuring fit is worse than this (RMS, cm; the sensors' noise is
about 0.1) is measured again from a start that needs no shoulder centre
(:func:`_forearm_start`), and the better fit is kept. Every measurement starts from the
calibrated centre, which the shoulder may have drifted a few cm from; in some poses (the arm
hanging, the elbow near straight) the 7-parameter fit then lands in a wrong minimum
(measured on the corpus: 0.35 to 1 cm RMS, the centre 3 to 7 cm off)."""

RETRY_TRACK_ITERATIONS = 5
"""Gauss-Newton iterations of that second measurement (its start is rougher)."""

SHOULDER_GATE_CM = 2.0
"""A shoulder measurement this far (cm) from the filtered centre at its block's start counts
half, and much less beyond (weight ``1 / (1 + (d / gate)^4)``): a fit can also land in a wrong
minimum that fits the sensors well (measured on the corpus: 0.2 cm RMS with the centre 11 cm
off), and the shoulder does not jump."""

FILTER_BLOCK_FRAMES = 16
"""Frames the shoulder filter fuses per step (0.53 s at 30 Hz; blocks counted from the first
frame, whatever the chunking): each frame's estimate is exact given the state at its
block's start, and only the block-to-block step runs sequentially."""

FINAL_ITERATIONS = 1
"""Gauss-Newton iterations about the filtered shoulder centre, from the measuring fit's pose
(the centres differ by a fraction of a mm: one step converges)."""

RETRY_RESIDUAL_CM = 1.0
"""A frame whose final fit is worse than this (RMS, cm) is solved again from a fresh
closed-form start about the filtered shoulder, and the better fit is kept."""

FRESH_ITERATIONS = 4
"""Gauss-Newton iterations from the closed-form start about a known centre: a retried
frame, and every frame when shoulder tracking is off."""

BRANCH_ER_MIN_RAD = 0.0
"""A frame whose elbow angle is below this (rad: bent backwards, or hyperextended) is solved
again from its mirror pose (``R Rz(180)``, ``-er``: with the sensors near the bone's axis
both fit about equally), and the mirror is kept where it bends the elbow further forwards
and fits within :data:`BRANCH_TOLERANCE_CM` of the original. A human elbow hyperextends by
a few degrees at most and never bends backwards; where the sensors sit off the bone's axis
the mirror misfits by centimetres and a real hyperextension stays as it is."""

BRANCH_TOLERANCE_CM = 1.5
"""How much worse (RMS, cm) the anatomical mirror of a backwards-bent elbow may fit and still
be kept: about what a real arm's model errors leave (the bands on the skin, the hand's
sensor turning at the wrist; measured on imported motion capture, where 0.5 cm left
clips with frames bent backwards). Where the sensors sit a few cm off the bone's axis the
mirror misfits by more and is refused."""

BRANCH_ITERATIONS = 2
"""Gauss-Newton iterations from the mirror pose."""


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
    iterations: int = FRESH_ITERATIONS,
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
    """:class:`ArmGeometry` laid out for the component algebra: floats and ``(3,)``/``(4,)``
    arrays for one arm; ``(n, 1)``/``(n, k)`` arrays, a row per frame, for several stacked
    (:meth:`from_rows`)."""

    upper: Any
    o1: Any
    ox: Any
    oy: Any
    oz: Any
    my: Any
    my_sum: Any
    beta0: Any
    rho: Any
    phi: Any
    fc: Any
    phi_w: Any
    scalar: bool
    row: FloatArray
    _rows: FloatArray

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
        # the forearm start (see _forearm_start)
        self.fc = tuple(float(v) for v in np.mean(geom.fore, axis=0))
        self.phi_w = math.atan2(self.o1[0], self.o1[2] - self.upper)
        self.scalar = True
        # every attribute in one row (layout: from_rows), for stacking arms cheaply
        self.row = np.array(
            [
                self.upper, *self.o1, *self.ox.tolist(), *self.oy.tolist(), *self.oz.tolist(),
                *self.my_l, self.my_sum, self.beta0, self.rho, self.phi, *self.fc, self.phi_w,
            ]
        )  # fmt: skip

    ROW = 25
    """Values per arm in :attr:`row`."""

    @classmethod
    def from_rows(cls, rows: FloatArray) -> _Arm:
        """Arms stacked row by row: ``rows`` ``(n, ROW)`` (one :attr:`row` per frame). Every
        attribute the vectorised algebra reads becomes a per-row array (a column view), so
        each row is computed exactly as with its own arm."""
        r = np.asfortranarray(rows)
        out = cls.__new__(cls)
        out.upper = r[:, 0:1]
        out.o1 = [r[:, 1:2], r[:, 2:3], r[:, 3:4]]
        out.ox, out.oy, out.oz = r[:, 4:7], r[:, 7:10], r[:, 10:13]
        out.my = r[:, 13:17]
        out.my_sum, out.beta0, out.rho, out.phi = r[:, 17:18], r[:, 18:19], r[:, 19:20], r[:, 20:21]
        out.fc = (r[:, 21:22], r[:, 22:23], r[:, 23:24])
        out.phi_w = r[:, 24:25]
        out.scalar = False
        out._rows = r
        return out

    def rows(self, idx: NDArray[np.intp]) -> _Arm:
        """This arm for the rows ``idx`` of a batch (itself when it is one arm)."""
        if self.scalar:
            return self
        return _Arm.from_rows(self._rows[idx])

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
        mx[:, 0:1] = self.o1[0]
        mz[:, 0:1] = self.o1[2]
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
    a00: Any, a01: Any, a02: Any, a03: Any, a11: Any,
    a12: Any, a13: Any, a22: Any, a23: Any, a33: Any,
    sqrt: Any = np.sqrt, floor: Any = np.maximum,
) -> tuple[Any, ...]:  # fmt: skip
    """Cholesky factor of symmetric positive definite 4x4 matrices (entries ``(n, 1)``, or
    floats with ``sqrt=math.sqrt, floor=max``: the same bits):
    ``(l00, l10, l20, l30, l11, l21, l31, l22, l32, l33)``."""
    tiny = 1e-300  # J^T J is positive definite here; the floor only keeps NaN out
    l00 = sqrt(floor(a00, tiny))
    l10 = a01 / l00
    l20 = a02 / l00
    l30 = a03 / l00
    l11 = sqrt(floor(a11 - l10 * l10, tiny))
    l21 = (a12 - l20 * l10) / l11
    l31 = (a13 - l30 * l10) / l11
    l22 = sqrt(floor(a22 - l20 * l20 - l21 * l21, tiny))
    l32 = (a23 - l30 * l20 - l31 * l21) / l22
    l33 = sqrt(floor(a33 - l30 * l30 - l31 * l31 - l32 * l32, tiny))
    return l00, l10, l20, l30, l11, l21, l31, l22, l32, l33


def _chol4_solve(
    lf: tuple[Any, ...], b0: Any, b1: Any, b2: Any, b3: Any
) -> tuple[Any, Any, Any, Any]:
    """Solve ``L L^T x = b`` with the factor of :func:`_chol4` (arrays or floats)."""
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


def _gn_solve(
    h: tuple[Any, ...],
    b: tuple[Any, Any, Any, Any],
    sums: tuple[Any, ...] | None,
    r: tuple[Any, ...],
    s: tuple[Any, Any, Any] | None,
    info: bool,
    zero: Any,
    sqrt: Any = np.sqrt,
    floor: Any = np.maximum,
) -> tuple[tuple[Any, Any, Any, Any], tuple[Any, Any, Any] | None, tuple[Any, ...] | None]:
    """The Gauss-Newton increment from the normal equations, arrays or floats alike (the
    same operations in the same order).

    ``h`` the rotation/er block ``(h00, h01, h02, h03, h11, h12, h13, h22, h23, h33)``, ``b``
    the gradient; with the shoulder free (``s`` given), ``sums`` the sensor sums of the model
    and the residual ``(mx, my, mz, gx, gz, ex, ey, ez)``: the shoulder block is 4 I and is
    eliminated in closed form. Returns the increment ``(x0, x1, x2, x3)``, the new centre
    and, with ``info``, the centre's information (body axes, see :func:`_gn`)."""
    h00, h01, h02, h03, h11, h12, h13, h22, h23, h33 = h
    b0, b1, b2, b3 = b
    if s is None or sums is None:
        lf = _chol4(h00, h01, h02, h03, h11, h12, h13, h22, h23, h33, sqrt, floor)
        return _chol4_solve(lf, -b0, -b1, -b2, -b3), None, None
    # the shoulder block is 4 I: eliminate it (rows of H_xs: [M]x and (Gx, 0, Gz))
    mx_, my_, mz_, gx_, gz_, ex_, ey_, ez_ = sums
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
        sqrt,
        floor,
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
    out_info: tuple[Any, ...] | None = None
    if info:
        # 4 I - H_sx H_xx^-1 H_xs, with H_xx the rotation/er block alone
        lx = _chol4(h00, h01, h02, h03, h11, h12, h13, h22, h23, h33, sqrt, floor)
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
    return (x0, x1, x2, x3), s_new, out_info


def _rodrigues(
    r: tuple[Any, ...], a: Any, b: Any, th2: Any, wx: Any, wy: Any, wz: Any
) -> tuple[Any, ...]:
    """``R exp([w]x)`` from the Rodrigues coefficients ``a = sin(th)/th``,
    ``b = (1 - cos(th))/th^2`` and ``th2 = |w|^2``; arrays or floats alike (the same bits)."""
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


def _rot_exp(r: _Rot, wx: FloatArray, wy: FloatArray, wz: FloatArray) -> _Rot:
    """``R exp([w]x)`` (Rodrigues, series below 1e-6 rad), ``w`` ``(n, 1)`` rad."""
    th2 = wx * wx + wy * wy + wz * wz
    th = np.sqrt(th2)
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / (ths * ths))
    return _rodrigues(r, a, b, th2, wx, wy, wz)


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
    sums = None
    if s is not None:
        sums = (_s4(mx), arm.my_sum, _s4(mz), _s4(gx), _s4(gz), _s4(ex), _s4(ey), _s4(ez))
    (x0, x1, x2, x3), s_new, out_info = _gn_solve(
        (h00, h01, h02, h03, h11, h12, h13, h22, h23, h33),
        (b0, b1, b2, b3),
        sums,
        r,
        s,
        info,
        None if sums is None else np.zeros_like(sums[0]),
    )
    return _rot_exp(r, x0, x1, x2), er + x3, s_new, out_info


def _resid(arm: _Arm, p: _Vec, r: _Rot, er: FloatArray) -> FloatArray:
    """RMS model-to-sensor distance (cm) ``(n, 1)``; ``p`` shoulder-relative."""
    mx, mz, _, _ = arm.model(er)
    q = _rt_p(r, p)
    ex, ey, ez = mx - q[0], arm.my - q[1], mz - q[2]
    return np.asarray(np.sqrt(_s4(ex * ex + ey * ey + ez * ez) * 0.25))


def _triad(
    a: tuple[Any, Any, Any], b: tuple[Any, Any, Any], sqrt: Any
) -> tuple[tuple[Any, ...], ...]:
    """Orthonormal frame ``(e1, e2, e3)`` from a primary vector ``a`` (``e1`` along it) and a
    secondary ``b`` (``e2`` along ``a x b``); floats (``sqrt=math.sqrt``) or arrays alike."""
    ax, ay, az = a
    bx, by, bz = b
    na = sqrt(ax * ax + ay * ay + az * az)
    e1 = (ax / na, ay / na, az / na)
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    nc = sqrt(cx * cx + cy * cy + cz * cz)
    e2 = (cx / nc, cy / nc, cz / nc)
    e3 = (
        e1[1] * e2[2] - e1[2] * e2[1],
        e1[2] * e2[0] - e1[0] * e2[2],
        e1[0] * e2[1] - e1[1] * e2[0],
    )
    return e1, e2, e3


def _triad_rotation(
    em: tuple[tuple[Any, ...], ...], ep: tuple[tuple[Any, ...], ...]
) -> tuple[Any, ...]:
    """``R = sum_k ep_k em_k^T``: takes the model frame onto the measured one (row-major)."""
    return tuple(
        ep[0][i] * em[0][j] + ep[1][i] * em[1][j] + ep[2][i] * em[2][j]
        for i in range(3)
        for j in range(3)
    )


def _start(arm: _Arm, p: _Vec) -> tuple[_Rot, FloatArray]:
    """Closed-form start from shoulder-relative sensors ``p``: ``er`` from the forearm
    sensors' distances to the shoulder (two candidates ``±``, see :func:`_initial_pose`);
    for each, the rotation that aligns the model's and the measured sensors by their sum (the
    arm's direction) and sensor 1 (TRIAD, a few array operations where a Kabsch SVD per frame
    costs microseconds; Gauss-Newton refines it); the candidate that fits better wins."""
    px, py, pz = p
    d2 = px[:, 1:] ** 2 + py[:, 1:] ** 2 + pz[:, 1:] ** 2
    beta = ((d2[:, 0:1] + d2[:, 1:2] + d2[:, 2:3]) - arm.beta0) / (2.0 * arm.upper)
    base = np.arccos(np.clip(beta / arm.rho, -1.0, 1.0))
    my = arm.my
    ep = _triad((_s4(px), _s4(py), _s4(pz)), (px[:, 0:1], py[:, 0:1], pz[:, 0:1]), np.sqrt)
    best: tuple[FloatArray, ...] | None = None
    best_cost: FloatArray | None = None
    for sign in (1.0, -1.0):
        er = sign * base - arm.phi
        mx, mz, _, _ = arm.model(er)
        em = _triad((_s4(mx), arm.my_sum, _s4(mz)), (arm.o1[0], arm.o1[1], arm.o1[2]), np.sqrt)
        rr = _triad_rotation(em, ep)
        q = _rt_p(rr, p)
        cost = _s4((mx - q[0]) ** 2 + (my - q[1]) ** 2 + (mz - q[2]) ** 2)
        cand = (*rr, er)
        if best is None or best_cost is None:
            best, best_cost = cand, cost
        else:
            better = cost < best_cost  # NaN never wins: the first candidate stays
            best = tuple(np.where(better, c, b_) for c, b_ in zip(cand, best, strict=True))
            best_cost = np.where(better, cost, best_cost)
    assert best is not None
    n = px.shape[0]
    out = tuple(np.broadcast_to(v, (n, 1)).copy() for v in best)
    return out[:9], out[9]  # type: ignore[return-value]


def _solve_soa(arm: _Arm, geom: ArmGeometry, p: _Vec, iterations: int) -> tuple[_Rot, FloatArray]:
    """:func:`solve_fixed` in the component algebra: shoulder-relative ``p``."""
    r, er = _start(arm, p)
    for _ in range(iterations):
        r, er, _, _ = _gn(arm, p, r, er, None)
    return r, er


# --------------------------------------------------------------------------------------------
# the stateful solver


def _inv3(
    a00: Any, a01: Any, a02: Any, a11: Any, a12: Any, a22: Any
) -> tuple[Any, Any, Any, Any, Any, Any]:
    """Inverse of symmetric 3x3 matrices (upper triangle), floats or arrays alike: the same
    operations in the same order either way (the filter's scalar and vector paths agree)."""
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    return c00 / det, c01 / det, c02 / det, c11 / det, c12 / det, c22 / det


def _kalman(
    p: tuple[Any, ...], s: tuple[Any, ...], qdt: Any, acc: tuple[Any, ...]
) -> tuple[tuple[Any, ...], tuple[Any, Any, Any]]:
    """One filter posterior, floats or arrays alike: prior ``p`` (covariance, upper
    triangle) and ``s`` (centre) at the block start, random-walk growth ``qdt`` (cm^2) since
    then, and ``acc`` the block's information so far: ``sum L`` (6) then ``sum L z`` (3).
    Returns the posterior covariance and centre."""
    ia = _inv3(p[0] + qdt, p[1], p[2], p[3] + qdt, p[4], p[5] + qdt)
    pn = _inv3(
        ia[0] + acc[0],
        ia[1] + acc[1],
        ia[2] + acc[2],
        ia[3] + acc[3],
        ia[4] + acc[4],
        ia[5] + acc[5],
    )
    s0, s1, s2 = s
    v0 = ia[0] * s0 + ia[1] * s1 + ia[2] * s2 + acc[6]
    v1 = ia[1] * s0 + ia[3] * s1 + ia[4] * s2 + acc[7]
    v2 = ia[2] * s0 + ia[4] * s1 + ia[5] * s2 + acc[8]
    return pn, (
        pn[0] * v0 + pn[1] * v1 + pn[2] * v2,
        pn[1] * v0 + pn[3] * v1 + pn[4] * v2,
        pn[2] * v0 + pn[4] * v1 + pn[5] * v2,
    )


def _forearm_start(arm: _Arm, p: _Vec) -> tuple[_Rot, FloatArray, _Vec]:
    """A start that needs no shoulder centre: the forearm's rigid fit (Kabsch, about the
    centroid of sensors 2-4) gives the forearm frame and the elbow; sensor 1, turned about
    the elbow's hinge, gives ``er``; the upper arm then ends at the shoulder. ``p`` in body
    axes; returns ``(R, er, shoulder)``."""
    px, py, pz = p
    n = px.shape[0]
    third = 1.0 / 3.0
    pcx = (px[:, 1:2] + px[:, 2:3] + px[:, 3:4]) * third
    pcy = (py[:, 1:2] + py[:, 2:3] + py[:, 3:4]) * third
    pcz = (pz[:, 1:2] + pz[:, 2:3] + pz[:, 3:4]) * third
    ocx, ocy, ocz = arm.fc
    dp = (px[:, 1:] - pcx, py[:, 1:] - pcy, pz[:, 1:] - pcz)
    do = (arm.ox - ocx, arm.oy - ocy, arm.oz - ocz)
    h = np.empty((n, 3, 3))
    for i in range(3):
        for j in range(3):
            d = dp[i] * do[j]
            h[:, i, j] = d[:, 0] + d[:, 1] + d[:, 2]
    u, _, vt = np.linalg.svd(h)
    sg = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    u[:, :, 2] *= np.where(sg == 0.0, 1.0, sg)[:, None]
    rf = u @ vt
    f = [rf[:, i, j : j + 1] for i in range(3) for j in range(3)]
    ex = pcx - (f[0] * ocx + f[1] * ocy + f[2] * ocz)
    ey = pcy - (f[3] * ocx + f[4] * ocy + f[5] * ocz)
    ez = pcz - (f[6] * ocx + f[7] * ocy + f[8] * ocz)
    # sensor 1 seen from the elbow, in the forearm frame: Ry(-er) (o1 - L z)
    qx, qy, qz = px[:, 0:1] - ex, py[:, 0:1] - ey, pz[:, 0:1] - ez
    vx = f[0] * qx + f[3] * qy + f[6] * qz
    vz = f[2] * qx + f[5] * qy + f[8] * qz
    er = arm.phi_w - np.arctan2(vx, vz)
    c, s = np.cos(er), -np.sin(er)
    # R = R_f Ry(-er)
    r = (
        f[0] * c - f[2] * s, f[1], f[0] * s + f[2] * c,
        f[3] * c - f[5] * s, f[4], f[3] * s + f[5] * c,
        f[6] * c - f[8] * s, f[7], f[6] * s + f[8] * c,
    )  # fmt: skip
    sh = (ex - r[2] * arm.upper, ey - r[5] * arm.upper, ez - r[8] * arm.upper)
    return r, er, sh


def _measure(
    arm: _Arm, p: _Vec, s0: _Vec
) -> tuple[_Rot, FloatArray, _Vec, tuple[FloatArray, ...], FloatArray]:
    """The shoulder measurement of every frame on its own: the 7-parameter fit (rotation,
    er, centre) from the closed-form start about ``s0`` (the calibrated centre, per frame
    ``(n, 1)``); frames that fit worse than :data:`RETRY_MEASURE_CM` are measured again from
    :func:`_forearm_start` and keep the better fit. Returns the pose, the centre, its
    information (see :func:`_gn`) and the fit residual ``(n, 1)`` cm."""
    rel0: _Vec = (p[0] - s0[0], p[1] - s0[1], p[2] - s0[2])
    r, er = _start(arm, rel0)
    for _ in range(INIT_ITERATIONS):
        r, er, _, _ = _gn(arm, rel0, r, er, None)
    r, er, s, info, resid = _track(arm, p, r, er, s0, TRACK_ITERATIONS)
    bad = np.flatnonzero(resid[:, 0] > RETRY_MEASURE_CM)
    if bad.size:
        pb: _Vec = (p[0][bad], p[1][bad], p[2][bad])
        r2, er2, s2, info2, res2 = _retry_measure(arm.rows(bad), pb)
        keep = (res2 < resid[bad])[:, 0]  # NaN never wins
        rows = bad[keep]
        if rows.size:
            r = tuple(_put(x, rows, y[keep]) for x, y in zip(r, r2, strict=True))  # type: ignore[assignment]
            er = _put(er, rows, er2[keep])
            s = tuple(_put(x, rows, y[keep]) for x, y in zip(s, s2, strict=True))  # type: ignore[assignment]
            info = tuple(_put(x, rows, y[keep]) for x, y in zip(info, info2, strict=True))
            resid = _put(resid, rows, res2[keep])
    return r, er, s, info, resid


def _put(a: FloatArray, rows: NDArray[np.intp], v: FloatArray) -> FloatArray:
    """``a`` with ``a[rows] = v`` (a copy: the inputs may be shared views)."""
    out = np.array(a, copy=True)
    out[rows] = v
    return out


def _track(
    arm: _Arm, p: _Vec, r: _Rot, er: FloatArray, s: _Vec, iterations: int
) -> tuple[_Rot, FloatArray, _Vec, tuple[FloatArray, ...], FloatArray]:
    """``iterations`` steps of the 7-parameter fit from ``(r, er, s)``: the pose, the
    centre, its information at the last step and the fit residual ``(n, 1)`` cm."""
    info: tuple[FloatArray, ...] | None = None
    for it in range(iterations):
        r, er, s_new, info = _gn(arm, p, r, er, s, info=it == iterations - 1)
        assert s_new is not None
        s = s_new
    assert info is not None
    return r, er, s, info, _resid(arm, (p[0] - s[0], p[1] - s[1], p[2] - s[2]), r, er)


def _retry_measure(
    arm: _Arm, p: _Vec
) -> tuple[_Rot, FloatArray, _Vec, tuple[FloatArray, ...], FloatArray]:
    """The measurement again from :func:`_forearm_start` (frames ``p`` that fit badly)."""
    r, er, s = _forearm_start(arm, p)
    return _track(arm, p, r, er, s, RETRY_TRACK_ITERATIONS)


def _weighted(
    s_meas: tuple[Any, Any, Any], info: tuple[Any, ...], resid: Any, noise_var: Any, gate: Any
) -> tuple[Any, ...]:
    """A frame's shoulder information ``L`` (6) and ``L z`` (3), floats or arrays alike
    (``noise_var`` the sensors' noise variance, ``gate`` three times their sd): frames that
    fit badly (slipped band, glitch) say little about the shoulder."""
    q = resid / gate
    w = 1.0 / (noise_var * (1.0 + q * q))
    l00, l01, l02, l11, l12, l22 = (v * w for v in info)
    zx, zy, zz = s_meas
    return (
        l00, l01, l02, l11, l12, l22,
        l00 * zx + l01 * zy + l02 * zz,
        l01 * zx + l11 * zy + l12 * zz,
        l02 * zx + l12 * zy + l22 * zz,
    )  # fmt: skip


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


def _check_shape(sensors_cm: ArrayLike) -> FloatArray:
    p = np.asarray(sensors_cm, dtype=np.float64)
    if p.ndim == 2 and p.shape == (4, 3):
        p = p[None]
    if p.ndim != 3 or p.shape[1:] != (4, 3):
        raise KinematicsError(
            f"sensor positions must have shape (n, 4, 3) cm (stations 1..4, x y z); "
            f"got shape {np.shape(sensors_cm)}"
        )
    return p


def _check_sensors(sensors_cm: ArrayLike) -> FloatArray:
    p = _check_shape(sensors_cm)
    if not np.all(np.isfinite(p)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(p), axis=(1, 2)))[0])
        raise KinematicsError(f"sensor positions of frame {bad} are not finite: {p[bad].tolist()}")
    return p


_ROW_LEN = 39
"""A solver's row for the compiled solve (see :data:`streamprim.kinematics.kernel.ROW`)."""

_STATE_LEN = 20
"""A solver's state row (see :data:`streamprim.kinematics.kernel.STATE`, plus the count)."""


class IKBank(SlotBank):
    """The state of several online IK stages, one slot each, in shared arrays: each
    stage's solver (``row`` ``(slots, 39)``, ``q``, ``tracked``, ``state`` ``(slots, 20)``,
    ``sfe`` the last sfe, NaN for none) and the stage's previous frame for station alignment
    (``prev_pos`` ``(slots, 4, 3)``, ``prev_st`` ``(slots, 4)``, ``has_prev``). The live
    service's trackers share one, so that one compiled call solves a frame of each
    (:func:`solve_slots`); a solver or stage alone has a bank of its own."""

    row: FloatArray
    q: FloatArray
    tracked: NDArray[np.bool_]
    state: FloatArray
    sfe: FloatArray
    prev_pos: FloatArray
    prev_st: FloatArray
    has_prev: NDArray[np.bool_]

    def __init__(self, size: int = 1) -> None:
        super().__init__(
            {
                "row": ((_ROW_LEN,), np.float64, "zeros"),
                "q": ((), np.float64, "zeros"),
                "tracked": ((), np.bool_, "zeros"),
                "state": ((_STATE_LEN,), np.float64, "zeros"),
                "sfe": ((), np.float64, "zeros"),
                "prev_pos": ((4, 3), np.float64, "zeros"),
                "prev_st": ((4,), np.float64, "zeros"),
                "has_prev": ((), np.bool_, "zeros"),
            },
            {},
            size,
        )

    def adopt(self, stage: Any) -> None:
        """Move ``stage``'s slot (a stage holding ``_bank``, ``_slot`` and maybe a
        ``_solver`` in that slot) into this bank; the stage and its solver go on as they
        were."""
        super().adopt(stage)
        solver = getattr(stage, "_solver", None)
        if solver is not None:
            solver._bank, solver._slot = stage._bank, stage._slot


class IKSolver:
    """Inverse kinematics for a stream of frames, with explicit state.

    ``calibration`` fixes the arm, the shoulder centre at the start and the body axes. State
    (one float row ``state_``, read by name through the properties below): the shoulder
    filter at the start of the current block (``block_variance_`` cm^2 as the upper triangle
    ``(xx, xy, xz, yy, yz, zz)``, ``block_shoulder_`` in body axes, ``block_t_``), the
    information gathered since (``block_sum_``), the frame count (``frames_``); and the last
    sfe (``last_sfe_``, for singular poses); each frame's filtered centre is in its result.
    Feeding frames whole, in chunks or one at a time gives identical results; so does solving
    several solvers' frames in one call (:func:`solve_many`).

    The state lives in slot ``slot`` of ``bank`` (an :class:`IKBank`; by default one of the
    solver's own), reset there.
    """

    def __init__(
        self, calibration: Calibration, *, bank: IKBank | None = None, slot: int | None = None
    ) -> None:
        self.calibration = calibration
        if bank is None:
            bank, slot = IKBank(), None
        self._bank = bank
        self._slot = bank.take() if slot is None else slot
        self._geom = ArmGeometry.from_anthropometry(self.calibration.anthropometry)
        self._arm = _Arm(self._geom)
        self._body = np.asarray(self.calibration.body_rotation, dtype=np.float64)
        self._body_l: list[float] = self._body.reshape(9).tolist()
        s0 = (self._body @ np.asarray(self.calibration.shoulder_cm, dtype=np.float64)).tolist()
        self._s0: tuple[float, float, float] = (s0[0], s0[1], s0[2])
        sd = float(self.calibration.tracking.sensor_noise_cm)
        # what a batch needs per row (see _solve_tracked): the arm, the calibrated centre,
        # the noise variance and gate of the filter's weights, the body axes
        self._row = np.concatenate([self._arm.row, s0, [sd * sd, 3.0 * sd], self._body_l])
        trk = self.calibration.tracking
        self._q = np.array([float(trk.drift_cm_per_sqrt_s) ** 2])
        self._tracked = np.array([bool(trk.enabled)])
        self.reset()

    def __repr__(self) -> str:
        return f"IKSolver(calibration={self.calibration!r})"

    def reset(self) -> None:
        """Back to the state right after construction."""
        v0 = float(self.calibration.tracking.initial_sd_cm) ** 2
        b, k = self._bank, self._slot
        b.row[k] = self._row
        b.q[k] = self._q[0]
        b.tracked[k] = self._tracked[0]
        # the layout of streamprim.kinematics.kernel.STATE: one row, so that the compiled
        # solve advances it in place
        b.state[k] = [v0, 0.0, 0.0, v0, 0.0, v0, *self._s0, math.nan, *([0.0] * 9), 0.0]
        b.sfe[k] = math.nan

    @property
    def state_(self) -> FloatArray:
        """The state row (a view of the bank's; written in place by the solve)."""
        row: FloatArray = self._bank.state[self._slot]
        return row

    @state_.setter
    def state_(self, v: FloatArray) -> None:
        self._bank.state[self._slot] = v

    @property
    def last_sfe_(self) -> float | None:
        v = float(self._bank.sfe[self._slot])
        return None if math.isnan(v) else v

    @last_sfe_.setter
    def last_sfe_(self, v: float | None) -> None:
        self._bank.sfe[self._slot] = math.nan if v is None else v

    # the state's parts, by name
    @property
    def block_variance_(self) -> tuple[float, ...]:
        return tuple(self.state_[0:6].tolist())

    @block_variance_.setter
    def block_variance_(self, v: tuple[float, ...]) -> None:
        self.state_[0:6] = v

    @property
    def block_shoulder_(self) -> tuple[float, float, float]:
        a, b, c = self.state_[6:9].tolist()
        return (a, b, c)

    @block_shoulder_.setter
    def block_shoulder_(self, v: tuple[float, float, float]) -> None:
        self.state_[6:9] = v

    @property
    def block_t_(self) -> float | None:
        t = float(self.state_[9])
        return None if math.isnan(t) else t

    @block_t_.setter
    def block_t_(self, v: float | None) -> None:
        self.state_[9] = math.nan if v is None else v

    @property
    def block_sum_(self) -> tuple[float, ...]:
        return tuple(self.state_[10:19].tolist())

    @block_sum_.setter
    def block_sum_(self, v: tuple[float, ...]) -> None:
        self.state_[10:19] = v

    @property
    def frames_(self) -> int:
        return int(self.state_[19])

    @frames_.setter
    def frames_(self, v: int) -> None:
        self.state_[19] = v

    def clone(self) -> IKSolver:
        """A fresh solver with the same calibration (state reset)."""
        return IKSolver(self.calibration)

    def solve(self, sensors_cm: ArrayLike, t: ArrayLike | None = None) -> IKResult:
        """Angles for ``sensors_cm`` ``(n, 4, 3)`` (transmitter frame, cm) at times ``t`` (n,) s.

        Without ``t`` frames are taken ``1 / calibration.tracking.nominal_rate_hz`` apart.
        """
        return solve_many([(self, sensors_cm, t)])[0]

    # -- internals ---------------------------------------------------------------------------

    def _body_axes(self, p_tr: FloatArray) -> _Vec:
        b = self._body_l
        qx, qy, qz = p_tr[:, :, 0], p_tr[:, :, 1], p_tr[:, :, 2]
        return (
            b[0] * qx + b[1] * qy + b[2] * qz,
            b[3] * qx + b[4] * qy + b[5] * qz,
            b[6] * qx + b[7] * qy + b[8] * qz,
        )

    def _times(self, tt: FloatArray | None, n: int) -> FloatArray:
        if tt is None:
            # frame k of the stream at k / rate: the same times however it is chunked
            rate = self.calibration.tracking.nominal_rate_hz
            return (self.frames_ + np.arange(n, dtype=np.float64)) / rate
        return tt

    def _filter_chunk(
        self, x: tuple[FloatArray, ...], z: tuple[FloatArray, ...], tt: FloatArray
    ) -> FloatArray:
        """Causal Kalman filter of the shoulder centre (random walk) for ``n`` frames:
        information ``x`` (9 arrays ``(n, 1)``, see :func:`_weighted`) of the measured centres
        ``z`` (3 arrays ``(n, 1)``) at times ``tt`` (n,).

        Frames are fused block by block (:data:`FILTER_BLOCK_FRAMES`, counted from the first
        frame): a frame's estimate is the posterior from the state at its block's start, grown
        by the random walk up to the frame's time, and the block's information so far. A
        measurement far from the block's starting centre (:data:`SHOULDER_GATE_CM`) counts
        less. Only the block-to-block step is sequential. Returns the centres ``(n, 3)``.
        """
        n = tt.shape[0]
        m = FILTER_BLOCK_FRAMES
        pos0 = self.frames_ % m
        nb = (pos0 + n + m - 1) // m
        cols = np.concatenate(x, axis=1)  # (n, 9)
        zx, zy, zz = z[0][:, 0], z[1][:, 0], z[2][:, 0]
        acc = np.empty((n, 9))
        if self.block_t_ is None:
            self.block_t_ = float(tt[0])
        q = self.calibration.tracking.drift_cm_per_sqrt_s**2
        # the state at each block's start: sequential over the blocks
        ps = np.empty((nb, 6))
        ss = np.empty((nb, 3))
        ts = np.empty(nb)
        p_b, s_b, t_b = self.block_variance_, self.block_shoulder_, self.block_t_
        first: FloatArray = np.array(self.block_sum_)
        zero9 = np.zeros(9)
        tl = tt.tolist()
        for b in range(nb):
            ps[b], ss[b], ts[b] = p_b, s_b, t_b
            i0 = max(0, b * m - pos0)
            i1 = min(n, (b + 1) * m - pos0)
            dx, dy, dz = zx[i0:i1] - s_b[0], zy[i0:i1] - s_b[1], zz[i0:i1] - s_b[2]
            u = np.sqrt(dx * dx + dy * dy + dz * dz) / SHOULDER_GATE_CM
            u2 = u * u
            g = 1.0 / (1.0 + u2 * u2)
            rows = np.concatenate([(first if b == 0 else zero9)[None, :], cols[i0:i1] * g[:, None]])
            acc[i0:i1] = np.cumsum(rows, axis=0)[1:]
            if (b + 1) * m - pos0 <= n:  # the block ends within the chunk
                e = i1 - 1
                dt = tl[e] - t_b
                qdt = q * (dt if dt > 0.0 else 0.0)
                p_b, s_b = _kalman(p_b, s_b, qdt, tuple(acc[e].tolist()))
                t_b = tl[e]
        blk = (pos0 + np.arange(n)) // m
        pf, sf = ps[blk], ss[blk]
        qdt_f = q * np.maximum(tt - ts[blk], 0.0)
        _, (sx, sy, sz) = _kalman(
            tuple(pf[:, k] for k in range(6)),
            (sf[:, 0], sf[:, 1], sf[:, 2]),
            qdt_f,
            tuple(acc[:, k] for k in range(9)),
        )
        self.block_variance_, self.block_shoulder_, self.block_t_ = p_b, s_b, t_b
        self.frames_ += n
        self.block_sum_ = (0.0,) * 9 if self.frames_ % m == 0 else tuple(acc[n - 1].tolist())
        return np.stack([sx, sy, sz], axis=1)


def solve_many(
    work: Sequence[tuple[IKSolver, ArrayLike, ArrayLike | None]],
) -> list[IKResult]:
    """Solve the frames of several solvers (trackers) in one vectorised pass.

    ``work``: ``(solver, sensors_cm (n_i, 4, 3), t (n_i,) or None)`` per solver, each
    solver at most once. Every frame is measured and solved on its own, with its solver's
    arm; only the shoulder filter and the angles' singular-pose hold run per solver. The
    results are those of ``solver.solve(sensors_cm, t)`` for each, bit for bit, and each
    solver's state advances the same way.
    """
    items: list[tuple[IKSolver, FloatArray, FloatArray | None]] = []
    for solver, sensors, t in work:
        p_tr = _check_shape(sensors)
        tt: FloatArray | None = None
        if t is not None:
            tt = np.asarray(t, dtype=np.float64).reshape(-1)
            if tt.shape[0] != p_tr.shape[0]:
                raise KinematicsError(f"t must have shape ({p_tr.shape[0]},) s; got {np.shape(t)}")
        items.append((solver, p_tr, tt))
    if not items:
        return []
    # every check before any state changes: a bad frame raises and no solver has moved on
    p_all = items[0][1] if len(items) == 1 else np.concatenate([it[1] for it in items])
    if not np.isfinite(p_all).all():
        for it in items:
            _check_sensors(it[1])
    kern = _kernel()
    if kern is not None:
        return _solve_compiled(kern, items, p_all)
    return _solve_vectorised(items, p_all)


_KERNEL: Any = None
_KERNEL_TRIED = False


def _kernel() -> Any:
    """The compiled per-frame solve (:mod:`streamprim.kinematics.kernel`), or None where
    numba cannot be imported (then the vectorised numpy solver runs: the same bits)."""
    global _KERNEL, _KERNEL_TRIED
    if not _KERNEL_TRIED:
        _KERNEL_TRIED = True
        try:
            from streamprim.kinematics import kernel
        except ImportError:  # pragma: no cover - numba is a dependency
            _KERNEL = None
        else:
            assert (kernel.ROW, kernel.STATE + 1) == (_ROW_LEN, _STATE_LEN), "IKBank layout"
            _KERNEL = kernel
    return _KERNEL


def compiled_solve_available() -> bool:
    """Whether the compiled per-frame solve is in use (:func:`solve_rows` and
    :func:`solve_slots` need it)."""
    return _kernel() is not None


_CFG: FloatArray | None = None


def kernel_cfg() -> FloatArray:
    """The constants above in the compiled solve's order (its ``cfg``)."""
    return _kernel_cfg()


def _kernel_cfg() -> FloatArray:
    """The constants above in the kernel's order (its ``cfg``)."""
    global _CFG
    if _CFG is None:
        _CFG = np.array([float(globals()[name]) for name in _kernel().CFG_FIELDS])
    return _CFG


def warm_up() -> bool:
    """Load (or, on first use, compile and cache) the compiled solve now, so that the first
    frame of a live stream does not wait for it. Returns whether it is in use."""
    kern = _kernel()
    if kern is None:
        return False
    kern.solve(
        np.zeros((1, kern.ROW)), np.zeros(1), np.zeros(1, dtype=np.bool_),
        np.zeros((1, kern.STATE + 1)), np.array([0, 1], dtype=np.int64),
        np.zeros((1, 4, 3)), np.zeros(1), _kernel_cfg(),
        np.empty((1, 9)), np.empty(1), np.empty((1, 4)), np.empty(1), np.empty((1, 3)),
        np.empty(1, dtype=np.bool_),
    )  # fmt: skip
    return True


def _gather(solvers: Sequence[IKSolver]) -> tuple[FloatArray, FloatArray, Any, FloatArray]:
    """The kernel's per-solver rows ``(arm row, q, tracked, state)``, one row a solver
    (concatenate + reshape: np.stack costs a Python-level call per solver)."""
    b = len(solvers)
    return (
        np.concatenate([sv._row for sv in solvers]).reshape(b, -1),
        np.concatenate([sv._q for sv in solvers]),
        np.concatenate([sv._tracked for sv in solvers]),
        np.concatenate([sv.state_ for sv in solvers]).reshape(b, -1),
    )


def _run_kernel(
    kern: Any,
    solvers: tuple[FloatArray, FloatArray, Any, FloatArray],
    seg: Any,
    p: FloatArray,
    tt: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, Any]:
    """One call of the compiled solve over every frame of ``p`` ``(n, 4, 3)`` (solver j's
    frames ``seg[j]:seg[j + 1]``); returns ``(rotations (n, 9), elevation terms (n,),
    angles (n, 4), residuals (n,), shoulders (n, 3), singular (m,))``."""
    rows, q, tracked, state = solvers
    n, m = p.shape[0], rows.shape[0]
    rm = np.empty((n, 9))
    er = np.empty(n)
    angles = np.empty((n, 4))
    resid = np.empty(n)
    sh = np.empty((n, 3))
    singular = np.empty(m, dtype=np.bool_)
    kern.solve(
        rows, q, tracked, state, seg, p, tt, _kernel_cfg(), rm, er, angles, resid, sh,
        singular,
    )  # fmt: skip
    return rm, er, angles, resid, sh, singular


def _solve_compiled(
    kern: Any, items: list[tuple[IKSolver, FloatArray, FloatArray | None]], p_all: FloatArray
) -> list[IKResult]:
    """:func:`solve_many` on the compiled per-frame solve: one call for every frame."""
    m = len(items)
    n = p_all.shape[0]
    if m == 1:
        solver, _, t = items[0]
        # views: the kernel advances the solver's own state
        gathered = (solver._row[None], solver._q, solver._tracked, solver.state_[None])
        seg = np.array([0, n], dtype=np.int64)
        tt = solver._times(t, n)
    else:
        counts = [it[1].shape[0] for it in items]
        gathered = _gather([it[0] for it in items])
        seg = np.zeros(m + 1, dtype=np.int64)
        np.cumsum(counts, out=seg[1:])
        tt = np.concatenate([sv._times(t, k) for (sv, _, t), k in zip(items, counts, strict=True)])
    state = gathered[3]
    p = np.ascontiguousarray(p_all, dtype=np.float64)
    rm, er, angles, resid, sh, singular = _run_kernel(
        kern, gathered, seg, p, np.ascontiguousarray(tt, dtype=np.float64)
    )
    if m == 1:
        if singular[0]:
            angles, solver.last_sfe_ = angles_from_rotation(
                rm.reshape(n, 3, 3), er, solver.last_sfe_
            )
        elif n:
            solver.last_sfe_ = float(angles[n - 1, 0])
        return [IKResult(angles=angles, shoulder_cm=sh, residual_cm=resid)]
    out = []
    for j, (solver, _, _) in enumerate(items):
        solver.state_ = state[j]
        i0, i1 = int(seg[j]), int(seg[j + 1])
        a = angles[i0:i1]
        if singular[j]:
            a, solver.last_sfe_ = angles_from_rotation(
                rm[i0:i1].reshape(-1, 3, 3), er[i0:i1], solver.last_sfe_
            )
        elif i1 > i0:
            solver.last_sfe_ = float(a[-1, 0])
        out.append(IKResult(angles=a, shoulder_cm=sh[i0:i1], residual_cm=resid[i0:i1]))
    return out


def solve_rows(solvers: Sequence[IKSolver], p: FloatArray, t: FloatArray) -> FloatArray | None:
    """One frame for each solver (the live case of :func:`solve_many`): ``p`` ``(b, 4, 3)``
    cm finite and C-contiguous, ``t`` ``(b,)`` s, each solver once.

    Returns the angles ``(b, 4)`` deg, row j what ``solvers[j].solve(p[j:j+1], t[j:j+1])``
    gives, bit for bit, with the solvers' state advanced the same way; None (nothing
    changed) where the compiled solve is not available.
    """
    bank = solvers[0]._bank
    if all(sv._bank is bank for sv in solvers):
        slots = np.fromiter((sv._slot for sv in solvers), np.int64, len(solvers))
        return solve_slots(bank, slots, p, t)
    kern = _kernel()
    if kern is None:
        return None
    b = len(solvers)
    gathered = _gather(solvers)
    state = gathered[3]
    rm, er, angles, _, _, singular = _run_kernel(
        kern, gathered, np.arange(b + 1, dtype=np.int64), p, t
    )
    sfe = angles[:, 0].tolist()
    for j, solver in enumerate(solvers):
        solver.state_ = state[j]
        if singular[j]:
            a, solver.last_sfe_ = angles_from_rotation(
                rm[j : j + 1].reshape(-1, 3, 3), er[j : j + 1], solver.last_sfe_
            )
            angles[j] = a[0]
        else:
            solver.last_sfe_ = sfe[j]
    return angles


def solve_slots(
    bank: IKBank, slots: NDArray[np.int64], p: FloatArray, t: FloatArray
) -> FloatArray | None:
    """:func:`solve_rows` for the solvers in slots ``slots`` (distinct) of ``bank``: one
    frame each, ``p`` ``(b, 4, 3)`` cm finite and C-contiguous, ``t`` ``(b,)`` s. Their
    state is gathered from the bank and put back in one step each, not solver by solver."""
    kern = _kernel()
    if kern is None:
        return None
    b = slots.shape[0]
    state = bank.state[slots]
    gathered = (bank.row[slots], bank.q[slots], bank.tracked[slots], state)
    rm, er, angles, _, _, singular = _run_kernel(
        kern, gathered, np.arange(b + 1, dtype=np.int64), p, t
    )
    bank.state[slots] = state
    if singular.any():
        hold_singular(bank, slots, angles, rm, er, singular)
    else:
        bank.sfe[slots] = angles[:, 0]
    return angles


def hold_singular(
    bank: IKBank,
    slots: NDArray[np.int64],
    angles: FloatArray,
    rm: FloatArray,
    er: FloatArray,
    singular: NDArray[np.bool_],
) -> None:
    """The singular rows of a compiled solve of one frame per slot (``angles`` ``(b, 4)``,
    rotations ``rm`` ``(b, 9)``, elevation terms ``er``): sfe held at each slot's previous
    value, the angles set from the rotation (in place), and every row's sfe stored."""
    last = bank.sfe[slots]
    sfe = angles[:, 0].copy()
    for j in np.flatnonzero(singular).tolist():
        held = float(last[j])
        a, new = angles_from_rotation(
            rm[j : j + 1].reshape(-1, 3, 3), er[j : j + 1], None if math.isnan(held) else held
        )
        angles[j] = a[0]
        sfe[j] = math.nan if new is None else new
    bank.sfe[slots] = sfe


def _solve_vectorised(
    items: list[tuple[IKSolver, FloatArray, FloatArray | None]], p_all: FloatArray
) -> list[IKResult]:
    """:func:`solve_many` in numpy (the reference the compiled solve follows to the bit)."""
    out: list[IKResult | None] = [None] * len(items)
    batch: list[int] = []
    for i, (solver, p_tr, _) in enumerate(items):
        if p_tr.shape[0] == 0:
            out[i] = IKResult.empty()
        elif not solver.calibration.tracking.enabled:
            out[i] = _solve_untracked(solver, p_tr)
        else:
            batch.append(i)
    if batch:
        whole = len(batch) == len(items) and len(items) > 1
        results = _solve_tracked([items[i] for i in batch], p_all if whole else None)
        for i, res in zip(batch, results, strict=True):
            out[i] = res
    return [r if r is not None else IKResult.empty() for r in out]


def _solve_untracked(solver: IKSolver, p_tr: FloatArray) -> IKResult:
    """Frames about the calibrated shoulder centre (tracking off)."""
    n = p_tr.shape[0]
    arm, geom = solver._arm, solver._geom
    p = solver._body_axes(p_tr)
    b0, b1, b2 = solver._s0
    rel: _Vec = (p[0] - b0, p[1] - b1, p[2] - b2)
    solver.frames_ += n
    r, er = _solve_soa(arm, geom, rel, FRESH_ITERATIONS)
    sh = np.broadcast_to(np.array(solver._s0), (n, 3))
    return _finish([solver], [n], arm, rel, r, er, sh, solver._body_l)[0]


def _solve_tracked(
    items: list[tuple[IKSolver, FloatArray, FloatArray | None]], p_all: FloatArray | None = None
) -> list[IKResult]:
    """Tracked frames of one or more solvers; ``p_all`` their sensors concatenated, if at hand."""
    solvers = [it[0] for it in items]
    counts = [it[1].shape[0] for it in items]
    if len(items) == 1:
        solver = solvers[0]
        arm = solver._arm
        p = solver._body_axes(items[0][1])
        s0: _Vec = solver._s0  # type: ignore[assignment]
        sd = float(solver.calibration.tracking.sensor_noise_cm)
        noise_var: Any = sd * sd
        gate: Any = 3.0 * sd
        body: Sequence[Any] = solver._body_l
    else:
        rows = np.stack([sv._row for sv in solvers])
        if any(k != 1 for k in counts):
            rows = np.repeat(rows, np.asarray(counts), axis=0)
        rows = np.asfortranarray(rows)
        k0 = _Arm.ROW
        arm = _Arm.from_rows(rows[:, :k0])
        s0 = (rows[:, k0 : k0 + 1], rows[:, k0 + 1 : k0 + 2], rows[:, k0 + 2 : k0 + 3])
        noise_var, gate = rows[:, k0 + 3 : k0 + 4], rows[:, k0 + 4 : k0 + 5]
        body = b = [rows[:, k0 + 5 + j : k0 + 6 + j] for j in range(9)]
        p_tr = p_all if p_all is not None else np.concatenate([it[1] for it in items])
        qx, qy, qz = p_tr[:, :, 0], p_tr[:, :, 1], p_tr[:, :, 2]
        p = (
            b[0] * qx + b[1] * qy + b[2] * qz,
            b[3] * qx + b[4] * qy + b[5] * qz,
            b[6] * qx + b[7] * qy + b[8] * qz,
        )
    r, er, s_meas, info, resid_m = _measure(arm, p, s0)
    x = _weighted(s_meas, info, resid_m, noise_var, gate)
    # the shoulder filter: per solver, in stream order
    n = p[0].shape[0]
    sh = np.empty((n, 3))
    xm = np.concatenate(x, axis=1)  # (n, 9)
    zm = np.concatenate(s_meas, axis=1)  # (n, 3)
    i0 = 0
    for (solver, _, tt), k in zip(items, counts, strict=True):
        i1 = i0 + k
        sh[i0:i1] = solver._filter_chunk(
            tuple(xm[i0:i1, j : j + 1] for j in range(9)),
            tuple(zm[i0:i1, j : j + 1] for j in range(3)),
            solver._times(tt, k),
        )
        i0 = i1
    # the angles about the filtered centre: every frame on its own
    rel: _Vec = (p[0] - sh[:, 0:1], p[1] - sh[:, 1:2], p[2] - sh[:, 2:3])
    for _ in range(FINAL_ITERATIONS):
        r, er, _, _ = _gn(arm, rel, r, er, None)
    return _finish(solvers, counts, arm, rel, r, er, sh, body)


def _to_transmitter(b: Sequence[Any], sh: FloatArray) -> FloatArray:
    """Centres ``(n, 3)`` from body axes back to the transmitter frame: ``B^T s``."""
    sx, sy, sz = sh[:, 0:1], sh[:, 1:2], sh[:, 2:3]
    return np.concatenate(
        [
            b[0] * sx + b[3] * sy + b[6] * sz,
            b[1] * sx + b[4] * sy + b[7] * sz,
            b[2] * sx + b[5] * sy + b[8] * sz,
        ],
        axis=1,
    )


def _finish(
    solvers: list[IKSolver],
    counts: list[int],
    arm: _Arm,
    rel: _Vec,
    r: _Rot,
    er: FloatArray,
    sh: FloatArray,
    body: Sequence[Any],
) -> list[IKResult]:
    """Residuals, the retry of frames that still fit badly, and the angles per solver
    (``body``: the 9 entries of the body axes, floats or per row)."""
    n = rel[0].shape[0]
    resid = _resid(arm, rel, r, er)[:, 0]
    rm = np.concatenate(r, axis=1).reshape(n, 3, 3)
    er_f = er[:, 0].copy()
    bad = np.flatnonzero(resid > RETRY_RESIDUAL_CM)
    if bad.size:
        # a wrong minimum (or a glitch): start that frame afresh and keep the better fit
        pr: _Vec = (rel[0][bad], rel[1][bad], rel[2][bad])
        sub = arm.rows(bad)
        r2, er2 = _solve_soa(sub, solvers[0]._geom, pr, FRESH_ITERATIONS)
        resid2 = _resid(sub, pr, r2, er2)[:, 0]
        better = resid2 < resid[bad]
        idx = bad[better]
        rm2 = np.concatenate(r2, axis=1).reshape(-1, 3, 3)
        rm[idx], er_f[idx], resid[idx] = rm2[better], er2[better, 0], resid2[better]
    _anatomical(arm, rel, rm, er_f, resid)
    if len(solvers) == 1:
        solver = solvers[0]
        angles, solver.last_sfe_ = angles_from_rotation(rm, er_f, solver.last_sfe_)
        shoulder = _to_transmitter(body, sh)
        return [IKResult(angles=angles, shoulder_cm=shoulder, residual_cm=resid)]
    return _angles(solvers, counts, rm, er_f, resid, _to_transmitter(body, sh))


def _anatomical(arm: _Arm, rel: _Vec, rm: FloatArray, er_f: FloatArray, resid: FloatArray) -> None:
    """Frames whose elbow bends backwards (``er`` < :data:`BRANCH_ER_MIN_RAD`) solved again
    from their mirror pose, which is kept (in place) where it bends further forwards and fits
    within :data:`BRANCH_TOLERANCE_CM`: the sensors near the bone's axis cannot tell the two
    apart, and a human elbow does not bend backwards."""
    # the solve leaves er unwrapped: its angle in [-pi, pi) is what bends backwards or not
    er_w = (er_f + math.pi) % (2.0 * math.pi) - math.pi
    low = np.flatnonzero(er_w < BRANCH_ER_MIN_RAD)
    if not low.size:
        return
    pr: _Vec = (rel[0][low], rel[1][low], rel[2][low])
    sub = arm.rows(low)
    m = rm[low]
    r2: _Rot = (
        -m[:, 0, 0:1], -m[:, 0, 1:2], m[:, 0, 2:3],
        -m[:, 1, 0:1], -m[:, 1, 1:2], m[:, 1, 2:3],
        -m[:, 2, 0:1], -m[:, 2, 1:2], m[:, 2, 2:3],
    )  # fmt: skip
    er2 = -er_w[low][:, None]
    for _ in range(BRANCH_ITERATIONS):
        r2, er2, _, _ = _gn(sub, pr, r2, er2, None)
    resid2 = _resid(sub, pr, r2, er2)[:, 0]
    ok = (er2[:, 0] > er_w[low]) & (resid2 < resid[low] + BRANCH_TOLERANCE_CM)
    idx = low[ok]
    rm[idx] = np.concatenate(r2, axis=1).reshape(-1, 3, 3)[ok]
    er_f[idx], resid[idx] = er2[ok, 0], resid2[ok]


def _angles(
    solvers: list[IKSolver],
    counts: list[int],
    rm: FloatArray,
    er_f: FloatArray,
    resid: FloatArray,
    shoulder: FloatArray,
) -> list[IKResult]:
    """The angles of several solvers' frames: all rows at once, a solver with a singular pose
    again on its own (it needs its history)."""
    angles, _ = angles_from_rotation(rm, er_f, None)
    singular = np.hypot(rm[:, 1, 0], rm[:, 1, 1]) < SINGULAR_COS_SAA
    out = []
    i0 = 0
    for solver, k in zip(solvers, counts, strict=True):
        i1 = i0 + k
        if singular[i0:i1].any():
            angles[i0:i1], solver.last_sfe_ = angles_from_rotation(
                rm[i0:i1], er_f[i0:i1], solver.last_sfe_
            )
        else:
            solver.last_sfe_ = float(angles[i1 - 1, 0])
        out.append(
            IKResult(angles=angles[i0:i1], shoulder_cm=shoulder[i0:i1], residual_cm=resid[i0:i1])
        )
        i0 = i1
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
    "IKBank",
    "IKResult",
    "IKSolver",
    "angles_from_rotation",
    "fit_residual_cm",
    "hold_singular",
    "inverse",
    "joint_positions",
    "kabsch_pivot",
    "kernel_cfg",
    "solve_fixed",
    "solve_many",
    "solve_rows",
    "solve_slots",
]
