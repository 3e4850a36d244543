"""Turn motion capture (BVH, ASF/AMC) into FASTRAK-like sensor recordings, with the truth.

  streamprim import walk.bvh --out recs
  streamprim import 07-walk.asf 07_05-walk.amc --out recs --on-axis --seed 3
  streamprim import clips/*.bvh --out recs --arm left --orientation euler

For each clip NAME it writes NAME.csv (the four receivers as a FASTRAK reports them: one
120 Hz cycle, station k sampled (k-1)/120 s after station 1, positions in cm and, unless
--orientation none, each receiver's orientation), NAME.truth.csv (the true joint angles
t,sfe,saa,hr,er and the true shoulder, elbow and wrist centres, transmitter frame, at
station 1's times) and NAME.json (source, labels, joints used, placement, mounting
rotations, anthropometry). The arm is found by joint name (CMU, Bandai Namco, common BVH
rigs and Mixamo; --joints for others) and expressed relative to the trunk; the subject
faces +X. An AMC needs its ASF: name it before the AMC, or keep it beside the AMC under the
CMU naming (07.asf or 07-*.asf for 07_05*.amc). See docs/recordings.md, "Importing motion
capture".
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

HELP = "import motion capture (BVH, ASF/AMC) as sensor recordings with their true angles"
ORDER = 14
COMMAND = "import"


def _triple(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in cm; got {text!r}") from None
    if len(vals) != 3 or not all(math.isfinite(v) and abs(v) <= 500 for v in vals):
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in cm (each within 500); got {text!r}")
    return (vals[0], vals[1], vals[2])


def _amount(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number; got {text!r}") from None
    if not (math.isfinite(v) and 0.0 <= v <= 100.0):
        raise argparse.ArgumentTypeError(f"expected a number 0..100; got {text!r}")
    return v


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer seed; got {text!r}") from None
    if not 0 <= v < 2**63:
        raise argparse.ArgumentTypeError(f"seed must be 0 .. 2^63-1; got {text!r}")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "mocap", nargs="+", metavar="MOCAP", help="BVH files, and ASF/AMC files (ASF before AMC)"
    )
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="output directory")
    p.add_argument(
        "--joints",
        metavar="MAP",
        help="the arm's joints for other skeletons: upper=A,forearm=B,hand=C"
        "[,trunk=T][,other=OTHER_ARMS_UPPER]",
    )
    p.add_argument(
        "--arm",
        choices=("right", "left"),
        default="right",
        help="which arm (left is mirrored into the right-arm convention; default right)",
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--placement", type=Path, metavar="FILE", help="sensor placement and mounting (JSON)"
    )
    where.add_argument(
        "--on-axis",
        action="store_true",
        help="sensors on the bone axis (within 0.5 cm) instead of 1.5-4 cm off it",
    )
    p.add_argument("--seed", type=_seed, default=0, help="seed of placement, sway, noise (0)")
    p.add_argument(
        "--shoulder",
        type=_triple,
        metavar="X,Y,Z",
        help="shoulder centre at the first frame, transmitter frame, cm "
        "(default drawn: 20-35 cm in front of the transmitter, 8-20 right, 10-22 above)",
    )
    p.add_argument(
        "--sway", type=_amount, default=1.0, metavar="CM", help="shoulder sway, cm (0: none; 1)"
    )
    p.add_argument(
        "--noise-cm", type=_amount, default=0.1, metavar="S", help="position noise sd, cm (0.1)"
    )
    p.add_argument(
        "--noise-deg",
        type=_amount,
        default=0.15,
        metavar="S",
        help="orientation noise sd, degrees per axis (0.15)",
    )
    p.add_argument(
        "--orientation",
        choices=("quaternion", "euler", "none"),
        default="quaternion",
        help="receiver orientation columns: q0..q3, azimuth,elevation,roll, or none",
    )


def run(args: argparse.Namespace) -> int:
    from streamprim.errors import ConfigError, RecordingError
    from streamprim.mocap.importer import ImportOptions, import_files
    from streamprim.mocap.sensors import load_placement
    from streamprim.mocap.skeleton import parse_joint_map

    started = time.perf_counter()
    try:
        joints = parse_joint_map(args.joints) if args.joints else None
        placement = load_placement(args.placement) if args.placement is not None else None
        opts = ImportOptions(
            arm=args.arm,
            joints=joints,
            placement=placement,
            on_axis=args.on_axis,
            seed=args.seed,
            shoulder_cm=args.shoulder,
            sway_cm=args.sway,
            noise_cm=args.noise_cm,
            noise_deg=args.noise_deg,
            orientation=args.orientation,
        )
        if args.out.exists() and not args.out.is_dir():
            raise ConfigError(f"--out {args.out}: not a directory")
        items = import_files(args.mocap, args.out, opts)
    except (ConfigError, RecordingError) as exc:
        # bad input (a file, a flag): usage-class error
        print(f"streamprim import: error: {exc}", file=sys.stderr)
        return 2
    frames = sum(len(it.truth_t) for it in items)
    secs = sum(float(it.truth_t[-1] - it.truth_t[0]) for it in items)
    print(
        f"wrote {len(items)} recording(s) to {args.out} ({frames} frames, {secs:.1f} s of "
        f"movement, {time.perf_counter() - started:.1f} s)",
        file=sys.stderr,
    )
    return 0
