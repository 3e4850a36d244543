"""The true joint angles of a clip in the project's convention, and the segments' frames.

``docs/kinematics.md``: ``R_shoulder = Ry(sfe)·Rx(-saa)·Rz(hr)``, its z axis along the upper
arm; ``R_forearm = R_shoulder·Ry(er)``. From the true joint centres:

* ``u`` = unit(elbow - shoulder), ``f`` = unit(wrist - elbow);
* **er** = the angle between ``u`` and ``f`` (>= 0);
* **sfe, saa** from ``u`` (the z axis of ``R_shoulder``);
* **hr** where the elbow is bent: ``R_shoulder``'s x axis is the component of ``f``
  perpendicular to ``u`` (so the forearm lies in the x-z plane of the upper-arm frame, as
  in the model). Where the elbow is nearly straight that direction is undefined, and hr
  comes from the humerus bone's own twist: the upper-arm bone's frame from the skeleton,
  turned by one constant rotation about the bone fitted so that its x axis agrees, on
  average, with the forearm-derived one over the clip's bent-elbow frames. Between
  er = 10 and 30 degrees hr blends smoothly from the bone's to the forearm's.

The angles come out of :func:`streamprim.kinematics.inverse.angles_from_rotation`, so their
windows are the IK's. The segments' frames used to place the sensors
(:func:`segment_frames`): the upper arm's (that bone frame: it turns with humeral rotation),
the forearm's (the forearm bone's frame turned about the forearm by the twist the skeleton
carries further down, in ``rwrist`` or the hand joint: it turns with pronation; aligned so
its y axis is the elbow's hinge, ``R_shoulder``'s y, over the bent frames) and the hand's
(the hand bone's rotation applied to the forearm's frame at rest: wrist flexion moves it).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from streamprim.kinematics.inverse import angles_from_rotation
from streamprim.mocap.clip import FloatArray
from streamprim.mocap.skeleton import ArmMotion, axis_angle, twist_angle, unit

BLEND_DEG = (10.0, 30.0)
"""Elbow angles over which hr goes from the humerus bone's twist to the forearm's direction."""


@dataclass(frozen=True, eq=False)
class Segments:
    """Per-time frames (columns: the segment's x, y, z axes, body frame) of the upper arm,
    forearm and hand, and how the constant alignments were fitted."""

    upper: FloatArray
    forearm: FloatArray
    hand: FloatArray
    bent_frames: int
    fallback: bool


def _weights(er_deg: FloatArray) -> FloatArray:
    lo, hi = BLEND_DEG
    s = np.clip((er_deg - lo) / (hi - lo), 0.0, 1.0)
    out: FloatArray = s * s * (3.0 - 2.0 * s)
    return out


def _geometry(m: ArmMotion) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    u = unit(m.elbow - m.shoulder)
    f = unit(m.wrist - m.elbow)
    cos = np.clip(np.einsum("ni,ni->n", u, f), -1.0, 1.0)
    perp = f - cos[:, None] * u
    er = np.arctan2(np.linalg.norm(perp, axis=1), cos)
    return u, f, unit(perp), er


def _align(local_z: FloatArray, local_x: FloatArray) -> FloatArray:
    """The constant rotation (columns x, y, z in the bone's local frame) with z the mean of
    ``local_z`` and x the (weighted) mean of ``local_x`` made perpendicular to it."""
    z = unit(local_z)
    x = local_x - (local_x @ z) * z
    x = unit(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def segment_frames(m: ArmMotion) -> Segments:
    """The three segments' frames in the project's convention (see the module doc)."""
    u, f, x_geo, er = _geometry(m)
    w = _weights(np.degrees(er)) * np.sin(er) ** 2
    fallback = False
    if float(w.sum()) < 1e-6:
        w = np.sin(er) ** 2
        fallback = True
    wt = np.swapaxes(m.w_upper, 1, 2)
    z_loc = np.einsum("nij,nj->ni", wt, u).mean(axis=0)
    if float(w.sum()) < 1e-9:
        # the elbow never bends: the bone's x axis is taken toward the body's forward
        fwd = np.array([1.0, 0.0, 0.0])
        x0 = unit(fwd - (fwd @ u[0]) * u[0])
        x_loc = wt[0] @ x0
    else:
        x_loc = (w[:, None] * np.einsum("nij,nj->ni", wt, x_geo)).sum(axis=0)
    a_u = _align(z_loc, x_loc)
    upper = m.w_upper @ a_u
    # forearm: its bone frame, turned by the twist carried further down the chain
    rest_rel = (
        m.w_hand @ m.rest_hand.transpose() @ (m.w_forearm @ m.rest_forearm.T).transpose(0, 2, 1)
    )
    tau = twist_angle(rest_rel, f)
    turned = axis_angle(f, tau) @ m.w_forearm
    tt = np.swapaxes(turned, 1, 2)
    zf_loc = np.einsum("nij,nj->ni", tt, f).mean(axis=0)
    y_geo = np.cross(u, x_geo) if not fallback and float(w.sum()) >= 1e-9 else upper[:, :, 1]
    y_loc = (np.maximum(w, 1e-12)[:, None] * np.einsum("nij,nj->ni", tt, y_geo)).sum(axis=0)
    zf = unit(zf_loc)
    y = unit(y_loc - (y_loc @ zf) * zf)
    a_f = np.stack([np.cross(y, zf), y, zf], axis=1)
    forearm = turned @ a_f
    hand = m.w_hand @ m.rest_hand.T @ m.rest_forearm @ a_f
    bent = int(np.count_nonzero(np.degrees(er) > BLEND_DEG[1]))
    return Segments(upper, forearm, hand, bent, fallback)


def true_angles(m: ArmMotion, seg: Segments) -> FloatArray:
    """``(m, 4)`` degrees [sfe, saa, hr, er] (see the module doc)."""
    u, _, x_geo, er = _geometry(m)
    r_geo = np.stack([x_geo, np.cross(u, x_geo), u], axis=2)
    a_geo, _ = angles_from_rotation(r_geo, er)
    a_bone, _ = angles_from_rotation(seg.upper, er)
    w = _weights(np.degrees(er))
    d = (a_geo[:, 2] - a_bone[:, 2] + 180.0) % 360.0 - 180.0
    out = a_geo.copy()
    out[:, 2] = (a_bone[:, 2] + w * d + 180.0) % 360.0 - 180.0
    # sfe, saa from the upper arm alone (both rotations share their z axis)
    out[:, 0] = np.where(w > 0.5, a_geo[:, 0], a_bone[:, 0])
    out[:, 1] = np.where(w > 0.5, a_geo[:, 1], a_bone[:, 1])
    return out


# ------------------------------------------------------------------ the truth file and errors

TRUTH_COLUMNS: tuple[str, ...] = (
    "t",
    "sfe",
    "saa",
    "hr",
    "er",
    *(f"{j}_{a}" for j in ("shoulder", "elbow", "wrist") for a in "xyz"),
)
"""Columns of ``NAME.truth.csv``: station 1's sample times (s), the true angles (deg), the
true shoulder, elbow and wrist centres (cm, transmitter frame)."""

MAX_TRUTH_BYTES = 512 * 1024 * 1024

HR_BENT_DEG = 20.0
"""hr is scored only where the true elbow is bent more than this (elsewhere it is barely
defined by any sensor)."""

WRONG_BRANCH_DEG = 10.0
"""A frame is on the wrong elbow branch when er < -10 deg where the truth is > 10 deg."""


@dataclass(frozen=True, eq=False)
class Truth:
    """A truth table: ``t`` ``(n,)``, ``angles`` ``(n, 4)``, ``shoulder``/``elbow``/``wrist``
    ``(n, 3)`` (``elbow`` and ``wrist`` NaN where the file has no such columns)."""

    t: FloatArray
    angles: FloatArray
    shoulder: FloatArray
    elbow: FloatArray
    wrist: FloatArray


def read_truth(path: str | Path) -> Truth:
    """Read a ``NAME.truth.csv`` (the importer's, or the corpus's 8 columns)."""
    from streamprim.errors import RecordingError

    p = Path(path)
    try:
        if p.stat().st_size > MAX_TRUTH_BYTES:
            raise RecordingError(f"truth file over {MAX_TRUTH_BYTES} bytes", path=p)
        with p.open(encoding="utf-8") as fh:
            header = fh.readline().strip()
            cols = tuple(c.strip() for c in header.split(","))
            if cols not in (TRUTH_COLUMNS, TRUTH_COLUMNS[:8]):
                raise RecordingError(
                    f"expected the header {','.join(TRUTH_COLUMNS)} (or its first 8 columns); "
                    f"got {header[:120]!r}",
                    path=p,
                    line=1,
                )
            arr = np.loadtxt(fh, delimiter=",", dtype=np.float64, ndmin=2)
    except OSError as exc:
        raise RecordingError(f"cannot read: {exc.strerror or exc}", path=p) from exc
    except (ValueError, UnicodeDecodeError) as exc:
        raise RecordingError(f"bad truth values: {exc}", path=p) from exc
    if arr.shape[0] == 0 or arr.shape[1] != len(cols):
        raise RecordingError(f"expected rows of {len(cols)} numbers", path=p)
    if not np.all(np.isfinite(arr)):
        raise RecordingError("NaN or infinity in the truth", path=p)
    nan3 = np.full((arr.shape[0], 3), np.nan)
    full = arr.shape[1] == len(TRUTH_COLUMNS)
    return Truth(
        t=arr[:, 0],
        angles=arr[:, 1:5],
        shoulder=arr[:, 5:8],
        elbow=arr[:, 8:11] if full else nan3,
        wrist=arr[:, 11:14] if full else nan3,
    )


def _wrap180(d: FloatArray) -> FloatArray:
    out: FloatArray = (d + 180.0) % 360.0 - 180.0
    return out


def _rms(d: FloatArray) -> float | None:
    return float(np.sqrt(np.mean(d * d))) if d.size else None


def compare_to_truth(
    t: FloatArray,
    angles: FloatArray,
    truth: Truth,
    elbow_cm: FloatArray | None = None,
) -> dict[str, Any]:
    """Errors of estimated angles ``(n, 4)`` (deg, at times ``t``) against the truth, matched
    by frame time (within 1 ms): RMS of sfe, saa, er over all matched frames, of hr where
    the true elbow is bent > 20 deg (angle differences wrapped to +-180); the RMS distance of
    ``elbow_cm`` ``(n, 3)`` (transmitter frame) from the true elbow; and the share of frames
    on the wrong elbow branch (estimated er < -10 where the true er > 10 deg).
    ``frames``: how many matched. Missing figures are None."""
    t = np.asarray(t, dtype=np.float64)
    i = np.clip(np.searchsorted(truth.t, t), 0, len(truth.t) - 1)
    j = np.clip(i - 1, 0, len(truth.t) - 1)
    best = np.where(np.abs(truth.t[j] - t) < np.abs(truth.t[i] - t), j, i)
    ok = np.abs(truth.t[best] - t) < 1e-3
    est = np.asarray(angles, dtype=np.float64)[ok]
    tru = truth.angles[best[ok]]
    d = _wrap180(est - tru)
    bent = tru[:, 3] > HR_BENT_DEG
    flexed = tru[:, 3] > WRONG_BRANCH_DEG
    out: dict[str, Any] = {
        "frames": int(ok.sum()),
        "sfe": _rms(d[:, 0]),
        "saa": _rms(d[:, 1]),
        "hr": _rms(d[bent, 2]),
        "er": _rms(d[:, 3]),
        "hr_frames": int(bent.sum()),
        "wrong_branch": (
            float(np.mean(est[flexed, 3] < -WRONG_BRANCH_DEG)) if flexed.any() else 0.0
        ),
        "elbow_cm": None,
    }
    if elbow_cm is not None:
        e = np.asarray(elbow_cm, dtype=np.float64)[ok]
        te = truth.elbow[best[ok]]
        good = np.all(np.isfinite(te), axis=1) & np.all(np.isfinite(e), axis=1)
        if good.any():
            out["elbow_cm"] = float(np.sqrt(np.mean(np.sum((e[good] - te[good]) ** 2, axis=1))))
    return out


def elbow_in_transmitter(elbow_body: FloatArray, calibration: Any) -> FloatArray:
    """``--joints`` elbow positions (body frame: origin at the calibrated shoulder centre,
    the calibration's body axes) -> transmitter frame, cm."""
    body = np.asarray(calibration.body_rotation, dtype=np.float64)
    out: FloatArray = np.asarray(calibration.shoulder_cm) + np.asarray(elbow_body) @ body
    return out


__all__ = [
    "BLEND_DEG",
    "HR_BENT_DEG",
    "TRUTH_COLUMNS",
    "WRONG_BRANCH_DEG",
    "Segments",
    "Truth",
    "compare_to_truth",
    "elbow_in_transmitter",
    "read_truth",
    "segment_frames",
    "true_angles",
]
