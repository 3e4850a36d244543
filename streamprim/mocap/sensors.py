"""The four receivers on the arm: where they sit, how they are mounted, what they report.

**Placement** (paper figure 2): station 1 on the centre of the upper arm, 2 on the centre of
the forearm, 3 above the wrist (about 2 cm before it), 4 on the middle finger's phalanx (on
the hand: it moves with the wrist's flexion). Each sits on the skin at an offset fixed in
its bone's frame (:class:`~streamprim.mocap.truth.Segments`: x, y across the bone, z along
it), so station 1 turns with humeral rotation and stations 2-3 with pronation. Offsets are
measured from the bone's proximal joint: station 1 from the shoulder centre, 2 and 3 from
the elbow, 4 from the wrist along the hand. Drawn per subject from the seed: 1.5-4 cm off the
bone axis on any side (``on_axis``: within 0.5 cm), along the bone at 40-60 % of the upper
arm and of the forearm, 1.5-3 cm before the wrist, 45-60 % along the hand.

**Mounting.** A receiver's orientation is its bone's frame times a mounting rotation (drawn
uniformly over all rotations per subject, or given): ``R_receiver = R_bone · R_mount``, the
matrix whose columns are the receiver's axes in the transmitter frame. Written as the
FASTRAK does: ``q0..q3`` (scalar first, q0 >= 0) or ``azimuth, elevation, roll`` with
``R = Rz(az)·Ry(el)·Rx(roll)`` (:mod:`fastrak.orientation`).

**Placement file** (``--placement FILE``, JSON)::

    {"format": "streamprim-placement", "version": 1,
     "sensors": [
       {"station": 1, "offset_cm": [0.0, 3.0, 15.0], "mount_deg": [0.0, 0.0, 0.0]},
       {"station": 2, "offset_cm": [0.0, 2.5, 13.0]},
       {"station": 3, "offset_cm": [1.0, 2.0, 24.0]},
       {"station": 4, "offset_cm": [0.0, 1.5, 10.0], "mount_deg": [90.0, 0.0, 0.0]}]}

``offset_cm`` in the bone's frame from its proximal joint (above); ``mount_deg`` the mounting
rotation as azimuth, elevation, roll (default none). All four stations, each once.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fastrak.orientation import euler_to_matrix, matrix_to_euler, matrix_to_quaternion

from streamprim.errors import ConfigError
from streamprim.mocap.clip import FloatArray
from streamprim.mocap.skeleton import axis_angle

STATIONS = 4
CYCLE_HZ = 120.0
"""One FASTRAK cycle: station k is sampled (k - 1)/120 s after station 1, each at 30 Hz."""

MAX_PLACEMENT_BYTES = 64 * 1024
MAX_OFFSET_CM = 60.0


@dataclass(frozen=True)
class Placement:
    """Offsets ``(4, 3)`` cm (each in its bone's frame from its proximal joint) and mounting
    rotations ``(4, 3, 3)``; ``kind``: ``skin``, ``on-axis`` or the placement file."""

    offsets_cm: FloatArray
    mounts: FloatArray
    kind: str

    def to_dict(self) -> dict[str, object]:
        return {
            "format": "streamprim-placement",
            "version": 1,
            "kind": self.kind,
            "sensors": [
                {
                    "station": k + 1,
                    "offset_cm": [round(float(v), 6) for v in self.offsets_cm[k]],
                    "mount_deg": [round(float(v), 6) for v in matrix_to_euler(self.mounts[k])],
                    "mount_matrix": [[round(float(v), 9) for v in row] for row in self.mounts[k]],
                }
                for k in range(STATIONS)
            ],
        }


def _random_rotation(rng: np.random.Generator) -> FloatArray:
    from fastrak.orientation import quaternion_to_matrix

    q = rng.normal(0.0, 1.0, 4)
    out: FloatArray = quaternion_to_matrix(q / np.linalg.norm(q))
    return out


def draw_placement(
    rng: np.random.Generator, upper_cm: float, forearm_cm: float, hand_cm: float, on_axis: bool
) -> Placement:
    """A realistic placement for an arm of these lengths (see the module doc)."""
    lo, hi = (0.0, 0.5) if on_axis else (1.5, 4.0)
    offs = np.zeros((STATIONS, 3))
    along = (
        upper_cm * rng.uniform(0.4, 0.6),
        forearm_cm * rng.uniform(0.4, 0.6),
        forearm_cm - rng.uniform(1.5, 3.0),
        hand_cm * rng.uniform(0.45, 0.6),
    )
    for k in range(STATIONS):
        r = rng.uniform(lo, hi)
        phi = rng.uniform(0.0, 2.0 * math.pi)
        offs[k] = (r * math.cos(phi), r * math.sin(phi), along[k])
    mounts = np.stack([_random_rotation(rng) for _ in range(STATIONS)])
    return Placement(offs, mounts, "on-axis" if on_axis else "skin")


def load_placement(path: str | Path) -> Placement:
    """Read a placement file (see the module doc); :class:`ConfigError` naming the field."""
    p = Path(path)
    try:
        if p.stat().st_size > MAX_PLACEMENT_BYTES:
            raise ConfigError(f"{p}: placement file over {MAX_PLACEMENT_BYTES} bytes")
        doc = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read placement file: {exc.strerror or exc}") from exc
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{p}: not a JSON placement file: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("format") != "streamprim-placement":
        raise ConfigError(f'{p}: expected an object with "format": "streamprim-placement"')
    if doc.get("version") != 1:
        raise ConfigError(f"{p}: field 'version': expected 1; got {doc.get('version')!r}")
    sensors = doc.get("sensors")
    if not isinstance(sensors, list) or len(sensors) != STATIONS:
        raise ConfigError(f"{p}: field 'sensors': expected a list of {STATIONS} objects")
    offs = np.zeros((STATIONS, 3))
    mounts = np.zeros((STATIONS, 3, 3))
    seen: set[int] = set()
    for i, s in enumerate(sensors):
        where = f"{p}: sensors[{i}]"
        if not isinstance(s, dict):
            raise ConfigError(f"{where}: expected an object")
        st = s.get("station")
        if not isinstance(st, int) or isinstance(st, bool) or not 1 <= st <= STATIONS or st in seen:
            raise ConfigError(f"{where}: field 'station': expected a new station 1..4; got {st!r}")
        seen.add(st)
        offs[st - 1] = _vec3(s.get("offset_cm"), f"{where}: field 'offset_cm'", MAX_OFFSET_CM)
        m = s.get("mount_deg", [0.0, 0.0, 0.0])
        mounts[st - 1] = euler_to_matrix(_vec3(m, f"{where}: field 'mount_deg'", 360.0))
    return Placement(offs, mounts, str(p))


def _vec3(v: object, where: str, limit: float) -> FloatArray:
    ok = (
        isinstance(v, list)
        and len(v) == 3
        and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
    )
    if not ok:
        raise ConfigError(f"{where}: expected 3 numbers; got {v!r}")
    a = np.asarray(v, dtype=np.float64)
    if not np.all(np.isfinite(a)) or np.any(np.abs(a) > limit):
        raise ConfigError(f"{where}: values must be finite and within +-{limit:g}; got {v!r}")
    return a


def sway(t: FloatArray, amplitude_cm: float, rng: np.random.Generator) -> FloatArray:
    """Slow shoulder sway ``(m, 3)`` cm, zero at t = 0: three 0.05-0.25 Hz sinusoids per
    axis, each ``amplitude_cm`` x 0.2-0.67 (the corpus's drift, faster for short clips)."""
    f = rng.uniform(0.05, 0.25, (3, 3))
    a = rng.uniform(0.3, 1.0, (3, 3)) * amplitude_cm / 1.5
    ph = rng.uniform(0.0, 2.0 * math.pi, (3, 3))
    waves = np.sin(2 * np.pi * f[None] * t[:, None, None] + ph[None]) - np.sin(ph)[None]
    out: FloatArray = np.einsum("nij,ij->ni", waves, a)
    return out


def noisy_rotations(r: FloatArray, sigma_deg: float, rng: np.random.Generator) -> FloatArray:
    """``r`` ``(m, 3, 3)`` each turned by a small random rotation in its own frame (rotation
    vector with sd ``sigma_deg`` per axis)."""
    if sigma_deg <= 0:
        return r
    w = rng.normal(0.0, math.radians(sigma_deg), (r.shape[0], 3))
    ang = np.linalg.norm(w, axis=1)
    axis = w / np.where(ang < 1e-15, 1.0, ang)[:, None]
    axis[ang < 1e-15] = (1.0, 0.0, 0.0)
    out: FloatArray = r @ axis_angle(axis, ang)
    return out


def orientation_columns(r: FloatArray, kind: str) -> FloatArray:
    """Rotation matrices ``(m, 3, 3)`` as ``q0..q3`` or ``azimuth, elevation, roll``."""
    if kind == "quaternion":
        out: FloatArray = np.round(matrix_to_quaternion(r), 6)
        return out
    return np.asarray(np.round(matrix_to_euler(r), 4))


__all__ = [
    "CYCLE_HZ",
    "STATIONS",
    "Placement",
    "draw_placement",
    "load_placement",
    "noisy_rotations",
    "orientation_columns",
    "sway",
]
