"""Evaluate a primitive model as the paper's section 7 does, and beyond.

The --test recordings (and --train recordings, when given) go through the online path with
the model's settings. Printed: the median RMS angular error of each segment's
reconstruction from its nearest centroid (the paper's figure 11) and from its projection,
the paper's three tables (projection error by f, clustering error by k, total error and
theta; for SEG-1 and SEG-2 when --train is given, else the model's stored training
figures), and beyond the paper: clusters against the imitated stimulus (ARI, NMI),
unknown-movement rejection (ROC AUC), position correction with and without, and the
segmentation against the true strokes.

  streamprim evaluate mine.npz --test corpus/ --held-out
  streamprim evaluate mine.npz --test a.csv b.csv --train c.csv d.csv --json
  streamprim evaluate models/default.npz --test corpus/ --held-out --report report/

--held-out: of the --test recordings, evaluate on those the model was not trained on, and
use those it was trained on as --train (for a model made with `streamprim train
--hold-out`). --report DIR writes PNG figures like the paper's and an index.html.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

HELP = "evaluate a model: the paper's tables, train/test medians, ROC, figures"
ORDER = 31


def add_arguments(p: argparse.ArgumentParser) -> None:
    from streamprim.cli.train import add_jobs_argument

    p.add_argument("model", type=Path, metavar="MODEL", help="model file (.npz)")
    p.add_argument(
        "--test",
        nargs="+",
        required=True,
        metavar="RECORDING",
        help="test recordings (CSV files or corpus directories)",
    )
    p.add_argument(
        "--train",
        nargs="+",
        default=None,
        metavar="RECORDING",
        help="the training recordings (for the tables of both segmenters, train medians, "
        "unknown-movement rejection and position correction)",
    )
    p.add_argument(
        "--held-out",
        action="store_true",
        help="split --test into what the model was not trained on (test) and what it was (train)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--report", type=Path, metavar="DIR", help="write figures and index.html")
    p.add_argument(
        "--no-extras",
        action="store_true",
        help="skip unknown-movement rejection and position correction (faster)",
    )
    add_jobs_argument(p)
    p.add_argument("--skip-bad", action="store_true", help="skip malformed lines of CSV recordings")


def run(args: argparse.Namespace) -> int:
    from streamprim.cli._inputs import load_checked_model, numeric_guard, require_inputs_frames
    from streamprim.errors import ConfigError
    from streamprim.primitives.evaluation import run_evaluation
    from streamprim.primitives.report import format_text, write_report
    from streamprim.primitives.training import load_inputs

    log = logging.getLogger("streamprim.evaluate")
    model = load_checked_model(args.model)
    test = load_inputs(args.test, skip_bad=args.skip_bad)
    require_inputs_frames(test)
    train = load_inputs(args.train, skip_bad=args.skip_bad) if args.train else None
    if train is not None:
        require_inputs_frames(train)
    trained_on = set(model.training_set.get("names", []))
    if args.held_out:
        if not trained_on:
            raise ConfigError(f"--held-out: {args.model} does not list its training recordings")
        if train is None:
            train = [i for i in test if i.name in trained_on]
        test = [i for i in test if i.name not in trained_on]
        if not test:
            raise ConfigError(
                "--held-out: every --test recording was used to train the model: nothing left "
                "to test on (train with --hold-out, or give other recordings)"
            )
    overlap = [i.name for i in test if i.name in trained_on]
    if overlap:
        log.warning(
            "%d of the %d test recordings were used to train the model (e.g. %s): these "
            "figures are not test figures",
            len(overlap),
            len(test),
            overlap[0],
        )
    with numeric_guard("evaluation"):
        run_ = run_evaluation(
            model,
            test,
            train,
            extras=not args.no_extras,
            n_jobs=args.jobs,
            progress=sys.stderr.isatty(),
            on_step=lambda s: log.info("%s", s),
        )
    if args.report is not None:
        index = write_report(run_, args.report)
        log.info("report written to %s", index)
    if args.json:
        print(json.dumps(run_.result, allow_nan=False, separators=(",", ":")))
    else:
        sys.stdout.write(format_text(run_.result))
        if args.report is not None:
            print(f"\nreport: {args.report / 'index.html'}")
    return 0
