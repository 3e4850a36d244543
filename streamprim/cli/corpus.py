"""Write the synthetic imitation corpus: subjects imitating stimulus movements, as a FASTRAK
with four receivers on the right arm would have recorded them, with ground truth.

  streamprim corpus --out corpus/
  streamprim corpus --out small/ --subjects 2 --stimuli 5 --seed 3

Every recording is SUBJECT-STIMULUS.csv (the recording CSV contract, docs/recordings.md),
beside it SUBJECT-STIMULUS.truth.csv (true joint angles and shoulder centre at each frame)
and SUBJECT-STIMULUS.json (repetitions, their true boundaries, strokes, anthropometry);
corpus.json lists them all. The same seed gives the same corpus, byte for byte. OUT must
be new, empty, or hold an earlier corpus (which is replaced). See docs/corpus.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

HELP = "write the synthetic imitation corpus (recordings + ground truth) to a directory"
ORDER = 10


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number; got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a number >= 1; got {v}")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--subjects", type=_positive, default=11, metavar="N", help="number of subjects (11)"
    )
    p.add_argument(
        "--stimuli",
        type=_positive,
        default=20,
        metavar="N",
        help="number of stimuli, 1..20 (20): the first N of the catalogue",
    )
    p.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (0)")


def run(args: argparse.Namespace) -> int:
    from streamprim import corpus

    t0 = time.perf_counter()
    items = corpus.generate(args.out, subjects=args.subjects, stimuli=args.stimuli, seed=args.seed)
    elapsed = time.perf_counter() - t0
    s = corpus.summary(items)
    print(
        f"wrote {int(s['recordings'])} recordings to {args.out} "
        f"({args.subjects} subjects x {args.stimuli} stimuli, seed {args.seed}): "
        f"{s['duration_s'] / 60:.1f} min, {int(s['frames'])} frames, "
        f"{int(s['repetitions'])} repetitions, {int(s['strokes'])} strokes, "
        f"in {elapsed:.1f} s"
    )
    return 0
