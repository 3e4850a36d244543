"""Write the joint angles of a sensor recording, one row per frame.

  streamprim angles rec.csv -o angles.csv
  streamprim angles rec.csv -o angles.csv --joints --save-calibration arm.json
  streamprim angles other.csv -o other-angles.csv --calibration arm.json

The output is CSV with the header t,sfe,saa,hr,er (seconds; degrees, in the order and
convention of docs/kinematics.md); with --joints also the shoulder, elbow and wrist
positions shoulder_x,shoulder_y,shoulder_z,elbow_x,...,wrist_z in cm, in the body frame
(origin: the shoulder centre found by calibration; the shoulder columns show its drift).

This is exactly what the live service computes (the online path): unless --calibration
gives a calibration file, the arm is calibrated from the recording itself, on its first
--calibration-s seconds (functional calibration: the shoulder centre, segment lengths and
sensor placement from the movement; no ground truth). The arm should move at the shoulder
in that window. --save-calibration writes the calibration used, for reuse on other
recordings of the same session. Use -o - to write to standard output.

--truth [TRUTH.csv] (for recordings made by `streamprim import`; TRUTH defaults to
NAME.truth.csv beside NAME.csv) also reports the error against the true angles: per-angle
RMS (hr only where the true elbow is bent > 20 deg), the elbow position's RMS error (cm)
and the share of frames on the wrong elbow branch (er < -10 where the truth is > 10 deg).
"""

from __future__ import annotations

import argparse
import io
import math
import sys
from pathlib import Path

HELP = "compute the joint angles (sfe, saa, hr, er) of a sensor recording and write them as CSV"
ORDER = 20

ANGLE_COLUMNS = ("t", "sfe", "saa", "hr", "er")
JOINT_COLUMNS = tuple(f"{j}_{a}" for j in ("shoulder", "elbow", "wrist") for a in "xyz")


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds; got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds; got {text!r}")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", type=Path, metavar="RECORDING", help="sensor recording (CSV)")
    p.add_argument(
        "-o", "--out", required=True, metavar="OUT.csv", help="output CSV file ('-': stdout)"
    )
    p.add_argument(
        "--joints",
        action="store_true",
        help="also write shoulder, elbow and wrist positions (cm, body frame)",
    )
    p.add_argument(
        "--calibration",
        type=Path,
        metavar="FILE",
        help="calibration file (JSON) to use instead of calibrating from the recording",
    )
    p.add_argument(
        "--save-calibration",
        type=Path,
        metavar="FILE",
        help="write the calibration used (JSON) to FILE",
    )
    p.add_argument(
        "--calibration-s",
        type=_positive_float,
        default=10.0,
        metavar="S",
        help="seconds at the start used for functional calibration (10)",
    )
    p.add_argument(
        "--truth",
        nargs="?",
        const="",
        default=None,
        metavar="TRUTH",
        help="report the error against the true angles (default file: NAME.truth.csv)",
    )
    p.add_argument(
        "--skip-bad",
        action="store_true",
        help="drop malformed lines of the recording (and count them) instead of failing",
    )


def _fmt_rows(cols: list[list[float]], first_repr: bool) -> str:
    """CSV rows: the first column by repr (exact times), the rest to 1e-6."""
    buf = io.StringIO()
    n = len(cols[0])
    for i in range(n):
        head = repr(cols[0][i]) if first_repr else f"{cols[0][i]:.6f}"
        buf.write(head)
        for c in cols[1:]:
            buf.write(f",{c[i]:.6f}")
        buf.write("\n")
    return buf.getvalue()


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from streamprim.errors import ConfigError
    from streamprim.kinematics.calibration import Calibration
    from streamprim.recordings import read_recording
    from streamprim.stages.ik import recording_ik

    calib = Calibration.load(args.calibration) if args.calibration is not None else None
    rec = read_recording(args.recording, skip_bad=args.skip_bad)
    out, used = recording_ik(rec, calib, calibration_s=args.calibration_s)
    cols: list[list[float]] = [out.t.tolist(), *(out.angles[:, j].tolist() for j in range(4))]
    header = list(ANGLE_COLUMNS)
    if args.joints:
        sh, el, wr = out.joints(used)
        for arr in (sh, el, wr):
            cols.extend(np.asarray(arr)[:, j].tolist() for j in range(3))
        header.extend(JOINT_COLUMNS)
    text = ",".join(header) + "\n" + _fmt_rows(cols, first_repr=True)
    if args.out == "-":
        sys.stdout.write(text)
        sys.stdout.flush()
    else:
        try:
            Path(args.out).write_text(text, encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"cannot write {args.out}: {exc.strerror or exc}") from exc
    if args.save_calibration is not None:
        try:
            used.save(args.save_calibration)
        except OSError as exc:
            raise ConfigError(
                f"cannot write calibration file {args.save_calibration}: {exc.strerror or exc}"
            ) from exc
    if args.calibration is not None:
        how = f"calibration file {args.calibration}"
    else:
        res = "" if used.residual_cm is None else f", fit residual {used.residual_cm:.2f} cm RMS"
        how = f"calibrated on the first {used.duration_s:.1f} s ({used.frames} frames{res})"
    skipped = f"; skipped {rec.skipped} bad lines" if args.skip_bad else ""
    where = "stdout" if args.out == "-" else args.out
    print(f"wrote {len(out)} frames to {where} ({how}){skipped}", file=sys.stderr)
    if args.truth is not None:
        _report_truth(args, out, used)
    return 0


def _report_truth(args: argparse.Namespace, out: object, used: object) -> None:
    from streamprim.mocap.truth import compare_to_truth, elbow_in_transmitter, read_truth

    path = Path(args.truth) if args.truth else args.recording.with_suffix(".truth.csv")
    truth = read_truth(path)
    _, elbow, _ = out.joints(used)  # type: ignore[attr-defined]
    res = compare_to_truth(
        out.t,  # type: ignore[attr-defined]
        out.angles,  # type: ignore[attr-defined]
        truth,
        elbow_in_transmitter(elbow, used),
    )

    def f(v: float | None, unit: str) -> str:
        return "n/a" if v is None else f"{v:.2f}{unit}"

    print(
        f"against {path} ({res['frames']} frames): RMS sfe {f(res['sfe'], ' deg')}, "
        f"saa {f(res['saa'], ' deg')}, hr {f(res['hr'], ' deg')} (elbow bent > 20 deg, "
        f"{res['hr_frames']} frames), er {f(res['er'], ' deg')}; elbow position "
        f"{f(res['elbow_cm'], ' cm')}; wrong elbow branch {100 * res['wrong_branch']:.1f} % "
        "of flexed frames",
        file=sys.stderr,
    )
