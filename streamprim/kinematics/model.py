"""The arm model and its forward kinematics (the convention of ``docs/development.md``).

Body frame: origin at the shoulder centre, axes those of the tracker's transmitter frame,
**X forward, Y right, Z down** (right-handed); the subject faces +X; right arm.

Zero pose: the arm hangs straight down (upper arm along +Z), elbow fully extended, palm
facing the body (−Y).

Rotations (``rx``, ``ry``, ``rz`` are the right-handed elementary rotations about the body
axes)::

    R_shoulder = Ry(sfe) · Rx(-saa) · Rz(hr)        (intrinsic Y, X', Z'')
    R_forearm  = R_shoulder · Ry(er)
    u = R_shoulder · ez,  f = R_forearm · ez       (ez = (0, 0, 1))
    elbow = shoulder + L_upper · u
    wrist = elbow + L_forearm · f
    hand  = wrist + L_hand · f                     (no wrist DOF)

* ``sfe`` > 0 raises the arm forward (90: forward horizontal, 180: straight up);
* ``saa`` > 0 abducts (moves the arm out to the right);
* ``hr`` > 0 turns the flexed forearm from forward (+X) toward the right (+Y);
* ``er`` is elbow flexion, 0 fully extended (at zero shoulder angles er = 90 points the
  forearm forward).

The singular pose is |saa| = 90, where the SFE and HR axes align; arm hanging and reaching
forward are far from it. Ranges in :data:`JOINT_RANGES_DEG`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from streamprim import JOINTS
from streamprim.errors import KinematicsError

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]

JOINT_RANGES_DEG: Mapping[str, tuple[float, float]] = MappingProxyType(
    {"sfe": (-60.0, 180.0), "saa": (-45.0, 85.0), "hr": (-90.0, 90.0), "er": (0.0, 150.0)}
)
"""Anatomical range of each joint, degrees, ``{name: (low, high)}`` in :data:`JOINTS` order."""

SENSOR_NAMES: tuple[str, str, str, str] = ("upper_arm", "lower_arm", "wrist", "finger")
"""The four receivers, stations 1..4 (paper figure 2)."""


def joint_ranges_array() -> FloatArray:
    """The joint ranges as a ``(4, 2)`` array ``[[low, high], ...]`` in degrees, JOINTS order."""
    return np.array([JOINT_RANGES_DEG[j] for j in JOINTS], dtype=np.float64)


def _rot(angle_deg: ArrayLike, axis: int) -> FloatArray:
    a = np.deg2rad(np.asarray(angle_deg, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    out = np.zeros((*a.shape, 3, 3), dtype=np.float64)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def rx(angle_deg: ArrayLike) -> FloatArray:
    """Right-handed rotation about X by ``angle_deg`` (scalar or ``(...)``) -> ``(..., 3, 3)``."""
    return _rot(angle_deg, 0)


def ry(angle_deg: ArrayLike) -> FloatArray:
    """Right-handed rotation about Y by ``angle_deg`` (scalar or ``(...)``) -> ``(..., 3, 3)``."""
    return _rot(angle_deg, 1)


def rz(angle_deg: ArrayLike) -> FloatArray:
    """Right-handed rotation about Z by ``angle_deg`` (scalar or ``(...)``) -> ``(..., 3, 3)``."""
    return _rot(angle_deg, 2)


def _as_angles(angles_deg: ArrayLike) -> FloatArray:
    a = np.asarray(angles_deg, dtype=np.float64)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 4:
        raise KinematicsError(
            f"angles must have shape (n, 4) or (4,) [sfe, saa, hr, er] in degrees; "
            f"got shape {np.shape(angles_deg)}"
        )
    return a


def rotations(angles_deg: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Segment rotations for angles ``(n, 4)`` or ``(4,)`` degrees.

    Returns ``(R_shoulder, R_forearm)``, each ``(n, 3, 3)``: the upper-arm and forearm frames
    in the body frame (columns are the segment's x, y, z axes).
    """
    a = _as_angles(angles_deg)
    r_sh = ry(a[:, 0]) @ rx(-a[:, 1]) @ rz(a[:, 2])
    r_fa = r_sh @ ry(a[:, 3])
    return r_sh, r_fa


def _default_offsets(upper: float, forearm: float, hand: float) -> tuple[Vec3, Vec3, Vec3, Vec3]:
    # Sensors ride on the skin of the lateral / dorsal side (+y of the segment frame: with the
    # palm facing the body that is the back of the forearm and hand), a few cm off the bone
    # axis, as elastic bands hold them on a real arm (paper figure 2).
    return (
        (0.0, 4.5, 0.5 * upper),  # 1: centre of the upper arm, lateral skin
        (0.0, 3.5, 0.5 * forearm),  # 2: centre of the lower arm, dorsal skin
        (0.0, 2.5, forearm - 2.0),  # 3: above the wrist, 2 cm proximal of the wrist centre
        (0.0, 1.5, forearm + 0.55 * hand),  # 4: proximal phalanx of the middle finger
    )


_DEFAULT_UPPER, _DEFAULT_FOREARM, _DEFAULT_HAND = 30.0, 26.0, 19.0


@dataclass(frozen=True)
class Anthropometry:
    """Segment lengths and sensor mounting of one subject's right arm (cm).

    ``sensor_offsets_cm`` holds 4 entries, each sensor's position in its segment's frame:
    sensor 1 in the upper-arm frame (``R_shoulder``, origin at the shoulder centre); sensors
    2, 3, 4 in the forearm frame (``R_forearm``, origin at the elbow centre). At the zero
    pose the frame axes coincide with the body axes (x forward, y right, z along the
    segment, down). The defaults are a typical adult (upper arm 30, forearm 26, hand 19 cm);
    :meth:`from_lengths` places the sensors for other lengths.
    """

    upper_arm_cm: float = _DEFAULT_UPPER
    forearm_cm: float = _DEFAULT_FOREARM
    hand_cm: float = _DEFAULT_HAND
    sensor_offsets_cm: tuple[tuple[float, float, float], ...] = field(
        default=_default_offsets(_DEFAULT_UPPER, _DEFAULT_FOREARM, _DEFAULT_HAND)
    )

    def __post_init__(self) -> None:
        for name in ("upper_arm_cm", "forearm_cm", "hand_cm"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and v > 0):
                raise KinematicsError(
                    f"Anthropometry.{name} must be a positive length in cm; got {v!r}"
                )
        offs = self.sensor_offsets_cm
        if len(offs) != 4 or any(len(o) != 3 for o in offs):
            raise KinematicsError(
                f"Anthropometry.sensor_offsets_cm must hold 4 (x, y, z) offsets in cm; got {offs!r}"
            )
        if not np.all(np.isfinite(np.asarray(offs, dtype=np.float64))):
            raise KinematicsError(f"Anthropometry.sensor_offsets_cm must be finite; got {offs!r}")
        # normalise to plain float tuples so equality and hashing behave
        object.__setattr__(
            self,
            "sensor_offsets_cm",
            tuple((float(o[0]), float(o[1]), float(o[2])) for o in offs),
        )

    @classmethod
    def from_lengths(cls, upper_arm_cm: float, forearm_cm: float, hand_cm: float) -> Anthropometry:
        """An arm with these segment lengths (cm) and the default sensor placement."""
        return cls(
            upper_arm_cm=float(upper_arm_cm),
            forearm_cm=float(forearm_cm),
            hand_cm=float(hand_cm),
            sensor_offsets_cm=_default_offsets(upper_arm_cm, forearm_cm, hand_cm),
        )

    def offsets_array(self) -> FloatArray:
        """``sensor_offsets_cm`` as a ``(4, 3)`` array (cm, segment frames)."""
        return np.asarray(self.sensor_offsets_cm, dtype=np.float64)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form (lengths and offsets in cm)."""
        return {
            "upper_arm_cm": self.upper_arm_cm,
            "forearm_cm": self.forearm_cm,
            "hand_cm": self.hand_cm,
            "sensor_offsets_cm": [list(o) for o in self.sensor_offsets_cm],
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, object]) -> Anthropometry:
        """Inverse of :meth:`to_dict`; raises :class:`KinematicsError` on a bad mapping."""
        try:
            offs_raw = d["sensor_offsets_cm"]
            if not isinstance(offs_raw, Sequence):
                raise TypeError("sensor_offsets_cm is not a list")
            offs = tuple(
                (float(o[0]), float(o[1]), float(o[2])) for o in offs_raw if isinstance(o, Sequence)
            )
            return cls(
                upper_arm_cm=float(d["upper_arm_cm"]),  # type: ignore[arg-type]
                forearm_cm=float(d["forearm_cm"]),  # type: ignore[arg-type]
                hand_cm=float(d["hand_cm"]),  # type: ignore[arg-type]
                sensor_offsets_cm=offs,
            )
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise KinematicsError(f"invalid anthropometry {dict(d)!r}: {exc}") from exc


@dataclass(frozen=True)
class ArmPose:
    """Positions of the arm's landmarks (cm, body/transmitter frame), one row per pose.

    ``shoulder``, ``elbow``, ``wrist``, ``hand`` (tip of the middle finger): ``(n, 3)``;
    ``sensors``: ``(n, 4, 3)``, stations 1..4; ``r_shoulder``, ``r_forearm``: ``(n, 3, 3)``
    segment frames.
    """

    shoulder: FloatArray
    elbow: FloatArray
    wrist: FloatArray
    hand: FloatArray
    sensors: FloatArray
    r_shoulder: FloatArray
    r_forearm: FloatArray

    def __len__(self) -> int:
        return int(self.shoulder.shape[0])


def forward(
    angles_deg: ArrayLike,
    anth: Anthropometry | None = None,
    shoulder: ArrayLike = (0.0, 0.0, 0.0),
) -> ArmPose:
    """Forward kinematics.

    ``angles_deg``: ``(n, 4)`` or ``(4,)`` [sfe, saa, hr, er] degrees (a ``(4,)`` input gives
    n = 1). ``anth``: the arm (default :class:`Anthropometry()`). ``shoulder``: the shoulder
    centre, ``(3,)`` or ``(n, 3)`` cm, so a swaying shoulder can be given per pose.
    """
    anth = Anthropometry() if anth is None else anth
    a = _as_angles(angles_deg)
    n = a.shape[0]
    sh = np.asarray(shoulder, dtype=np.float64)
    if sh.shape == (3,):
        sh = np.broadcast_to(sh, (n, 3))
    elif sh.shape != (n, 3):
        raise KinematicsError(f"shoulder must have shape (3,) or ({n}, 3) cm; got {sh.shape}")
    sh = np.array(sh, dtype=np.float64)
    r_sh, r_fa = rotations(a)
    u = r_sh[:, :, 2]
    f = r_fa[:, :, 2]
    elbow = sh + anth.upper_arm_cm * u
    wrist = elbow + anth.forearm_cm * f
    hand = wrist + anth.hand_cm * f
    offs = anth.offsets_array()
    sensors = np.empty((n, 4, 3), dtype=np.float64)
    sensors[:, 0] = sh + r_sh @ offs[0]
    sensors[:, 1:] = elbow[:, None, :] + np.einsum("nij,kj->nki", r_fa, offs[1:])
    return ArmPose(
        shoulder=sh,
        elbow=elbow,
        wrist=wrist,
        hand=hand,
        sensors=sensors,
        r_shoulder=r_sh,
        r_forearm=r_fa,
    )


def in_range(angles_deg: ArrayLike, margin_deg: float = 0.0) -> NDArray[np.bool_]:
    """Whether each pose ``(n, 4)`` lies within :data:`JOINT_RANGES_DEG` (shrunk by margin)."""
    a = _as_angles(angles_deg)
    r = joint_ranges_array()
    ok: NDArray[np.bool_] = np.all(
        (a >= r[:, 0] + margin_deg) & (a <= r[:, 1] - margin_deg), axis=1
    )
    return ok


__all__ = [
    "JOINT_RANGES_DEG",
    "SENSOR_NAMES",
    "Anthropometry",
    "ArmPose",
    "forward",
    "in_range",
    "joint_ranges_array",
    "rotations",
    "rx",
    "ry",
    "rz",
]
