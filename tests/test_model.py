"""The primitive model: PCA as the paper, k-means, position correction, the known/unknown
threshold, and the paper's error identities (eq. 10 and 12)."""

from __future__ import annotations

import numpy as np
import pytest

from streamprim.errors import ModelError, NotFittedError
from streamprim.primitives import evaluation as ev
from streamprim.primitives.classify import Classifier
from streamprim.primitives.model import PrimitiveModel
from streamprim.primitives.pca import fit_kmeans, fit_pca
from streamprim.primitives.vectors import vectorise


def _stroke(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    u = np.linspace(0, 1, n)
    m = 10 * u**3 - 15 * u**4 + 6 * u**5
    return a + (b - a) * m[:, None]


def synthetic(
    n_stimuli: int = 8, n_recordings: int = 48, reps: int = 3, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectors of min-jerk strokes: each stimulus a stroke between two poses; each recording
    (of one stimulus) ``reps`` noisy repetitions. Returns (vectors, groups, labels)."""
    rng = np.random.default_rng(seed)
    protos = [(rng.uniform(-30, 90, 4), rng.uniform(-30, 90, 4)) for _ in range(n_stimuli)]
    vecs, groups, labels = [], [], []
    for r in range(n_recordings):
        s = r % n_stimuli
        a, b = protos[s]
        for _ in range(reps):
            n = int(rng.integers(15, 45))
            seg = _stroke(a + rng.normal(0, 4, 4), b + rng.normal(0, 4, 4), n)
            seg += rng.normal(0, 0.3, seg.shape)
            vecs.append(vectorise(seg))
            groups.append(r)
            labels.append(s)
    return np.array(vecs), np.array(groups), np.array(labels)


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return synthetic()


@pytest.fixture(scope="module")
def fitted(data: tuple[np.ndarray, np.ndarray, np.ndarray]) -> PrimitiveModel:
    v, g, lab = data
    return PrimitiveModel(components=10, clusters=12).fit(v, groups=g, labels=lab)


def test_constructor_only_stores_parameters_and_use_before_fit_raises() -> None:
    m = PrimitiveModel(components=7, clusters=3, points=50, seed=4)
    assert (m.components, m.clusters, m.points, m.seed) == (7, 3, 50, 4)
    assert not hasattr(m, "components_")
    for use in (
        lambda: m.project(np.zeros(200)),
        lambda: m.nearest(np.zeros(7)),
        lambda: m.known_threshold,
        lambda: m.model_id,
        lambda: m.save("never.npz"),
        lambda: Classifier(m),
    ):
        with pytest.raises(NotFittedError, match="not fitted"):
            use()


def test_clone_copies_parameters_not_the_fit(fitted: PrimitiveModel) -> None:
    c = fitted.clone(clusters=5)
    assert c.clusters == 5
    assert c.components == fitted.components
    assert not hasattr(c, "components_")
    with pytest.raises(ModelError, match="unknown model parameters"):
        fitted.clone(colours=3)


def test_pca_is_the_paper_s(data: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    v = data[0]
    pca = fit_pca(v)
    n = v.shape[0]
    np.testing.assert_allclose(pca.mean, v.sum(axis=0) / n)  # eq. 2
    k = (v - pca.mean).T @ (v - pca.mean) / n  # eq. 3: divided by N
    np.testing.assert_allclose(
        pca.eigenvectors @ np.diag(pca.eigenvalues) @ pca.eigenvectors.T, k, atol=1e-8
    )
    assert np.all(np.diff(pca.eigenvalues) <= 0)  # sorted descending
    np.testing.assert_allclose(pca.eigenvectors.T @ pca.eigenvectors, np.eye(400), atol=1e-10)


def test_projection_error_is_the_sum_of_the_dropped_eigenvalues(
    data: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    # eq. 10, on the training set, for several f
    v = data[0]
    for f in (2, 5, 10, 20):
        m = PrimitiveModel(components=f, clusters=4, known_rule="fixed", known_threshold=1.0)
        m.fit(v)
        err = ev.squared_errors(m, v)["projection"].mean()
        assert err == pytest.approx(ev.projection_mse(m.eigenvalues_, f), rel=1e-9)
        assert ev.projection_mse(m.eigenvalues_, f) == pytest.approx(m.eigenvalues_[f:].sum())


@pytest.mark.parametrize("mode", ["none", "midpoint", "endpoints"])
def test_projection_and_clustering_errors_add_up(
    data: tuple[np.ndarray, np.ndarray, np.ndarray], mode: str
) -> None:
    # eq. 9 and 12: orthogonal parts, per segment and on average, train or new data
    v = data[0]
    m = PrimitiveModel(
        components=10,
        clusters=12,
        position_correction=mode,
        known_rule="fixed",
        known_threshold=1.0,
    ).fit(v[:100])
    for x in (v[:100], v[100:]):
        e = ev.squared_errors(m, x)
        np.testing.assert_allclose(e["total"], e["projection"] + e["clustering"], rtol=1e-9)
    e = ev.squared_errors(m, v[:100])
    assert e["clustering"].mean() == pytest.approx(m.inertia_ / 100, rel=1e-9)  # eq. 11


def test_kmeans_is_seeded_and_numbered_by_cluster_size(fitted: PrimitiveModel) -> None:
    sizes = fitted.cluster_sizes_
    assert sizes.sum() == fitted.n_segments_
    assert np.all(np.diff(sizes) <= 0)
    p = np.random.default_rng(3).normal(size=(60, 5))
    a, b = fit_kmeans(p, 6, seed=2), fit_kmeans(p, 6, seed=2)
    assert np.array_equal(a.centroids, b.centroids)
    with pytest.raises(ModelError, match="exceeds the number of segments"):
        fit_kmeans(p, 61)


def test_more_clusters_than_segments_is_refused(
    data: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    with pytest.raises(ModelError, match="exceeds the number of training segments N=20"):
        PrimitiveModel(components=5, clusters=21).fit(data[0][:20])


def test_fitting_twice_gives_identical_arrays(
    data: tuple[np.ndarray, np.ndarray, np.ndarray], fitted: PrimitiveModel
) -> None:
    v, g, lab = data
    again = PrimitiveModel(components=10, clusters=12).fit(v, groups=g, labels=lab)
    for name in ("mean_", "eigenvalues_", "components_", "centroids_"):
        assert np.array_equal(getattr(again, name), getattr(fitted, name))
    assert again.known_threshold == fitted.known_threshold
    assert again.model_id == fitted.model_id


def test_nearest_is_the_brute_force_nearest_centroid(
    data: tuple[np.ndarray, np.ndarray, np.ndarray], fitted: PrimitiveModel
) -> None:
    p = fitted.project(data[0])
    idx, dist = fitted.nearest(p)
    d = np.linalg.norm(p[:, None, :] - fitted.centroids_[None], axis=2)
    assert np.array_equal(idx, d.argmin(axis=1))
    np.testing.assert_allclose(dist, d.min(axis=1), rtol=1e-12)
    one = fitted.nearest(p[3])
    assert one == (int(idx[3]), pytest.approx(float(dist[3])))


def test_classifier_hot_path_matches_the_model(
    data: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    v = data[0]
    for mode in ("none", "midpoint", "endpoints"):
        m = PrimitiveModel(components=10, clusters=12, position_correction=mode).fit(v)
        clf = Classifier(m)
        for x in v[:10]:
            p, j, d = clf.project_nearest(x)
            np.testing.assert_allclose(p, m.project(x), atol=1e-9)
            assert (j, d) == (m.nearest(m.project(x))[0], pytest.approx(m.nearest(p)[1]))


def test_reconstruction_is_mean_plus_eigenvectors_times_coefficients(
    fitted: PrimitiveModel, data: tuple[np.ndarray, np.ndarray, np.ndarray]
) -> None:
    p = fitted.project(data[0][:5])
    np.testing.assert_allclose(
        fitted.reconstruct(p), p @ fitted.components_ + fitted.mean_, rtol=1e-12
    )
    # projecting a reconstruction gives the coefficients back (E_f^T E_f = I)
    np.testing.assert_allclose(fitted.project(fitted.reconstruct(p)), p, atol=1e-8)


def test_position_correction_separates_where_from_shape() -> None:
    # the same stroke shape at two places: with correction the model sees one shape
    base = _stroke(np.array([0.0, 0, 0, 20]), np.array([40.0, 10, -20, 60]), 30)
    rng = np.random.default_rng(1)
    vecs = [
        vectorise(base + rng.uniform(-40, 40, 4) + rng.normal(0, 0.2, base.shape))
        for _ in range(30)
    ]
    v = np.array(vecs)
    for mode in ("midpoint", "endpoints"):
        m = PrimitiveModel(
            components=3,
            clusters=2,
            position_correction=mode,
            known_rule="fixed",
            known_threshold=1.0,
        ).fit(v)
        none = PrimitiveModel(
            components=3, clusters=2, known_rule="fixed", known_threshold=1.0
        ).fit(v)
        e_pc = ev.squared_errors(m, v)["total"].mean()
        e_none = ev.squared_errors(none, v)["total"].mean()
        assert e_pc < 0.05 * e_none
    # endpoints: every reconstruction starts and ends at the segment's own poses
    m = PrimitiveModel(
        components=3,
        clusters=2,
        position_correction="endpoints",
        known_rule="fixed",
        known_threshold=1.0,
    ).fit(v)
    start, end = v.reshape(30, 4, 100)[:, :, 0], v.reshape(30, 4, 100)[:, :, -1]
    rec = m.reconstruct(m.centroids_[m.nearest(m.project(v))[0]], start, end).reshape(30, 4, 100)
    np.testing.assert_allclose(rec[:, :, 0], start, atol=1e-9)
    np.testing.assert_allclose(rec[:, :, -1], end, atol=1e-9)
    with pytest.raises(ModelError, match="start and end poses"):
        m.reconstruct(m.centroids_[0])


def test_known_threshold_by_youden_with_labels(fitted: PrimitiveModel) -> None:
    rule = fitted.known_rule_
    assert rule["rule"] == "youden"
    assert len(rule["unknown_stimuli"]) == 3
    assert 0.5 <= rule["auc"] <= 1.0
    assert fitted.known_threshold > 0


def test_known_threshold_by_held_out_quantile_without_labels(
    data: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    v, g, _ = data
    m = PrimitiveModel(components=10, clusters=12, known_quantile=0.9).fit(v, groups=g)
    assert m.known_rule_["rule"] == "quantile"
    assert m.known_rule_["quantile"] == 0.9
    # new recordings of the same movements: about 90 % of their segments are known
    new = synthetic(n_recordings=96)[0][v.shape[0] :]
    known = np.asarray(m.nearest(m.project(new))[1]) <= m.known_threshold
    assert 0.75 <= known.mean() <= 1.0
    fixed = PrimitiveModel(components=10, clusters=12, known_threshold=7.5).fit(v)
    assert fixed.known_threshold == 7.5
    assert fixed.known_rule_ == {"rule": "fixed"}


def test_bad_training_input_is_refused() -> None:
    m = PrimitiveModel(components=3, clusters=2)
    with pytest.raises(ModelError, match=r"expected \(N, 400\)"):
        m.fit(np.zeros((10, 399)))
    with pytest.raises(ModelError, match="NaN"):
        m.fit(np.full((10, 400), np.nan))
    with pytest.raises(ModelError, match="position_correction"):
        PrimitiveModel(position_correction="centre", clusters=2).fit(np.zeros((10, 400)))
    with pytest.raises(ModelError, match="components f=500"):
        PrimitiveModel(components=500, clusters=2).fit(np.zeros((10, 400)))
