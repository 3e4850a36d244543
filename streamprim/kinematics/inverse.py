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
        self._body = np.asarray(self.calibration.body_rotation, dtype=np.float64)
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
        # body axes (rotation only; the shoulder is subtracted below)
        p = np.einsum("ij,nkj->nki", self._body, p_tr)
        # cut at block boundaries counted from the first frame ever, so that every frame
        # starts from the same shoulder estimate however the stream was chunked
        first = (-self.frames_) % BLOCK_FRAMES
        cuts = [0, *range(first if first else BLOCK_FRAMES, n, BLOCK_FRAMES), n]
        parts = []
        for i0, i1 in itertools.pairwise(cuts):
            if i1 > i0:
                parts.append(self._solve_block(p[i0:i1], None if tt is None else tt[i0:i1]))
        return IKResult.concatenate(parts)

    def _solve_block(self, p: FloatArray, t: FloatArray | None) -> IKResult:
        """Frames ``p`` ``(n, 4, 3)`` (body axes) that lie within one block."""
        n = p.shape[0]
        geom = self._geom
        tracking = self.calibration.tracking
        if not tracking.enabled:
            s = np.broadcast_to(self.shoulder_, (n, 3)).copy()
            r, er = solve_fixed(p - s[:, None, :], geom, INIT_ITERATIONS + FINAL_ITERATIONS)
        else:
            # each frame's own shoulder measurement, started from the filtered centre at
            # the last block boundary (drift within a block is a fraction of a mm; starting
            # from the calibrated centre instead can be cm off late in a recording and land
            # in the wrong minimum)
            s_init = self.block_shoulder_
            r, er = solve_fixed(p - s_init[None, None, :], geom, iterations=INIT_ITERATIONS)
            s_meas = np.broadcast_to(s_init, (n, 3)).copy()
            info: FloatArray | None = None
            for it in range(TRACK_ITERATIONS):
                last = it == TRACK_ITERATIONS - 1
                s_meas, r, er, info = _gn_step_tracked(p, s_meas, r, er, geom, info=last)
            assert info is not None
            resid = fit_residual_cm(p - s_meas[:, None, :], r, er, geom)
            s = self._filter(s_meas, info, resid, t, n)
            for _ in range(FINAL_ITERATIONS):
                r, er = _gn_step_fixed(p - s[:, None, :], r, er, geom)
        resid = fit_residual_cm(p - s[:, None, :], r, er, geom)
        bad = np.flatnonzero(resid > RETRY_RESIDUAL_CM)
        if bad.size:
            # a wrong minimum (or a glitch): start that frame afresh and keep the better fit
            pb = p[bad] - s[bad][:, None, :]
            r2, er2 = solve_fixed(pb, geom, iterations=INIT_ITERATIONS + FINAL_ITERATIONS)
            resid2 = fit_residual_cm(pb, r2, er2, geom)
            better = resid2 < resid[bad]
            idx = bad[better]
            r[idx], er[idx], resid[idx] = r2[better], er2[better], resid2[better]
        angles, self.last_sfe_ = angles_from_rotation(r, er, self.last_sfe_)
        self.frames_ += n
        if self.frames_ % BLOCK_FRAMES == 0:
            self.block_shoulder_ = self.shoulder_.copy()
        shoulder_tr = s @ self._body  # back to the transmitter frame: B^T s
        return IKResult(angles=angles, shoulder_cm=shoulder_tr, residual_cm=resid)

    def _filter(
        self,
        s_meas: FloatArray,
        info: FloatArray,
        resid: FloatArray,
        t: FloatArray | None,
        n: int,
    ) -> FloatArray:
        """Causal Kalman filter of the shoulder centre (random walk), frame by frame.

        ``s_meas`` ``(n, 3)`` per-frame centres, ``info`` ``(n, 3, 3)`` their information
        (per unit noise variance, body axes), ``resid`` ``(n,)`` their fit residual (cm).
        """
        tracking = self.calibration.tracking
        if t is None:
            tt = np.arange(1, n + 1, dtype=np.float64) / tracking.nominal_rate_hz
            if self.last_t_ is not None:
                tt += self.last_t_
            else:
                tt -= tt[0]
        else:
            tt = t
        prev = np.concatenate([[tt[0] if self.last_t_ is None else self.last_t_], tt[:-1]])
        qdt = (tracking.drift_cm_per_sqrt_s**2 * np.maximum(tt - prev, 0.0)).tolist()
        noise_var = tracking.sensor_noise_cm**2
        # frames that fit badly (slipped band, glitch) say little about the shoulder
        gate = 3.0 * tracking.sensor_noise_cm
        lam = info * (1.0 / (noise_var * (1.0 + (resid / gate) ** 2)))[:, None, None]
        # information-weighted measurement lam @ z, computed vectorised
        lz = np.einsum("nij,nj->ni", lam, s_meas).tolist()
        lam_l = lam.reshape(n, 9).tolist()
        sx, sy, sz = (float(v) for v in self.shoulder_)
        p = self.variance_
        out = np.empty((n, 3))
        for i in range(n):
            # predict: P + q dt I (isotropic random walk; P kept as a full matrix below)
            a00, a01, a02, a11, a12, a22 = p
            w = qdt[i]
            a00 += w
            a11 += w
            a22 += w
            # information form: P' = (P^-1 + L)^-1, s' = P' (P^-1 s + L z)
            c00 = a11 * a22 - a12 * a12
            c01 = a02 * a12 - a01 * a22
            c02 = a01 * a12 - a02 * a11
            c11 = a00 * a22 - a02 * a02
            c12 = a01 * a02 - a00 * a12
            c22 = a00 * a11 - a01 * a01
            det = a00 * c00 + a01 * c01 + a02 * c02
            l_ = lam_l[i]
            i00 = c00 / det + l_[0]
            i01 = c01 / det + l_[1]
            i02 = c02 / det + l_[2]
            i11 = c11 / det + l_[4]
            i12 = c12 / det + l_[5]
            i22 = c22 / det + l_[8]
            v0 = (c00 * sx + c01 * sy + c02 * sz) / det + lz[i][0]
            v1 = (c01 * sx + c11 * sy + c12 * sz) / det + lz[i][1]
            v2 = (c02 * sx + c12 * sy + c22 * sz) / det + lz[i][2]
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
