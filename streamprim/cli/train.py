"""Train a primitive model (eigenmovements and their clusters) from recordings.

Each RECORDING is a CSV recording or a corpus directory (`streamprim corpus --out DIR`);
they go through the online path (IK, causal Butterworth, SEG-2 or SEG-1), the segments are
resampled to 100 points per joint, PCA keeps --components eigenvectors and k-means finds
--clusters primitives. The same recordings and seed give a byte-identical MODEL file.

  streamprim corpus --out corpus/
  streamprim train corpus/ -o mine.npz
  streamprim train corpus/ -o mine.npz --hold-out 0.25     # keep a test split aside
  streamprim evaluate mine.npz --test corpus/ --held-out

The SEG-2 threshold is calibrated as the paper did (as many segments as repetitions) when
every recording's repetition count is known (a corpus), else set automatically; give a
number in (deg/s)^2 with --threshold. See docs/training.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

HELP = "train a primitive model (PCA + k-means) from recordings or a corpus directory"
ORDER = 30


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a number >= 1, got {v}")
    return v


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0 <= v < 1:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1), got {v}")
    return v


def _threshold(text: str) -> str | float:
    if text in ("calibrate", "auto"):
        return text
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected 'calibrate', 'auto' or a number in (deg/s)^2, got {text!r}"
        ) from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a threshold > 0, got {v}")
    return v


def add_jobs_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--jobs",
        type=int,
        default=-1,
        metavar="N",
        help="parallel workers for the per-recording work (-1: all cores, 1: none)",
    )


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "recordings", nargs="+", metavar="RECORDING", help="CSV recordings or corpus directories"
    )
    p.add_argument("-o", "--output", type=Path, required=True, metavar="MODEL", help="model file")
    p.add_argument("--segmenter", choices=("seg1", "seg2"), default="seg2", help="(seg2)")
    p.add_argument(
        "--components", type=_positive, default=30, metavar="F", help="eigenvectors kept (30)"
    )
    p.add_argument("--clusters", type=_positive, default=100, metavar="K", help="k-means k (100)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (0)")
    p.add_argument(
        "--threshold",
        type=_threshold,
        default=None,
        metavar="T",
        help="SEG-2 threshold: a number in (deg/s)^2, 'calibrate' or 'auto' "
        "(default: calibrate when repetition counts are known, else auto)",
    )
    p.add_argument(
        "--position-correction",
        choices=("none", "midpoint", "endpoints"),
        default="none",
        help="model the stroke's shape apart from where it happens (none: the paper)",
    )
    p.add_argument(
        "--hold-out",
        type=_fraction,
        default=0.0,
        metavar="FRACTION",
        help="leave this fraction of the recordings out (seeded, by recording) for "
        "`streamprim evaluate --held-out` (0)",
    )
    p.add_argument(
        "--known-threshold",
        type=float,
        default=None,
        metavar="DEG",
        help="a fixed known/unknown distance threshold in degrees (default: calibrated, "
        "see docs/training.md)",
    )
    p.add_argument("--description", default=None, help="free text stored in the model")
    add_jobs_argument(p)
    p.add_argument("--skip-bad", action="store_true", help="skip malformed lines of CSV recordings")
    p.add_argument(
        "--strict",
        action="store_true",
        help="stop at a recording the IK fails on (default: leave it out, with a warning)",
    )


def run(args: argparse.Namespace) -> int:
    import logging

    from streamprim.primitives.training import describe_inputs, load_inputs, split_inputs, train

    log = logging.getLogger("streamprim.train")
    t0 = time.perf_counter()
    from streamprim.cli._inputs import numeric_guard, require_inputs_frames

    inputs = load_inputs(args.recordings, skip_bad=args.skip_bad)
    require_inputs_frames(inputs)
    held: list[object] = []
    if args.hold_out > 0:
        inputs, held = split_inputs(inputs, args.hold_out, args.seed)  # type: ignore[assignment]
    with numeric_guard("training"):
        res = _train(args, inputs, train, describe_inputs, log)
    m = res.model
    left = m.training_set.get("left_out", [])
    path = m.save(args.output)
    _report(args, res, m, left, path, inputs, held, t0)
    return 0


def _train(
    args: argparse.Namespace, inputs: Any, train: Any, describe_inputs: Any, log: Any
) -> Any:
    return train(
        inputs,
        components=args.components,
        clusters=args.clusters,
        segmenter=args.segmenter,
        threshold=args.threshold,
        position_correction=args.position_correction,
        seed=args.seed,
        known_threshold=args.known_threshold,
        description=args.description
        if args.description is not None
        else f"trained on {describe_inputs(inputs)}",
        n_jobs=args.jobs,
        progress=sys.stderr.isatty(),
        strict=args.strict,
        on_step=lambda s: log.info("%s", s),
    )


def _report(
    args: argparse.Namespace,
    res: Any,
    m: Any,
    left: Any,
    path: Any,
    inputs: Any,
    held: Any,
    t0: float,
) -> None:
    elapsed = time.perf_counter() - t0
    s = m.settings
    thr = s.segmenter_params.get("threshold")
    tm = m.training_metrics
    print(f"wrote {path}: model {m.model_id}")
    print(
        f"  {len(res.segments)} segments from {len(inputs)} recordings"
        + (f" ({len(held)} held out)" if held else "")
        + (f" ({len(left)} left out: IK failed)" if left else "")
        + f"; {s.segmenter}"
        + (f" threshold {thr:.4g} (deg/s)^2 ({s.threshold_rule})" if thr else "")
    )
    print(
        f"  f = {m.n_components_}, k = {m.n_clusters_}, position correction "
        f"{m.position_correction}; known threshold {m.known_threshold:.4g} deg "
        f"({m.known_rule_.get('rule')}"
        + (f", AUC {m.known_rule_['auc']:.3f}" if "auc" in m.known_rule_ else "")
        + ")"
    )
    if tm:
        theta = ((tm["mse_p"] + tm["mse_c"]) / m.dim) ** 0.5
        print(
            f"  training set: MSE_p {tm['mse_p']:.4g}, MSE_c {tm['mse_c']:.4g} deg^2, "
            f"theta {theta:.2f} deg; median RMS error {tm['median_rms_deg']:.2f} deg"
        )
    print(f"  in {elapsed:.1f} s")
