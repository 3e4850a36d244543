"""Motion capture -> FASTRAK-like sensor recordings with their truth (``streamprim import``).

One clip becomes ``NAME.csv`` (the recording, ``docs/recordings.md``), ``NAME.truth.csv``
(``t,sfe,saa,hr,er,shoulder_x..z,elbow_x..z,wrist_x..z``: the true angles and joint centres,
transmitter frame, at station 1's sample times) and ``NAME.json`` (source, labels, joints,
placement, mounting rotations, anthropometry in ``Anthropometry`` form). Steps: read the
clip (:mod:`~streamprim.mocap.bvh`, :mod:`~streamprim.mocap.asf`), find the arm and the
trunk and evaluate the arm at every station's own sample time of one shared 120 Hz cycle
(:mod:`~streamprim.mocap.skeleton`), take the true angles and the segments' frames
(:mod:`~streamprim.mocap.truth`), place and mount the receivers, add the shoulder's sway
and the noise (:mod:`~streamprim.mocap.sensors`). Everything random is drawn from
``numpy.random.default_rng([seed, crc32(NAME)])`` (placement, shoulder position, sway) and
``[seed, crc32(NAME), 1]`` (noise), so a clip's output depends on its name and the seed
only, never on which other clips are imported with it.
"""

from __future__ import annotations

import json
import math
import re
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from streamprim.errors import ConfigError, StreamprimError
from streamprim.kinematics.model import Anthropometry
from streamprim.mocap.asf import AsfSkeleton, read_amc, read_asf
from streamprim.mocap.bvh import read_bvh
from streamprim.mocap.clip import FloatArray, MocapClip, MocapError
from streamprim.mocap.sensors import (
    CYCLE_HZ,
    STATIONS,
    Placement,
    draw_placement,
    noisy_rotations,
    orientation_columns,
    sway,
)
from streamprim.mocap.skeleton import arm_motion, clip_labels, resolve_arm
from streamprim.mocap.truth import TRUTH_COLUMNS, segment_frames, true_angles
from streamprim.recordings import Recording, format_recording

FRAME_HZ = CYCLE_HZ / STATIONS
HAND_TO_FOREARM = 0.73
"""Hand length (wrist to the middle fingertip) as a share of the forearm's (elbow to wrist):
mocap skeletons rarely model the hand's length (Bandai's ends at the wrist), so it is set
from the forearm, as an adult's (19 / 26 cm)."""

ORIENTATIONS = ("quaternion", "euler", "none")


class OutputError(StreamprimError):
    """The output cannot be written (a runtime failure, not bad input)."""


@dataclass(frozen=True)
class ImportOptions:
    """How to turn a clip into a recording (the ``streamprim import`` flags)."""

    arm: str = "right"
    joints: Mapping[str, str] | None = None
    placement: Placement | None = None
    on_axis: bool = False
    seed: int = 0
    shoulder_cm: tuple[float, float, float] | None = None
    sway_cm: float = 1.0
    noise_cm: float = 0.1
    noise_deg: float = 0.15
    orientation: str = "quaternion"

    def __post_init__(self) -> None:
        if self.orientation not in ORIENTATIONS:
            raise ConfigError(
                f"orientation must be one of {', '.join(ORIENTATIONS)}; got {self.orientation!r}"
            )
        for name in ("sway_cm", "noise_cm", "noise_deg"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 100.0):
                raise ConfigError(f"{name} must be 0..100; got {v!r}")


@dataclass(eq=False)
class ImportedClip:
    """One imported clip in memory: its recording, its truth and its description."""

    name: str
    recording: Recording
    truth_t: FloatArray
    truth_angles: FloatArray
    truth_shoulder: FloatArray
    truth_elbow: FloatArray
    truth_wrist: FloatArray
    info: dict[str, Any] = field(default_factory=dict)

    def truth_table(self) -> FloatArray:
        return np.column_stack(
            [
                self.truth_t,
                self.truth_angles,
                self.truth_shoulder,
                self.truth_elbow,
                self.truth_wrist,
            ]
        )


def _seed_for(seed: int, name: str) -> list[int]:
    return [int(seed), zlib.crc32(name.encode("utf-8"))]


def import_clip(clip: MocapClip, name: str, opts: ImportOptions | None = None) -> ImportedClip:
    """One clip -> its recording and truth (in memory; :func:`write_imported` writes them)."""
    opts = opts or ImportOptions()
    arm = resolve_arm(clip, opts.arm, opts.joints)
    n = math.floor((clip.duration_s - (STATIONS - 1) / CYCLE_HZ) * FRAME_HZ + 1e-9) + 1
    if clip.duration_s < (STATIONS - 1) / CYCLE_HZ or n < 2:
        raise MocapError(
            f"clip is {clip.duration_s:.3f} s long: too short for two FASTRAK frames",
            path=clip.source,
        )
    t_all = (np.arange(n)[:, None] / FRAME_HZ + np.arange(STATIONS)[None, :] / CYCLE_HZ).ravel()
    motion = arm_motion(clip, arm, t_all, opts.arm)
    seg = segment_frames(motion)
    upper = float(np.median(np.linalg.norm(motion.elbow - motion.shoulder, axis=1)))
    fore = float(np.median(np.linalg.norm(motion.wrist - motion.elbow, axis=1)))
    hand = HAND_TO_FOREARM * fore
    labels = clip_labels(name)
    subject = f"cmu-{labels['cmu_subject']}" if "cmu_subject" in labels else name
    # placement, mounting and the shoulder's place: per subject (a session's straps); the
    # sway and the noise: per clip
    rng = np.random.default_rng(_seed_for(opts.seed, subject))
    drawn = draw_placement(rng, upper, fore, hand, opts.on_axis)
    shoulder0 = np.array(
        [rng.uniform(20.0, 35.0), rng.uniform(8.0, 20.0), rng.uniform(-22.0, -10.0)]
    )
    sway_rng = np.random.default_rng([*_seed_for(opts.seed, name), 2])
    placement = opts.placement or drawn
    if opts.shoulder_cm is not None:
        shoulder0 = np.asarray(opts.shoulder_cm, dtype=np.float64)
    offs = placement.offsets_cm
    # true sensor positions and frames (body frame), every sample
    frames = (seg.upper, seg.forearm, seg.forearm, seg.hand)
    bases = (motion.shoulder, motion.elbow, motion.elbow, motion.wrist)
    shift = shoulder0 - motion.shoulder[0]
    sw = sway(t_all, opts.sway_cm, sway_rng) if opts.sway_cm > 0 else np.zeros((len(t_all), 3))
    noise_rng = np.random.default_rng([*_seed_for(opts.seed, name), 1])
    m = len(t_all)
    station_of = np.tile(np.arange(STATIONS), n)
    xyz = np.empty((m, 3))
    rot = np.empty((m, 3, 3))
    for k in range(STATIONS):
        rows = np.flatnonzero(station_of == k)
        fr = frames[k][rows]
        xyz[rows] = bases[k][rows] + fr @ offs[k] + shift + sw[rows]
        rot[rows] = fr @ placement.mounts[k]
    xyz = xyz + noise_rng.normal(0.0, opts.noise_cm, xyz.shape) if opts.noise_cm > 0 else xyz
    rot = noisy_rotations(rot, opts.noise_deg, noise_rng)
    xyz = np.round(xyz, 4)
    ori = None if opts.orientation == "none" else orientation_columns(rot, opts.orientation)
    meta = {
        "source": Path(clip.source).name,
        "name": name,
        "subject": subject,
        **{k: v for k, v in labels.items() if k in ("content", "style", "take", "trial", "label")},
        "arm": opts.arm,
        "placement": placement.kind,
        "seed": str(opts.seed),
        "stations": str(STATIONS),
        "cycle_hz": f"{CYCLE_HZ:g}",
        "mocap_hz": f"{clip.rate_hz:.6g}",
    }
    rec = Recording(
        t=t_all,
        station=(station_of + 1).astype(np.int8),
        xyz=xyz,
        orientation=ori,
        orientation_kind=None if ori is None else opts.orientation,  # type: ignore[arg-type]
        metadata=meta,
    )
    first = np.arange(0, m, STATIONS)
    angles = true_angles(motion, seg)[first]
    tx = shift + sw[first]
    s4 = offs[3]
    anth = Anthropometry(
        upper_arm_cm=upper,
        forearm_cm=fore,
        hand_cm=hand,
        sensor_offsets_cm=(
            tuple(offs[0]),
            tuple(offs[1]),
            tuple(offs[2]),
            (float(s4[0]), float(s4[1]), fore + float(s4[2])),
        ),
    )
    info = {
        "format": "streamprim-mocap-import",
        "version": 1,
        "name": name,
        "source": str(clip.source),
        "source_format": clip.fmt,
        "labels": labels,
        "arm": opts.arm,
        "rig": arm.rig,
        "joints": arm.names,
        "length_units": motion.units,
        "mocap_hz": clip.rate_hz,
        "frames": n,
        "duration_s": float(t_all[first][-1]),
        "twist_range_deg": {k: round(v, 3) for k, v in motion.twist_deg.items()},
        "bent_elbow_frames": seg.bent_frames,
        "hr_alignment_fallback": seg.fallback,
        "seed": opts.seed,
        "shoulder_cm": [float(v) for v in shoulder0],
        "sway_cm": opts.sway_cm,
        "noise_cm": opts.noise_cm,
        "noise_deg": opts.noise_deg,
        "orientation": opts.orientation,
        "placement": placement.to_dict(),
        "anthropometry": anth.to_dict(),
    }
    return ImportedClip(
        name=name,
        recording=rec,
        truth_t=t_all[first],
        truth_angles=angles,
        truth_shoulder=motion.shoulder[first] + tx,
        truth_elbow=motion.elbow[first] + tx,
        truth_wrist=motion.wrist[first] + tx,
        info=info,
    )


def write_imported(out_dir: str | Path, item: ImportedClip) -> Path:
    """Write ``NAME.csv``, ``NAME.truth.csv``, ``NAME.json`` into ``out_dir``; the CSV's path."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        rec_path = out / f"{item.name}.csv"
        rec_path.write_text(format_recording(item.recording), encoding="utf-8")
        table = item.truth_table()
        body = "".join(
            repr(float(r[0])) + "," + ",".join(f"{v:.6f}" for v in r[1:]) + "\n" for r in table
        )
        (out / f"{item.name}.truth.csv").write_text(
            ",".join(TRUTH_COLUMNS) + "\n" + body, encoding="utf-8"
        )
        (out / f"{item.name}.json").write_text(json.dumps(item.info, indent=1) + "\n", "utf-8")
    except OSError as exc:
        raise OutputError(f"cannot write into {out}: {exc.strerror or exc}") from exc
    return rec_path


def _subject(p: Path) -> str:
    return re.split(r"[-_.]", p.stem, maxsplit=1)[0]


def _find_asf(amc: Path) -> Path:
    subject = _subject(amc)
    exact = amc.with_name(f"{subject}.asf")
    if exact.is_file():
        return exact
    cands = sorted(p for p in amc.parent.glob("*.asf") if _subject(p) == subject)
    if len(cands) == 1:
        return cands[0]
    why = "none" if not cands else f"{len(cands)} ({', '.join(c.name for c in cands)})"
    raise MocapError(
        f"which ASF skeleton goes with this AMC? Looked for {subject}.asf or {subject}-*.asf "
        f"beside it and found {why}; give it first: streamprim import SUBJECT.asf {amc.name}",
        path=amc,
    )


def load_clips(paths: Sequence[str | Path]) -> list[tuple[str, MocapClip]]:
    """Read the files a user names: ``.bvh`` files, and ``.amc`` files, each with the
    last ``.asf`` named before it when their subjects match by the CMU naming (``07`` in
    ``07.asf``, ``07-walk.asf``, ``07_05-walk.amc``), else the one found beside it by that
    naming, else the last ``.asf`` named. Returns ``(NAME, clip)`` pairs."""
    out: list[tuple[str, MocapClip]] = []
    skeleton: AsfSkeleton | None = None
    asf_used = True
    cache: dict[Path, AsfSkeleton] = {}
    for raw in paths:
        p = Path(raw)
        ext = p.suffix.lower()
        if ext == ".bvh":
            out.append((p.stem, read_bvh(str(p))))
        elif ext == ".asf":
            if not asf_used and skeleton is not None:
                raise ConfigError(f"{skeleton.source}: an ASF skeleton with no AMC after it")
            skeleton = read_asf(str(p))
            asf_used = False
        elif ext == ".amc":
            if skeleton is not None and _subject(Path(skeleton.source)) == _subject(p):
                sk = skeleton
            else:
                try:
                    asf = _find_asf(p)
                except MocapError:
                    if skeleton is None:
                        raise
                    sk = skeleton  # named on the command line, whatever its name
                else:
                    sk = cache.get(asf) or read_asf(str(asf))
                    cache[asf] = sk
            asf_used = True
            out.append((p.stem, read_amc(str(p), sk)))
        else:
            raise ConfigError(f"{p}: unknown motion-capture file type {ext!r} (.bvh, .asf, .amc)")
    if not asf_used and skeleton is not None:
        raise ConfigError(f"{skeleton.source}: an ASF skeleton with no AMC after it")
    names = [n for n, _ in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"two inputs would write the same output name: {', '.join(dup)}")
    return out


def import_files(
    paths: Sequence[str | Path], out_dir: str | Path, opts: ImportOptions | None = None
) -> list[ImportedClip]:
    """Read, import and write every named file (all are read and checked before any is
    written)."""
    clips = load_clips(paths)
    items = [import_clip(c, name, opts) for name, c in clips]
    for it in items:
        write_imported(out_dir, it)
    return items


__all__ = [
    "HAND_TO_FOREARM",
    "ORIENTATIONS",
    "ImportOptions",
    "ImportedClip",
    "OutputError",
    "import_clip",
    "import_files",
    "load_clips",
    "write_imported",
]
