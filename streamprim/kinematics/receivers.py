"""The receivers' attitudes: how each is mounted on its segment, and the angles they give.

Every FASTRAK record carries the receiver's attitude as well as its position (the default
output list: position and azimuth/elevation/roll; or a quaternion). A receiver strapped to a
segment turns with it, so once its *mount* (its attitude in the segment's frame) is known,
the segment's attitude follows from the receiver's alone. That makes humeral rotation
observable with a straight elbow, where positions see it only through the sensors'
few-centimetre skin offsets, and it needs no sensor to sit off the bone's axis.

What is calibrated (:func:`fit_arm_from_attitudes`, from the calibration window, without
ground truth and without an arm model): each receiver is rigid on its segment, so its
position is its segment's joint centre plus its attitude times a fixed offset in its own
frame. Station 1 gives the shoulder's path (``p_1 = S(t) + A_1 c_1``), stations 2 and 3 the
elbow (``p_k - p_1 = A_1 d_1 + A_k c_k``), station 4 on the hand the wrist, about which the
hand turns (``p_4 - p_2 = A_2 v_2 + A_4 c_4``): one linear least-squares fit, with no prior
on where the sensors sit. From it:

* station 1's mount ``M1``, the upper arm's frame in the receiver's: its z axis is the
  shoulder-to-elbow direction, its y axis the elbow's hinge (perpendicular to the upper arm
  and to the forearm in every frame; found from the elbow's flexion in the window), so
  ``R_shoulder = B · A_1 · M1`` (``B`` the body axes);
* the forearm's long axis (elbow to wrist centre) in the frames of stations 2 and 3. Those
  receivers also turn with pronation, which the arm model has no angle for, but the long
  axis is the same in any pronation. Station 4 rides on the hand and turns at the wrist, so
  it gives the wrist's centre and no angle;
* the shoulder centre from station 1 (``shoulder = p_1 - A_1 c_1`` every frame: it follows
  the shoulder girdle's movement at once), and the upper-arm and forearm lengths.

Where the hand hardly turns at the wrist the pivot alone does not locate the wrist, and a
weak prior holds it near the line through the elbow closest to the forearm's sensors.

The attitude convention is :mod:`fastrak.orientation`'s: the columns of ``A`` are the
receiver's axes in the transmitter frame. A device or file that writes the transpose is
detected at calibration (the mounts of the wrong convention do not hold still) and
recorded (``transposed``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from fastrak.orientation import euler_to_quaternion, quaternion_to_matrix
from numpy.typing import NDArray

from streamprim.errors import KinematicsError

FloatArray = NDArray[np.float64]

MAX_RIGID_RESIDUAL_CM = 1.5
"""The attitudes are trusted only if the receivers, taken as rigid on their segments, fit
their positions within this RMS distance (cm)."""

MIN_BEND_WEIGHT = 0.05
"""Weight of a frame with a straight elbow in station 1's mount (a bent one weighs up to 1):
the positions fix humeral rotation through the elbow's plane."""


def as_quaternions(orientation: FloatArray, kind: str) -> FloatArray:
    """Orientation ``(..., 3)`` azimuth/elevation/roll degrees (``kind`` "euler") or
    ``(..., 4)`` scalar-first quaternions ("quaternion") as unit quaternions ``(..., 4)``."""
    o = np.asarray(orientation, dtype=np.float64)
    if kind == "euler":
        q: FloatArray = euler_to_quaternion(o)
        return q
    if kind != "quaternion":
        raise KinematicsError(f"orientation kind must be 'euler' or 'quaternion'; got {kind!r}")
    norm = np.linalg.norm(o, axis=-1, keepdims=True)
    if not np.all(norm > 1e-6):
        raise KinematicsError("a receiver quaternion is zero")
    out: FloatArray = o / norm
    return out


def attitudes(quaternions: FloatArray) -> FloatArray:
    """Unit quaternions ``(..., 4)`` as attitude matrices ``(..., 3, 3)``."""
    r: FloatArray = quaternion_to_matrix(quaternions)
    return r


def _vec(v: FloatArray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _rows(m: FloatArray) -> tuple[tuple[float, float, float], ...]:
    return tuple(_vec(r) for r in np.asarray(m, dtype=np.float64).reshape(-1, 3))


def _perpendicular(v: FloatArray, z: FloatArray) -> FloatArray:
    """``v``'s part perpendicular to the unit vector ``z``, normalised."""
    out = v - (v @ z) * z
    norm = float(np.linalg.norm(out))
    if norm < 1e-9:
        out = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
        norm = float(np.linalg.norm(out))
    result: FloatArray = out / norm
    return result


def _polar(m: FloatArray) -> FloatArray:
    """The rotation nearest ``m`` (3x3)."""
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    out: FloatArray = u @ np.diag([1.0, 1.0, d if d != 0 else 1.0]) @ vt
    return out


def _angle_between(a: FloatArray, b: FloatArray) -> FloatArray:
    """Angles (deg) between unit vectors ``(n, 3)``."""
    c = np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)
    return np.asarray(np.degrees(np.arccos(c)))


def _rotation_angle(r: FloatArray) -> FloatArray:
    """Rotation angle (deg) of each ``(n, 3, 3)``."""
    tr = np.trace(r, axis1=1, axis2=2)
    return np.asarray(np.degrees(np.arccos(np.clip((tr - 1.0) * 0.5, -1.0, 1.0))))


@dataclass(frozen=True)
class ReceiverMounts:
    """How the receivers sit on the arm (see the module's text).

    ``upper_arm``: station 1's mount ``M1`` (3x3 rows), ``R_shoulder = B A_1 M1``;
    ``forearm_axes``: the forearm's long axis in the frames of stations 2 and 3 (unit
    vectors); ``shoulder_from_sensor1``: the shoulder centre from station 1 in its own frame
    (cm), so ``shoulder = p_1 + A_1 s``; ``upper_arm_cm``, ``forearm_cm``: the shoulder to
    elbow and elbow to wrist distances; ``transposed``: the attitudes were written as the
    transpose of the FASTRAK convention; ``residual_cm``: the rigid fit's RMS residual;
    ``flexion_range_deg``: how far the elbow flexed in the window (its hinge is found from
    that); ``wrist_conditioning``: how well the hand's turning at the wrist located the
    wrist (0 none, 1 perfect).
    """

    upper_arm: tuple[tuple[float, float, float], ...]
    forearm_axes: tuple[tuple[float, float, float], ...]
    shoulder_from_sensor1: tuple[float, float, float] = (0.0, 0.0, 0.0)
    upper_arm_cm: float = 30.0
    forearm_cm: float = 26.0
    transposed: bool = False
    residual_cm: float = 0.0
    flexion_range_deg: float = 0.0
    wrist_conditioning: float = 0.0

    def __post_init__(self) -> None:
        m = np.asarray(self.upper_arm, dtype=np.float64)
        if m.shape != (3, 3) or not np.all(np.isfinite(m)):
            raise KinematicsError(
                f"receivers.upper_arm must be a 3x3 matrix; got {self.upper_arm!r}"
            )
        if np.max(np.abs(m @ m.T - np.eye(3))) > 1e-4 or np.linalg.det(m) < 0:
            raise KinematicsError(f"receivers.upper_arm must be a rotation; got {m.tolist()}")
        a = np.asarray(self.forearm_axes, dtype=np.float64)
        if a.shape != (2, 3) or not np.all(np.isfinite(a)):
            raise KinematicsError(
                f"receivers.forearm_axes must be 2 unit vectors (stations 2, 3); "
                f"got {self.forearm_axes!r}"
            )
        if np.max(np.abs(np.linalg.norm(a, axis=1) - 1.0)) > 1e-4:
            raise KinematicsError(f"receivers.forearm_axes must be unit vectors; got {a.tolist()}")
        sh = np.asarray(self.shoulder_from_sensor1, dtype=np.float64)
        if sh.shape != (3,) or not np.all(np.isfinite(sh)):
            raise KinematicsError(
                f"receivers.shoulder_from_sensor1 must be 3 numbers (cm); "
                f"got {self.shoulder_from_sensor1!r}"
            )
        for name in ("upper_arm_cm", "forearm_cm"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0 < v < 200):
                raise KinematicsError(f"receivers.{name} must be a length in cm; got {v!r}")
        object.__setattr__(self, "upper_arm", tuple(tuple(float(v) for v in r) for r in m))
        object.__setattr__(self, "forearm_axes", tuple(tuple(float(v) for v in r) for r in a))
        object.__setattr__(
            self, "shoulder_from_sensor1", (float(sh[0]), float(sh[1]), float(sh[2]))
        )

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (the calibration file's ``receivers``)."""
        return {
            "upper_arm_mount": [list(r) for r in self.upper_arm],
            "forearm_axes": [list(r) for r in self.forearm_axes],
            "shoulder_from_sensor1_cm": list(self.shoulder_from_sensor1),
            "upper_arm_cm": self.upper_arm_cm,
            "forearm_cm": self.forearm_cm,
            "transposed": self.transposed,
            "fit": {
                "residual_cm": self.residual_cm,
                "flexion_range_deg": self.flexion_range_deg,
                "wrist_conditioning": self.wrist_conditioning,
            },
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ReceiverMounts:
        """Inverse of :meth:`to_dict`; :class:`KinematicsError` names the bad field."""
        if not isinstance(d, Mapping):
            raise KinematicsError(f"receivers must be an object; got {type(d).__name__}")
        known = {
            "upper_arm_mount", "forearm_axes", "shoulder_from_sensor1_cm", "upper_arm_cm",
            "forearm_cm", "transposed", "fit",
        }  # fmt: skip
        unknown = sorted(set(d) - known)
        if unknown:
            raise KinematicsError(f"unknown field(s) {unknown} in 'receivers'")
        fit = d.get("fit", {}) or {}
        try:
            up = tuple(tuple(float(v) for v in row) for row in d["upper_arm_mount"])
            ax = tuple(tuple(float(v) for v in row) for row in d["forearm_axes"])
            sh = tuple(float(v) for v in d["shoulder_from_sensor1_cm"])
            if len(sh) != 3:
                raise ValueError("shoulder_from_sensor1_cm must be 3 numbers")
            lengths = (float(d["upper_arm_cm"]), float(d["forearm_cm"]))
            quality = (
                float(fit.get("residual_cm", 0.0)),
                float(fit.get("flexion_range_deg", 0.0)),
                float(fit.get("wrist_conditioning", 0.0)),
            )
        except KeyError as exc:
            raise KinematicsError(f"field 'receivers.{exc.args[0]}' is missing") from exc
        except (TypeError, ValueError, AttributeError) as exc:
            raise KinematicsError(f"invalid 'receivers': {exc}") from exc
        transposed = d.get("transposed", False)
        if not isinstance(transposed, bool):
            raise KinematicsError(
                f"field 'receivers.transposed' must be true or false; got {transposed!r}"
            )
        return cls(
            upper_arm=_rows(np.asarray(up)),
            forearm_axes=_rows(np.asarray(ax)),
            shoulder_from_sensor1=(sh[0], sh[1], sh[2]),
            upper_arm_cm=lengths[0],
            forearm_cm=lengths[1],
            transposed=transposed,
            residual_cm=quality[0],
            flexion_range_deg=quality[1],
            wrist_conditioning=quality[2],
        )

    def matrix(self) -> FloatArray:
        """``M1`` as an array."""
        return np.asarray(self.upper_arm, dtype=np.float64)

    def axes(self) -> FloatArray:
        """``a_2``, ``a_3`` as a ``(2, 3)`` array."""
        return np.asarray(self.forearm_axes, dtype=np.float64)


KNOT_SPACING_S = 1.0
"""The shoulder centre is fitted as a piecewise-linear path with knots this far apart (s)."""

SWAY_PRIOR_CM_PER_SQRT_S = 1.0
"""Random-walk prior on the shoulder path's knots (cm per sqrt(s)), relative to the noise."""

PURE_HINGE_DEG = 1.0
"""The elbow is taken as a pure hinge where the forearm receiver's turning relative to the
upper arm's keeps one axis fixed within this RMS angle (deg)."""

HINGE_SEPARATION = 20.0
"""... and that axis stands out: every other axis is held this many times worse."""

MIN_BENT_DEG = 8.0
"""Where the elbow hardly flexes in the window but is held bent by at least this much (deg;
a relaxed hanging arm is), the forearm's plane gives the hinge."""

MIN_FLEXION_RANGE_DEG = 10.0
"""The elbow must flex through at least this range (deg) in the window for its hinge to be
found from the attitudes alone."""

WRIST_BEYOND_SENSOR3_CM = 2.0
"""The wrist's centre lies about this far beyond the wrist's sensor along the forearm (cm)."""

WRIST_PRIOR_WEIGHT = 0.2
"""Weight of the prior that holds the wrist centre near the forearm sensors' line, relative
to a position residual: a prior of ~2 cm sd against ~0.1 cm sensor noise."""

HAND_STILL_DEG = 2.0
"""A hand whose receiver stayed within this RMS angle (deg) of one attitude in the forearm
receiver's frame did not turn at the wrist: the pivot is not seen at all, and what the
fit would find along it is noise and the stations' interpolation (measured: the wrist
tens of cm off in fast synthetic movement with a rigid hand)."""


def hat_weights(tau: FloatArray, knots_t: FloatArray) -> FloatArray:
    """Linear-interpolation weights ``(n, k)`` of times ``tau`` on the knot times (a
    piecewise-linear path through knots: the shoulder's, here and in calibration)."""
    k = knots_t.shape[0]
    w = np.zeros((tau.shape[0], k))
    if k == 1:
        w[:, 0] = 1.0
        return w
    j = np.clip(np.searchsorted(knots_t, tau, side="right") - 1, 0, k - 2)
    frac = (tau - knots_t[j]) / (knots_t[j + 1] - knots_t[j])
    rows = np.arange(tau.shape[0])
    w[rows, j] = 1.0 - frac
    w[rows, j + 1] = frac
    return w


def _lstsq(a: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """Least squares: solution, residuals, relative conditioning (smallest / largest
    singular value of the column-scaled system)."""
    scale = np.linalg.norm(a, axis=0)
    scale[scale == 0] = 1.0
    x, _, _, sv = np.linalg.lstsq(a / scale, b, rcond=None)
    x = x / scale
    cond = float(sv[-1] / sv[0]) if sv.size and sv[0] > 0 else 0.0
    return x, b - a @ x, cond


def _rigid_fit(
    p: FloatArray, att: FloatArray, tau: FloatArray
) -> tuple[dict[str, FloatArray], float, float]:
    """The linear calibration of the arm from positions ``p`` ``(n, 4, 3)`` and attitudes
    ``att`` ``(n, 4, 3, 3)`` (both body axes, the shoulder path's times ``tau``).

    Each receiver is rigid on its segment, so its position is its segment's joint plus its
    attitude times a constant offset in its own frame: ``p1 = S(t) + A1 c1``,
    ``p2 - p1 = A1 d1 + A2 c2``, ``p3 - p1 = A1 d1 + A3 c3``, ``p4 - p2 = A2 v2 + A4 c4``
    (``S`` the shoulder centre, ``d1`` the elbow minus sensor 1 in receiver 1's frame,
    ``c_k`` each sensor from its joint, ``v2`` the wrist minus sensor 2): linear in every
    unknown. Returns them, the RMS residual (cm) and the wrist pivot's conditioning."""
    n = p.shape[0]
    span = float(tau[-1] - tau[0]) if n else 0.0
    nk = max(2, math.ceil(span / KNOT_SPACING_S) + 1) if span > 0 else 1
    knots_t = np.linspace(float(tau[0]), float(tau[-1]), nk) if nk > 1 else tau[:1].copy()
    w = hat_weights(tau, knots_t)
    # p1 = sum_j w_j S_j + A1 c1
    a = np.zeros((n, 3, 3 * nk + 3))
    for j in range(nk):
        a[:, :, 3 * j : 3 * j + 3] = w[:, j, None, None] * np.eye(3)[None]
    a[:, :, 3 * nk :] = att[:, 0]
    rows = [a.reshape(3 * n, -1)]
    rhs = [p[:, 0].reshape(-1)]
    if nk > 1:
        # the shoulder sways slowly: a weak random-walk prior between knots
        dt = np.diff(knots_t)
        for j in range(nk - 1):
            sd = SWAY_PRIOR_CM_PER_SQRT_S * math.sqrt(float(dt[j]))
            blk = np.zeros((3, 3 * nk + 3))
            blk[:, 3 * j : 3 * j + 3] = -np.eye(3) * 0.1 / sd
            blk[:, 3 * j + 3 : 3 * j + 6] = np.eye(3) * 0.1 / sd
            rows.append(blk)
            rhs.append(np.zeros(3))
    x1, r1, _ = _lstsq(np.vstack(rows), np.concatenate(rhs))
    knots = x1[: 3 * nk].reshape(nk, 3)
    c1 = x1[3 * nk :]
    # the forearm: p2 - p1 = A1 d1 + A2 c2, p3 - p1 = A1 d1 + A3 c3
    b = np.zeros((n, 2, 3, 9))
    b[:, 0, :, 0:3] = att[:, 0]
    b[:, 0, :, 3:6] = att[:, 1]
    b[:, 1, :, 0:3] = att[:, 0]
    b[:, 1, :, 6:9] = att[:, 2]
    rhs2 = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], axis=1)
    x2, r2, _ = _lstsq(b.reshape(6 * n, 9), rhs2.reshape(-1))
    d1, c2, c3 = x2[0:3], x2[3:6], x2[6:9]
    # the wrist: p4 - p2 = A2 v2 + A4 c4; where the hand hardly turned at the wrist, the
    # finger's receiver stands in for the wrist centre (c4 held near 0)
    c = np.zeros((n, 3, 6))
    c[:, :, 0:3] = att[:, 1]
    c[:, :, 3:6] = att[:, 3]
    # where the hand hardly turned, the pivot alone does not locate it: a prior holds the
    # wrist on the line through the elbow that passes closest to the forearm's sensors and
    # the finger's (skin offsets scatter about the bone), in receiver 2's frame
    elbow = w @ knots + np.einsum("nij,j->ni", att[:, 0], c1 + d1)
    q3 = np.mean(np.einsum("nji,nj->ni", att[:, 1], p[:, 2] - elbow), axis=0)
    q4 = np.mean(np.einsum("nji,nj->ni", att[:, 1], p[:, 3] - elbow), axis=0)
    _, _, vt = np.linalg.svd(np.stack([c2, q3, q4]), full_matrices=False)
    axis = vt[0] if vt[0] @ q4 > 0 else -vt[0]
    w_line = axis * (float(q3 @ axis) + WRIST_BEYOND_SENSOR3_CM)
    # a hand that never turned against the forearm (its receiver's attitude in the forearm
    # receiver's frame held within HAND_STILL_DEG) shows no pivot at all: the prior's wrist
    # stands, with the finger's offset that goes with it. Else the data and a weak prior
    # (WRIST_PRIOR_WEIGHT) locate the wrist together.
    a3 = c.reshape(3 * n, 6)
    b3 = (p[:, 3] - p[:, 1]).reshape(-1)
    rel24 = np.einsum("nji,njk->nik", att[:, 1], att[:, 3])
    mean24 = _polar(rel24.sum(axis=0))
    still = float(np.sqrt(np.mean(_rotation_angle(np.einsum("ji,njk->nik", mean24, rel24)) ** 2)))
    prior = np.zeros((3, 6))
    prior[:, 0:3] = WRIST_PRIOR_WEIGHT * np.eye(3)
    x3, _, cond = _lstsq(
        np.vstack([a3, prior]), np.concatenate([b3, WRIST_PRIOR_WEIGHT * (w_line - c2)])
    )
    if still < HAND_STILL_DEG:
        v2_0 = w_line - c2
        c4_0, _, _ = _lstsq(a3[:, 3:6], b3 - a3[:, 0:3] @ v2_0)
        x3 = np.concatenate([v2_0, c4_0])
    r3 = b3 - a3 @ x3
    v2, c4 = x3[0:3], x3[3:6]
    res = np.concatenate([r1[: 3 * n], r2, r3])
    rms = float(np.sqrt(np.mean(res.reshape(-1, 3) ** 2) * 3.0))
    out = {"knots": knots, "knots_t": knots_t, "c1": c1, "d1": d1, "c2": c2, "c3": c3,
           "v2": v2, "c4": c4}  # fmt: skip
    return out, rms, cond


def fit_arm_from_attitudes(
    p_tr: FloatArray,
    att_tr: FloatArray,
    t: FloatArray,
    body: FloatArray,
    fallback: tuple[FloatArray, FloatArray] | None = None,
) -> tuple[ReceiverMounts | None, str]:
    """The receivers' mounts from positions and attitudes alone (no arm model, no priors).

    Each receiver's position is its joint plus its attitude times a fixed offset, so the
    shoulder's path, the elbow and the wrist centres in the receivers' frames are one linear
    least-squares fit (:func:`_rigid_fit`). The upper arm's axis is then the shoulder-to-elbow
    direction in receiver 1's frame, the forearm's the elbow-to-wrist direction in receiver
    2's, and the elbow's hinge the direction perpendicular to both in every frame (it needs
    the elbow to flex in the window; else ``fallback``, the positions' poses ``(R, er)``,
    fix the hinge: the weighted mean of their upper-arm x axes, bent frames counting most).
    Returns the mounts, or None and why.
    """
    n = p_tr.shape[0]
    if n < 10:
        return None, f"{n} frames with receiver attitudes, at least 10 needed"
    p = np.einsum("ij,nkj->nki", body, p_tr)
    best: tuple[float, bool, dict[str, FloatArray], float, FloatArray] | None = None
    for transposed in (False, True):
        a = np.swapaxes(att_tr, -1, -2) if transposed else att_tr
        att = np.einsum("ij,nkjl->nkil", body, a)
        sol, rms, cond = _rigid_fit(p, att, t - t[0])
        if best is None or rms < best[0]:
            best = (rms, transposed, sol, cond, att)
    assert best is not None
    rms, transposed, sol, cond, att = best
    if not rms <= MAX_RIGID_RESIDUAL_CM:
        return None, (
            f"the receivers do not ride rigidly on the arm's segments (the rigid fit of their "
            f"positions and attitudes leaves {rms:.2f} cm RMS, at most "
            f"{MAX_RIGID_RESIDUAL_CM:g} allowed): a receiver slipped, or the orientation "
            f"columns are not the receivers' attitudes"
        )
    # the axis the forearm's receiver turns about relative to the upper arm's: for a hinge,
    # R_rel^T h1 = h2 in every frame (h1 in receiver 1's frame, h2 in receiver 2's)
    rel = np.einsum("nji,njk->nik", att[:, 0], att[:, 1])  # receiver 2 in receiver 1's frame
    h_sys = np.concatenate([np.swapaxes(rel, 1, 2), -np.tile(np.eye(3), (n, 1, 1))], axis=2)
    _, sv, vt = np.linalg.svd(h_sys.reshape(3 * n, 6), full_matrices=False)
    hinge_deg = math.degrees(float(sv[-1]) * math.sqrt(2.0 / n))
    separated = float(sv[-2]) > HINGE_SEPARATION * float(sv[-1])
    h1_axis = vt[-1, :3] / max(float(np.linalg.norm(vt[-1, :3])), 1e-12)
    h2_axis = vt[-1, 3:] / max(float(np.linalg.norm(vt[-1, 3:])), 1e-12)
    d1, c2 = sol["d1"], sol["c2"]
    if separated:
        # turning about the hinge moves no point on it: the elbow's place along the hinge
        # is not seen, and is taken where the hinge crosses the upper arm's axis
        lam = float((sol["c1"] + d1) @ h1_axis)
        d1, c2 = d1 - lam * h1_axis, c2 + lam * h2_axis
    e1 = sol["c1"] + d1  # the elbow centre in receiver 1's frame
    upper = float(np.linalg.norm(e1))
    w2 = sol["v2"] + c2  # the wrist centre from the elbow, receiver 2's frame
    if upper < 5.0 or float(np.linalg.norm(w2)) < 5.0:
        return None, (
            f"the fit puts the elbow {upper:.1f} cm from the shoulder and the wrist "
            f"{float(np.linalg.norm(w2)):.1f} cm from the elbow: the movement does not "
            f"locate the joints"
        )
    z1 = e1 / upper
    a2 = w2 / float(np.linalg.norm(w2))
    # the elbow's hinge. Where the elbow is a hinge to the sensors' precision, it is that
    # axis, and the forearm's axis a2 is perpendicular to h2. A real elbow also pronates the
    # forearm about its own axis (and carries it a little off the hinge's plane), which that
    # does not fit: there the hinge is the direction across the upper arm that the forearm's
    # axis sweeps least (the truth's own definition: the plane of the forearm).
    e_a = _perpendicular(np.array([1.0, 0.0, 0.0] if abs(z1[0]) < 0.9 else [0.0, 1.0, 0.0]), z1)
    e_b = np.cross(z1, e_a)
    if hinge_deg < PURE_HINGE_DEG and separated:
        h1 = _perpendicular(h1_axis, z1)
        a2 = a2 - (a2 @ h2_axis) * h2_axis
        a2 /= float(np.linalg.norm(a2))
    else:
        g = np.einsum("nij,j->ni", rel, a2)  # the forearm's axis in receiver 1's frame
        gp = np.stack([g @ e_a, g @ e_b], axis=1)
        _, gvec = np.linalg.eigh(gp.T @ gp)
        h1 = _perpendicular(gvec[0, 0] * e_a + gvec[1, 0] * e_b, z1)
    g = np.einsum("nij,j->ni", rel, a2)
    flex = np.degrees(np.arccos(np.clip(g @ z1, -1.0, 1.0)))
    if float(np.percentile(flex, 95) - np.percentile(flex, 5)) >= MIN_FLEXION_RANGE_DEG:
        y1 = h1
        x1 = np.cross(y1, z1)
        gx = g @ x1
        # the elbow flexes forwards, far more than it overstretches: the side it bends to
        if float(np.percentile(gx, 95)) < -float(np.percentile(gx, 5)):
            y1, x1 = -y1, -x1
    elif float(np.median(flex)) >= MIN_BENT_DEG:
        # the elbow held bent (a hanging arm is a little flexed): the forearm's plane is the
        # hinge's, and the elbow bends towards the forearm
        x1 = _perpendicular(np.sum(g - np.outer(g @ z1, z1), axis=0), z1)
        y1 = np.cross(z1, x1)
    elif fallback is not None:
        r_pos, er_pos = fallback
        # the positions' hinge: the rotation average of their upper-arm frames' x axes
        x_pos = np.einsum("nji,nj->ni", att[:, 0], r_pos[:, :, 0])
        wgt = np.sin(er_pos) ** 2 + MIN_BEND_WEIGHT
        xm = np.sum(wgt[:, None] * x_pos, axis=0)
        x1 = xm - (xm @ z1) * z1
        x1 /= np.linalg.norm(x1)
        y1 = np.cross(z1, x1)
        if float(np.median(g @ x1)) < 0.0:  # an elbow does not bend backwards
            y1, x1 = -y1, -x1
    else:
        return None, "the elbow hardly flexed in the window: its hinge is not located"
    m1 = np.stack([x1, y1, z1], axis=1)
    a3v = np.einsum("nji,njk,k->ni", att[:, 2], att[:, 1], a2).sum(axis=0)
    a3 = a3v / float(np.linalg.norm(a3v))
    er = np.arctan2(g @ x1, g @ z1)
    return (
        ReceiverMounts(
            upper_arm=_rows(m1),
            forearm_axes=(_vec(a2), _vec(a3)),
            shoulder_from_sensor1=_vec(-sol["c1"]),
            upper_arm_cm=upper,
            forearm_cm=float(np.linalg.norm(w2)),
            transposed=transposed,
            residual_cm=rms,
            flexion_range_deg=float(np.degrees(np.ptp(er))),
            wrist_conditioning=cond,
        ),
        "",
    )


def shoulder_centres(p1_tr: FloatArray, att_tr: FloatArray, mounts: ReceiverMounts) -> FloatArray:
    """The shoulder centre ``(n, 3)`` of every frame (transmitter frame, cm) from station 1's
    position ``p1_tr`` ``(n, 3)`` and the attitudes ``att_tr`` ``(n, 4, 3, 3)``."""
    a = np.swapaxes(att_tr[:, 0], -1, -2) if mounts.transposed else att_tr[:, 0]
    out: FloatArray = p1_tr + np.einsum("nij,j->ni", a, np.asarray(mounts.shoulder_from_sensor1))
    return out


def shoulder_and_forearm(
    att_tr: FloatArray, mounts: ReceiverMounts, body: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Per frame, the upper arm's frame ``(n, 3, 3)`` and the forearm's direction ``(n, 3)``
    (unit, body axes) from the attitudes ``att_tr`` ``(n, 4, 3, 3)`` (transmitter frame)."""
    a = np.swapaxes(att_tr, -1, -2) if mounts.transposed else att_tr
    r_sh = np.einsum("ij,njk,kl->nil", body, a[:, 0], mounts.matrix())
    ax = mounts.axes()
    f = np.einsum("ij,njk,k->ni", body, a[:, 1], ax[0]) + np.einsum(
        "ij,njk,k->ni", body, a[:, 2], ax[1]
    )
    f /= np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12)
    return r_sh, f


def elbow_from_forearm(r_sh: FloatArray, f: FloatArray) -> FloatArray:
    """``er`` (rad) ``(n,)``: the angle between the upper arm's axis and the forearm's
    direction ``f``, negative where the forearm points behind the upper arm's x-z plane's
    zero (the elbow bent backwards). A real elbow is not a perfect hinge (the carrying
    angle): the full angle, not its projection on the hinge plane, is the flexion."""
    fx = np.einsum("ni,ni->n", f, r_sh[:, :, 0])
    fy = np.einsum("ni,ni->n", f, r_sh[:, :, 1])
    fz = np.einsum("ni,ni->n", f, r_sh[:, :, 2])
    return np.asarray(np.arctan2(np.copysign(np.hypot(fx, fy), fx), fz))


__all__ = [
    "ReceiverMounts",
    "as_quaternions",
    "attitudes",
    "elbow_from_forearm",
    "fit_arm_from_attitudes",
    "hat_weights",
    "shoulder_and_forearm",
    "shoulder_centres",
]
