"""The online path stage by stage, and training cost as the corpus grows.

* ``pipeline_stages``: per-frame / per-sample / per-segment cost of each stage of the online
  path (docs/development.md), fed as the live service feeds it (one frame or sample at a
  time) and as replay feeds it (a whole recording in one call): online IK, causal
  Butterworth, incremental SEG-2, and projection + nearest centroid (the classifier's hot
  path; issue 3 asks for at most 20 us per segment), plus the whole ``Classifier.classify``
  (vectorise, project, nearest, reconstruction error, message) and the one-off functional
  calibration of the IK.
* ``pipeline_training``: training time and peak memory for 250, 2,500, 25,000 and 250,000
  segments (quick mode stops at 2,500), for each PCA and k-means variant a user could pick:
  the paper's covariance eigendecomposition (streamprim) against scikit-learn's full and
  randomized SVD, and Lloyd k-means with 10 restarts (streamprim) against one restart and
  MiniBatchKMeans; with their log-log slopes (1 = linear in the work) and what each variant
  gives up (explained variance, k-means inertia relative to streamprim's).

All timings are single-threaded (``threadpoolctl`` limits BLAS and OpenMP to one thread), as
streamprim fits its model, so the variants compare on equal terms and the figures mean "one
core".
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._data import begin, corpus_segments, pick
from benchmarks._timing import loglog_slope, measure, once, peak_memory_mib

FS = 30.0


# ----------------------------------------------------------------------------- stages


def _stream(stimulus: int = 7, subject: int = 1) -> tuple[Any, Any, Any]:
    """One corpus recording: (recording, its frames, its IK calibration)."""
    from streamprim.corpus import generate_item
    from streamprim.stages.ik import recording_ik

    item = generate_item(subject, stimulus, seed=0)
    rec = item.recording
    _, calib = recording_ik(rec)
    return rec, rec.frames(), calib


def _frame(frames: Any, i: int) -> Any:
    from streamprim.recordings import Frames

    return Frames(frames.t[i : i + 1], frames.positions[i : i + 1], frames.station_t[i : i + 1])


def _fit_model(segs: Any, components: int = 30) -> Any:
    from streamprim.primitives.model import OnlineSettings, PrimitiveModel

    k = int(min(100, max(2, len(segs) // 4)))
    model = PrimitiveModel(
        components=min(components, len(segs) - 1),
        clusters=k,
        settings=OnlineSettings.from_dict(segs.settings),
    )
    return model.fit(segs.vectors, groups=segs.recording, labels=segs.stimulus)


def bench_pipeline_stages(quick: bool, out: Path) -> dict[str, Any]:
    begin(quick)
    from streamprim.kinematics import calibrate
    from streamprim.primitives.classify import Classifier
    from streamprim.primitives.model import OnlineSettings
    from streamprim.stages.filter import CausalButterworth
    from streamprim.stages.ik import OnlineIK
    from streamprim.stages.seg2 import IncrementalSeg2

    repeat = pick(2, 3, 9)
    _, frames, calib = _stream()
    n = len(frames)
    rows: list[dict[str, Any]] = []
    res: dict[str, Any] = {"stream_frames": n, "stream_s": float(frames.t[-1] - frames.t[0])}

    def row(stage: str, unit: str, feed: str, tm: dict[str, float], per: int) -> None:
        us = tm["median_s"] / per * 1e6
        rows.append(
            {
                "stage": stage,
                "fed": feed,
                "unit": unit,
                "median_us": us,
                "p10_us": tm["p10_s"] / per * 1e6,
                "p90_us": tm["p90_s"] / per * 1e6,
                "per_s": 1e6 / us,
                "runs": tm["repeat"],
            }
        )
        res[f"{stage} [{feed}]"] = {**tm, "items": per, f"us_per_{unit}": us}

    # -- IK: calibration (once per stream), then per frame
    from streamprim.stages.ik import DEFAULT_CALIBRATION_S

    # what OnlineIK buffers and calibrates on when no calibration file is given
    cal_frames = frames.positions[frames.t - frames.t[0] <= DEFAULT_CALIBRATION_S]
    tm = measure(lambda: calibrate(cal_frames), repeat=max(2, repeat // 2), warmup=0)
    row("IK calibration (once per stream)", "stream", f"{cal_frames.shape[0]} frames", tm, 1)
    # the live IK costs milliseconds per frame: a shorter stretch is enough in smoke mode
    n_live = pick(60, min(n, 150), n)
    one = [_frame(frames, i) for i in range(n_live)]

    def ik_live() -> Any:
        ik = OnlineIK(calib)
        return [ik.process(f) for f in one]

    def ik_whole() -> Any:
        return OnlineIK(calib).process(frames)

    row("online IK", "frame", "1 frame per call", measure(ik_live, repeat=repeat), n_live)
    row("online IK", "frame", "whole recording", measure(ik_whole, repeat=repeat), n)
    t, angles = OnlineIK(calib).process(frames)

    # -- causal Butterworth, per sample
    rows_a = [angles[i : i + 1] for i in range(angles.shape[0])]

    def filt_live() -> Any:
        f = CausalButterworth()
        return [f.process(x) for x in rows_a]

    def filt_whole() -> Any:
        return CausalButterworth().process(angles)

    m = angles.shape[0]
    row("causal Butterworth", "sample", "1 sample per call", measure(filt_live, repeat=repeat), m)
    row("causal Butterworth", "sample", "whole recording", measure(filt_whole, repeat=repeat), m)
    filtered = CausalButterworth().process(angles)

    # -- incremental SEG-2, per sample
    segs = corpus_segments(out)
    settings = OnlineSettings.from_dict(segs.settings)
    params = settings.segmenter_object()
    ts = [t[i : i + 1] for i in range(m)]
    xs = [filtered[i : i + 1] for i in range(m)]

    def seg_live() -> Any:
        d = IncrementalSeg2(params, fs=settings.fs_hz)
        closed = []
        for a, b in zip(ts, xs, strict=True):
            closed += d.push(a, b)
        return closed + d.flush()

    def seg_whole() -> Any:
        d = IncrementalSeg2(params, fs=settings.fs_hz)
        return d.push(t, filtered) + d.flush()

    row("incremental SEG-2", "sample", "1 sample per call", measure(seg_live, repeat=repeat), m)
    row("incremental SEG-2", "sample", "whole recording", measure(seg_whole, repeat=repeat), m)
    closed = seg_whole()

    # -- projection + nearest centroid, and the whole classification of a segment
    model = _fit_model(segs)
    clf = Classifier(model)
    vecs = [np.ascontiguousarray(v) for v in segs.vectors]
    number = pick(1, 3, 10)

    def proj_nearest() -> Any:
        return [clf.project_nearest(v) for v in vecs]

    row(
        "projection + nearest centroid",
        "segment",
        "1 segment per call",
        measure(proj_nearest, repeat=repeat, number=number),
        len(vecs),
    )
    pieces = [(c.t, c.angles) for c in closed] or [(t[:30], filtered[:30])]

    def classify_all() -> Any:
        return [clf.classify(a, b, tracker="bench", seq=i) for i, (a, b) in enumerate(pieces)]

    row(
        "Classifier.classify (vectorise .. message)",
        "segment",
        "1 segment per call",
        measure(classify_all, repeat=repeat, number=number * 5),
        len(pieces),
    )
    pn = res["projection + nearest centroid [1 segment per call]"]["us_per_segment"]
    res.update(
        {
            "model": {
                "components": model.n_components_,
                "clusters": model.n_clusters_,
                "segments": len(segs),
            },
            "table": rows,
            "summary": (
                f"One {res['stream_s']:.1f} s corpus recording ({n} frames at 30 Hz) through "
                f"each stage on one core, median of {repeat} runs after a warm-up. Live "
                "feeding (one frame or sample per call) is what the daemon does; whole "
                "recording is what replay and training do. Projection + nearest centroid "
                f"(f={model.n_components_}, k={model.n_clusters_}, numpy on the fitted "
                f"arrays): **{pn:.1f} us per segment** (aim <= 20 us). A 30 Hz stream has "
                "33,333 us per frame; the per-frame cost of the live path is the sum of "
                "the IK, filter and SEG-2 rows."
            ),
        }
    )
    return res


# ----------------------------------------------------------------------------- training


def synthesise(base: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """``n`` segment vectors ``(n, 400)`` made from corpus vectors ``base`` ``(m, 400)``.

    Each is a corpus segment drawn at random (with replacement) whose DOFs are scaled about
    their own mean by U(0.85, 1.15), shifted by N(0, 3 deg), and perturbed by a smooth
    random curve (the first four orthonormal DCT-II basis functions with standard deviations
    2, 1, 0.5, 0.25 deg): like more subjects doing the same movements a little differently.
    Made in blocks, so that 250,000 vectors (800 MB) need no more than that.
    """
    from scipy.fft import idct

    rng = np.random.default_rng(seed)
    points = base.shape[1] // 4
    out = np.empty((n, base.shape[1]))
    sd = np.array([2.0, 1.0, 0.5, 0.25])
    for a in range(0, n, 25_000):
        b = min(n, a + 25_000)
        k = b - a
        v = base[rng.integers(0, base.shape[0], k)].reshape(k, 4, points)
        mu = v.mean(axis=2, keepdims=True)
        scale = rng.uniform(0.85, 1.15, size=(k, 4, 1))
        shift = rng.normal(0.0, 3.0, size=(k, 4, 1))
        c = np.zeros((k, 4, points))
        c[:, :, :4] = rng.normal(size=(k, 4, 4)) * sd
        smooth = idct(c, type=2, norm="ortho", axis=2)
        out[a:b] = (mu + (v - mu) * scale + shift + smooth).reshape(k, -1)
    return out


def _variants(f: int, k: int) -> dict[str, Any]:
    """name -> (kind, fit function of the input array, returning a quality figure)."""
    from sklearn.cluster import KMeans, MiniBatchKMeans
    from sklearn.decomposition import PCA

    from streamprim.primitives.pca import fit_kmeans, fit_pca

    def pca_eigh(x: np.ndarray) -> float:
        r = fit_pca(x)
        return float(r.eigenvalues[:f].sum() / r.eigenvalues.sum())

    def pca_full(x: np.ndarray) -> float:
        p = PCA(n_components=f, svd_solver="full").fit(x)
        return float(p.explained_variance_ratio_.sum())

    def pca_rand(x: np.ndarray) -> float:
        p = PCA(n_components=f, svd_solver="randomized", random_state=0).fit(x)
        return float(p.explained_variance_ratio_.sum())

    def km_lloyd10(c: np.ndarray) -> float:
        return fit_kmeans(c, k, seed=0, n_init=10).inertia

    def km_lloyd1(c: np.ndarray) -> float:
        return float(KMeans(k, n_init=1, random_state=0, algorithm="lloyd").fit(c).inertia_)

    def km_minibatch(c: np.ndarray) -> float:
        mb = MiniBatchKMeans(k, batch_size=4096, n_init=3, random_state=0).fit(c)
        from scipy.spatial.distance import cdist

        # inertia of the final centroids on all points (MiniBatch's own is on the last batches)
        return float(cdist(c, mb.cluster_centers_, "sqeuclidean").min(axis=1).sum())

    return {
        "PCA: covariance eigh (streamprim)": ("pca", pca_eigh),
        "PCA: sklearn full SVD": ("pca", pca_full),
        "PCA: sklearn randomized SVD": ("pca", pca_rand),
        "k-means: Lloyd x10 restarts (streamprim)": ("kmeans", km_lloyd10),
        "k-means: Lloyd x1": ("kmeans", km_lloyd1),
        "k-means: MiniBatchKMeans x3": ("kmeans", km_minibatch),
    }


def bench_pipeline_training(quick: bool, out: Path) -> dict[str, Any]:
    begin(quick)
    from threadpoolctl import threadpool_limits

    from streamprim.primitives.model import PrimitiveModel
    from streamprim.primitives.pca import fit_pca

    segs = corpus_segments(out)
    sizes = pick([250], [250, 2_500], [250, 2_500, 25_000, 250_000])
    f, k = 30, 100
    variants = _variants(f, k)
    results: dict[str, dict[str, Any]] = {name: {} for name in variants}
    whole: dict[str, Any] = {}
    rows: list[dict[str, Any]] = []
    for n in sizes:
        print(f"[bench]   training: {n:,} segments", file=sys.stderr, flush=True)
        x = synthesise(segs.vectors, n, seed=n)
        with threadpool_limits(limits=1):
            pca = fit_pca(x)
            coeffs = (x - pca.mean) @ pca.eigenvectors[:, :f]
            for name, (kind, fn) in variants.items():
                data = x if kind == "pca" else coeffs
                # untraced timing (full mode: median of 3 up to 2,500 segments), then one
                # traced run for the peak memory: tracemalloc slows sklearn's Python-level
                # work several times over, so it never times anything
                rep = pick(1, 1, 3) if n <= 2_500 else 1
                times, qual = [], None
                for _ in range(rep):
                    dt, qual = once(lambda fn=fn, data=data: fn(data))
                    times.append(dt)
                mem, _ = peak_memory_mib(lambda fn=fn, data=data: fn(data))
                results[name][n] = {
                    "s": float(np.median(times)),
                    "runs": len(times),
                    "peak_mib": mem,
                    "quality": qual,
                }
            # the whole PrimitiveModel.fit as `streamprim train` runs it (PCA, k-means x10,
            # and the known/unknown calibration, which fits a second model on 75 %)
            model = PrimitiveModel(components=f, clusters=k, known_rule="quantile")
            dt, _ = once(lambda model=model, x=x: model.fit(x))
            whole[n] = {"s": dt, "runs": 1}
        del x, coeffs
    ref_pca = "PCA: covariance eigh (streamprim)"
    ref_km = "k-means: Lloyd x10 restarts (streamprim)"
    for name, by_n in results.items():
        for n, r in by_n.items():
            ref = results[ref_pca if "PCA" in name else ref_km][n]["quality"]
            if "PCA" in name:
                rel = f"explained var {r['quality']:.4f}"
            else:
                rel = f"inertia x{r['quality'] / ref:.3f}"
            rows.append(
                {
                    "variant": name,
                    "segments": n,
                    "s": r["s"],
                    "us_per_segment": r["s"] / n * 1e6,
                    "peak_MiB": r["peak_mib"],
                    "quality": rel,
                }
            )
    for n, r in whole.items():
        rows.append(
            {
                "variant": "PrimitiveModel.fit, whole (streamprim train)",
                "segments": n,
                "s": r["s"],
                "us_per_segment": r["s"] / n * 1e6,
                "peak_MiB": float("nan"),
                "quality": "",
            }
        )
    slopes = {name: _slope(by_n) for name, by_n in results.items()}
    slopes["PrimitiveModel.fit, whole"] = _slope(whole)
    figs = _plot_training(out, results, whole)
    prep = segs.timings
    best_pca = min((n for n in results if "PCA" in n), key=lambda n: results[n][max(sizes)]["s"])
    best_km = min((n for n in results if "k-means" in n), key=lambda n: results[n][max(sizes)]["s"])
    summary = (
        f"Segment vectors synthesised from the {len(segs)} corpus segments "
        "(`synthesise`: resampled, rescaled, shifted and smoothly perturbed); f = 30, "
        "k = 100, single-threaded; "
        + pick(
            "one run per size",
            "one run per size",
            "median of 3 runs up to 2,500 segments, one above",
        )
        + "; peak memory (what the fit allocates beyond its input) from a separate run under "
        "tracemalloc"
        + (
            ". Log-log slopes over sizes >= 2,500 (1 = linear): "
            + ", ".join(f"{n} {s:.2f}" for n, s in slopes.items())
            if len(sizes) > 1
            else ". (One size: no slopes.)"
        )
        + f" Fastest at {max(sizes):,} segments: {best_pca} and {best_km}. "
        f"End to end, `streamprim train` also runs the IK: {prep['ik_filter_s']:.1f} s for "
        f"the {segs.recordings} recordings of this corpus "
        f"({prep['ik_filter_jobs']:.0f} process(es)"
        + (", timed when the segment cache was built" if segs.cached else "")
        + "), which grows with the recordings, not the segments."
    )
    return {
        "sizes": sizes,
        "variants": {n: {str(s): r for s, r in v.items()} for n, v in results.items()},
        "primitive_model_fit": {str(s): r for s, r in whole.items()},
        "loglog_slopes": slopes,
        "corpus_prep": {**prep, "cached": segs.cached, "recordings": segs.recordings},
        "table": rows,
        "figures": figs,
        "summary": summary,
    }


def _slope(by_n: dict[int, Any]) -> float:
    """Log-log slope of time against segments, over the sizes >= 2,500 when there are two
    or more of them (below that, fixed costs dominate), else over all sizes."""
    ns = [n for n in sorted(by_n) if n >= 2_500]
    if len(ns) < 2:
        ns = sorted(by_n)
    return loglog_slope([float(n) for n in ns], [by_n[n]["s"] for n in ns])


def _plot_training(
    out: Path, results: dict[str, dict[int, Any]], whole: dict[int, Any]
) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.8))
    for name, by_n in results.items():
        ns = sorted(by_n)
        style = "-" if "streamprim" in name else "--"
        marker = "o" if "PCA" in name else "s"
        ax.loglog(ns, [by_n[n]["s"] for n in ns], style, marker=marker, label=name)
        bx.loglog(
            ns, [max(by_n[n]["peak_mib"], 1e-3) for n in ns], style, marker=marker, label=name
        )
    ns = sorted(whole)
    ax.loglog(ns, [whole[n]["s"] for n in ns], "k-", marker="D", label="PrimitiveModel.fit, whole")
    if ns:
        lo, hi = min(ns), max(ns)
        ref = whole[lo]["s"]
        ax.loglog([lo, hi], [ref, ref * hi / lo], ":", color="grey", label="linear (slope 1)")
    ax.set_xlabel("training segments")
    ax.set_ylabel("fit time, s (one core)")
    ax.set_title("Training time as the corpus grows")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    bx.set_xlabel("training segments")
    bx.set_ylabel("peak memory beyond the input, MiB")
    bx.set_title("Peak memory (tracemalloc)")
    bx.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    name = "training_scaling.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return [name]


BENCHMARKS = {
    "pipeline_stages": bench_pipeline_stages,
    "pipeline_training": bench_pipeline_training,
}


if __name__ == "__main__":  # python -m benchmarks.bench_pipeline: same as --only pipeline
    import sys

    from benchmarks.__main__ import main

    sys.exit(main(["--only", "pipeline", *sys.argv[1:]]))
