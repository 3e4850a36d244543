"""Execute a recording's classified segments on the simulated humanoid (MuJoCo), offline.

The recording goes through the online path (IK, causal filter, the model's segmenter, the
classifier), each segment is rebuilt from its primitive coefficients (or its nearest
centroid with --source centroid), stretched to its duration and splined to the 2 ms
simulation step, and the sequence is tracked by the arm's PD servos (the paper's eq. 13),
holding the last pose between segments. Printed: the tracking error (simulated vs desired
angles) and the reconstruction error (desired vs the recorded angles the classifier saw),
RMS per joint and overall, in degrees.

    streamprim simulate corpus/s01-m07.csv
    streamprim simulate corpus/s01-m07.csv --render arm.mp4      # or arm.gif, or frames/
    streamprim simulate corpus/s01-m07.csv --json

Rendering is headless (MUJOCO_GL=egl by default without a display; needs libEGL and
Mesa's drivers, or MUJOCO_GL=osmesa with libosmesa6). See docs/simulation.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

HELP = "execute a recording's classified segments on the simulated humanoid (MuJoCo)"
ORDER = 70


def add_servo_arguments(p: argparse.ArgumentParser) -> None:
    """Flags shared with ``streamprim mirror``: servo, reconstruction, rendering."""
    p.add_argument(
        "--source",
        choices=("coefficients", "centroid"),
        default="coefficients",
        help="rebuild each segment from its own coefficients (default) or its nearest centroid",
    )
    p.add_argument(
        "--no-gravity-compensation",
        dest="gravity_compensation",
        action="store_false",
        help="servos alone, as the paper (default: gravity compensated)",
    )
    p.add_argument(
        "--gain",
        action="append",
        default=[],
        metavar="JOINT=KP:KD",
        help="servo gains of one joint, N·m/rad and N·m·s/rad (e.g. sfe=2000:60); repeatable",
    )
    p.add_argument(
        "--blend",
        type=float,
        default=0.0,
        metavar="S",
        help="smooth the step between a held pose and the next segment's start over S seconds "
        "(default 0: the reconstructions exactly)",
    )
    p.add_argument(
        "--render",
        type=Path,
        default=None,
        metavar="FILE",
        help="write a video: FILE.mp4, FILE.gif, or a folder of PNG frames",
    )
    p.add_argument("--fps", type=float, default=30.0, help="video frame rate (default 30)")
    p.add_argument(
        "--size",
        default="640x480",
        metavar="WxH",
        help="video size in pixels (default 640x480, at most 1280x960)",
    )
    p.add_argument("--camera", default="right_arm", help="MJCF camera (default right_arm)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", type=Path, metavar="RECORDING", help="CSV recording or raw capture")
    p.add_argument(
        "--model",
        default=None,
        metavar="MODEL",
        help="primitive model file (default: the shipped default model)",
    )
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    add_servo_arguments(p)


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> ``(480, 640)`` (height, width)."""
    from streamprim.errors import ConfigError

    w, sep, h = text.lower().partition("x")
    try:
        width, height = int(w), int(h)
    except ValueError:
        width = height = 0
    if not sep or not (16 <= width <= 1280 and 16 <= height <= 960):
        raise ConfigError(f"--size {text!r}: expected WxH within 16x16 .. 1280x960, e.g. 640x480")
    return height, width


def servo_from_args(args: argparse.Namespace) -> Any:
    from streamprim.errors import ConfigError
    from streamprim.sim.servo import ServoConfig, parse_gains

    if not args.blend >= 0:
        raise ConfigError(f"--blend: expected seconds >= 0, got {args.blend}")
    if not args.fps > 0:
        raise ConfigError(f"--fps: expected > 0, got {args.fps}")
    return ServoConfig(gravity_compensation=args.gravity_compensation).with_gains(
        **parse_gains(args.gain)
    )


def load_model(spec: str | None) -> Any:
    from streamprim.cli._inputs import load_checked_model
    from streamprim.errors import ConfigError
    from streamprim.resources import model_path

    path = model_path() if spec in (None, "", "default") else Path(str(spec))
    if not path.is_file():
        raise ConfigError(f"--model {spec!r}: no such file {path}")
    return load_checked_model(path)


def read_any(path: Path) -> Any:
    """A CSV recording (``.csv``), or a raw capture decoded as ``streamprim replay`` does."""
    from streamprim.errors import RecordingError
    from streamprim.recordings import read_recording

    if not path.is_file():
        raise RecordingError("no such file", path=path)
    if path.suffix.lower() == ".csv":
        return read_recording(path)
    from streamprim.captures import read_capture

    rec, _, _ = read_capture(path)
    return rec


def _fmt_row(label: str, err: dict[str, Any]) -> str:
    from streamprim import JOINTS

    per = "  ".join(f"{j} {err['rms_deg'][j]:5.2f}" for j in JOINTS)
    worst = max(err["max_abs_deg"].values())
    return f"  {label:<44} {per}   overall {err['rms_overall_deg']:5.2f}  (max {worst:.2f})"


def print_report(d: dict[str, Any], recording: Path, out: Any = None) -> None:
    # sys.stdout is looked up at call time: a default bound at import would keep a stale stream
    out = sys.stdout if out is None else out
    s = d["settings"]
    gc = "on" if s["gravity_compensation"] else "off"
    print(f"recording {recording}: {d['segments']} segments, model {s['model']}", file=out)
    print(
        f"executed {d['simulated_s']:.2f} s at {1000 * s['timestep_s']:.0f} ms steps, rebuilt "
        f"from the {s['source']}, gravity compensation {gc}, blend {s['blend_s']:g} s",
        file=out,
    )
    print("errors, RMS in degrees:", file=out)
    print(_fmt_row("tracking (simulated vs desired)", d["tracking"]), file=out)
    print(_fmt_row("  inside segments", d["tracking_in_segments"]), file=out)
    if d["reconstruction"] is not None:
        print(_fmt_row("reconstruction (desired vs recorded)", d["reconstruction"]), file=out)
        print(_fmt_row("simulated vs recorded", d["execution_vs_recorded"]), file=out)
    print("segments:", file=out)
    for row in d["per_segment"]:
        rec = row.get("reconstruction_rms_deg")
        print(
            f"  seq {row['seq']:>3}  {row['t_start']:7.2f}-{row['t_end']:7.2f} s  "
            f"cluster {row['cluster']:>3} {'known  ' if row['known'] else 'unknown'}  "
            f"tracking {row['tracking_rms_deg']:5.2f}"
            + ("" if rec is None else f"  reconstruction {rec:5.2f}"),
            file=out,
        )


def run(args: argparse.Namespace) -> int:
    from streamprim.sim.render import ensure_headless_gl

    ensure_headless_gl()  # before MuJoCo is imported
    size = parse_size(args.size)
    servo = servo_from_args(args)
    if args.render is not None:
        from streamprim.cli._inputs import require_render_modules

        require_render_modules(args.render)  # a bad suffix or a missing extra: before the work
    from streamprim.cli._inputs import numeric_guard, require_frames

    rec = require_frames(read_any(args.recording), args.recording)
    model = load_model(args.model)

    from streamprim.sim.execute import simulate_recording

    with numeric_guard(str(args.recording)):
        report = simulate_recording(rec, model, servo=servo, source=args.source, blend_s=args.blend)
    d = report.to_dict()
    d["recording"] = str(args.recording)
    if args.render is not None:
        from streamprim.sim.render import render_qpos
        from streamprim.sim.simulator import ArmSimulator

        ex = report.execution
        humanoid = ArmSimulator(servo=servo).humanoid
        frames = render_qpos(
            humanoid, ex.t, ex.qpos, args.render, fps=args.fps, camera=args.camera, size=size
        )
        d["render"] = {"path": str(args.render), "frames": frames, "fps": args.fps}
    if args.json:
        print(json.dumps(d, allow_nan=False))
    else:
        print_report(d, args.recording)
        if "render" in d:
            print(f"wrote {d['render']['frames']} frames to {args.render}")
    return 0
