"""Calibration: where the shoulder is and how the sensors sit on the arm, from the data alone.

A :class:`Calibration` holds what inverse kinematics needs besides the sensors: the shoulder
centre (transmitter frame, cm), the arm (:class:`~streamprim.kinematics.Anthropometry`:
upper-arm length and the four sensors' positions in their segments' frames), the body axes
(an optional rotation of the transmitter axes), and how the shoulder's slow sway is tracked.
It is saved as a small JSON file (:meth:`Calibration.save`), the *calibration file* that
``streamprim angles --calibration FILE`` and the service accept.

:func:`calibrate` is functional calibration, without ground truth:

1. the shoulder centre starts as the centre of the sphere on which sensor 1 (rigid on the
   upper arm) moves (linear least-squares sphere fit; if the upper arm only swung in one
   plane, a circle fit plus the nominal sensor-1 distance, both sides tried);
2. a bundle adjustment then fits everything together, by Levenberg-Marquardt over all
   calibration frames: the shoulder centre and a linear drift of it, sensor 1's offset, the
   upper-arm length (the elbow hinge: forearm sensors turn about an axis through the elbow),
   the three forearm sensors' offsets, and every frame's pose (rotation and elbow angle).
   Distances between sensors on one segment and the hinge are what pin these down; weak
   priors at the default sensor placement keep directions the movement did not excite
   from wandering.

Gauges (what the sensors cannot tell, fixed by convention): the zero of the elbow angle is
not observable (turning the forearm frame about the hinge moves no sensor), so the forearm
axis is taken as the least-squares line, in the hinge plane, through the elbow and the three
forearm sensors (skin bands scatter about the bone, not all to one side); during the fit
sensor 3's x offset is held at 0 and the result is re-expressed in that convention. The
forearm and hand lengths move no sensor relative to the others, so they are set from sensors
3 and 4 by the default placement (the wrist centre :data:`WRIST_BEYOND_SENSOR3_CM` cm beyond
sensor 3, sensor 4 at :data:`FINGER_SENSOR_FRACTION` of the hand). They only matter for
the joint positions ``streamprim angles --joints`` writes, never for the angles.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from streamprim.errors import KinematicsError
from streamprim.kinematics.inverse import (
    ArmGeometry,
    _check_sensors,
    _r_apply,
    _rt_apply,
    fit_residual_cm,
    solve_fixed,
)
from streamprim.kinematics.model import JOINT_RANGES_DEG, Anthropometry
from streamprim.kinematics.receivers import ReceiverMounts, fit_arm_from_attitudes, hat_weights

FloatArray = NDArray[np.float64]

_log = logging.getLogger(__name__)

FORMAT = "streamprim-calibration"
VERSION = 1

WRIST_BEYOND_SENSOR3_CM = 2.0
"""Default placement: sensor 3 sits this far (cm) proximal of the wrist centre."""

FINGER_SENSOR_FRACTION = 0.55
"""Default placement: sensor 4 sits at this fraction of the hand length beyond the wrist."""

MAX_CALIBRATION_FRAMES = 900
""":func:`calibrate` fits at most this many frames (evenly subsampled beyond it)."""

GEOMETRY_PRIOR_SD_CM = 5.0
"""Standard deviation (cm) of the weak prior that holds each sensor offset and the upper-arm
length near the (scaled) default placement where the movement does not determine them."""

RADIUS_PRIOR_SD_CM = 1.0
"""Standard deviation (cm) of the prior that each sensor sits the limb's radius from the bone
axis (the default placement's skin offsets: 4.5, 3.5, 2.5, 1.5 cm), whichever side it is on.
With little elbow flexion in the calibration window the hinge axis is poorly pinned and a
tilt of the arm's frame trades against the sensors' offsets along it; this resolves it."""

MAX_SHOULDER_SD_CM = 1.0
"""Calibration fails when the fit leaves the shoulder centre more uncertain than this (cm,
posterior standard deviation in its worst direction): the arm did not turn at the shoulder
(a still arm on a swaying body moves sensor 1 too, but locates nothing)."""

MIN_SPREAD_CM = 0.8
"""Sensor 1 must move at least this much (RMS, cm) for the shoulder to be found."""

LAST_RESORT_SHOULDER_SD_CM = 2.0
""":func:`calibrate` with ``last_resort`` (a short recording's end, or the stream's last
try) accepts a shoulder centre this uncertain (cm): the arm barely turned at the shoulder,
so its angles are approximate (a warning says so) but the recording is not lost."""

LAST_RESORT_SPREAD_CM = 0.3
"""The movement of sensor 1 (RMS, cm) that ``last_resort`` needs."""

RING_CANDIDATES = 8
"""Shoulder starts tried around sensor 1's path besides the sphere and circle fits."""

SCREEN_FRAMES = 40
"""Frames (evenly subsampled) of the quick fit that ranks the shoulder starts."""

SCREEN_ITERATIONS = 6
"""Levenberg-Marquardt iterations of that quick fit."""

KEEP_CANDIDATES = 2
"""Best-ranked starts refined on all calibration frames."""

_IDENTITY: tuple[tuple[float, float, float], ...] = (
    (1.0, 0.0, 0.0),
    (0.0, 1.0, 0.0),
    (0.0, 0.0, 1.0),
)


@dataclass(frozen=True)
class ShoulderTracking:
    """How the shoulder's slow sway is followed during inverse kinematics.

    ``enabled``: track it (else the calibrated centre stays fixed). ``drift_cm_per_sqrt_s``:
    the random-walk intensity of the shoulder (cm per sqrt(s)): larger follows faster sway,
    smaller smooths more. ``sensor_noise_cm``: the sensors' noise (1 sd, cm; set from the
    calibration residual). ``initial_sd_cm``: uncertainty of the calibrated centre.
    ``nominal_rate_hz``: frame rate assumed when no times are given.
    """

    enabled: bool = True
    drift_cm_per_sqrt_s: float = 0.3
    sensor_noise_cm: float = 0.2
    initial_sd_cm: float = 0.3
    nominal_rate_hz: float = 30.0

    def __post_init__(self) -> None:
        for name in ("drift_cm_per_sqrt_s", "sensor_noise_cm", "initial_sd_cm", "nominal_rate_hz"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise KinematicsError(
                    f"shoulder_tracking.{name} must be a positive number; got {v!r}"
                )


@dataclass(frozen=True)
class Calibration:
    """The calibrated arm: everything inverse kinematics needs besides the sensors.

    ``shoulder_cm``: shoulder centre at the start, transmitter frame (cm).
    ``anthropometry``: upper-arm length and sensor offsets (forearm and hand lengths by the
    default placement). ``body_rotation``: rows are the body axes (forward, right, down)
    written in transmitter coordinates, so ``body = body_rotation @ (p - shoulder)``;
    identity when the subject faces the transmitter's +X. ``tracking``: shoulder sway.
    ``method``, ``frames``, ``duration_s``, ``residual_cm``, ``shoulder_sd_cm``: how it was
    obtained (the RMS sensor fit residual, and how uncertain the shoulder centre was left:
    posterior sd in its worst direction, both cm). ``receivers``: how the receivers are
    mounted (:mod:`streamprim.kinematics.receivers`), when the calibration window had their
    attitudes and they held still on the arm; then the angles come from the attitudes.
    """

    shoulder_cm: tuple[float, float, float]
    anthropometry: Anthropometry = field(default_factory=Anthropometry)
    body_rotation: tuple[tuple[float, float, float], ...] = _IDENTITY
    tracking: ShoulderTracking = field(default_factory=ShoulderTracking)
    method: str = "given"
    frames: int = 0
    duration_s: float = 0.0
    residual_cm: float | None = None
    shoulder_sd_cm: float | None = None
    receivers: ReceiverMounts | None = None

    def __post_init__(self) -> None:
        sh = np.asarray(self.shoulder_cm, dtype=np.float64)
        if sh.shape != (3,) or not np.all(np.isfinite(sh)):
            raise KinematicsError(
                f"shoulder_cm must be 3 finite numbers (cm); got {self.shoulder_cm!r}"
            )
        object.__setattr__(self, "shoulder_cm", (float(sh[0]), float(sh[1]), float(sh[2])))
        b = np.asarray(self.body_rotation, dtype=np.float64)
        if b.shape != (3, 3) or not np.all(np.isfinite(b)):
            raise KinematicsError(f"body_rotation must be a 3x3 matrix; got {self.body_rotation!r}")
        if np.max(np.abs(b @ b.T - np.eye(3))) > 1e-4 or np.linalg.det(b) < 0.0:
            raise KinematicsError(
                f"body_rotation must be a rotation (orthonormal rows, determinant +1); "
                f"got {b.tolist()}"
            )
        # re-orthonormalise a matrix written with few digits (an exact one is kept as given,
        # so save/load round-trips exactly)
        if np.max(np.abs(b @ b.T - np.eye(3))) > 1e-9:
            u, _, vt = np.linalg.svd(b)
            b = u @ vt
        object.__setattr__(
            self, "body_rotation", tuple((float(r[0]), float(r[1]), float(r[2])) for r in b)
        )

    # -- body axes ---------------------------------------------------------------------------

    def with_body_yaw(self, yaw_deg: float) -> Calibration:
        """The same calibration for a subject facing ``yaw_deg`` about the transmitter's Z.

        0 faces +X; 90 faces +Y (Z points down, so +90 turns from forward to the right).
        """
        return replace(self, body_rotation=body_rotation_for_yaw(yaw_deg))

    # -- serialisation -----------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (see ``docs/kinematics.md``)."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "shoulder_cm": list(self.shoulder_cm),
            "body_rotation": [list(r) for r in self.body_rotation],
            "anthropometry": self.anthropometry.to_dict(),
            "shoulder_tracking": {
                "enabled": self.tracking.enabled,
                "drift_cm_per_sqrt_s": self.tracking.drift_cm_per_sqrt_s,
                "sensor_noise_cm": self.tracking.sensor_noise_cm,
                "initial_sd_cm": self.tracking.initial_sd_cm,
                "nominal_rate_hz": self.tracking.nominal_rate_hz,
            },
            "fit": {
                "method": self.method,
                "frames": self.frames,
                "duration_s": self.duration_s,
                "residual_cm": self.residual_cm,
                "shoulder_sd_cm": self.shoulder_sd_cm,
            },
            **({} if self.receivers is None else {"receivers": self.receivers.to_dict()}),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, source: str = "<dict>") -> Calibration:
        """Inverse of :meth:`to_dict`; raises :class:`KinematicsError` naming the bad field."""
        if not isinstance(d, Mapping):
            raise KinematicsError(
                f"{source}: a calibration must be a JSON object; got {type(d).__name__}"
            )
        if d.get("format", FORMAT) != FORMAT:
            raise KinematicsError(
                f"{source}: field 'format' must be {FORMAT!r}; got {d.get('format')!r}"
            )
        version = d.get("version", VERSION)
        if version != VERSION:
            raise KinematicsError(
                f"{source}: field 'version' must be {VERSION}; got {version!r} "
                f"(written by a different streamprim?)"
            )
        if "shoulder_cm" not in d:
            raise KinematicsError(f"{source}: field 'shoulder_cm' is missing")
        try:
            shoulder = tuple(float(v) for v in d["shoulder_cm"])
        except (TypeError, ValueError) as exc:
            raise KinematicsError(
                f"{source}: field 'shoulder_cm' must be 3 numbers (cm); got {d['shoulder_cm']!r}"
            ) from exc
        if len(shoulder) != 3:
            raise KinematicsError(
                f"{source}: field 'shoulder_cm' must be 3 numbers (cm); got {d['shoulder_cm']!r}"
            )
        anth_d = d.get("anthropometry")
        anth = (
            Anthropometry()
            if anth_d is None
            else _field(source, "anthropometry", Anthropometry.from_dict, anth_d)
        )
        body_raw = d.get("body_rotation", _IDENTITY)
        try:
            body_l = [[float(v) for v in row] for row in body_raw]
            if len(body_l) != 3 or any(len(row) != 3 for row in body_l):
                raise ValueError("not 3x3")
            body = tuple((row[0], row[1], row[2]) for row in body_l)
        except (TypeError, ValueError, IndexError) as exc:
            raise KinematicsError(
                f"{source}: field 'body_rotation' must be a 3x3 list of numbers; got {body_raw!r}"
            ) from exc
        tr_d = d.get("shoulder_tracking", {})
        if not isinstance(tr_d, Mapping):
            raise KinematicsError(
                f"{source}: field 'shoulder_tracking' must be an object; got {tr_d!r}"
            )
        known = {
            "enabled",
            "drift_cm_per_sqrt_s",
            "sensor_noise_cm",
            "initial_sd_cm",
            "nominal_rate_hz",
        }
        unknown = sorted(set(tr_d) - known)
        if unknown:
            raise KinematicsError(
                f"{source}: unknown field(s) {unknown} in 'shoulder_tracking' "
                f"(known: {sorted(known)})"
            )
        if "enabled" in tr_d and not isinstance(tr_d["enabled"], bool):
            raise KinematicsError(
                f"{source}: field 'shoulder_tracking.enabled' must be true or false; "
                f"got {tr_d['enabled']!r}"
            )
        tracking = _field(source, "shoulder_tracking", lambda x: ShoulderTracking(**x), dict(tr_d))
        receivers = None
        if d.get("receivers") is not None:
            receivers = _field(source, "receivers", ReceiverMounts.from_dict, d["receivers"])
        fit = d.get("fit", {}) or {}
        try:
            return cls(
                shoulder_cm=(shoulder[0], shoulder[1], shoulder[2]),
                anthropometry=anth,
                body_rotation=body,
                tracking=tracking,
                method=str(fit.get("method", "given")),
                frames=int(fit.get("frames", 0)),
                duration_s=float(fit.get("duration_s", 0.0)),
                residual_cm=None if fit.get("residual_cm") is None else float(fit["residual_cm"]),
                shoulder_sd_cm=(
                    None if fit.get("shoulder_sd_cm") is None else float(fit["shoulder_sd_cm"])
                ),
                receivers=receivers,
            )
        except KinematicsError as exc:
            raise KinematicsError(f"{source}: {exc}") from exc
        except (TypeError, ValueError, AttributeError) as exc:
            raise KinematicsError(f"{source}: invalid field in 'fit': {exc}") from exc

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the calibration file (JSON)."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Calibration:
        """Read a calibration file; raises :class:`KinematicsError` naming file and field."""
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise KinematicsError(
                f"cannot read calibration file {p}: {exc.strerror or exc}"
            ) from exc
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise KinematicsError(f"{p}: line {exc.lineno}: not valid JSON ({exc.msg})") from exc
        return cls.from_dict(d, source=str(p))


def _field(source: str, name: str, fn: Any, value: Any) -> Any:
    try:
        return fn(value)
    except KinematicsError as exc:
        raise KinematicsError(f"{source}: field {name!r}: {exc}") from exc
    except (TypeError, ValueError) as exc:
        raise KinematicsError(f"{source}: field {name!r} is invalid: {exc}") from exc


def body_rotation_for_yaw(yaw_deg: float) -> tuple[tuple[float, float, float], ...]:
    """Body axes (rows, transmitter coordinates) of a subject facing ``yaw_deg`` about Z."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    # forward = (c, s, 0), right = (-s, c, 0), down = Z
    return ((c, s, 0.0), (-s, c, 0.0), (0.0, 0.0, 1.0))


# ---------------------------------------------------------------------------------------------
# functional calibration


def fit_sphere(points: FloatArray) -> tuple[FloatArray, float]:
    """Least-squares sphere through ``points`` ``(n, 3)``: ``(centre (3,), radius)`` in cm.

    The algebraic fit ``|x|^2 = 2 c.x + d`` (linear), about the points' mean for conditioning.
    """
    mu = points.mean(axis=0)
    x = points - mu
    a = np.hstack([2.0 * x, np.ones((x.shape[0], 1))])
    b = np.sum(x * x, axis=1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    c = sol[:3]
    r2 = float(sol[3] + c @ c)
    return c + mu, math.sqrt(max(r2, 0.0))


def _shoulder_candidates(
    p1: FloatArray, r_nominal: float, min_spread_cm: float = MIN_SPREAD_CM
) -> list[FloatArray]:
    """Starting shoulder centres from sensor 1's path ``p1`` ``(n, 3)`` (body axes).

    The sphere fit when the path spans a surface; a circle fit (both sides of its plane) when
    it is nearer an arc; and, as an arc of a few tens of degrees fixes its centre poorly, a
    ring of points ``r_nominal`` from the path's mean, perpendicular to its main direction.
    The bundle adjustment, which also sees the forearm, picks among them.
    """
    mu = p1.mean(axis=0)
    x = p1 - mu
    _, sv, vt = np.linalg.svd(x, full_matrices=False)
    spread = np.zeros(3)
    spread[: sv.shape[0]] = sv / math.sqrt(max(x.shape[0], 1))
    if spread[0] < min_spread_cm:
        raise KinematicsError(
            f"cannot calibrate: the upper-arm sensor (station 1) moved too little "
            f"(RMS spread {spread[0]:.2f} cm along its main direction, at least "
            f"{min_spread_cm} cm needed): move the whole arm at the shoulder in the first "
            f"seconds, or give a calibration file"
        )
    e1, e2, e3 = vt[0], vt[1], vt[2]
    cands: list[FloatArray] = []
    if spread[1] > 0.1 * spread[0] and spread[2] > 0.25 * spread[1]:
        c, _ = fit_sphere(p1)
        cands.append(c)
    if spread[1] > 0.05 * spread[0]:
        uv = np.stack([x @ e1, x @ e2], axis=1)
        a = np.hstack([2.0 * uv, np.ones((uv.shape[0], 1))])
        sol, *_ = np.linalg.lstsq(a, np.sum(uv * uv, axis=1), rcond=None)
        cc = sol[:2]
        rho2 = float(sol[2] + cc @ cc)
        if rho2 < (2.0 * r_nominal) ** 2:
            h = math.sqrt(max(r_nominal**2 - rho2, 0.0))
            centre = mu + cc[0] * e1 + cc[1] * e2
            cands.extend([centre + h * e3, centre - h * e3])
    for k in range(RING_CANDIDATES):
        phi = 2.0 * math.pi * k / RING_CANDIDATES
        cands.append(mu + r_nominal * (math.cos(phi) * e2 + math.sin(phi) * e3))
    return cands


POSE_ITERATIONS = 4
"""Gauss-Newton iterations when a frame's pose is solved afresh during calibration."""

REFRESH_EVERY = 5
"""During the fit, every frame's pose is solved afresh every this many iterations (and at
the end), keeping what fits better: a frame stuck in a wrong minimum cannot leave it in the
joint fit, and would bend the arm's geometry toward it."""

KNOT_SPACING_S = 1.5
"""During calibration the shoulder centre is a piecewise-linear curve with knots this far apart."""


@dataclass
class _Params:
    """The global unknowns of the bundle adjustment (body axes, cm).

    ``knots`` ``(k, 3)``: the shoulder centre at the knot times (piecewise linear between);
    ``o1`` ``(3,)``; ``upper``; ``fore`` ``(3, 3)`` whose ``[1, 0]`` (sensor 3's x) stays 0:
    the elbow-angle gauge.
    """

    knots: FloatArray
    o1: FloatArray
    upper: float
    fore: FloatArray

    def vector(self) -> FloatArray:
        return np.concatenate(
            [
                self.knots.ravel(),
                self.o1,
                [self.upper],
                self.fore[0],
                self.fore[1, 1:],
                self.fore[2],
            ]
        )

    def with_vector(self, x: FloatArray) -> _Params:
        k = 3 * self.knots.shape[0]
        g = x[k:]
        fore = np.array([g[4:7], [0.0, g[7], g[8]], g[9:12]])
        return _Params(
            knots=x[:k].reshape(-1, 3).copy(), o1=g[0:3].copy(), upper=float(g[3]), fore=fore
        )

    def geometry(self) -> ArmGeometry:
        return ArmGeometry(o1=self.o1, upper=self.upper, fore=self.fore)


_NA = 12  # unknowns of the arm (besides the shoulder knots)


def _ba_system(
    p: FloatArray,
    w: FloatArray,
    prm: _Params,
    r: FloatArray,
    er: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Residuals ``(n, 12)`` and Jacobians wrt the frame unknowns ``(n, 12, 4)`` and globals
    ``(n, 12, 3k + 12)``, all in the upper-arm frame. ``w`` ``(n, k)``: knot weights."""
    n = p.shape[0]
    k = prm.knots.shape[0]
    ng = 3 * k + _NA
    geom = prm.geometry()
    m, g = geom.model_points(er)
    s_t = w @ prm.knots
    e = m - _rt_apply(r, p - s_t[:, None, :])  # (n, 4, 3)
    jl = np.zeros((n, 4, 3, 4))
    jl[:, :, :, :3] = -_skew_batch(m)
    jl[:, :, :, 3] = g
    jg = np.zeros((n, 4, 3, ng))
    rt = np.swapaxes(r, 1, 2)  # R^T
    for j in range(k):
        jg[:, :, :, 3 * j : 3 * j + 3] = (rt * w[:, j, None, None])[:, None, :, :]
    a0 = 3 * k
    jg[:, 0, :, a0 : a0 + 3] = np.eye(3)
    jg[:, 1:, 2, a0 + 3] = 1.0
    c, sn = np.cos(er), np.sin(er)
    ry = np.zeros((n, 3, 3))
    ry[:, 0, 0] = c
    ry[:, 0, 2] = sn
    ry[:, 1, 1] = 1.0
    ry[:, 2, 0] = -sn
    ry[:, 2, 2] = c
    jg[:, 1, :, a0 + 4 : a0 + 7] = ry
    jg[:, 2, :, a0 + 7 : a0 + 9] = ry[:, :, 1:]
    jg[:, 3, :, a0 + 9 : a0 + 12] = ry
    return e.reshape(n, 12), jl.reshape(n, 12, 4), jg.reshape(n, 12, ng)


def _skew_batch(v: FloatArray) -> FloatArray:
    out = np.zeros((*v.shape, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


@dataclass
class _Prior:
    """Priors: linear rows ``|A x - b|^2`` (already weighted) and radial terms
    ``w^2 (sqrt(x_i^2 + x_j^2) - r0)^2`` (a sensor's distance from its bone's axis)."""

    a: FloatArray  # (m, ng)
    b: FloatArray  # (m,)
    radial: list[tuple[int, int | None, float, float]]  # (index x, index y, r0 cm, weight)

    def residual(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Weighted prior residuals and their Jacobian ``(m + k, ng)`` at ``x``."""
        rows = [self.a @ x - self.b]
        jac = [self.a]
        if self.radial:
            res = np.empty(len(self.radial))
            jr = np.zeros((len(self.radial), x.shape[0]))
            for k, (ix, iy, r0, w) in enumerate(self.radial):
                vx = float(x[ix])
                vy = 0.0 if iy is None else float(x[iy])
                r = math.hypot(vx, vy)
                res[k] = w * (r - r0)
                if r > 1e-9:
                    jr[k, ix] = w * vx / r
                    if iy is not None:
                        jr[k, iy] = w * vy / r
            rows.append(res)
            jac.append(jr)
        return np.concatenate(rows), np.vstack(jac)


def _bundle_adjust(
    p: FloatArray,
    w: FloatArray,
    prm: _Params,
    prior: _Prior,
    iterations: int,
    poses: tuple[FloatArray, FloatArray] | None = None,
    rounds: int = 2,
) -> tuple[_Params, FloatArray, FloatArray, float]:
    """Levenberg-Marquardt over globals and every frame's pose. Returns the fit and cost.

    ``poses``: a start for the frames' ``(R, er)`` (default: solved with ``prm``'s arm).
    ``rounds``: how many times a converged fit may start again after its frames were
    re-solved into better minima.
    """
    if poses is None:
        r, er = solve_fixed(p - (w @ prm.knots)[:, None, :], prm.geometry(), POSE_ITERATIONS)
    else:
        r, er = poses
    ng = prior.a.shape[1]

    def refresh_poses(
        prm_: _Params, r_: FloatArray, er_: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        # a frame whose pose sits in a wrong minimum cannot leave it while everything is
        # fitted jointly: solve every frame afresh with the current arm, keep what fits better
        pr_ = p - (w @ prm_.knots)[:, None, :]
        g_ = prm_.geometry()
        r_new, er_new = solve_fixed(pr_, g_, iterations=POSE_ITERATIONS)
        better = fit_residual_cm(pr_, r_new, er_new, g_) < fit_residual_cm(pr_, r_, er_, g_)
        return (
            np.where(better[:, None, None], r_new, r_),
            np.where(better, er_new, er_),
        )

    def cost_of(prm_: _Params, r_: FloatArray, er_: FloatArray) -> float:
        m, _ = prm_.geometry().model_points(er_)
        e = m - _rt_apply(r_, p - (w @ prm_.knots)[:, None, :])
        dx, _ = prior.residual(prm_.vector())
        return float(np.sum(e * e) + np.sum(dx * dx))

    cost = cost_of(prm, r, er)
    mu = 1e-3
    done = False
    eye4 = np.eye(4)
    for it in range(iterations):
        if it % REFRESH_EVERY == REFRESH_EVERY - 1:
            r, er = refresh_poses(prm, r, er)
            cost = cost_of(prm, r, er)
        e, jl, jg = _ba_system(p, w, prm, r, er)
        x = prm.vector()
        jlt = np.swapaxes(jl, 1, 2)
        hll = jlt @ jl
        hlg = jlt @ jg
        jg2 = jg.reshape(-1, ng)
        pr, pj = prior.residual(x)
        hgg = jg2.T @ jg2 + pj.T @ pj
        bl = (jlt @ e[:, :, None])[:, :, 0]
        bg = jg2.T @ e.reshape(-1) + pj.T @ pr
        diag_ll = np.einsum("nii->ni", hll)
        improved = False
        for _try in range(8):
            hll_d = hll + (mu * diag_ll + 1e-9)[:, :, None] * eye4
            hgg_d = hgg + mu * np.diag(np.diag(hgg)) + 1e-9 * np.eye(ng)
            inv_hll = np.linalg.inv(hll_d)
            inv_hlg = inv_hll @ hlg  # (n, 4, ng)
            inv_bl = (inv_hll @ bl[:, :, None])[:, :, 0]
            hlg2 = hlg.reshape(-1, ng)
            schur = hgg_d - hlg2.T @ inv_hlg.reshape(-1, ng)
            rhs = -(bg - hlg2.T @ inv_bl.reshape(-1))
            try:
                dg = np.linalg.solve(schur, rhs)
            except np.linalg.LinAlgError:
                mu *= 10.0
                continue
            dl = -(inv_bl + inv_hlg @ dg)
            prm_new = prm.with_vector(x + dg)
            r_new = r @ _expmap(dl[:, :3])
            er_new = er + dl[:, 3]
            if prm_new.upper <= 1.0:
                mu *= 10.0
                continue
            c_new = cost_of(prm_new, r_new, er_new)
            if c_new < cost:
                done = (cost - c_new) <= 1e-8 * cost
                prm, r, er, cost = prm_new, r_new, er_new, c_new
                mu = max(mu / 3.0, 1e-9)
                improved = True
                break
            mu *= 10.0
        if not improved or done:
            break
    r2, er2 = refresh_poses(prm, r, er)
    if rounds > 1 and cost_of(prm, r2, er2) < cost * (1.0 - 1e-6):
        # frames moved to better minima: let the arm settle on them
        return _bundle_adjust(p, w, prm, prior, iterations, (r2, er2), rounds - 1)
    return prm, r, er, cost


def _prior(
    prm0: _Params,
    knot_dt: FloatArray,
    tracking: ShoulderTracking,
    geometry_sd_cm: float,
    radii: FloatArray,
) -> _Prior:
    """Priors: the arm near ``prm0`` (sd ``geometry_sd_cm``), each sensor ``radii[k]`` cm from
    its bone's axis (sd :data:`RADIUS_PRIOR_SD_CM`), the shoulder a random walk."""
    k = prm0.knots.shape[0]
    ng = 3 * k + _NA
    rows: list[FloatArray] = []
    rhs: list[float] = []
    noise = tracking.sensor_noise_cm
    x0 = prm0.vector()
    for i in range(3 * k, ng):
        row = np.zeros(ng)
        row[i] = noise / geometry_sd_cm
        rows.append(row)
        rhs.append(float(row[i] * x0[i]))
    for j in range(k - 1):
        sd = tracking.drift_cm_per_sqrt_s * math.sqrt(float(knot_dt[j]))
        for c in range(3):
            row = np.zeros(ng)
            row[3 * (j + 1) + c] = noise / sd
            row[3 * j + c] = -noise / sd
            rows.append(row)
            rhs.append(0.0)
    # each sensor's distance from its bone's axis is about the limb's radius there (skin)
    a0 = 3 * k
    w_r = noise / RADIUS_PRIOR_SD_CM
    radial: list[tuple[int, int | None, float, float]] = [
        (a0 + 0, a0 + 1, radii[0], w_r),  # sensor 1 (x, y)
        (a0 + 4, a0 + 5, radii[1], w_r),  # sensor 2
        (a0 + 7, None, radii[2], w_r),  # sensor 3 (x held at 0 during the fit)
        (a0 + 9, a0 + 10, radii[3], w_r),  # sensor 4
    ]
    return _Prior(a=np.array(rows), b=np.array(rhs), radial=radial)


def _expmap(w: FloatArray) -> FloatArray:
    from streamprim.kinematics.inverse import _expmap as ex

    return ex(w)


def _shoulder_sd(
    p: FloatArray,
    w: FloatArray,
    prm: _Params,
    prior: _Prior,
    r: FloatArray,
    er: FloatArray,
    sd: float,
) -> float:
    """Posterior standard deviation (cm, worst direction) of the shoulder centre at the first
    frame: how well the movement (and the priors) pinned it down."""
    _, jl, jg = _ba_system(p, w, prm, r, er)
    ng = jg.shape[2]
    _, pj = prior.residual(prm.vector())
    jlt = np.swapaxes(jl, 1, 2)
    hll_inv = np.linalg.inv(jlt @ jl + 1e-9 * np.eye(4))
    hlg = jlt @ jg
    jg2 = jg.reshape(-1, ng)
    schur = jg2.T @ jg2 + pj.T @ pj - hlg.reshape(-1, ng).T @ (hll_inv @ hlg).reshape(-1, ng)
    try:
        cov = np.linalg.inv(schur)[:3, :3] * sd * sd
    except np.linalg.LinAlgError:
        return math.inf
    return float(math.sqrt(max(float(np.max(np.linalg.eigvalsh(cov))), 0.0)))


def _regauged_er(fore_fit: FloatArray, fore: FloatArray, er: FloatArray) -> FloatArray:
    """The fitted elbow angles ``er`` in the gauge of :func:`_regauge_elbow`: the offsets
    turned by ``Ry(-d)`` about the hinge mean every angle grows by ``d``."""
    d_fit = math.atan2(float(fore_fit[1, 0]), float(fore_fit[1, 2]))
    d_new = math.atan2(float(fore[1, 0]), float(fore[1, 2]))
    return np.asarray(er + (d_fit - d_new))


def _regauge_elbow(fore: FloatArray) -> FloatArray:
    """Forearm sensor offsets ``(3, 3)`` re-expressed so the forearm axis is the
    least-squares line through the elbow and the three sensors, in the hinge plane.

    Turning the forearm frame about the hinge by ``d`` (offsets ``Ry(-d) o``, every elbow
    angle ``+ d``) changes no sensor position: the elbow's zero is a convention. The one
    chosen minimises the sensors' summed squared x offsets (their distance from the axis
    within the hinge plane): skin-mounted bands scatter about the bone, not to one side.
    """
    x, z = fore[:, 0], fore[:, 2]
    d = 0.5 * math.atan2(2.0 * float(np.sum(x * z)), float(np.sum(z * z - x * x)))
    c, s = math.cos(d), math.sin(d)
    out = fore.copy()
    out[:, 0] = c * x - s * z
    out[:, 2] = s * x + c * z
    return out


ELBOW_HYPEREXTENSION_DEG = 10.0
"""Most an elbow bends backwards (deg): beyond it a pose is taken as the mirror solution."""


def _branch_score(r: FloatArray, er: FloatArray) -> float:
    """How anatomical the fitted poses are: the share of frames whose elbow bends forwards
    (er >= -ELBOW_HYPEREXTENSION_DEG) plus the share whose humeral rotation is in range."""
    er_deg = np.degrees(er)
    hr = np.degrees(np.arctan2(r[:, 1, 0], r[:, 1, 1]))
    lo, hi = JOINT_RANGES_DEG["hr"]
    ok_er = (er_deg >= -ELBOW_HYPEREXTENSION_DEG) & (er_deg <= JOINT_RANGES_DEG["er"][1] + 20.0)
    ok_hr = (hr >= lo - 20.0) & (hr <= hi + 20.0)
    return float(np.mean(ok_er)) + float(np.mean(ok_hr))


def _anatomical_branch(
    prm: _Params, r: FloatArray, er: FloatArray
) -> tuple[_Params, FloatArray, FloatArray]:
    """The fit, or its mirror if that is the anatomical one.

    Turning the upper-arm frame half a turn about its own axis and bending the elbow the
    other way (``R -> R Rz(180)``, ``er -> -er``), with every sensor offset's x and y
    negated, puts every sensor exactly where it was: the sensors cannot tell an arm from its
    mirror (with the straps on the other side and the elbow bent backwards). A human elbow
    does not bend backwards, and humeral rotation stays within about +-90 degrees: the branch
    whose poses are anatomical is kept."""
    flip = np.array([-1.0, -1.0, 1.0])
    r_m = r * flip[None, None, :]  # R Rz(180): the x and y columns negated
    er_m = -er
    if _branch_score(r_m, er_m) <= _branch_score(r, er):
        return prm, r, er
    fore = prm.fore * flip[None, :]
    mirrored = _Params(knots=prm.knots.copy(), o1=prm.o1 * flip, upper=prm.upper, fore=fore)
    return mirrored, r_m, er_m


def calibrate(
    sensors_cm: ArrayLike,
    t: ArrayLike | None = None,
    *,
    body_rotation: tuple[tuple[float, float, float], ...] | None = None,
    tracking: ShoulderTracking | None = None,
    nominal: Anthropometry | None = None,
    iterations: int = 40,
    attitudes: ArrayLike | None = None,
    last_resort: bool = False,
) -> Calibration:
    """Functional calibration from sensor positions ``(n, 4, 3)`` cm (transmitter frame).

    ``t`` ``(n,)`` s are the frame times (default: 30 Hz); the shoulder may drift linearly
    over the frames given (use the first seconds of a recording). ``body_rotation``: the
    body axes (default: the subject faces +X). ``nominal``: the arm the weak priors and the
    start use (default :class:`Anthropometry`). ``attitudes`` ``(n, 4, 3, 3)``: the
    receivers' attitudes (transmitter frame), when the recording has them: their mounts are
    then calibrated too (:mod:`streamprim.kinematics.receivers`). ``last_resort``: accept a
    movement that locates the shoulder only roughly (:data:`LAST_RESORT_SHOULDER_SD_CM`),
    with a warning, where no more data will come. The returned calibration's
    ``shoulder_cm`` is the centre at the first frame. Raises :class:`KinematicsError` when
    the upper arm moved too little to locate the shoulder.
    """
    from threadpoolctl import threadpool_limits

    # one BLAS thread: the fit's products are small, threads only contend (10x slower on a
    # busy 2-core machine), and the result is then the same to the last bit everywhere
    with threadpool_limits(limits=1, user_api="blas"):
        return _calibrate(
            sensors_cm, t, body_rotation, tracking, nominal, iterations, attitudes, last_resort
        )


def _calibrate(
    sensors_cm: ArrayLike,
    t: ArrayLike | None,
    body_rotation: tuple[tuple[float, float, float], ...] | None,
    tracking: ShoulderTracking | None,
    nominal: Anthropometry | None,
    iterations: int,
    attitudes: ArrayLike | None = None,
    last_resort: bool = False,
) -> Calibration:
    p_tr = _check_sensors(sensors_cm)
    n = p_tr.shape[0]
    if n < 10:
        raise KinematicsError(f"cannot calibrate from {n} frames: at least 10 are needed")
    if t is None:
        tt = np.arange(n, dtype=np.float64) / 30.0
    else:
        tt = np.asarray(t, dtype=np.float64).reshape(-1)
        if tt.shape[0] != n:
            raise KinematicsError(f"t must have shape ({n},) s; got {np.shape(t)}")
    body = np.asarray(_IDENTITY if body_rotation is None else body_rotation, dtype=np.float64)
    tracking = ShoulderTracking() if tracking is None else tracking
    nominal = Anthropometry() if nominal is None else nominal
    if n > MAX_CALIBRATION_FRAMES:
        idx = np.unique(np.linspace(0, n - 1, MAX_CALIBRATION_FRAMES).round().astype(np.intp))
    else:
        idx = np.arange(n)
    p = np.einsum("ij,nkj->nki", body, p_tr[idx])
    t_ref = float(tt[0])
    tau = tt[idx] - t_ref
    span = float(tau[-1])
    n_knots = max(2, math.ceil(span / KNOT_SPACING_S) + 1) if span > 0 else 1
    knots_t = np.linspace(0.0, span, n_knots) if n_knots > 1 else np.zeros(1)
    w = hat_weights(tau, knots_t)
    offs = nominal.offsets_array()
    r_nom = float(np.linalg.norm(offs[0]))
    radii = np.hypot(offs[:, 0], offs[:, 1])

    def start(s0: FloatArray, rows: NDArray[np.intp]) -> tuple[_Params, _Prior]:
        r1 = float(np.median(np.linalg.norm(p[rows, 0, :] - s0, axis=1)))
        # the start: the nominal arm scaled so sensor 1 sits at the fitted radius
        scale = r1 / r_nom if r_nom > 0 else 1.0
        prm0 = _Params(
            knots=np.tile(s0, (n_knots, 1)),
            o1=offs[0] * np.array([1.0, 1.0, scale]),
            upper=nominal.upper_arm_cm * scale,
            fore=offs[1:] * np.array([1.0, 1.0, scale]),
        )
        prm0.fore[1, 0] = 0.0
        return prm0, _prior(prm0, np.diff(knots_t), tracking, GEOMETRY_PRIOR_SD_CM, radii)

    cands = _shoulder_candidates(
        p[:, 0, :], r_nom, LAST_RESORT_SPREAD_CM if last_resort else MIN_SPREAD_CM
    )
    all_rows = np.arange(p.shape[0])
    if len(cands) > KEEP_CANDIDATES:
        rows = np.unique(np.linspace(0, p.shape[0] - 1, SCREEN_FRAMES).round().astype(np.intp))
        ranked = []
        for s0 in cands:
            prm0, prior = start(s0, rows)
            prm, _, _, cost = _bundle_adjust(p[rows], w[rows], prm0, prior, SCREEN_ITERATIONS)
            ranked.append((cost, prm.knots[0]))
        ranked.sort(key=lambda c: c[0])
        cands = [c[1] for c in ranked[:KEEP_CANDIDATES]]
    best: tuple[float, _Params, FloatArray, FloatArray, _Prior] | None = None
    for s0 in cands:
        prm0, prior = start(s0, all_rows)
        prm, r, er, cost = _bundle_adjust(p, w, prm0, prior, iterations)
        if best is None or cost < best[0]:
            best = (cost, prm, r, er, prior)
    assert best is not None
    cost, prm, r, er, best_prior = best
    prm, r, er = _anatomical_branch(prm, r, er)
    geom = prm.geometry()
    s_t = w @ prm.knots
    m, _ = geom.model_points(er)
    resid = _r_apply(r, m) - (p - s_t[:, None, :])
    dof = max(resid.size - 4 * len(idx) - 3 * n_knots - _NA, 1)
    sd = math.sqrt(float(np.sum(resid**2)) / dof)
    rms = float(np.sqrt(np.mean(np.sum(resid**2, axis=-1))))
    shoulder_sd = _shoulder_sd(p, w, prm, best_prior, r, er, max(sd, 0.05))
    max_sd = LAST_RESORT_SHOULDER_SD_CM if last_resort else MAX_SHOULDER_SD_CM
    if shoulder_sd > max_sd:
        raise KinematicsError(
            f"cannot calibrate: the movement does not locate the shoulder (its centre is "
            f"uncertain by {shoulder_sd:.1f} cm, at most {max_sd} cm allowed): "
            f"move the whole arm at the shoulder (raise it, swing it) in the first seconds, "
            f"or give a calibration file"
        )
    if shoulder_sd > MAX_SHOULDER_SD_CM:
        _log.warning(
            "calibration: the movement locates the shoulder only to %.1f cm (%.1f s of frames): "
            "the angles are approximate; move the whole arm at the shoulder, or give a "
            "calibration file",
            shoulder_sd,
            float(tt[-1] - tt[0]),
        )
    fore = _regauge_elbow(prm.fore)
    o3z = float(fore[1, 2])
    forearm = max(o3z + WRIST_BEYOND_SENSOR3_CM, 1.0)
    hand = max((float(fore[2, 2]) - forearm) / FINGER_SENSOR_FRACTION, 1.0)
    anth = Anthropometry(
        upper_arm_cm=prm.upper,
        forearm_cm=forearm,
        hand_cm=hand,
        sensor_offsets_cm=tuple(
            (float(o[0]), float(o[1]), float(o[2])) for o in np.vstack([prm.o1, fore])
        ),
    )
    shoulder_tr = body.T @ prm.knots[0]
    receivers = None
    if attitudes is not None:
        att = np.asarray(attitudes, dtype=np.float64)
        if att.shape != (n, 4, 3, 3):
            raise KinematicsError(
                f"attitudes must have shape ({n}, 4, 3, 3) (one matrix per station); "
                f"got {att.shape}"
            )
        # the poses in the convention the angles use: the elbow angle regauged as the offsets
        er_g = _regauged_er(prm.fore, fore, er)
        receivers, why = fit_arm_from_attitudes(p_tr[idx], att[idx], tt[idx], body, (r, er_g))
        if receivers is None:
            _log.warning("calibration: not using the receivers' attitudes: %s", why)
    return Calibration(
        shoulder_cm=(float(shoulder_tr[0]), float(shoulder_tr[1]), float(shoulder_tr[2])),
        anthropometry=anth,
        body_rotation=tuple((float(r_[0]), float(r_[1]), float(r_[2])) for r_ in body),
        tracking=replace(tracking, sensor_noise_cm=max(sd, 0.05)),
        method="functional",
        frames=n,
        duration_s=float(tt[-1] - tt[0]),
        residual_cm=rms,
        shoulder_sd_cm=shoulder_sd,
        receivers=receivers,
    )


__all__ = [
    "FINGER_SENSOR_FRACTION",
    "WRIST_BEYOND_SENSOR3_CM",
    "Calibration",
    "ShoulderTracking",
    "body_rotation_for_yaw",
    "calibrate",
    "fit_sphere",
]
