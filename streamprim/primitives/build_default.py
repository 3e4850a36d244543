"""Rebuild the shipped default model, byte for byte, and its model card.

    python -m streamprim.primitives.build_default            # writes models/default.npz + .md

It does exactly what these commands do (the model file is the same, byte for byte):

    streamprim corpus --out CORPUS                            # 11 subjects x 20 stimuli, seed 0
    streamprim train CORPUS -o models/default.npz --hold-out 0.25 --seed 0

i.e. the synthetic corpus with its default arguments, written to a temporary directory and
read back (the model sees exactly what a corpus on disk gives), split 75/25 by recording
with seed 0, and trained with the defaults of ``streamprim train`` (SEG-2 with the
threshold calibrated on the repetition counts, f = 30, k = 100, no position correction).
The model card (``default.md``) is then written from an evaluation on the 25 % held out
(``streamprim evaluate models/default.npz --test CORPUS --held-out`` prints the same
figures), with the training time measured on the machine that ran it.

Options: ``--out DIR`` (default: the ``models/`` directory of the source tree),
``--corpus DIR`` (use an existing default corpus instead of generating one), ``--no-card``,
``--jobs N``.

To the byte on any x86-64 machine: OpenBLAS picks its kernels by CPU (AVX2, AVX-512, ...)
and splits work by thread count, and either changes the last bits of the PCA and k-means,
hence the model file; numpy's own AVX-512 versions of exp, log, arccos, arctan2, power and
the like differ from the C library's (which its AVX2 and baseline versions are) by a few
units in the last place, which the simulated corpus carries into every number after it.
So the build runs with OpenBLAS's Haswell (AVX2) kernels, one BLAS and OpenMP thread, and
numpy's AVX-512 paths left out (:data:`PINNED_ENV`; ``main`` re-executes itself with it):
the same model, bit for bit, for any ``--jobs`` and on any x86-64 CPU with AVX2. Elsewhere
(ARM) the model is equivalent, not byte-identical.
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from streamprim.primitives.model import PrimitiveModel
from streamprim.primitives.modelfile import FORMAT_VERSION

SEED = 0
HOLD_OUT = 0.25
PINNED_ENV = {
    "OPENBLAS_CORETYPE": "Haswell",
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",  # numpy 2.4's names
}
"""The numeric environment the default model is built in (see above): set before numpy
loads, so a running process cannot switch to it; ``main`` re-executes itself."""
MODELS_DIR = Path(__file__).resolve().parents[2] / "models"

log = logging.getLogger(__name__)


def build(
    out_dir: str | Path = MODELS_DIR,
    *,
    corpus_dir: str | Path | None = None,
    card: bool = True,
    n_jobs: int = -1,
    progress: bool = False,
) -> tuple[Path, PrimitiveModel, dict[str, Any] | None]:
    """Train the default model into ``out_dir/default.npz`` (and its card ``default.md``).

    Returns the model path, the model and the evaluation result (None without ``card``).
    """
    from streamprim.corpus import generate
    from streamprim.primitives.training import describe_inputs, load_inputs, split_inputs, train

    out = Path(out_dir)
    with tempfile.TemporaryDirectory(prefix="streamprim-corpus-") as tmp:
        t0 = time.perf_counter()
        cdir = Path(corpus_dir) if corpus_dir is not None else Path(tmp) / "corpus"
        if corpus_dir is None:
            generate(cdir, seed=SEED)
        t_corpus = time.perf_counter() - t0
        t0 = time.perf_counter()
        inputs = load_inputs([cdir])
        tr, te = split_inputs(inputs, HOLD_OUT, SEED)
        res = train(
            tr,
            seed=SEED,
            description=f"trained on {describe_inputs(tr)}",
            n_jobs=n_jobs,
            progress=progress,
        )
        t_train = time.perf_counter() - t0
        path = res.model.save(out / "default.npz")
        if not card:
            return path, res.model, None
        from streamprim.primitives.evaluation import run_evaluation

        t0 = time.perf_counter()
        run = run_evaluation(res.model, te, tr, n_jobs=n_jobs, progress=progress)
        t_eval = time.perf_counter() - t0
    timing = {"corpus_s": t_corpus, "train_s": t_train, "evaluate_s": t_eval}
    (out / "default.md").write_text(model_card(res.model, run.result, timing))
    return path, res.model, run.result


def _n_test(result: dict[str, Any]) -> int:
    te = result["test"]
    return int(te.get("input_recordings", te["recordings"]))


def _row(vals: list[str]) -> str:
    return "| " + " | ".join(vals) + " |"


def _g(v: float | None, fmt: str = ".3g") -> str:
    return "-" if v is None else format(v, fmt)


def model_card(model: PrimitiveModel, result: dict[str, Any], timing: dict[str, float]) -> str:
    """The model card (Markdown) from an evaluation result."""
    m = result["model"]
    tables = result["tables"]
    te, tr = result["test"], result.get("train", {})
    thr = m["segmenter_params"].get("threshold")
    left = model.training_set.get("left_out", [])
    lines = [
        "# The default primitive model",
        "",
        f"Model id **{m['id']}**, file `models/default.npz` (format version {FORMAT_VERSION}: "
        "arrays and JSON "
        "metadata in an `.npz`, no pickle; see docs/training.md). `streamprim classify`, "
        "`streamprim run` and `streamprim replay` use it when no model is given.",
        "",
        "**A demonstration model.** It was learned from synthetic movement, not from real "
        "people, so that the demo and the tests run anywhere: real arm movement (the "
        "shared motion capture imported with `streamprim import`) mostly comes out "
        "`UNKNOWN` with it, and a real wave of several strokes as one segment. For real "
        "use, train a model on recordings of your own subjects (`streamprim train`, "
        "docs/training.md); benchmarks/README.md (`peers_real`) has what models trained on "
        "real movement reach.",
        "",
        "## How it was made",
        "",
        "From the synthetic imitation corpus (`streamprim corpus` with its defaults: 11 "
        "subjects x 20 stimuli, seed 0; docs/corpus.md), split 75/25 by recording with seed 0, "
        "trained on the 75 % through the online path (IK, causal Butterworth order 10 / 0.25 "
        "of Nyquist, SEG-2), 100 points per joint, PCA f = 30, k-means k = 100 (k-means++, "
        "seed 0). Rebuild it byte for byte with",
        "",
        "```sh",
        "python -m streamprim.primitives.build_default",
        "```",
        "",
        "which is the same as `streamprim corpus --out CORPUS && streamprim train CORPUS "
        "-o models/default.npz --hold-out 0.25 --seed 0` (the same bytes with the library "
        "versions of `constraints.txt`, which the file's metadata lists; the model id does "
        "not depend on them, only on the numbers they compute).",
        "",
        f"- training set: {model.training_set.get('description', '')}, "
        f"{m['training_segments']} segments"
        + (
            f"; {len(left)} recording(s) left out because the IK could not calibrate on "
            f"them: {', '.join(x['name'] for x in left)}"
            if left
            else ""
        ),
        f"- stream rate {m['fs_hz']:g} Hz; SEG-2 threshold {_g(thr, '.4g')} (deg/s)^2 "
        f"({m['threshold_rule']}: each training recording yields about as many segments as it "
        "has repetitions), min duration "
        f"{m['segmenter_params'].get('min_duration_s')} s, max duration "
        f"{m['segmenter_params'].get('max_duration_s')} s, min amplitude "
        f"{m['segmenter_params'].get('min_amplitude_deg')} deg",
        f"- known/unknown threshold {m['known_threshold']:.4g} deg (distance to the nearest "
        f"centroid), rule `{m['known_rule'].get('rule')}`"
        + (
            f" (calibration ROC AUC {m['known_rule']['auc']:.3f}, stimuli "
            f"{m['known_rule'].get('unknown_stimuli')} held out as unknown)"
            if "auc" in m["known_rule"]
            else ""
        ),
        f"- time on {platform.machine()} ({platform.python_implementation()} "
        f"{platform.python_version()}), measured when this card was written: corpus "
        f"{timing['corpus_s']:.1f} s, training {timing['train_s']:.1f} s (reading the corpus, "
        f"IK and filter, segmentation, PCA, k-means, threshold calibration, the tables), "
        f"evaluation {timing['evaluate_s']:.1f} s",
        "",
        "## Evaluation (the paper's section 7)",
        "",
        f"Test set: {te['segments']} segments from {te['recordings']} of the "
        f"{_n_test(result)} held-out recordings; "
        f"train: {tr.get('segments')} segments from {tr.get('recordings')} of the "
        f"{model.training_set.get('recordings')} training recordings.",
        "",
        _row(["", "train", "test", "paper train", "paper test"]),
        _row(["---"] * 5),
        _row(
            [
                "median RMS error, nearest centroid (deg)",
                _g(tr.get("median_rms_deg"), ".2f"),
                _g(te["median_rms_deg"], ".2f"),
                "19.4",
                "22.27",
            ]
        ),
        _row(
            [
                "median RMS error, projection (deg)",
                _g(tr.get("projection_median_rms_deg"), ".2f"),
                _g(te["projection_median_rms_deg"], ".2f"),
                "",
                "",
            ]
        ),
        _row(
            [
                "segments known (distance <= threshold)",
                _g(100 * tr.get("known_fraction", float("nan")), ".1f") + " %",
                _g(100 * te["known_fraction"], ".1f") + " %",
                "",
                "",
            ]
        ),
        "",
        "Table 1. MSE of projection (sum of the dropped eigenvalues, deg^2), training set",
        "",
        _row(["f", "SEG-1", "SEG-2"]),
        _row(["---"] * 3),
    ]
    t1 = {
        s: {r["f"]: r["mse_p"] for r in (tables.get(s) or {}).get("table1") or []}
        for s in ("seg1", "seg2")
    }
    for f in (10, 20, 30, 40):
        lines.append(_row([str(f), _g(t1["seg1"].get(f)), _g(t1["seg2"].get(f))]))
    lines += [
        "",
        "Table 2. MSE of clustering (deg^2, f = 30), training set",
        "",
        _row(["k", "SEG-1", "SEG-2"]),
        _row(["---"] * 3),
    ]
    t2 = {
        s: {r["k"]: r["mse_c"] for r in (tables.get(s) or {}).get("table2") or []}
        for s in ("seg1", "seg2")
    }
    t3 = {
        s: {r["k"]: r for r in (tables.get(s) or {}).get("table3") or []} for s in ("seg1", "seg2")
    }
    for k in (10, 20, 30, 100, 170):
        lines.append(_row([str(k), _g(t2["seg1"].get(k)), _g(t2["seg2"].get(k))]))
    lines += [
        "",
        "Table 3. Total error E = MSE_p + MSE_c (deg^2) and theta = sqrt(E / 400) (deg), f = 30",
        "",
        _row(["k", "E SEG-1", "theta SEG-1", "E SEG-2", "theta SEG-2"]),
        _row(["---"] * 5),
    ]
    for k in (10, 20, 30, 100, 170):
        a, b = t3["seg1"].get(k, {}), t3["seg2"].get(k, {})
        lines.append(
            _row(
                [
                    str(k),
                    _g(a.get("total")),
                    _g(a.get("theta_deg"), ".2f"),
                    _g(b.get("total")),
                    _g(b.get("theta_deg"), ".2f"),
                ]
            )
        )
    n1 = (tables.get("seg1") or {}).get("segments")
    n2 = (tables.get("seg2") or {}).get("segments")
    lines += [
        "",
        f"SEG-1 cut {n1} segments and SEG-2 {n2} from the training recordings. A dash: k "
        "exceeds the number of segments.",
        "",
        "## Beyond the paper",
        "",
    ]
    ca_te = te.get("cluster_agreement") or {}
    ca_tr = tr.get("cluster_agreement") or {}
    lines.append(
        f"- clusters vs the imitated stimulus: ARI {_g(ca_te.get('ari'), '.3f')} (test), "
        f"{_g(ca_tr.get('ari'), '.3f')} (train); NMI {_g(ca_te.get('nmi'), '.3f')} (test), "
        f"{_g(ca_tr.get('nmi'), '.3f')} (train). With k = 100 clusters for 20 stimuli a "
        "stimulus spans several clusters, which ARI penalises and NMI much less."
    )
    beyond = result.get("beyond") or {}
    ur = beyond.get("unknown_rejection") or {}
    if ur.get("available"):
        lines.append(
            f"- unknown movements: a model trained without stimuli {ur['unknown_stimuli']} "
            f"(k = {ur['clusters']}) tells their {ur['unknown_segments']} segments from the "
            f"{ur['known_segments']} test segments of the stimuli it knows with ROC AUC "
            f"**{ur['auc']:.3f}**; its own threshold rule ({ur['threshold']:.4g} deg) rejects "
            f"{100 * ur['tpr']:.0f} % of the unknown and {100 * ur['fpr']:.0f} % of the known "
            f"segments (best possible, Youden: {100 * ur['best_tpr']:.0f} % / "
            f"{100 * ur['best_fpr']:.0f} %)."
        )
    pc = beyond.get("position_correction") or {}
    if pc.get("rows"):
        modes = list(dict.fromkeys(r["mode"] for r in pc["rows"]))
        lines += [
            "- position correction (the paper's figure 10): the model sees the stroke's shape, "
            "its position is restored from the segment's start and end poses (`midpoint`: "
            "their mean; `endpoints`: the straight line between them). Test median RMS error "
            "of the nearest-centroid reconstruction (deg):",
            "",
            _row(["k", *modes]),
            _row(["---"] * (len(modes) + 1)),
        ]
        for k in sorted({r["k"] for r in pc["rows"]}):
            row = {r["mode"]: r for r in pc["rows"] if r["k"] == k}
            lines.append(
                _row(
                    [str(k)] + [_g(row.get(x, {}).get("test_median_rms_deg"), ".2f") for x in modes]
                )
            )
        lines.append("")
    sq = beyond.get("segmentation")
    if sq:
        a, d = sq["as_detected"], sq["delay_corrected"]
        lines.append(
            f"- segmentation against the true repetitions (tolerance {sq['tolerance_s']} s, "
            f"test recordings): precision {a['precision']:.2f}, recall {a['recall']:.2f}, F1 "
            f"{a['f1']:.2f} as the live path sees it; after subtracting the causal filter's "
            f"delay ({sq['offset_s']:.3f} s): F1 {d['f1']:.2f}."
        )
    lines += [
        "",
        "All figures: `streamprim evaluate models/default.npz --test CORPUS --held-out "
        "--report DIR` (the paper's figures 5-9 and 11, the ROC curve and the position "
        "correction plot).",
        "",
    ]
    return "\n".join(lines)


def pinned() -> bool:
    """Whether this process runs in :data:`PINNED_ENV`."""
    return all(os.environ.get(k) == v for k, v in PINNED_ENV.items())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m streamprim.primitives.build_default",
        description="Rebuild models/default.npz byte for byte, and its model card.",
    )
    p.add_argument("--out", type=Path, default=MODELS_DIR, help=f"directory ({MODELS_DIR})")
    p.add_argument("--corpus", type=Path, default=None, help="an existing default corpus")
    p.add_argument("--no-card", action="store_true", help="only the model file")
    p.add_argument("--jobs", type=int, default=-1, help="parallel workers (-1: all cores)")
    args = p.parse_args(argv)
    if platform.machine().lower() in ("x86_64", "amd64") and not pinned():
        env = {**os.environ, **PINNED_ENV}
        argv_ = sys.argv[1:] if argv is None else argv
        cmd = [sys.executable, "-m", "streamprim.primitives.build_default", *argv_]
        return subprocess.run(cmd, env=env, check=False).returncode
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    path, model, _ = build(
        args.out,
        corpus_dir=args.corpus,
        card=not args.no_card,
        n_jobs=args.jobs,
        progress=sys.stderr.isatty(),
    )
    print(f"wrote {path} (model {model.model_id})")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
