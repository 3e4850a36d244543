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
  (predicted against true stimulus) and time per classification as ratios to streamprim;
  then accuracy in a harder, data-poor case: one subject's segments train, all the other
  subjects' test. k is the default model's 100 on the full corpus, scaled with the
  training set on smaller ones, never below the number of stimuli.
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
* ``peers_verdict``: where streamprim is ahead, level, or not, with the numbers.

Every method runs in one process on one thread (threadpoolctl limits BLAS and OpenMP), so
the times compare like with like.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._data import CorpusSegments, begin, corpus_segments, pick, split_by_recording
from benchmarks._peers_common import dct_reconstruct, promp_reconstruct
from benchmarks._timing import measure, once

F = 30  # the paper's and the default model's number of eigenmovements
_DONE: dict[str, dict[str, Any]] = {}  # results of this run, for the verdict


def _clusters(n_train: int, stimuli: int) -> int:
    """k: the default model's 100 on the full corpus (~4 training segments per cluster),
    scaled down with the training set on smaller ones, but never below the number of
    stimuli (a cluster labelled by its majority stimulus cannot name more stimuli than
    there are clusters) nor above the number of training segments."""
    return int(min(n_train, max(stimuli, min(100, n_train // 4))))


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


SP_CLUSTERS = "streamprim: nearest primitive (cluster -> majority stimulus)"
SP_CENTROIDS = "streamprim: nearest stimulus centroid (projection)"
SK_PER_CALL = "scikit-learn PCA + KMeans, per call"
SK_BATCH = "scikit-learn PCA + KMeans, whole test set in one call"
DTW_1NN = "tslearn DTW 1-NN, per call"


class _Fitted:
    """The four classifiers fitted on one training set, with batch predictors.

    ``_fit_model`` and ``_fit_dtw`` are the hooks a variant overrides (the real-movement
    benchmark: its own f, a windowed and pruned DTW)."""

    def _fit_model(self, train: CorpusSegments, k: int) -> Any:
        return _fit_streamprim(train, k)

    def _fit_dtw(self, train: CorpusSegments) -> Any:
        return _tslearn()(n_neighbors=1, metric="dtw").fit(train.series(), train.stimulus)

    def __init__(self, train: CorpusSegments, k: int) -> None:
        from streamprim.primitives.classify import Classifier

        self.k = k
        self.model = self._fit_model(train, k)
        self.clf = Classifier(self.model)
        self.lab = _majority(self.model.labels_, train.stimulus, self.model.n_clusters_)
        p_train = self.model.project(train.vectors)
        self.stims = np.unique(train.stimulus)
        self.cent = np.stack([p_train[train.stimulus == s].mean(axis=0) for s in self.stims])
        self.cent_sq = np.einsum("ij,ij->i", self.cent, self.cent)
        self.pca, self.km = _fit_sklearn(train, k)
        self.sk_lab = _majority(self.km.labels_, train.stimulus, k)
        self.dtw = self._fit_dtw(train)

    # one segment at a time, as the live path classifies
    def sp_one(self, v: np.ndarray) -> Any:
        return self.lab[self.clf.project_nearest(v)[1]]

    def sp_cent_one(self, v: np.ndarray) -> Any:
        p = self.clf.project_nearest(v)[0]
        return self.stims[np.argmin(self.cent_sq - 2.0 * (self.cent @ p))]

    def sk_one(self, row: np.ndarray) -> Any:
        return self.sk_lab[self.km.predict(self.pca.transform(row))[0]]

    def predict_all(self, test: CorpusSegments) -> dict[str, np.ndarray]:
        vecs = [np.ascontiguousarray(v) for v in test.vectors]
        return {
            SP_CLUSTERS: np.array([self.sp_one(v) for v in vecs]),
            SP_CENTROIDS: np.array([self.sp_cent_one(v) for v in vecs]),
            SK_PER_CALL: self.sk_lab[self.km.predict(self.pca.transform(test.vectors))],
            DTW_1NN: np.asarray(self.dtw.predict(test.series())),
        }


def bench_peers_classification(quick: bool, out: Path) -> dict[str, Any]:
    begin(quick)
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        return _classification(out)


def _classification(out: Path) -> dict[str, Any]:
    segs, train, test = _data(out)
    k = _clusters(len(train), segs.stimuli)
    repeat = pick(2, 3, 5)
    res: dict[str, Any] = {
        "corpus": f"{segs.subjects} subjects x {segs.stimuli} stimuli, {segs.recordings} "
        f"recordings",
        "segments": {"all": len(segs), "train": len(train), "test": len(test)},
        "f": min(F, len(train) - 1),
        "k": k,
    }
    fitted = _Fitted(train, k)
    jit_s, _ = once(lambda: fitted.dtw.predict(test.series()[:1]))  # numba compiles here
    preds = fitted.predict_all(test)
    methods: dict[str, dict[str, Any]] = {n: _scores(test.stimulus, p) for n, p in preds.items()}
    methods[SK_BATCH] = dict(methods[SK_PER_CALL])

    # -- time per classification, one segment per call
    vecs = [np.ascontiguousarray(v) for v in test.vectors]
    rows2d = [v[None, :] for v in test.vectors]
    series = test.series()[: pick(2, 5, 20)]
    number = pick(1, 5, 10)
    timings = {
        SP_CLUSTERS: (
            measure(lambda: [fitted.sp_one(v) for v in vecs], repeat=repeat, number=number),
            len(vecs),
        ),
        SP_CENTROIDS: (
            measure(lambda: [fitted.sp_cent_one(v) for v in vecs], repeat=repeat, number=number),
            len(vecs),
        ),
        SK_PER_CALL: (
            measure(lambda: [fitted.sk_one(r) for r in rows2d], repeat=repeat),
            len(vecs),
        ),
        SK_BATCH: (
            measure(lambda: fitted.km.predict(fitted.pca.transform(test.vectors)), repeat=repeat),
            len(vecs),
        ),
        DTW_1NN: (
            measure(
                lambda: [fitted.dtw.predict(x[None]) for x in series],
                repeat=pick(1, 2, 3),
                warmup=0,
            ),
            len(series),
        ),
    }
    for name, (tm, n) in timings.items():
        methods[name]["us_per_call"] = tm["median_s"] / n * 1e6
        methods[name]["timing"] = tm
    methods[DTW_1NN]["first_call_s"] = jit_s

    # -- a harder, data-poor case: one subject's segments train, every other subject's test
    one = segs.subset(segs.subject == segs.subject.min())
    rest = segs.subset(segs.subject != segs.subject.min())
    k1 = _clusters(len(one), segs.stimuli)
    preds1 = _Fitted(one, k1).predict_all(rest)
    scen = {n: _scores(rest.stimulus, p) for n, p in preds1.items()}
    res["one_subject_trains"] = {
        "train_segments": len(one),
        "test_segments": len(rest),
        "k": k1,
        "methods": scen,
    }
    ref = methods[SP_CLUSTERS]["us_per_call"]
    rows = []
    for name in (SP_CLUSTERS, SP_CENTROIDS, SK_PER_CALL, SK_BATCH, DTW_1NN):
        m = methods[name]
        row = {
            "method": name,
            "accuracy": m["accuracy"],
            "ARI": m["ari"],
            "us_per_classification": m["us_per_call"],
            "x_streamprim_time": m["us_per_call"] / ref,
        }
        sc = scen.get(name)
        row["accuracy_one_subject_trains"] = sc["accuracy"] if sc else None
        rows.append(row)
    res["methods"] = methods
    res["table"] = rows
    res["figures"] = _plot_classification(out, rows)
    sp, dt_, sk = methods[SP_CLUSTERS], methods[DTW_1NN], methods[SK_PER_CALL]
    res["summary"] = (
        f"{len(test)} held-out segments ({res['corpus']}; 75/25 by recording, train "
        f"{len(train)}), {segs.stimuli}-way stimulus classification; f = {res['f']}, "
        f"k = {k}. Accuracy: streamprim {sp['accuracy']:.3f} (clusters) / "
        f"{methods[SP_CENTROIDS]['accuracy']:.3f} (stimulus centroids), DTW 1-NN "
        f"{dt_['accuracy']:.3f}, scikit-learn {sk['accuracy']:.3f}. Time per segment: "
        f"streamprim {sp['us_per_call']:.1f} us; DTW 1-NN {dt_['us_per_call'] / 1e3:.1f} ms "
        f"(**{dt_['us_per_call'] / sp['us_per_call']:,.0f}x**; its first call also spends "
        f"{jit_s:.1f} s compiling); scikit-learn per call {sk['us_per_call']:.0f} us "
        f"(**{sk['us_per_call'] / sp['us_per_call']:.0f}x**). Harder case, one subject's "
        f"{len(one)} segments train (k = {k1}) and the other {len(rest)} test: "
        + ", ".join(
            f"{n.split(' (')[0].split(',')[0]} {m['accuracy']:.3f}" for n, m in scen.items()
        )
        + f". Times: median of {repeat} passes over the test set after a warm-up (DTW: "
        f"{len(series)} segments), one process, one thread (BLAS/OpenMP limited to 1)."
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
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        return _representation(out)


def _representation(out: Path) -> dict[str, Any]:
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
            return dct_reconstruct(y, m)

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
            return promp_reconstruct(y, pm.n_weights_per_dim, pm)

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
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        return _rejection(out)


def _rejection(out: Path) -> dict[str, Any]:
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
    k_full = _clusters(len(train), segs.stimuli)
    k = int(max(1, min(len(tr_known), round(k_full * len(tr_known) / len(train)))))
    probe = np.concatenate([te_known.vectors, unk.vectors])
    truth = np.r_[np.zeros(len(te_known)), np.ones(len(unk))]  # 1 = unknown, to reject
    scores: dict[str, np.ndarray] = {}
    cost: dict[str, float] = {}

    from streamprim.primitives.classify import Classifier

    # scores of every probe segment (batch), then the time of one score per call, as
    # the live path asks for it (DTW: on a few segments)
    SP, SUB = (
        "streamprim: distance to nearest centroid",
        "(streamprim arrays) distance from the PCA subspace",
    )
    SK, DT = (
        "scikit-learn PCA + KMeans: distance to nearest centroid",
        "tslearn DTW 1-NN: distance to nearest training segment",
    )
    model = _fit_streamprim(tr_known, k)
    clf = Classifier(model)
    scores[SP] = np.asarray(model.nearest(model.project(probe))[1])
    resid = probe - model.reconstruct(model.project(probe))
    scores[SUB] = np.sqrt(np.mean(resid * resid, axis=1))
    threshold = float(model.known_threshold)
    pca, km = _fit_sklearn(tr_known, k)
    scores[SK] = km.transform(pca.transform(probe)).min(axis=1)
    dtw = _tslearn()(n_neighbors=1, metric="dtw").fit(tr_known.series(), tr_known.stimulus)
    pr_series = np.ascontiguousarray(probe.reshape(probe.shape[0], 4, -1).transpose(0, 2, 1))
    scores[DT] = dtw.kneighbors(pr_series, n_neighbors=1)[0][:, 0]

    vecs = [np.ascontiguousarray(v) for v in probe]
    rows2d = [v[None, :] for v in probe]
    few = pr_series[: pick(2, 5, 20)]

    def sub_one(v: np.ndarray) -> float:
        p = clf.project_nearest(v)[0]
        r = v - (p @ model.components_ + model.mean_)
        return float(np.sqrt(r @ r / r.size))

    repeat = pick(1, 3, 5)
    per_call = {
        SP: (measure(lambda: [clf.project_nearest(v)[2] for v in vecs], repeat=repeat), len(vecs)),
        SUB: (measure(lambda: [sub_one(v) for v in vecs], repeat=repeat), len(vecs)),
        SK: (
            measure(lambda: [km.transform(pca.transform(r)).min() for r in rows2d], repeat=repeat),
            len(vecs),
        ),
        DT: (
            measure(
                lambda: [dtw.kneighbors(x[None], n_neighbors=1) for x in few],
                repeat=pick(1, 2, 3),
                warmup=0,
            ),
            len(few),
        ),
    }
    cost = {n: tm["median_s"] / c for n, (tm, c) in per_call.items()}

    rows, curves = [], {}
    for name, s in scores.items():
        auc = float(roc_auc_score(truth, s))
        fpr, tpr, _ = roc_curve(truth, s)
        curves[name] = (fpr, tpr, auc)
        rows.append(
            {
                "score": name,
                "roc_auc": auc,
                "us_per_segment_per_call": cost[name] * 1e6,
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
        "stimuli": int(stimuli.size),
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


LEVEL = 0.005
"""Accuracies, ARIs and AUCs closer than this count as level (a fraction, 0.5 points)."""


def verdict(cls: dict[str, Any], rep: dict[str, Any], rej: dict[str, Any]) -> dict[str, Any]:
    """Where streamprim is ahead, level, behind, or mixed, from the three comparisons."""
    m = cls["methods"]
    sp, spc, dtw, sk = m[SP_CLUSTERS], m[SP_CENTROIDS], m[DTW_1NN], m[SK_PER_CALL]
    out: dict[str, list[str]] = {"ahead": [], "level": [], "not_ahead": [], "mixed": []}

    def put(
        ours: float,
        theirs: float,
        text: str,
        *,
        higher_is_better: bool = True,
        compared: str | None = None,
    ) -> None:
        diff = (ours - theirs) if higher_is_better else (theirs - ours)
        if compared is not None:  # the exact comparison that placed it, signed
            text += (
                f"; compared: {compared}, {ours:.3f} - {theirs:.3f} = {ours - theirs:+.3f} "
                f"({100 * (ours - theirs):+.1f} points)"
            )
        if abs(ours - theirs) < LEVEL:
            out["level"].append(text)
        else:
            out["ahead" if diff > 0 else "not_ahead"].append(text)

    put(
        dtw["us_per_call"],
        sp["us_per_call"],
        f"classification time: {sp['us_per_call']:.1f} us per segment against DTW 1-NN's "
        f"{dtw['us_per_call'] / 1e3:.1f} ms ({dtw['us_per_call'] / sp['us_per_call']:,.0f}x) "
        f"and the naive scikit-learn pipeline's {sk['us_per_call']:.0f} us "
        f"({sk['us_per_call'] / sp['us_per_call']:.0f}x); DTW's first call also compiles for "
        f"{dtw['first_call_s']:.1f} s",
    )

    def better(clusters: dict[str, Any], centroids: dict[str, Any]) -> tuple[float, str]:
        """The better of streamprim's two variants, and which it is."""
        if clusters["accuracy"] >= centroids["accuracy"]:
            return float(clusters["accuracy"]), "streamprim's better variant (clusters)"
        return float(centroids["accuracy"]), "streamprim's better variant (stimulus centroids)"

    best, which = better(sp, spc)
    put(
        best,
        dtw["accuracy"],
        f"accuracy, 75/25 by recording: streamprim {sp['accuracy']:.3f} (clusters) / "
        f"{spc['accuracy']:.3f} (stimulus centroids) against DTW 1-NN {dtw['accuracy']:.3f} "
        f"and scikit-learn {sk['accuracy']:.3f} (ARI {sp['ari']:.3f} / {spc['ari']:.3f}, "
        f"{dtw['ari']:.3f}, {sk['ari']:.3f})",
        compared=f"{which} minus DTW 1-NN",
    )
    one = cls.get("one_subject_trains")
    if one:
        o = one["methods"]
        best1, which1 = better(o[SP_CLUSTERS], o[SP_CENTROIDS])
        put(
            best1,
            o[DTW_1NN]["accuracy"],
            f"accuracy when one subject's {one['train_segments']} segments train and the "
            f"others' {one['test_segments']} test: streamprim {o[SP_CLUSTERS]['accuracy']:.3f}"
            f" (clusters, k = {one['k']}) / {o[SP_CENTROIDS]['accuracy']:.3f} (stimulus "
            f"centroids) against DTW 1-NN {o[DTW_1NN]['accuracy']:.3f} and scikit-learn "
            f"{o[SK_PER_CALL]['accuracy']:.3f}",
            compared=f"{which1} minus DTW 1-NN",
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
        b = min(others, key=lambda a: others[a])
        text = (
            f"reconstruction with {p} parameters per segment: PCA median "
            f"{med[(pca_name, p)]:.2f} deg (mean {avg[(pca_name, p)]:.2f}) against the best "
            f"generic basis, {b.split(' (')[0]}, {others[b]:.2f} deg (mean {avg[(b, p)]:.2f})"
        )
        better_med = med[(pca_name, p)] < others[b]
        better_avg = avg[(pca_name, p)] < avg[(b, p)]
        if better_med == better_avg:
            out["ahead" if better_med else "not_ahead"].append(text)
        else:
            out["mixed"].append(text)
    auc = rej["auc"]
    a_sp = auc["streamprim: distance to nearest centroid"]
    a_dtw = auc["tslearn DTW 1-NN: distance to nearest training segment"]
    a_sk = auc["scikit-learn PCA + KMeans: distance to nearest centroid"]
    put(
        a_sp,
        a_dtw,
        f"rejection of unknown movements (3 of {rej.get('stimuli', 20)} stimuli left out): "
        f"ROC AUC {a_sp:.3f} against DTW 1-NN's {a_dtw:.3f}",
        compared="streamprim minus DTW 1-NN",
    )
    put(
        a_sp,
        a_sk,
        f"rejection against the naive scikit-learn pipeline (the same score): ROC AUC "
        f"{a_sp:.3f} against {a_sk:.3f}",
        compared="streamprim minus scikit-learn",
    )
    return out


def bench_peers_verdict(quick: bool, out: Path) -> dict[str, Any]:
    begin(quick)
    cls = _DONE.get("classification") or bench_peers_classification(quick, out)
    rep = _DONE.get("representation") or bench_peers_representation(quick, out)
    rej = _DONE.get("rejection") or bench_peers_rejection(quick, out)
    v = verdict(cls, rep, rej)
    titles = {
        "ahead": "Where streamprim is ahead",
        "level": "Where it is level (closer than 0.5 points either way; the signed "
        "difference is given)",
        "not_ahead": "Where it is not ahead",
        "mixed": "Mixed (better by the median, worse by the mean, or the reverse)",
    }
    lines: list[str] = []
    for key, title in titles.items():
        if v[key] or key in ("ahead", "not_ahead"):
            lines += [f"**{title}**", ""]
            lines += [f"- {s}" for s in v[key]] or ["- nowhere in this run"]
            lines.append("")
    return {**v, "summary": "\n".join(lines).rstrip()}


BENCHMARKS = {
    "peers_classification": bench_peers_classification,
    "peers_representation": bench_peers_representation,
    "peers_rejection": bench_peers_rejection,
    "peers_verdict": bench_peers_verdict,
}
