"""Evaluation output: the plain-text summary and the figure report.

:func:`format_text` renders an evaluation (``EvaluationRun.result``) as the paper's three
tables and the medians, for a terminal. :func:`write_report` writes PNG figures like the
paper's (figure 5: z over time with the threshold; 6: the eigenvalue spectrum; 7: the first
four eigenvectors; 8: a segment and its reconstructions; 9: a whole movement and its
reconstruction; 11: the histograms of the per-segment RMS errors, train and test) plus the
ROC curve of unknown-movement rejection and the position-correction comparison, and an
``index.html`` that shows them with the figures. matplotlib (Agg) is imported only here.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from streamprim import JOINTS

if TYPE_CHECKING:
    from streamprim.primitives.evaluation import EvaluationRun

PAPER_MEDIANS = {"train": 19.4, "test": 22.27}
"""The paper's median RMS reconstruction errors (degrees), section 7."""


def _num(v: float | None, fmt: str = ".3g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, fmt)


def _table_rows(tables: dict[str, Any], key: str, col: str) -> dict[int, dict[str, Any]]:
    rows: dict[int, dict[str, Any]] = {}
    for seg in ("seg1", "seg2"):
        t = tables.get(seg)
        if not t or not t.get(key):
            continue
        for r in t[key]:
            rows.setdefault(r[col], {})[seg] = r
    return rows


def format_tables(tables: dict[str, Any]) -> list[str]:
    """Tables 1-3 as text lines (SEG-1 and SEG-2 side by side, "-" where unavailable)."""
    out: list[str] = []
    fs_ = {s: tables[s]["f"] for s in ("seg1", "seg2") if (tables.get(s) or {}).get("f")}
    f: str = (
        str(next(iter(fs_.values()), 30))
        if len(set(fs_.values())) <= 1
        else ", ".join(f"{v} for {k.upper()}" for k, v in fs_.items())
    )
    n1 = (tables.get("seg1") or {}).get("segments", "-")
    n2 = (tables.get("seg2") or {}).get("segments", "-")
    out.append(
        f"The paper's tables, on the training set ({tables.get('source', '')}; "
        f"SEG-1: {n1} segments, SEG-2: {n2} segments)"
    )
    out.append("")
    out.append("Table 1. MSE of projection (sum of the dropped eigenvalues), deg^2")
    out.append(f"  {'f':>4}  {'MSE_p SEG-1':>12}  {'MSE_p SEG-2':>12}")
    for f_, r in sorted(_table_rows(tables, "table1", "f").items()):
        a = r.get("seg1", {}).get("mse_p")
        b = r.get("seg2", {}).get("mse_p")
        out.append(f"  {f_:>4}  {_num(a):>12}  {_num(b):>12}")
    out.append("")
    out.append(f"Table 2. MSE of clustering (f = {f}), deg^2")
    out.append(f"  {'k':>4}  {'MSE_c SEG-1':>12}  {'MSE_c SEG-2':>12}")
    for k, r in sorted(_table_rows(tables, "table2", "k").items()):
        a = r.get("seg1", {}).get("mse_c")
        b = r.get("seg2", {}).get("mse_c")
        out.append(f"  {k:>4}  {_num(a):>12}  {_num(b):>12}")
    out.append("")
    out.append(f"Table 3. Total error E = MSE_p + MSE_c and theta = sqrt(E / 400) (f = {f})")
    out.append(
        f"  {'k':>4}  {'E SEG-1':>10}  {'theta SEG-1':>11}  {'E SEG-2':>10}  {'theta SEG-2':>11}"
    )
    for k, r in sorted(_table_rows(tables, "table3", "k").items()):
        a = r.get("seg1", {})
        b = r.get("seg2", {})
        out.append(
            f"  {k:>4}  {_num(a.get('total')):>10}  {_num(a.get('theta_deg'), '.2f'):>11}  "
            f"{_num(b.get('total')):>10}  {_num(b.get('theta_deg'), '.2f'):>11}"
        )
    return out


def _set_lines(name: str, s: dict[str, Any]) -> list[str]:
    left = s.get("left_out") or []
    out = [
        f"{name}: {s['segments']} segments from {s.get('recordings', '?')} recordings"
        + (f" ({len(left)} left out: {', '.join(x['name'] for x in left[:5])})" if left else "")
    ]
    if not s["segments"]:
        return out
    paper = PAPER_MEDIANS.get(name)
    out.append(
        f"  median RMS error, nearest-centroid reconstruction: {s['median_rms_deg']:.2f} deg"
        + (f"  (paper: {paper})" if paper else "")
    )
    out.append(
        f"  median RMS error, projection only (f coefficients): "
        f"{s['projection_median_rms_deg']:.2f} deg"
    )
    mse = s.get("mse", {})
    out.append(
        f"  mean squared error per vector: projection {_num(mse.get('projection'))}, "
        f"clustering {_num(mse.get('clustering'))}, total {_num(mse.get('total'))} deg^2 "
        f"(theta {_num(mse.get('theta_deg'), '.2f')} deg)"
    )
    out.append(f"  known (distance <= threshold): {100 * s.get('known_fraction', 0):.1f} %")
    ca = s.get("cluster_agreement")
    if ca:
        out.append(f"  clusters vs imitated stimulus: ARI {ca['ari']:.3f}, NMI {ca['nmi']:.3f}")
    return out


def format_text(result: dict[str, Any]) -> str:
    """The evaluation as text: model, medians, the three tables, beyond the paper."""
    m = result["model"]
    thr = m["segmenter_params"].get("threshold")
    lines = [
        f"model {m['id']}: {m['segmenter']}"
        + (f" (threshold {thr:.4g} (deg/s)^2, {m['threshold_rule']})" if thr else "")
        + f", f = {m['f']}, k = {m['k']}, position correction {m['position_correction']}, "
        f"known threshold {m['known_threshold']:.4g} deg ({m['known_rule'].get('rule')})",
        "",
    ]
    lines += _set_lines("test", result["test"])
    if "train" in result:
        lines += _set_lines("train", result["train"])
    lines.append("")
    lines += format_tables(result["tables"])
    beyond = result.get("beyond") or {}
    if beyond:
        lines += ["", "Beyond the paper"]
    ur = beyond.get("unknown_rejection")
    if ur and ur.get("available"):
        lines.append(
            f"  unknown movements (stimuli {', '.join(map(str, ur['unknown_stimuli']))} left "
            f"out of training): ROC AUC {ur['auc']:.3f}; at the model's threshold rule "
            f"({ur['threshold']:.4g} deg) {100 * ur['tpr']:.0f} % of unknown segments "
            f"rejected, {100 * ur['fpr']:.0f} % of known test segments rejected; best "
            f"(Youden) {100 * ur['best_tpr']:.0f} % / {100 * ur['best_fpr']:.0f} %"
        )
    elif ur:
        lines.append(f"  unknown movements: not available ({ur.get('reason')})")
    pc = beyond.get("position_correction")
    if pc:
        modes = list(dict.fromkeys(r["mode"] for r in pc["rows"]))
        ks = sorted({r["k"] for r in pc["rows"]})
        lines.append("  position correction: test median RMS (deg) of the nearest-centroid")
        lines.append("  reconstruction, by number of clusters")
        lines.append("    " + f"{'k':>4}" + "".join(f"  {m_:>10}" for m_ in modes))
        for k in ks:
            row = {r["mode"]: r for r in pc["rows"] if r["k"] == k}
            lines.append(
                "    "
                + f"{k:>4}"
                + "".join(
                    f"  {_num(row.get(m_, {}).get('test_median_rms_deg'), '.2f'):>10}"
                    for m_ in modes
                )
            )
    sq = beyond.get("segmentation")
    if sq:
        a, d = sq["as_detected"], sq["delay_corrected"]
        lines.append(
            f"  segmentation vs true strokes (tolerance {sq['tolerance_s']:.2f} s, "
            f"{sq['recordings']} recordings): precision {a['precision']:.2f}, recall "
            f"{a['recall']:.2f}, F1 {a['f1']:.2f}; less the filter delay "
            f"({sq['offset_s']:.3f} s): F1 {d['f1']:.2f}"
        )
    return "\n".join(lines) + "\n"


# -- figures ----------------------------------------------------------------------------


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> str:
    # no timestamps or software tag in the PNG: the same figure gives the same bytes
    fig.savefig(path, dpi=100, metadata={"Software": None})
    fig.clf()
    return path.name


def _pick_recording(run: EvaluationRun) -> Any:
    """The test recording with the most segments (ties: the first by name)."""
    return max(run.test_processed, key=lambda p: len(p.segments))


def figure_z(run: EvaluationRun, out: Path) -> str:
    """Figure 5: z (sum of squared angular velocities) over time, the threshold, segments."""
    from streamprim.primitives.segmentation import z_signal

    plt = _plt()
    p = _pick_recording(run)
    z = z_signal(p.angles, run.model.settings.fs_hz)
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(p.t, z, lw=1, color="k", label="z")
    thr = run.model.settings.segmenter_params.get("threshold")
    if thr:
        ax.axhline(thr, color="tab:red", ls="--", lw=1, label=f"threshold {thr:.3g}")
    for s in p.segments:
        ax.axvspan(p.t[s.start], p.t[s.end - 1], color="tab:blue", alpha=0.15)
    # log scale: the threshold sits orders of magnitude below the strokes' peaks
    ax.set_yscale("log")
    floor = float(thr) / 100 if thr else 1e-2
    ax.set_ylim(floor, max(float(z.max()) * 2, floor * 10))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("z ((deg/s)$^2$, log scale)")
    ax.set_title(f"{p.name}: z over time, segments shaded ({run.model.settings.segmenter})")
    ax.legend(loc="upper right")
    fig.tight_layout()
    return _save(fig, out / "fig5_z.png")


def figure_eigenvalues(run: EvaluationRun, out: Path) -> str:
    """Figure 6: the largest eigenvalues (linear, first 11, as the paper; and log, 40)."""
    plt = _plt()
    ev = run.model.eigenvalues_
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.5))
    a1.bar(np.arange(1, 12), ev[:11], color="tab:blue")
    a1.set_xlabel("eigenvector index")
    a1.set_ylabel("eigenvalue (deg$^2$)")
    a1.set_title("the 11 largest eigenvalues")
    n = min(40, ev.size)
    a2.semilogy(np.arange(1, n + 1), np.maximum(ev[:n], 1e-12), "o-", ms=3)
    a2.axvline(run.model.n_components_, color="tab:red", ls="--", lw=1, label="f")
    a2.set_xlabel("eigenvector index")
    a2.set_title("spectrum (log)")
    a2.legend()
    fig.tight_layout()
    return _save(fig, out / "fig6_eigenvalues.png")


def figure_eigenvectors(run: EvaluationRun, out: Path) -> str:
    """Figure 7: the first four eigenvectors, each DOF over normalised time."""
    plt = _plt()
    m = run.model
    fig, axes = plt.subplots(1, 4, figsize=(12, 3.2), sharey=True)
    u = np.linspace(0, 1, m.points)
    for i, ax in enumerate(axes):
        if i >= m.n_components_:
            ax.axis("off")
            continue
        blocks = m.components_[i].reshape(4, m.points)
        for j, name in enumerate(JOINTS):
            ax.plot(u, blocks[j], label=name)
        ax.set_title(f"eigenvector {i + 1}")
        ax.set_xlabel("normalised time")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, out / "fig7_eigenvectors.png")


def _segment_reconstructions(run: EvaluationRun, i: int) -> tuple[Any, Any, Any, Any]:
    from streamprim.primitives.vectors import devectorise

    m = run.model
    seg = run.test
    v = seg.vectors[i]
    p = m.project(v)
    j, _ = m.nearest(p)
    start, end = seg.angles[i][0], seg.angles[i][-1]
    s_p = m.reconstruct(p, start, end)
    s_c = m.reconstruct(m.centroids_[j], start, end)
    t = seg.t[i]
    return t, seg.angles[i], devectorise(s_p, t), devectorise(s_c, t)


def figure_segment(run: EvaluationRun, out: Path) -> str:
    """Figure 8: one test segment (the one of median error) and its reconstructions."""
    from streamprim.primitives.evaluation import segment_rms

    plt = _plt()
    _, rms = segment_rms(run.model, run.test)
    i = int(np.argsort(rms)[len(rms) // 2])
    t, orig, rec_p, rec_c = _segment_reconstructions(run, i)
    fig, axes = plt.subplots(2, 2, figsize=(9, 5.5), sharex=True)
    for j, ax in enumerate(axes.ravel()):
        ax.plot(t, orig[:, j], "k-", label="original")
        ax.plot(t, rec_p[:, j], "b:", lw=2, label="projection (f coefficients)")
        ax.plot(t, rec_c[:, j], "r--", label="nearest centroid")
        ax.set_title(JOINTS[j])
        ax.set_ylabel("deg")
    axes[1, 0].set_xlabel("time (s)")
    axes[1, 1].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"a test segment of {run.test.recording[i]} (median error: {rms[i]:.2f} deg)")
    fig.tight_layout()
    return _save(fig, out / "fig8_segment.png")


def figure_movement(run: EvaluationRun, out: Path) -> str:
    """Figure 9: a whole test movement and its reconstruction by sequencing its segments."""
    from streamprim.primitives.classify import Classifier
    from streamprim.primitives.reconstruction import reconstruct_movement

    plt = _plt()
    p = _pick_recording(run)
    clf = Classifier(run.model)
    msgs = [
        clf.classify(p.t[s.start : s.end], p.angles[s.start : s.end], seq=i)
        for i, s in enumerate(p.segments)
    ]
    _, rec = reconstruct_movement(msgs, run.model, t=p.t, source="centroid")
    _, rec_p = reconstruct_movement(msgs, run.model, t=p.t, source="coefficients")
    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    for j, ax in enumerate(axes):
        ax.plot(p.t, p.angles[:, j], "k-", lw=1, label="original (filtered)")
        ax.plot(p.t, rec_p[:, j], "b:", lw=2, label="from coefficients")
        ax.plot(p.t, rec[:, j], "r--", lw=1, label="from nearest centroids")
        for s in p.segments:
            ax.axvline(p.t[s.start], color="0.8", lw=0.8)
        ax.set_ylabel(f"{JOINTS[j]} (deg)")
    axes[-1].set_xlabel("time (s)")
    axes[0].legend(fontsize=8, loc="upper right")
    fig.suptitle(f"{p.name}: the whole movement, {len(msgs)} segments sequenced")
    fig.tight_layout()
    return _save(fig, out / "fig9_movement.png")


def figure_histograms(run: EvaluationRun, out: Path) -> str:
    """Figure 11: histograms of the per-segment RMS errors, train (left) and test (right)."""
    plt = _plt()
    sets: list[tuple[str, dict[str, Any]]] = [
        (n, s)
        for n, s in (("train", run.result.get("train")), ("test", run.result["test"]))
        if s and s.get("rms_deg")
    ]
    fig, axes = plt.subplots(1, len(sets), figsize=(5 * len(sets), 3.5), squeeze=False)
    top = max(max(s["rms_deg"]) for _, s in sets)
    bins = np.linspace(0, top * 1.02, 30)
    for ax, (name, s) in zip(axes[0], sets, strict=True):
        ax.hist(s["rms_deg"], bins=bins, color="tab:blue" if name == "test" else "tab:green")
        ax.axvline(s["median_rms_deg"], color="k", ls="--", lw=1)
        ax.set_title(f"{name}: median {s['median_rms_deg']:.2f} deg ({s['segments']} segments)")
        ax.set_xlabel("RMS angular error (deg)")
        ax.set_ylabel("segments")
    fig.tight_layout()
    return _save(fig, out / "fig11_histograms.png")


def figure_roc(run: EvaluationRun, out: Path) -> str | None:
    """ROC curve of unknown-movement rejection by distance to the nearest centroid."""
    ur = (run.result.get("beyond") or {}).get("unknown_rejection")
    if not ur or not ur.get("available"):
        return None
    from sklearn.metrics import roc_curve

    plt = _plt()
    dk, du = ur["known_distances"], ur["unknown_distances"]
    y = np.r_[np.zeros(len(dk)), np.ones(len(du))]
    fpr, tpr, _ = roc_curve(y, np.r_[dk, du])
    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    ax.plot(fpr, tpr, "k-", label=f"AUC {ur['auc']:.3f}")
    ax.plot([ur["fpr"]], [ur["tpr"]], "ro", label="the model's threshold rule")
    ax.plot([0, 1], [0, 1], color="0.7", ls=":")
    ax.set_xlabel("known segments rejected (FPR)")
    ax.set_ylabel("unknown segments rejected (TPR)")
    ax.set_title("unknown-movement rejection")
    ax.legend(loc="lower right")
    fig.tight_layout()
    return _save(fig, out / "roc_unknown.png")


def figure_position_correction(run: EvaluationRun, out: Path) -> str | None:
    """Test median RMS error by number of clusters, with and without position correction."""
    pc = (run.result.get("beyond") or {}).get("position_correction")
    if not pc or not pc["rows"]:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for mode in dict.fromkeys(r["mode"] for r in pc["rows"]):
        rows = [r for r in pc["rows"] if r["mode"] == mode]
        ax.plot([r["k"] for r in rows], [r["test_median_rms_deg"] for r in rows], "o-", label=mode)
    ax.set_xlabel("clusters k")
    ax.set_ylabel("test median RMS error (deg)")
    ax.set_title("position correction")
    ax.legend()
    fig.tight_layout()
    return _save(fig, out / "position_correction.png")


def write_report(run: EvaluationRun, out_dir: str | Path) -> Path:
    """Write the figures, ``evaluation.json`` and ``index.html`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures: list[tuple[str, str]] = [
        (figure_z(run, out), "Figure 5: z over time with the SEG-2 threshold"),
        (figure_eigenvalues(run, out), "Figure 6: eigenvalue spectrum"),
        (figure_eigenvectors(run, out), "Figure 7: the first four eigenvectors"),
        (figure_segment(run, out), "Figure 8: a segment and its reconstructions"),
        (figure_movement(run, out), "Figure 9: a whole movement and its reconstruction"),
        (figure_histograms(run, out), "Figure 11: RMS errors, train and test"),
    ]
    for fn, title in (
        (figure_roc, "Unknown-movement rejection (ROC)"),
        (figure_position_correction, "Position correction, with and without"),
    ):
        name = fn(run, out)
        if name:
            figures.append((name, title))
    (out / "evaluation.json").write_text(json.dumps(run.result, indent=1) + "\n")
    text = format_text(run.result)
    body = "\n".join(
        f'<figure><img src="{html.escape(name)}" alt="{html.escape(title)}">'
        f"<figcaption>{html.escape(title)}</figcaption></figure>"
        for name, title in figures
    )
    page = (
        "<!doctype html>\n<html><head><meta charset='utf-8'>"
        f"<title>streamprim evaluation {html.escape(run.model.model_id)}</title>"
        "<style>body{font-family:sans-serif;max-width:1000px;margin:2em auto}"
        "img{max-width:100%}pre{background:#f4f4f4;padding:1em;overflow-x:auto}"
        "figure{margin:2em 0}</style></head><body>"
        f"<h1>Evaluation of model {html.escape(run.model.model_id)}</h1>"
        f"<pre>{html.escape(text)}</pre>{body}"
        "<p>All figures: evaluation.json has every number.</p></body></html>\n"
    )
    (out / "index.html").write_text(page)
    return out / "index.html"
