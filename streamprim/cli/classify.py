"""Classify the movement segments of a recording against a primitive model.

Runs the online path (IK, causal Butterworth, the model's segmenter, classification) on a
CSV recording and prints one line per segment: its time, duration, nearest primitive
(cluster), distance to it, known/unknown, and the RMS error of the primitive's
reconstruction against the segment. With --json, one segment message per line: exactly
what the live service publishes on streamprim/<tracker>/segment (published_at is null).

  streamprim classify corpus/s01-m07.csv
  streamprim classify session.csv --model mine.npz --json

Without --model, the shipped default model (trained on the synthetic corpus).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from streamprim.messages import SegmentMessage

HELP = "classify a recording's segments against a model (one line or JSON line each)"
ORDER = 32

HEADER = (
    f"{'seq':>4} {'t_start_s':>10} {'dur_s':>6} {'cluster':>7} {'distance':>9} "
    f"{'known':<7} {'rms_deg':>7}"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", type=Path, metavar="RECORDING", help="CSV recording")
    p.add_argument(
        "--model", type=Path, default=None, metavar="MODEL", help="model file (default: shipped)"
    )
    p.add_argument("--json", action="store_true", help="JSON lines (segment messages)")
    p.add_argument("--tracker", default="local", help="tracker id in the messages (local)")
    p.add_argument(
        "--skip-bad",
        action="store_true",
        help="skip malformed lines of the recording (counted on stderr) instead of stopping",
    )


def format_line(msg: SegmentMessage) -> str:
    """One human-readable line for a segment message."""
    known = "known" if msg.known else "UNKNOWN"
    return (
        f"{msg.seq:>4} {msg.t_start:>10.3f} {msg.duration_s:>6.2f} {msg.cluster:>7} "
        f"{msg.distance:>9.2f} {known:<7} {msg.reconstruction_rms_deg:>7.2f}"
    )


def run(args: argparse.Namespace) -> int:
    import logging
    import sys

    from streamprim.cli._inputs import load_checked_model, numeric_guard, require_frames
    from streamprim.messages import validate_tracker_id
    from streamprim.primitives.classify import classify_recording
    from streamprim.recordings import read_recording
    from streamprim.resources import model_path

    log = logging.getLogger("streamprim.classify")
    tracker = validate_tracker_id(args.tracker)
    model = load_checked_model(args.model if args.model is not None else model_path())
    rec = read_recording(args.recording, skip_bad=args.skip_bad)
    if rec.skipped:
        log.warning("%s: skipped %d malformed lines", args.recording, rec.skipped)
    require_frames(rec, args.recording)
    with numeric_guard(str(args.recording)):
        msgs = classify_recording(rec, model, tracker=tracker, source=str(args.recording))
    out = sys.stdout
    if args.json:
        for m in msgs:
            out.write(m.to_json() + "\n")
        return 0
    print(f"# {args.recording}: {len(msgs)} segments, model {model.model_id}")
    print(HEADER)
    for m in msgs:
        print(format_line(m))
    return 0
