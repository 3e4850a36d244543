"""The synthetic imitation corpus: a stand-in for the paper's data (11 subjects x 20 stimuli).

Fod, Matarić & Jenkins recorded 11 subjects imitating 20 short arm-movement videos with a
Polhemus FASTRAK (section 4); that data is not public. This module builds its stand-in,
deterministically from a seed, with ground truth beside every recording. The design (see
also ``docs/corpus.md``):

**Stimuli.** :data:`STIMULI` holds 20 distinct movements (reaches, raises, punches, waves,
circles, figure-eights, ...). Each is a closed path in joint space: from its start pose
through 2-14 via poses and back, 3-5 s at the nominal speed. The path turns at every via
pose rather than reversing on itself, so the arm never stops inside a repetition.

**Kinematics.** A repetition is a chain of minimum-jerk strokes (Flash & Hogan 1985), one
per via pose, in joint space. Strokes are co-articulated: the next stroke starts before the
previous one ends (overlap 30-50 % of a stroke), and the joint trajectory is the sum of the
strokes' displacement profiles ``Δ·(10τ³ − 15τ⁴ + 6τ⁵)``. It is smooth (C²) and still
exactly where no stroke is active.

**Imitation.** Each subject imitates each stimulus with 1-4 repetitions, separated by holds
(still poses of 0.5-1.5 s), after a lead-in hold and before a trailing hold (0.8-1.5 s).
A subject has their own anthropometry (segment lengths, sensor placement), speed (x0.85-1.2
duration), amplitude (x0.85-1.1 about the start pose), pose offset (a few degrees) and
co-articulation; each repetition varies again (durations ±8 %, amplitude ±5 %, via poses
±2°). The true ``boundaries`` are the (start, end) times of each repetition's movement (one
SEG-2 segment per repetition, as the paper tuned its threshold); ``strokes`` lists each
stroke's (start, end), finer and overlapping.

**Sensors as a FASTRAK reports them.** Four receivers share one 120 Hz cycle: station k is
measured (k − 1)/120 s after station 1, each station at 30 Hz, and each station's position
is computed at its own sample time. On top of forward kinematics
(:func:`streamprim.kinematics.forward`): white noise (σ 0.08-0.12 cm per axis), vibration
of the elastic fasteners (each sensor a damped 8-14 Hz oscillator, ζ 0.08-0.2, driven by
its acceleration and a little random excitation while the arm moves: a few mm), and slow
shoulder drift (sum of 0.01-0.06 Hz sinusoids plus a trend: a few cm over tens of seconds,
the same for all sensors, as the paper's section 5.2 assumes). The transmitter stands
behind the subject, 20-35 cm behind and 8-20 cm left of the right shoulder and 10-22 cm
below it, so all sensors stay in its +X hemisphere (x > 0). Positions are rounded to
1e-4 cm. The body frame has the transmitter's axes (no configured rotation). Each sensor
sits anywhere from on its bone's axis to a few cm off it, on any side (drawn per subject),
and each receiver, mounted at a random angle, reports its attitude (quaternion, 0.15 deg
of noise): the IK reads neither the placement nor the mounts.

**Ground truth.** True joint angles and the true shoulder centre at each frame time (the
time of station 1's sample), stimulus, subject, repetitions, boundaries, strokes and the
subject's anthropometry. Poses stay inside :data:`~streamprim.kinematics.JOINT_RANGES_DEG`
and at least 20° from the singular pose |saa| = 90.

**Files** (``generate(out_dir)``; ``load_corpus`` reads them back)::

    corpus.json            manifest: version, seed, generator parameters, stimuli, items
    s01-m07.csv            the recording (docs/recordings.md contract)
    s01-m07.truth.csv      t,sfe,saa,hr,er,shoulder_x,shoulder_y,shoulder_z
    s01-m07.json           subject, stimulus, repetitions, boundaries, strokes, anthropometry

Everything derives from ``numpy.random.default_rng([seed, subject, stimulus])`` (and
``[seed, subject]`` for a subject's traits), so one item can be made alone
(:func:`generate_item`) and equals the same item of the full corpus.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from streamprim import JOINTS, __version__
from streamprim.errors import ConfigError, RecordingError
from streamprim.kinematics.model import Anthropometry, forward, joint_ranges_array
from streamprim.recordings import Recording, read_recording, write_recording

FloatArray = NDArray[np.float64]
Pose = tuple[float, float, float, float]

FORMAT_VERSION = 2
CYCLE_HZ = 120.0
"""The FASTRAK's measurement cycle, shared by the receivers (Hz)."""
STATIONS = 4
FRAME_HZ = CYCLE_HZ / STATIONS
"""Each station's rate (Hz)."""
POSITION_DECIMALS = 4
"""Reported positions are rounded to 1e-4 cm."""
VIBRATION_CM = (0.05, 0.08, 0.1, 0.12)
"""Ringing of each sensor's fastener while the arm moves fast, RMS per axis (cm)."""
ORIENTATION_NOISE_DEG = 0.15
"""Each reported attitude is turned by a random rotation of this size (1 sd per axis, deg):
the FASTRAK's static orientation accuracy."""
ORIENTATION_DECIMALS = 5
"""Reported quaternion components are rounded to 1e-5."""
MAX_OFFSET_CM = (5.0, 4.5, 3.5, 2.5)
"""Farthest each sensor sits from its bone's axis (cm): upper arm, forearm, wrist, finger."""
_PLACEMENT_STREAM = 7
SINGULAR_MARGIN_DEG = 20.0
"""Poses keep |saa| <= 90 - this margin."""
RANGE_MARGIN_DEG = 3.0
"""Poses keep this far inside the joint ranges."""


# ------------------------------------------------------------------------------ stimuli


@dataclass(frozen=True)
class Stimulus:
    """One stimulus movement: a closed path in joint space (degrees, JOINTS order).

    ``start``: the pose held before, between and after repetitions; ``vias``: the poses the
    path passes through (it returns to ``start``); ``duration_s``: one repetition at the
    nominal speed.
    """

    id: int
    name: str
    description: str
    start: Pose
    vias: tuple[Pose, ...]
    duration_s: float

    @property
    def code(self) -> str:
        """``m01`` ... ``m20``."""
        return f"m{self.id:02d}"


REST: Pose = (8.0, 12.0, 0.0, 15.0)
"""Arm hanging relaxed, a little forward and out, elbow slightly bent."""


def _loop(
    centre: Pose, radii: Pose, phases: Pose, n: int, turns: float, freq: Pose = (1, 1, 1, 1)
) -> tuple[Pose, ...]:
    """Via poses on a closed curve: joint j = centre_j + radius_j * sin(freq_j*φ + phase_j)."""
    out: list[Pose] = []
    steps = round(n * turns)
    for i in range(1, steps + 1):
        phi = 2 * math.pi * i / n
        out.append(
            tuple(  # type: ignore[arg-type]
                round(c + r * math.sin(f * phi + math.radians(p)), 3)
                for c, r, p, f in zip(centre, radii, phases, freq, strict=True)
            )
        )
    return tuple(out)


def _stimuli() -> tuple[Stimulus, ...]:
    circle = _loop((90, 15, 0, 40), (18, 18, 0, 8), (90, 0, 0, 90), 6, 2.0)
    big_circle = _loop((95, 20, 5, 30), (40, 28, 10, 10), (90, 0, 0, 90), 6, 1.0)
    eight = _loop((90, 15, 0, 35), (15, 25, 5, 10), (0, 0, 90, 90), 8, 1.0, (2, 1, 1, 1))
    wave = _loop((65, 40, 20, 105), (0, 4, 30, 12), (0, 90, 0, 90), 4, 2.5)
    wipe = _loop((45, 20, 0, 80), (6, 20, 8, 20), (0, 0, 90, 90), 6, 2.0)
    curls = _loop((20, 16, 5, 88), (14, 6, 16, 42), (90, 0, 45, 0), 4, 2.0)
    return (
        Stimulus(
            1, "reach_forward", "reach forward to shoulder height, return bending the elbow",
            REST, ((85, 0, 5, 12), (55, 25, 15, 75)), 3.2,
        ),
        Stimulus(
            2, "reach_up", "raise the arm forward and overhead, lower it out to the side",
            REST, ((100, 8, 0, 25), (155, 15, 5, 20), (95, 40, 15, 55)), 4.2,
        ),
        Stimulus(
            3, "side_raise", "raise the arm out to the side, bring it back in front",
            REST, ((25, 62, 0, 20), (45, 30, 20, 60)), 3.4,
        ),
        Stimulus(
            4, "punch", "chamber the fist, punch forward, retract and lower",
            REST, ((45, 10, -25, 115), (88, 2, 0, 12), (60, 35, 30, 85)), 3.6,
        ),
        Stimulus(
            5, "wave", "raise the hand and wave it side to side",
            REST, ((50, 35, 15, 95), *wave, (35, 25, 10, 60)), 4.6,
        ),
        Stimulus(
            6, "circles_small", "two small circles with the hand in front of the body",
            REST, ((70, 10, 0, 45), *circle, (50, 20, 0, 40)), 4.8,
        ),
        Stimulus(
            7, "circle_large", "one large arm circle in front of the body",
            REST, ((60, 20, 5, 30), *big_circle, (45, 25, 5, 30)), 4.4,
        ),
        Stimulus(
            8, "figure_eight", "trace a figure-eight in front of the body",
            REST, ((75, 15, 0, 35), *eight, (50, 20, 0, 35)), 4.8,
        ),
        Stimulus(
            9, "hammer", "raise the forearm and chop down in front",
            REST, ((95, 20, 0, 120), (60, 10, 5, 25), (30, 25, 5, 50)), 3.2,
        ),
        Stimulus(
            10, "drink", "bring the hand to the mouth and back",
            REST, ((38, 14, -20, 125), (48, 28, -40, 118), (25, 25, 5, 65)), 3.6,
        ),
        Stimulus(
            11, "reach_across", "reach forward across the body, return out to the side",
            REST, ((80, -25, -20, 22), (70, 20, 5, 50)), 3.4,
        ),
        Stimulus(
            12, "reach_right", "reach forward and out to the right, return bending the elbow",
            REST, ((80, 50, 10, 15), (50, 25, 20, 80)), 3.4,
        ),
        Stimulus(
            13, "throw", "wind up overhand, throw forward, follow through",
            REST, ((110, 45, 55, 100), (100, 10, -30, 22), (50, 2, -20, 40)), 3.6,
        ),
        Stimulus(
            14, "comb_hair", "lift the hand to the head and stroke backwards",
            REST, ((120, 40, -20, 130), (140, 35, 10, 112), (100, 40, 5, 105)), 4.0,
        ),
        Stimulus(
            15, "scoop", "swing slightly back, scoop forward and up",
            REST, ((-5, 28, -15, 35), (70, 0, 30, 45), (40, 22, 10, 60)), 3.4,
        ),
        Stimulus(
            16, "curls", "two elbow curls with the arm at the side",
            REST, ((12, 14, 0, 60), *curls, (10, 15, 0, 30)), 4.4,
        ),
        Stimulus(
            17, "wipe", "wipe two circles on a table in front",
            REST, ((40, 15, 0, 70), *wipe, (25, 18, 0, 45)), 4.6,
        ),
        Stimulus(
            18, "point_up_left", "point up and to the left, come down in front",
            REST, ((130, -10, -20, 15), (80, 12, 0, 60)), 3.2,
        ),
        Stimulus(
            19, "pull_rope", "reach up, pull down to the chest, lower the arm",
            REST, ((120, 10, 0, 22), (45, 22, -10, 120), (55, 15, 10, 60)), 3.8,
        ),
        Stimulus(
            20, "zigzag", "draw a zigzag upwards in front of the body",
            REST,
            ((55, -5, 0, 45), (75, 28, 5, 30), (92, -5, 0, 45), (112, 28, 5, 30),
             (80, 25, 10, 70)),
            4.6,
        ),
    )  # fmt: skip


STIMULI: tuple[Stimulus, ...] = _stimuli()
"""The 20 stimuli, ``STIMULI[i].id == i + 1``."""


def stimulus_by_id(sid: int) -> Stimulus:
    """The stimulus with id ``sid`` (1..20)."""
    if not 1 <= sid <= len(STIMULI):
        raise ConfigError(f"stimulus must be 1..{len(STIMULI)}; got {sid!r}")
    return STIMULI[sid - 1]


# ------------------------------------------------------------------------------ subjects


@dataclass(frozen=True)
class SubjectTraits:
    """How one subject moves and is instrumented (drawn from ``[seed, subject]``)."""

    subject: int
    anthropometry: Anthropometry
    speed: float  # duration multiplier
    amplitude: float  # scale of the path about the start pose
    pose_offset: Pose  # deg added to every pose
    overlap: float  # co-articulation: fraction of a stroke the next one overlaps
    shoulder_cm: tuple[float, float, float]  # mean shoulder centre, transmitter frame
    noise_cm: float  # white-noise sigma per axis
    vib_hz: tuple[float, float, float, float]  # fastener resonance of each sensor
    vib_damping: float
    vib_gain: float  # coupling of the sensor's acceleration into the fastener
    drift_cm: float  # scale of the shoulder drift
    mounts: tuple[tuple[float, float, float, float], ...] = ()
    # each receiver's attitude in its segment's frame (scalar-first quaternions)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "subject": self.subject,
            "anthropometry": self.anthropometry.to_dict(),
            "speed": self.speed,
            "amplitude": self.amplitude,
            "pose_offset_deg": list(self.pose_offset),
            "overlap": self.overlap,
            "shoulder_cm": list(self.shoulder_cm),
            "noise_cm": self.noise_cm,
            "vibration_hz": list(self.vib_hz),
            "vibration_damping": self.vib_damping,
            "vibration_gain": self.vib_gain,
            "drift_cm": self.drift_cm,
            "receiver_mounts": [list(q) for q in self.mounts],
        }


def subject_traits(subject: int, *, seed: int = 0) -> SubjectTraits:
    """The traits of subject ``subject`` (1-based) for a corpus seed."""
    if subject < 1:
        raise ConfigError(f"subject must be >= 1; got {subject!r}")
    rng = np.random.default_rng([seed, subject])
    scale = float(np.clip(rng.normal(1.0, 0.05), 0.88, 1.12))
    upper = 30.0 * scale * float(rng.normal(1.0, 0.02))
    fore = 26.0 * scale * float(rng.normal(1.0, 0.02))
    hand = 19.0 * scale * float(rng.normal(1.0, 0.03))
    base = Anthropometry.from_lengths(upper, fore, hand).offsets_array()
    # where the bands sit is the experimenter's choice, not the model's: each sensor
    # anywhere from on the bone's axis to MAX_OFFSET_CM off it, on any side, and a cm or
    # two along the segment from the nominal spot (drawn apart from the other traits, so
    # they stay what they were); each receiver mounted at its own angle
    prng = np.random.default_rng([seed, subject, _PLACEMENT_STREAM])
    radius = prng.uniform(0.0, 1.0, 4) * np.asarray(MAX_OFFSET_CM)
    side = prng.uniform(-math.pi, math.pi, 4)
    offs = base.copy()
    offs[:, 0] = radius * np.cos(side)
    offs[:, 1] = radius * np.sin(side)
    offs[:, 2] += prng.uniform(-1.5, 1.5, 4)
    mounts = tuple(_random_quaternion(prng) for _ in range(4))
    anth = Anthropometry(
        upper_arm_cm=round(upper, 3),
        forearm_cm=round(fore, 3),
        hand_cm=round(hand, 3),
        sensor_offsets_cm=tuple(tuple(round(float(v), 3) for v in o) for o in offs),  # type: ignore[misc]
    )
    return SubjectTraits(
        subject=subject,
        anthropometry=anth,
        speed=float(rng.uniform(0.85, 1.2)),
        amplitude=float(rng.uniform(0.85, 1.1)),
        pose_offset=tuple(float(v) for v in rng.normal(0, 3.0, 4)),  # type: ignore[arg-type]
        overlap=float(rng.uniform(0.3, 0.5)),
        shoulder_cm=(
            float(rng.uniform(25, 38)),
            float(rng.uniform(8, 20)),
            float(rng.uniform(-22, -10)),
        ),
        noise_cm=float(rng.uniform(0.08, 0.12)),
        vib_hz=tuple(float(v) for v in rng.uniform(8, 14, 4)),  # type: ignore[arg-type]
        vib_damping=float(rng.uniform(0.08, 0.2)),
        vib_gain=float(rng.uniform(1.0, 2.0)),
        drift_cm=float(rng.uniform(0.8, 2.0)),
        mounts=mounts,
    )


def _random_quaternion(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """A uniformly random attitude (scalar-first unit quaternion, q0 >= 0)."""
    q = rng.normal(0.0, 1.0, 4)
    q /= np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


# ------------------------------------------------------------------------------ items


@dataclass
class CorpusItem:
    """One recording of the corpus and its ground truth.

    ``truth_t``: ``(n,)`` s, the frame times (station 1's sample times);
    ``truth_angles``: ``(n, 4)`` deg; ``truth_shoulder``: ``(n, 3)`` cm, transmitter frame;
    ``boundaries``: (start, end) s of each repetition's movement; ``strokes``: (start, end) s
    of every minimum-jerk stroke (overlapping, finer than boundaries).
    """

    name: str
    subject: int
    stimulus: int
    repetitions: int
    recording: Recording
    truth_t: FloatArray
    truth_angles: FloatArray
    boundaries: list[tuple[float, float]]
    recording_path: Path | None = None
    strokes: list[tuple[float, float]] = field(default_factory=list)
    truth_shoulder: FloatArray | None = None
    anthropometry: Anthropometry | None = None
    stimulus_name: str = ""
    seed: int = 0

    @property
    def duration(self) -> float:
        """Length of the recording, s."""
        return self.recording.duration

    def info(self) -> dict[str, Any]:
        """The item's JSON side file content."""
        return {
            "format_version": FORMAT_VERSION,
            "name": self.name,
            "subject": self.subject,
            "stimulus": self.stimulus,
            "stimulus_name": self.stimulus_name,
            "repetitions": self.repetitions,
            "boundaries": [list(b) for b in self.boundaries],
            "strokes": [list(s) for s in self.strokes],
            "anthropometry": None if self.anthropometry is None else self.anthropometry.to_dict(),
            "seed": self.seed,
            "duration_s": self.duration,
            "frames": len(self.truth_t),
        }


def _minjerk(tau: FloatArray) -> FloatArray:
    s = np.clip(tau, 0.0, 1.0)
    out: FloatArray = s**3 * (10.0 - 15.0 * s + 6.0 * s * s)
    return out


@dataclass(frozen=True)
class _Plan:
    start: FloatArray  # (4,) deg
    onsets: FloatArray  # (k,) s
    durations: FloatArray  # (k,) s
    deltas: FloatArray  # (k, 4) deg
    boundaries: list[tuple[float, float]]
    total_s: float

    def angles(self, t: FloatArray) -> FloatArray:
        """True angles ``(n, 4)`` deg at times ``t`` ``(n,)``."""
        prof = _minjerk((t[:, None] - self.onsets[None, :]) / self.durations[None, :])
        out: FloatArray = self.start[None, :] + prof @ self.deltas
        return out


def _clip_pose(p: FloatArray) -> FloatArray:
    r = joint_ranges_array()
    lo = r[:, 0] + RANGE_MARGIN_DEG
    hi = r[:, 1] - RANGE_MARGIN_DEG
    hi[1] = min(hi[1], 90.0 - SINGULAR_MARGIN_DEG)
    lo[1] = max(lo[1], -90.0 + SINGULAR_MARGIN_DEG)
    out: FloatArray = np.clip(p, lo, hi)
    return out


def _plan(stim: Stimulus, traits: SubjectTraits, rng: np.random.Generator) -> _Plan:
    reps = int(rng.integers(1, 5))
    start = _clip_pose(np.asarray(stim.start) + np.asarray(traits.pose_offset))
    vias0 = np.asarray(stim.vias, dtype=np.float64)
    nominal = np.asarray(stim.start, dtype=np.float64)
    onsets: list[float] = []
    durations: list[float] = []
    deltas: list[FloatArray] = []
    boundaries: list[tuple[float, float]] = []
    t = float(rng.uniform(0.8, 1.5))  # lead-in hold
    for r in range(reps):
        amp = traits.amplitude * float(rng.uniform(0.95, 1.05))
        vias = start + amp * (vias0 - nominal) + rng.normal(0, 2.0, vias0.shape)
        path = np.vstack([start, np.apply_along_axis(_clip_pose, 1, vias), start])
        steps = np.diff(path, axis=0)
        # stroke time grows with its angular distance (sqrt: small strokes are relatively slow)
        weight = np.sqrt(np.linalg.norm(steps, axis=1) + 5.0)
        weight *= rng.uniform(0.92, 1.08, weight.shape)
        ov = np.clip(traits.overlap + rng.uniform(-0.05, 0.05, weight.shape), 0.25, 0.55)
        total = stim.duration_s * traits.speed * float(rng.uniform(0.95, 1.05))
        # onset_k+1 = onset_k + (1 - ov_k) D_k; the repetition ends at onset_last + D_last
        span = float(np.sum(weight[:-1] * (1 - ov[:-1])) + weight[-1])
        dur = weight * (total / span)
        on = t + np.concatenate([[0.0], np.cumsum(dur[:-1] * (1 - ov[:-1]))])
        end = float(np.max(on + dur))
        onsets.extend(on.tolist())
        durations.extend(dur.tolist())
        deltas.extend(steps)
        boundaries.append((t, end))
        hold = float(rng.uniform(0.5, 1.5)) if r < reps - 1 else float(rng.uniform(0.8, 1.5))
        t = end + hold
    return _Plan(
        start=start,
        onsets=np.asarray(onsets),
        durations=np.asarray(durations),
        deltas=np.asarray(deltas),
        boundaries=boundaries,
        total_s=t,
    )


def _drift(t: FloatArray, traits: SubjectTraits, rng: np.random.Generator) -> FloatArray:
    """Shoulder displacement ``(n, 3)`` cm: a few slow sinusoids and a trend per axis."""
    f = rng.uniform(0.01, 0.04, (3, 3))
    a = rng.uniform(0.3, 1.0, (3, 3)) * traits.drift_cm / 1.5
    ph = rng.uniform(0, 2 * np.pi, (3, 3))
    trend = rng.normal(0, 0.04, 3) * traits.drift_cm
    waves = np.sin(2 * np.pi * f[None] * t[:, None, None] + ph[None]) - np.sin(ph)[None]
    out: FloatArray = np.einsum("nij,ij->ni", waves, a) + t[:, None] * trend[None, :]
    return out


def _vibration(
    accel: FloatArray, speed: FloatArray, traits: SubjectTraits, rng: np.random.Generator
) -> FloatArray:
    """Fastener vibration ``(n, 4, 3)`` cm from sensor accelerations ``(n, 4, 3)`` cm/s².

    Each sensor is a damped oscillator on the skin, x'' + 2ζωx' + ω²x = −g·a + w, where w is
    a small random excitation while the arm moves (``speed`` ``(n,)`` in 0..1). Exact
    zero-order-hold discretisation at the 120 Hz cycle.
    """
    from scipy.signal import lfilter

    n = accel.shape[0]
    out = np.zeros_like(accel)
    dt = 1.0 / CYCLE_HZ
    zeta = traits.vib_damping
    for k in range(STATIONS):
        w = 2 * np.pi * traits.vib_hz[k]
        b, a = _oscillator_zoh(w, zeta, dt)
        # random excitation sized so the band rings at VIBRATION_CM[k] (RMS per axis) at full
        # speed: white noise of variance s² per step gives x variance s²·dt / (4ζω³)
        sigma = VIBRATION_CM[k] * math.sqrt(4 * zeta * w**3 / dt)
        excite = rng.normal(0, 1, (n, 3)) * (speed[:, None] * sigma)
        drive = -traits.vib_gain * accel[:, k, :] + excite
        out[:, k, :] = lfilter(b, a, drive, axis=0)
    return out


def _oscillator_zoh(w: float, zeta: float, dt: float) -> tuple[FloatArray, FloatArray]:
    """Exact ZOH discretisation of 1 / (s² + 2ζωs + ω²) (underdamped), as ``(b, a)``.

    State (x, x'): Φ = e^{A dt} in closed form, Γ = A⁻¹(Φ − I)B, H(z) = C(zI − Φ)⁻¹Γ.
    """
    sig = zeta * w
    wd = w * math.sqrt(1.0 - zeta * zeta)
    e, c, sn = math.exp(-sig * dt), math.cos(wd * dt), math.sin(wd * dt)
    A = np.array([[0.0, 1.0], [-w * w, -2.0 * sig]])
    phi = e * (c * np.eye(2) + (sn / wd) * (A + sig * np.eye(2)))
    gamma = np.linalg.solve(A, (phi - np.eye(2)) @ np.array([0.0, 1.0]))
    b = np.array([0.0, gamma[0], phi[0, 1] * gamma[1] - phi[1, 1] * gamma[0]])
    a = np.array([1.0, -np.trace(phi), np.linalg.det(phi)])
    return b, a


def _item_name(subject: int, stim: int) -> str:
    return f"s{subject:02d}-m{stim:02d}"


def generate_item(subject: int, stimulus: int, *, seed: int = 0) -> CorpusItem:
    """Subject ``subject`` (1-based) imitating stimulus ``stimulus`` (1..20), in memory.

    Deterministic for ``(seed, subject, stimulus)`` and equal to the same item of
    :func:`generate`. A few milliseconds.
    """
    stim = stimulus_by_id(stimulus)
    traits = subject_traits(subject, seed=seed)
    rng = np.random.default_rng([seed, subject, stimulus])
    plan = _plan(stim, traits, rng)
    n_frames = math.ceil(plan.total_s * FRAME_HZ)
    ticks = np.arange(n_frames * STATIONS)
    t = ticks / CYCLE_HZ
    angles = plan.angles(t)
    drift = _drift(t, traits, rng)
    shoulder = np.asarray(traits.shoulder_cm)[None, :] + drift
    pose = forward(angles, traits.anthropometry, shoulder=shoulder)
    true_sensors = pose.sensors
    # acceleration of each sensor (central differences on the 120 Hz cycle)
    acc = np.gradient(np.gradient(true_sensors, t, axis=0), t, axis=0)
    vel = np.linalg.norm(np.gradient(angles, t, axis=0), axis=1)
    speed = np.clip(vel / 60.0, 0.0, 1.0)  # 60 deg/s (joint-space norm) counts as fast
    vib = _vibration(acc, speed, traits, rng)
    noise = rng.normal(0, traits.noise_cm, true_sensors.shape)
    measured = true_sensors + vib + noise
    station = (ticks % STATIONS).astype(np.int64)
    xyz = np.round(measured[ticks, station], POSITION_DECIMALS)
    quat = _attitudes(pose.r_shoulder, pose.r_forearm, station, traits, seed, subject, stimulus)
    name = _item_name(subject, stimulus)
    rec = Recording(
        t=t,
        station=(station + 1).astype(np.int8),
        xyz=xyz,
        orientation=quat,
        orientation_kind="quaternion",
        metadata={
            "source": "streamprim corpus",
            "corpus_version": str(FORMAT_VERSION),
            "name": name,
            "subject": f"s{subject:02d}",
            "stimulus": stim.code,
            "stimulus_name": stim.name,
            "seed": str(seed),
            "stations": str(STATIONS),
            "cycle_hz": f"{CYCLE_HZ:g}",
        },
    )
    frame_ticks = ticks[::STATIONS]
    strokes = [(float(o), float(o + d)) for o, d in zip(plan.onsets, plan.durations, strict=True)]
    return CorpusItem(
        name=name,
        subject=subject,
        stimulus=stimulus,
        repetitions=len(plan.boundaries),
        recording=rec,
        truth_t=t[frame_ticks],
        truth_angles=angles[frame_ticks],
        boundaries=plan.boundaries,
        strokes=strokes,
        truth_shoulder=shoulder[frame_ticks],
        anthropometry=traits.anthropometry,
        stimulus_name=stim.name,
        seed=seed,
    )


def _attitudes(
    r_shoulder: FloatArray,
    r_forearm: FloatArray,
    station: NDArray[np.int64],
    traits: SubjectTraits,
    seed: int,
    subject: int,
    stimulus: int,
) -> FloatArray:
    """Each sample's receiver attitude ``(m, 4)``: its segment's frame at the sample time
    (upper arm for station 1, forearm for 2-4) times the receiver's mount, turned by a
    little noise, as a scalar-first quaternion (q0 >= 0), rounded."""
    from fastrak.orientation import matrix_to_quaternion, quaternion_to_matrix

    m = station.shape[0]
    rows = np.arange(m)
    seg = np.where((station == 0)[:, None, None], r_shoulder, r_forearm)
    mounts = quaternion_to_matrix(np.asarray(traits.mounts, dtype=np.float64))
    att = seg @ mounts[station]
    # noise: a small rotation about a random axis, in the receiver's frame; its own stream,
    # so the positions are what they were
    nrng = np.random.default_rng([seed, subject, stimulus, _PLACEMENT_STREAM])
    w = np.radians(nrng.normal(0.0, ORIENTATION_NOISE_DEG, (m, 3)))
    th = np.linalg.norm(w, axis=1)
    k = w / np.maximum(th, 1e-300)[:, None]
    kx = np.zeros((m, 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx[:, 1, 0], kx[:, 2, 0], kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s_, c_ = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
    turn = np.eye(3)[None] + s_ * kx + (1.0 - c_) * (kx @ kx)
    q = matrix_to_quaternion(att[rows] @ turn)
    out: FloatArray = np.round(q, ORIENTATION_DECIMALS)
    return out


# ------------------------------------------------------------------------------ corpus


def _check_counts(subjects: int, stimuli: int) -> None:
    if not (isinstance(subjects, int) and subjects >= 1):
        raise ConfigError(f"subjects must be an integer >= 1; got {subjects!r}")
    if not (isinstance(stimuli, int) and 1 <= stimuli <= len(STIMULI)):
        raise ConfigError(f"stimuli must be an integer 1..{len(STIMULI)}; got {stimuli!r}")


def _fmt_rows(cols: Sequence[FloatArray]) -> str:
    lists = [c.tolist() for c in cols]
    return "".join(",".join(map(repr, row)) + "\n" for row in zip(*lists, strict=True))


def _write_item(out: Path, item: CorpusItem) -> None:
    rec_path = out / f"{item.name}.csv"
    write_recording(rec_path, item.recording)
    sh = (
        item.truth_shoulder
        if item.truth_shoulder is not None
        else np.full((len(item.truth_t), 3), np.nan)
    )
    header = "t," + ",".join(JOINTS) + ",shoulder_x,shoulder_y,shoulder_z\n"
    cols = [item.truth_t, *item.truth_angles.T, *sh.T]
    (out / f"{item.name}.truth.csv").write_text(header + _fmt_rows(cols), encoding="utf-8")
    (out / f"{item.name}.json").write_text(json.dumps(item.info(), indent=1) + "\n", "utf-8")
    item.recording_path = rec_path


def _prepare_dir(out: Path) -> None:
    manifest = out / "corpus.json"
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: not a directory")
    if out.is_dir() and any(out.iterdir()):
        if not manifest.exists():
            raise ConfigError(
                f"{out}: directory is not empty and holds no corpus.json; "
                "choose an empty or new directory (an existing corpus is replaced)"
            )
        # replace an earlier corpus: remove exactly the files it listed
        try:
            old = json.loads(manifest.read_text("utf-8"))
            files = [f for it in old.get("items", []) for f in it.get("files", {}).values()]
        except (OSError, ValueError, AttributeError) as exc:
            raise ConfigError(
                f"{manifest}: unreadable manifest ({exc}); remove it by hand"
            ) from exc
        for f in files:
            p = out / str(f)
            if p.parent == out and p.is_file():
                p.unlink()
        manifest.unlink()
    out.mkdir(parents=True, exist_ok=True)


def manifest_for(
    items: Sequence[CorpusItem], *, subjects: int, stimuli: int, seed: int
) -> dict[str, Any]:
    """The ``corpus.json`` content for these items."""
    return {
        "format_version": FORMAT_VERSION,
        "generator": f"streamprim {__version__}",
        "seed": seed,
        "subjects": subjects,
        "stimuli": stimuli,
        "cycle_hz": CYCLE_HZ,
        "frame_hz": FRAME_HZ,
        "stations": STATIONS,
        "units": "cm",
        "joints": list(JOINTS),
        "recordings": len(items),
        "total_duration_s": float(sum(it.duration for it in items)),
        "total_repetitions": int(sum(it.repetitions for it in items)),
        "stimulus_catalogue": [
            {
                "id": s.id,
                "code": s.code,
                "name": s.name,
                "description": s.description,
                "duration_s": s.duration_s,
            }
            for s in STIMULI[:stimuli]
        ],
        "subject_traits": [subject_traits(i, seed=seed).to_dict() for i in range(1, subjects + 1)],
        "items": [
            {
                "name": it.name,
                "subject": it.subject,
                "stimulus": it.stimulus,
                "repetitions": it.repetitions,
                "duration_s": it.duration,
                "files": {
                    "recording": f"{it.name}.csv",
                    "truth": f"{it.name}.truth.csv",
                    "info": f"{it.name}.json",
                },
            }
            for it in items
        ],
    }


def generate(
    out_dir: str | os.PathLike[str] | None = None,
    *,
    subjects: int = 11,
    stimuli: int = 20,
    seed: int = 0,
) -> list[CorpusItem]:
    """Make the corpus: every subject 1..``subjects`` imitating stimuli 1..``stimuli``.

    With ``out_dir``, also write it there (see the module docstring for the files); the
    directory must be new, empty, or hold an earlier corpus (which is replaced).
    Items are ordered by subject, then stimulus.
    """
    _check_counts(subjects, stimuli)
    items = [
        generate_item(s, m, seed=seed)
        for s in range(1, subjects + 1)
        for m in range(1, stimuli + 1)
    ]
    if out_dir is not None:
        out = Path(out_dir)
        _prepare_dir(out)
        for it in items:
            _write_item(out, it)
        man = manifest_for(items, subjects=subjects, stimuli=stimuli, seed=seed)
        tmp = out / "corpus.json.tmp"
        tmp.write_text(json.dumps(man, indent=1) + "\n", "utf-8")
        os.replace(tmp, out / "corpus.json")
    return items


def _corpus_error(path: Path, msg: str) -> RecordingError:
    return RecordingError(msg, path=path)


def load_corpus(directory: str | os.PathLike[str]) -> list[CorpusItem]:
    """Read a corpus written by :func:`generate` (manifest, recordings, truth, side files)."""
    d = Path(directory)
    mpath = d / "corpus.json"
    try:
        man = json.loads(mpath.read_text("utf-8"))
    except FileNotFoundError:
        raise _corpus_error(
            mpath, "no corpus manifest here (make one with `streamprim corpus`)"
        ) from None
    except (OSError, ValueError) as exc:
        raise _corpus_error(mpath, f"unreadable manifest: {exc}") from exc
    if not isinstance(man, dict) or man.get("format_version") != FORMAT_VERSION:
        got = man.get("format_version") if isinstance(man, dict) else type(man).__name__
        raise _corpus_error(mpath, f"expected corpus format_version {FORMAT_VERSION}; got {got!r}")
    items: list[CorpusItem] = []
    for entry in man.get("items", []):
        try:
            files = entry["files"]
            rec_path = d / files["recording"]
            truth_path = d / files["truth"]
            info_path = d / files["info"]
        except (KeyError, TypeError) as exc:
            raise _corpus_error(mpath, f"bad item entry {entry!r}: missing {exc}") from exc
        rec = read_recording(rec_path)
        try:
            info = json.loads(info_path.read_text("utf-8"))
        except (OSError, ValueError) as exc:
            raise _corpus_error(info_path, f"unreadable item file: {exc}") from exc
        truth = _read_truth(truth_path)
        anth = info.get("anthropometry")
        items.append(
            CorpusItem(
                name=str(info["name"]),
                subject=int(info["subject"]),
                stimulus=int(info["stimulus"]),
                repetitions=int(info["repetitions"]),
                recording=rec,
                truth_t=truth[:, 0].copy(),
                truth_angles=truth[:, 1:5].copy(),
                boundaries=[(float(a), float(b)) for a, b in info["boundaries"]],
                recording_path=rec_path,
                strokes=[(float(a), float(b)) for a, b in info.get("strokes", [])],
                truth_shoulder=truth[:, 5:8].copy(),
                anthropometry=None if anth is None else Anthropometry.from_dict(anth),
                stimulus_name=str(info.get("stimulus_name", "")),
                seed=int(info.get("seed", man.get("seed", 0))),
            )
        )
    return items


def _read_truth(path: Path) -> FloatArray:
    expected = "t," + ",".join(JOINTS) + ",shoulder_x,shoulder_y,shoulder_z"
    try:
        with path.open(encoding="utf-8") as fh:
            header = fh.readline().strip()
            if header != expected:
                raise RecordingError(
                    f"expected header {expected!r}; got {header!r}", path=path, line=1
                )
            arr = np.loadtxt(fh, delimiter=",", dtype=np.float64, ndmin=2)
    except OSError as exc:
        raise RecordingError(f"cannot read: {exc}", path=path) from exc
    except ValueError as exc:
        raise RecordingError(f"bad truth values: {exc}", path=path) from exc
    if arr.shape[1:] != (8,):
        raise RecordingError(f"expected 8 columns; got {arr.shape[1]}", path=path)
    out: FloatArray = arr
    return out


def summary(items: Sequence[CorpusItem]) -> dict[str, float]:
    """Counts for reports: recordings, total duration (s), repetitions, strokes, frames."""
    return {
        "recordings": float(len(items)),
        "duration_s": float(sum(it.duration for it in items)),
        "repetitions": float(sum(it.repetitions for it in items)),
        "strokes": float(sum(len(it.strokes) for it in items)),
        "frames": float(sum(len(it.truth_t) for it in items)),
    }


__all__ = [
    "CYCLE_HZ",
    "FRAME_HZ",
    "REST",
    "STATIONS",
    "STIMULI",
    "CorpusItem",
    "Stimulus",
    "SubjectTraits",
    "generate",
    "generate_item",
    "load_corpus",
    "manifest_for",
    "stimulus_by_id",
    "subject_traits",
    "summary",
]
