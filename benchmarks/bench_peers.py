"""Side by side, on the SAME corpus segments: streamprim against what a user would pick instead.

The segments are the synthetic corpus's, cut by the online path (:func:`benchmarks._data.
corpus_segments`: IK -> causal Butterworth -> SEG-2 -> 400-D vectors) and split 75/25 by
recording (seeded; segments of one recording stay on one side). Every method sees the same
vectors; DTW sees them as ``(100, 4)`` time series (each DOF resampled to 100 points over
the segment's normalised time, the method's own input).

* ``peers_classification``: which stimulus was imitated. streamprim's nearest-primitive
  classifier (the model's k-means clusters, each labelled with the majority stimulus of its
  training segments; a segment takes the label of its nearest centroid), and a variant with
  one centroid per stimulus (the mean projection of its training segments), against
  tslearn's DTW 1-nearest-neighbour (``KNeighborsTimeSeriesClassifier(n_neighbors=1,
  metric="dtw")``) and scikit-learn's ``PCA`` + ``KMeans`` used naively per call
  (``kmeans.predict(pca.transform(x))``, clusters labelled the same way). Accuracy, ARI
  (predicted against true stimulus) and time per classification as ratios to streamprim.
* ``peers_representation``: reconstruction error (RMS degrees over the 400 resampled values)
  of the held-out segments for the same number of parameters per segment: PCA
  eigenmovements (f coefficients, basis learned on the training split) against ProMP
  weights (``movement_primitives.promp.ProMP.weights``, f/4 radial basis functions per
  DOF), DMPs (``movement_primitives.dmp.DMP``: f/4 - 2 weights per DOF plus start and
  goal, i.e. f parameters) and a plain DCT basis (``scipy.fft.dct``, the first f/4
  coefficients per DOF).
* ``peers_rejection``: 3 of the 20 stimuli left out of training; how well a score tells
  their segments from held-out segments of the 17 known stimuli (ROC AUC): streamprim's
  distance to the nearest centroid, DTW-1NN's distance to the nearest training segment and
  the naive pipeline's distance to its nearest centroid.
* ``peers_verdict``: where streamprim is ahead and where it is not, with the numbers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._data import CorpusSegments, begin, corpus_segments, pick, split_by_recording
from benchmarks._timing import measure, once

F = 30  # the paper's and the default model's number of eigenmovements
_DONE: dict[str, dict[str, Any]] = {}  # results of this run, for the verdict


def _clusters(n_train: int) -> int:
    """k: the default model's 100 on the full corpus (~4 training segments per cluster),
    scaled down with the training set on the smaller corpora."""
    return int(min(100, max(2, n_train // 4)))


def _tslearn() -> Any:
    try:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "h5py not installed": irrelevant here
            from tslearn.neighbors import KNeighborsTimeSeriesClassifier
    except ImportError as exc:  # pragma: no cover - the bench extra is missing
        raise RuntimeError("tslearn is not installed: pip install 'streamprim[bench]'") from exc
    return KNeighborsTimeSeriesClassifier


def _majority(labels: np.ndarray, stimulus: np.ndarray, k: int) -> np.ndarray:
    """For each of ``k`` clusters the most frequent stimulus among its training members
    (ties: the smaller stimulus number; an empty cluster: the overall majority)."""
    vals = np.unique(stimulus)
    counts = np.zeros((k, vals.size), dtype=np.int64)
    np.add.at(counts, (labels, np.searchsorted(vals, stimulus)), 1)
    overall = vals[np.argmax(np.bincount(np.searchsorted(vals, stimulus)))]
    out = vals[np.argmax(counts, axis=1)]
    out[counts.sum(axis=1) == 0] = overall
    return out


def _data(out: Path) -> tuple[CorpusSegments, CorpusSegments, CorpusSegments]:
    segs = corpus_segments(out)
    tr, te = split_by_recording(segs)
    return segs, segs.subset(tr), segs.subset(te)


def _fit_streamprim(train: CorpusSegments, k: int) -> Any:
    from streamprim.primitives.model import OnlineSettings, PrimitiveModel

    model = PrimitiveModel(
        components=min(F, len(train) - 1),
        clusters=k,
        settings=OnlineSettings.from_dict(train.settings),
    )
    return model.fit(train.vectors, groups=train.recording, labels=train.stimulus)


def _fit_sklearn(train: CorpusSegments, k: int) -> tuple[Any, Any]:
    from sklearn.cluster import KMeans
    from sklearn.decomposition import PCA

    pca = PCA(n_components=min(F, len(train) - 1), svd_solver="full").fit(train.vectors)
    km = KMeans(n_clusters=k, n_init=10, random_state=0).fit(pca.transform(train.vectors))
    return pca, km


def _scores(y: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    from sklearn.metrics import adjusted_rand_score

    return {
        "accuracy": float(np.mean(pred == y)),
        "ari": float(adjusted_rand_score(y, pred)),
    }


# -------------------------------------------------------------------- classification


def bench_peers_classification(quick: bool, out: Path) -> dict[str, Any]:
    begin(quick)
    from streamprim.primitives.classify import Classifier

    segs, train, test = _data(out)
    k = _clusters(len(train))
    y = test.stimulus
    repeat = pick(2, 3, 5)
    res: dict[str, Any] = {
        "corpus": f"{segs.subjects} subjects x {segs.stimuli} stimuli, {segs.recordings} "
        f"recordings",
        "segments": {"all": len(segs), "train": len(train), "test": len(test)},
        "f": min(F, len(train) - 1),
        "k": k,
    }
    methods: dict[str, dict[str, Any]] = {}

    # -- streamprim: clusters labelled by majority stimulus; nearest labelled centroid
    model = _fit_streamprim(train, k)
    clf = Classifier(model)
    lab = _majority(model.labels_, train.stimulus, model.n_clusters_)
    vecs = [np.ascontiguousarray(v) for v in test.vectors]

    def sp_one() -> list[Any]:
        return [lab[clf.project_nearest(v)[1]] for v in vecs]

    pred = np.array(sp_one())
    tm = measure(sp_one, repeat=repeat, number=pick(1, 5, 10))
    methods["streamprim: nearest primitive (cluster -> majority stimulus)"] = {
        **_scores(y, pred),
        "us_per_call": tm["median_s"] / len(vecs) * 1e6,
        "timing": tm,
    }
    p_train = model.project(train.vectors)
    stims = np.unique(train.stimulus)
    cent = np.stack([p_train[train.stimulus == s].mean(axis=0) for s in stims])
    cent_sq = np.einsum("ij,ij->i", cent, cent)

    def sp_cent() -> list[Any]:
        return [stims[np.argmin(cent_sq - 2.0 * (cent @ clf.project_nearest(v)[0]))] for v in vecs]

    pred = np.array(sp_cent())
    tm = measure(sp_cent, repeat=repeat, number=pick(1, 5, 10))
    methods["streamprim: nearest stimulus centroid (projection)"] = {
        **_scores(y, pred),
        "us_per_call": tm["median_s"] / len(vecs) * 1e6,
        "timing": tm,
    }

    # -- scikit-learn PCA + KMeans, naively per call
    pca, km = _fit_sklearn(train, k)
    sk_lab = _majority(km.labels_, train.stimulus, k)
    rows2d = [v[None, :] for v in test.vectors]

    def sk_one() -> list[Any]:
        return [sk_lab[km.predict(pca.transform(r))[0]] for r in rows2d]

    pred = np.array(sk_one())
    tm = measure(sk_one, repeat=repeat)
    methods["scikit-learn PCA + KMeans, per call"] = {
        **_scores(y, pred),
        "us_per_call": tm["median_s"] / len(vecs) * 1e6,
        "timing": tm,
    }
    tm_b = measure(lambda: km.predict(pca.transform(test.vectors)), repeat=repeat)
    methods["scikit-learn PCA + KMeans, whole test set in one call"] = {
        **methods["scikit-learn PCA + KMeans, per call"],
        "us_per_call": tm_b["median_s"] / len(vecs) * 1e6,
        "timing": tm_b,
    }

    # -- tslearn DTW 1-NN
    KNN = _tslearn()
    xs_train, xs_test = train.series(), test.series()
    dtw = KNN(n_neighbors=1, metric="dtw").fit(xs_train, train.stimulus)
    jit_s, _ = once(lambda: dtw.predict(xs_test[:1]))  # numba compiles on the first call
    all_s, pred = once(lambda: dtw.predict(xs_test))
    sub = xs_test[: pick(2, 5, 20)]
    tm = measure(lambda: [dtw.predict(x[None]) for x in sub], repeat=pick(1, 2, 3), warmup=0)
    methods["tslearn DTW 1-NN, per call"] = {
        **_scores(y, np.asarray(pred)),
        "us_per_call": tm["median_s"] / len(sub) * 1e6,
        "timing": tm,
        "first_call_s": jit_s,
        "whole_test_set_us_per_segment": all_s / len(xs_test) * 1e6,
    }
    ref = methods["streamprim: nearest primitive (cluster -> majority stimulus)"]["us_per_call"]
    rows = []
    for name, m in methods.items():
        rows.append(
            {
                "method": name,
                "accuracy": m["accuracy"],
                "ARI": m["ari"],
                "us_per_classification": m["us_per_call"],
                "x_streamprim_time": m["us_per_call"] / ref,
            }
        )
    res["methods"] = methods
    res["table"] = rows
    res["figures"] = _plot_classification(out, rows)
    sp = methods["streamprim: nearest primitive (cluster -> majority stimulus)"]
    dt_ = methods["tslearn DTW 1-NN, per call"]
    sk = methods["scikit-learn PCA + KMeans, per call"]
    res["summary"] = (
        f"{len(test)} held-out segments ({res['corpus']}; train {len(train)}), "
        f"{segs.stimuli}-way "
        f"stimulus classification; f = {res['f']}, k = {k}. streamprim: accuracy "
        f"{sp['accuracy']:.3f}, {sp['us_per_call']:.1f} us per segment; DTW 1-NN: "
        f"{dt_['accuracy']:.3f}, {dt_['us_per_call'] / 1e3:.1f} ms per segment "
        f"(**{dt_['us_per_call'] / sp['us_per_call']:,.0f}x slower**, and its first call "
        f"spends {dt_['first_call_s']:.1f} s compiling); scikit-learn per call: "
        f"{sk['accuracy']:.3f}, {sk['us_per_call']:.0f} us "
        f"(**{sk['us_per_call'] / sp['us_per_call']:.0f}x slower**). Times: median of "
        f"{repeat} passes over the test set after a warm-up (DTW: over "
        f"{len(sub)} segments), one process, default threading."
    )
    _DONE["classification"] = res
    return res


def _plot_classification(out: Path, rows: list[dict[str, Any]]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r["method"].replace(", ", ",\n").replace(": ", ":\n") for r in rows]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 4.8))
    y = np.arange(len(rows))
    ax.barh(y, [r["accuracy"] for r in rows], color="tab:blue", label="accuracy")
    ax.barh(y + 0.35, [r["ARI"] for r in rows], height=0.35, color="tab:orange", label="ARI")
    ax.set_yticks(y + 0.17, names, fontsize=7)
    ax.set_xlim(0, 1)
    ax.set_title("Stimulus classification of held-out segments")
    ax.legend(fontsize=8)
    bx.barh(y, [r["us_per_classification"] for r in rows], color="tab:green")
    bx.set_xscale("log")
    bx.set_yticks(y, [""] * len(rows))
    bx.set_xlabel("us per classification (log)")
    bx.set_title("Time per segment")
    for i, r in enumerate(rows):
        bx.text(r["us_per_classification"], i, f" {r['us_per_classification']:,.0f}", va="center")
    fig.tight_layout()
    name = "peers_classification.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return [name]


# -------------------------------------------------------------------- representation


def _rms(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-segment RMS (degrees) over all values of ``(n, ...)`` arrays."""
    d = (a - b).reshape(a.shape[0], -1)
    return np.sqrt(np.mean(d * d, axis=1))


def _timed(fn: Any) -> tuple[float, Any]:
    """Median seconds of ``fn`` over a few runs after a warm-up, and its result."""
    tm = measure(fn, repeat=pick(1, 3, 3), warmup=1)
    return tm["median_s"], fn()


def bench_peers_representation(quick: bool, out: Path) -> dict[str, Any]:
    begin(quick)
    from scipy.fft import dct, idct

    from streamprim.primitives.pca import fit_pca

    _, train, test = _data(out)
    budgets = [8, 16, 20, 32, 40]
    y = test.series()  # (n, 100, 4)
    n, points = y.shape[0], y.shape[1]
    tt = np.linspace(0.0, 1.0, points)
    pca = fit_pca(train.vectors)
    x = test.vectors
    err: dict[str, dict[int, np.ndarray]] = {"PCA eigenmovements (streamprim)": {}}
    times: dict[str, dict[int, float]] = {"PCA eigenmovements (streamprim)": {}}
    for p in budgets:
        if p > len(train) - 1:
            continue
        e = pca.eigenvectors[:, :p]

        def pca_codec(e: np.ndarray = e) -> np.ndarray:
            return ((x - pca.mean) @ e) @ e.T + pca.mean

        dt, rec = _timed(pca_codec)
        err["PCA eigenmovements (streamprim)"][p] = _rms(rec, x)
        times["PCA eigenmovements (streamprim)"][p] = dt / n

    # DCT-II (orthonormal) per DOF, first m coefficients
    err["DCT basis (scipy.fft)"], times["DCT basis (scipy.fft)"] = {}, {}
    for p in budgets:
        m = p // 4

        def dct_codec(m: int = m) -> np.ndarray:
            c = dct(y, type=2, norm="ortho", axis=1)
            c[:, m:, :] = 0.0
            return idct(c, type=2, norm="ortho", axis=1)

        dt, rec = _timed(dct_codec)
        err["DCT basis (scipy.fft)"][p] = _rms(rec, y)
        times["DCT basis (scipy.fft)"][p] = dt / n

    # ProMP: per-segment weights of f/4 Gaussian basis functions per DOF (ridge, 1e-12)
    from movement_primitives.promp import ProMP

    err["ProMP weights (movement_primitives)"], times["ProMP weights (movement_primitives)"] = (
        {},
        {},
    )
    for p in budgets:
        pm = ProMP(n_dims=4, n_weights_per_dim=p // 4)

        def promp_codec(pm: ProMP = pm, y: np.ndarray = y) -> np.ndarray:
            return np.stack([pm.trajectory_from_weights(tt, pm.weights(tt, s)) for s in y])

        rec = promp_codec()
        err["ProMP weights (movement_primitives)"][p] = _rms(rec, y)
        few = y[: pick(2, 10, 20)]  # the time per segment, on a few of them
        times["ProMP weights (movement_primitives)"][p] = (
            _timed(lambda pm=pm, few=few: promp_codec(pm, few))[0] / few.shape[0]
        )

    # DMP: (f/4 - 2) forcing-term weights per DOF + start + goal = f parameters
    from movement_primitives.dmp import DMP

    n_dmp = min(n, pick(4, 25, 10_000))
    err["DMP (movement_primitives)"], times["DMP (movement_primitives)"] = {}, {}
    for p in budgets:
        nw = p // 4 - 2
        if nw < 2:  # movement_primitives needs at least 2 weights per DOF
            continue

        def dmp_codec(nw: int = nw) -> np.ndarray:
            outs = []
            for s in y[:n_dmp]:
                d = DMP(n_dims=4, execution_time=1.0, dt=1.0 / (points - 1), n_weights_per_dim=nw)
                d.imitate(tt, s)
                t_out, y_out = d.open_loop()
                outs.append(np.stack([np.interp(tt, t_out, y_out[:, j]) for j in range(4)], 1))
            return np.stack(outs)

        dt, rec = once(dmp_codec)
        err["DMP (movement_primitives)"][p] = _rms(rec, y[:n_dmp])
        times["DMP (movement_primitives)"][p] = dt / n_dmp

    rows = []
    for name, by_p in err.items():
        for p, e in by_p.items():
            rows.append(
                {
                    "representation": name,
                    "params_per_segment": p,
                    "median_rms_deg": float(np.median(e)),
                    "mean_rms_deg": float(np.mean(e)),
                    "p90_rms_deg": float(np.quantile(e, 0.9)),
                    "segments": int(e.size),
                    "us_per_segment": times[name][p] * 1e6,
                }
            )
    res: dict[str, Any] = {
        "segments": {"train": len(train), "test": n},
        "budgets": budgets,
        "table": rows,
        "figures": _plot_representation(out, rows),
    }
    by = {(r["representation"], r["params_per_segment"]): r["median_rms_deg"] for r in rows}
    p_ref = 20 if ("PCA eigenmovements (streamprim)", 20) in by else budgets[0]
    parts = [
        f"{name.split(' (')[0]} {by[(name, p_ref)]:.2f} deg" for name in err if (name, p_ref) in by
    ]
    res["summary"] = (
        f"Median RMS reconstruction error of the {n} held-out segments (each DOF resampled to "
        f"100 points; PCA learned on the {len(train)} training segments; DMP on "
        f"{min(n, n_dmp)} segments). At {p_ref} parameters per segment: "
        + ", ".join(parts)
        + ". The PCA basis is learned (its 400 x f matrix and mean are shared by all "
        "segments, not counted per segment); DCT and the RBFs of ProMP and DMP are generic."
    )
    res["median_rms_deg"] = {f"{a} @ {p}": v for (a, p), v in by.items()}
    _DONE["representation"] = res
    return res


def _plot_representation(out: Path, rows: list[dict[str, Any]]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.8))
    for name in dict.fromkeys(r["representation"] for r in rows):
        rr = [r for r in rows if r["representation"] == name]
        ax.plot(
            [r["params_per_segment"] for r in rr],
            [r["median_rms_deg"] for r in rr],
            "-o" if "streamprim" in name else "--s",
            label=name,
        )
    ax.set_yscale("log")
    ax.set_xlabel("parameters per segment")
    ax.set_ylabel("median RMS reconstruction error, deg (log)")
    ax.set_title("Representation: same parameters, held-out segments")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    name = "peers_representation.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return [name]


# ------------------------------------------------------------------------- rejection


def bench_peers_rejection(quick: bool, out: Path) -> dict[str, Any]:
    begin(quick)
    from sklearn.metrics import roc_auc_score, roc_curve

    segs, train, test = _data(out)
    stimuli = np.unique(segs.stimulus)
    n_unknown = 3
    if stimuli.size < n_unknown + 2:
        raise RuntimeError(f"rejection needs >= {n_unknown + 2} stimuli, got {stimuli.size}")
    # the same draw as streamprim.primitives.evaluation.unknown_rejection (model seed 0)
    unknown = np.sort(np.random.default_rng(0).choice(stimuli, n_unknown, replace=False))
    tr_known = train.subset(~np.isin(train.stimulus, unknown))
    te_known = test.subset(~np.isin(test.stimulus, unknown))
    unk = segs.subset(np.isin(segs.stimulus, unknown))
    k = int(max(1, min(len(tr_known), round(_clusters(len(train)) * len(tr_known) / len(train)))))
    probe = np.concatenate([te_known.vectors, unk.vectors])
    truth = np.r_[np.zeros(len(te_known)), np.ones(len(unk))]  # 1 = unknown, to reject
    scores: dict[str, np.ndarray] = {}
    cost: dict[str, float] = {}

    model = _fit_streamprim(tr_known, k)
    dt, d = once(lambda: np.asarray(model.nearest(model.project(probe))[1]))
    scores["streamprim: distance to nearest centroid"] = d
    cost["streamprim: distance to nearest centroid"] = dt / probe.shape[0]

    def subspace() -> np.ndarray:
        resid = probe - model.reconstruct(model.project(probe))
        return np.sqrt(np.mean(resid * resid, axis=1))

    name = "(streamprim arrays) distance from the PCA subspace"
    dt, scores[name] = once(subspace)
    cost[name] = dt / probe.shape[0]
    threshold = float(model.known_threshold)

    pca, km = _fit_sklearn(tr_known, k)
    dt, d = once(lambda: km.transform(pca.transform(probe)).min(axis=1))
    scores["scikit-learn PCA + KMeans: distance to nearest centroid"] = d
    cost["scikit-learn PCA + KMeans: distance to nearest centroid"] = dt / probe.shape[0]

    KNN = _tslearn()
    dtw = KNN(n_neighbors=1, metric="dtw").fit(tr_known.series(), tr_known.stimulus)
    pr_series = np.ascontiguousarray(probe.reshape(probe.shape[0], 4, -1).transpose(0, 2, 1))
    dt, (dist, _) = once(lambda: dtw.kneighbors(pr_series, n_neighbors=1))
    scores["tslearn DTW 1-NN: distance to nearest training segment"] = dist[:, 0]
    cost["tslearn DTW 1-NN: distance to nearest training segment"] = dt / probe.shape[0]

    rows, curves = [], {}
    for name, s in scores.items():
        auc = float(roc_auc_score(truth, s))
        fpr, tpr, _ = roc_curve(truth, s)
        curves[name] = (fpr, tpr, auc)
        rows.append(
            {
                "score": name,
                "roc_auc": auc,
                "us_per_segment": cost.get(name, float("nan")) * 1e6,
            }
        )
    sp_d = scores["streamprim: distance to nearest centroid"]
    at = {
        "threshold_deg": threshold,
        "rule": model.known_rule_.get("rule"),
        "unknown_rejected": float(np.mean(sp_d[truth == 1] > threshold)),
        "known_rejected": float(np.mean(sp_d[truth == 0] > threshold)),
    }
    res: dict[str, Any] = {
        "unknown_stimuli": [int(u) for u in unknown],
        "known_test_segments": len(te_known),
        "unknown_segments": len(unk),
        "train_known_segments": len(tr_known),
        "k": k,
        "streamprim_at_model_threshold": at,
        "table": rows,
        "figures": _plot_rejection(out, curves),
    }
    auc = {r["score"]: r["roc_auc"] for r in rows}
    res["auc"] = auc
    res["summary"] = (
        f"Stimuli {', '.join(map(str, res['unknown_stimuli']))} left out of training "
        f"({len(tr_known)} known training segments, k = {k}); {len(te_known)} held-out "
        f"known segments against {len(unk)} segments of the left-out stimuli. ROC AUC: "
        + ", ".join(f"{n.split(':')[0]} {a:.3f}" for n, a in auc.items())
        + f". At the model's own threshold ({threshold:.1f} deg, rule "
        f"{at['rule']}) streamprim rejects {at['unknown_rejected']:.0%} of the unknown "
        f"segments and {at['known_rejected']:.0%} of the known ones."
    )
    _DONE["rejection"] = res
    return res


def _plot_rejection(out: Path, curves: dict[str, Any]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 5.4))
    for name, (fpr, tpr, auc) in curves.items():
        ax.plot(
            fpr, tpr, "-" if name.startswith("streamprim") else "--", label=f"{name} ({auc:.3f})"
        )
    ax.plot([0, 1], [0, 1], ":", color="grey")
    ax.set_xlabel("known segments rejected (FPR)")
    ax.set_ylabel("unknown segments rejected (TPR)")
    ax.set_title("Rejection of unknown movements (3 of 20 stimuli left out)")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    name = "peers_rejection.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return [name]


# --------------------------------------------------------------------------- verdict


def verdict(cls: dict[str, Any], rep: dict[str, Any], rej: dict[str, Any]) -> dict[str, Any]:
    """Where streamprim is ahead and where it is not, from the three comparisons."""
    m = cls["methods"]
    sp = m["streamprim: nearest primitive (cluster -> majority stimulus)"]
    spc = m["streamprim: nearest stimulus centroid (projection)"]
    dtw = m["tslearn DTW 1-NN, per call"]
    sk = m["scikit-learn PCA + KMeans, per call"]
    ahead: list[str] = []
    behind: list[str] = []
    mixed: list[str] = []

    def put(cond: bool, text: str) -> None:
        (ahead if cond else behind).append(text)

    put(
        sp["us_per_call"] < dtw["us_per_call"],
        f"classification time: {sp['us_per_call']:.1f} us per segment against DTW 1-NN's "
        f"{dtw['us_per_call'] / 1e3:.1f} ms ({dtw['us_per_call'] / sp['us_per_call']:,.0f}x) "
        f"and scikit-learn's per-call {sk['us_per_call']:.0f} us "
        f"({sk['us_per_call'] / sp['us_per_call']:.0f}x)",
    )
    best_sp = max(sp["accuracy"], spc["accuracy"])
    put(
        best_sp >= dtw["accuracy"],
        f"accuracy: streamprim {sp['accuracy']:.3f} (clusters) / {spc['accuracy']:.3f} "
        f"(stimulus centroids) against DTW 1-NN {dtw['accuracy']:.3f} "
        f"(ARI {sp['ari']:.3f} / {spc['ari']:.3f} against {dtw['ari']:.3f})",
    )
    put(
        sp["accuracy"] >= sk["accuracy"] - 0.02,
        f"accuracy against the naive scikit-learn pipeline (the same method): "
        f"{sp['accuracy']:.3f} against {sk['accuracy']:.3f}",
    )
    rows = rep["table"]
    med = {(r["representation"], r["params_per_segment"]): r["median_rms_deg"] for r in rows}
    avg = {(r["representation"], r["params_per_segment"]): r["mean_rms_deg"] for r in rows}
    pca_name = "PCA eigenmovements (streamprim)"
    for p in rep["budgets"]:
        if (pca_name, p) not in med:
            continue
        others = {a: v for (a, q), v in med.items() if q == p and a != pca_name}
        if not others:
            continue
        best = min(others, key=lambda a: others[a])
        text = (
            f"reconstruction at {p} parameters per segment: PCA median {med[(pca_name, p)]:.2f} "
            f"deg (mean {avg[(pca_name, p)]:.2f}) against the best generic basis, "
            f"{best.split(' (')[0]}, {others[best]:.2f} deg (mean {avg[(best, p)]:.2f})"
        )
        better_med = med[(pca_name, p)] <= others[best]
        better_avg = avg[(pca_name, p)] <= avg[(best, p)]
        if better_med == better_avg:
            put(better_med, text)
        else:
            mixed.append(text)
    auc = rej["auc"]
    a_sp = auc["streamprim: distance to nearest centroid"]
    a_dtw = auc["tslearn DTW 1-NN: distance to nearest training segment"]
    a_sk = auc["scikit-learn PCA + KMeans: distance to nearest centroid"]
    put(
        a_sp >= a_dtw,
        f"rejection of unknown movements: ROC AUC {a_sp:.3f} against DTW 1-NN's {a_dtw:.3f}",
    )
    put(
        a_sp >= a_sk - 0.02,
        f"rejection against the naive scikit-learn pipeline: {a_sp:.3f} against {a_sk:.3f}",
    )
    return {"ahead": ahead, "not_ahead": behind, "mixed": mixed}


def bench_peers_verdict(quick: bool, out: Path) -> dict[str, Any]:
    begin(quick)
    cls = _DONE.get("classification") or bench_peers_classification(quick, out)
    rep = _DONE.get("representation") or bench_peers_representation(quick, out)
    rej = _DONE.get("rejection") or bench_peers_rejection(quick, out)
    v = verdict(cls, rep, rej)
    lines = ["**Where streamprim is ahead**", ""]
    lines += [f"- {s}" for s in v["ahead"]] or ["- nowhere in this run"]
    lines += ["", "**Where it is not**", ""]
    lines += [f"- {s}" for s in v["not_ahead"]] or ["- nowhere in this run"]
    if v["mixed"]:
        lines += ["", "**Mixed** (better by one statistic, worse by the other)", ""]
        lines += [f"- {s}" for s in v["mixed"]]
    return {**v, "summary": "\n".join(lines)}


BENCHMARKS = {
    "peers_classification": bench_peers_classification,
    "peers_representation": bench_peers_representation,
    "peers_rejection": bench_peers_rejection,
    "peers_verdict": bench_peers_verdict,
}
