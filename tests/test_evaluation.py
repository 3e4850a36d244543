"""The paper's evaluation on a small corpus through the real online path, and the parts
beyond the paper; batch classification agrees with the evaluation."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from streamprim.corpus import generate
from streamprim.primitives import evaluation as ev
from streamprim.primitives.classify import classify_recording
from streamprim.primitives.report import format_text, write_report
from streamprim.primitives.training import (
    TrainingResult,
    load_inputs,
    split_inputs,
    train,
)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("corpus")
    generate(out, subjects=3, stimuli=6, seed=0)
    return out


@pytest.fixture(scope="module")
def trained(corpus: Path) -> tuple[TrainingResult, list[Any], list[Any]]:
    inputs = load_inputs([corpus])
    tr, te = split_inputs(inputs, 0.25, seed=0)
    res = train(tr, components=10, clusters=10, seed=0)
    return res, tr, te


@pytest.fixture(scope="module")
def run(trained: tuple[TrainingResult, list[Any], list[Any]]) -> ev.EvaluationRun:
    res, tr, te = trained
    return ev.run_evaluation(res.model, te, tr)


def test_split_by_recording_is_seeded_and_disjoint() -> None:
    groups = np.repeat(np.arange(20), 3)
    a = ev.split_groups(groups, 0.75, np.random.default_rng(0))
    b = ev.split_groups(groups, 0.75, np.random.default_rng(0))
    assert np.array_equal(a, b)
    assert len(set(groups[a])) == 15
    assert not set(groups[a]) & set(groups[~a])


def test_youden_threshold_separates_what_can_be_separated() -> None:
    thr, stats = ev.youden_threshold(np.array([1.0, 2.0, 3.0]), np.array([5.0, 6.0]))
    assert 3.0 < thr < 5.0
    assert stats["auc"] == 1.0
    assert (stats["tpr"], stats["fpr"]) == (1.0, 0.0)
    _, mixed = ev.youden_threshold(np.array([1.0, 4.0]), np.array([2.0, 5.0]))
    assert mixed["auc"] == 0.75


def test_cluster_agreement_has_its_known_values() -> None:
    """ARI and NMI (arithmetic normalisation) on labellings worked out by hand."""
    same = ev.cluster_agreement([0, 0, 1, 1, 2, 2], [5, 5, 3, 3, 9, 9])  # renamed clusters
    assert same == {"ari": 1.0, "nmi": 1.0}
    # a stimulus split over two clusters. Of the 6 pairs, 2 share a stimulus, 1 a cluster,
    # 1 both: ARI = (1 - 2 * 1 / 6) / ((2 + 1) / 2 - 2 * 1 / 6) = 4 / 7. The cluster fixes
    # the stimulus, so MI = H(stimulus) = ln 2; H(cluster) = 1.5 ln 2: NMI = 1 / 1.25
    split = ev.cluster_agreement([0, 0, 1, 1], [0, 0, 1, 2])
    assert split["ari"] == pytest.approx(4 / 7, abs=1e-12)
    assert split["nmi"] == pytest.approx(0.8, abs=1e-12)
    # clusters that say nothing about the stimulus: MI = 0, ARI below chance
    none = ev.cluster_agreement([0, 0, 1, 1], [0, 1, 0, 1])
    assert none["ari"] == pytest.approx(-0.5, abs=1e-12)
    assert none["nmi"] == pytest.approx(0.0, abs=1e-12)


def _auc(d_known: list[float], d_unknown: list[float]) -> float:
    """ROC AUC by its definition: the chance that an unknown segment lies farther than a
    known one (ties half)."""
    k, u = np.asarray(d_known)[:, None], np.asarray(d_unknown)[None, :]
    return float(np.mean((u > k) + 0.5 * (u == k)))


def test_training_tables_are_the_paper_s_identities(
    trained: tuple[TrainingResult, list[Any], list[Any]],
) -> None:
    res = trained[0]
    m, tm = res.model, res.model.training_metrics
    ev_ = m.eigenvalues_
    for row in tm["table1"]:
        assert row["mse_p"] == pytest.approx(float(ev_[row["f"] :].sum()))
    n = len(res.segments)
    by_k = {r["k"]: r for r in tm["table2"]}
    assert by_k[10]["mse_c"] == pytest.approx(m.inertia_ / n)  # the model's own k
    assert by_k[170]["mse_c"] is None  # more clusters than segments: no value
    mse_p = ev.projection_mse(ev_, m.n_components_)
    for r in tm["table3"]:
        if r["total"] is not None:
            assert r["total"] == pytest.approx(mse_p + by_k[r["k"]]["mse_c"])
            assert r["theta_deg"] == pytest.approx(math.sqrt(r["total"] / 400))
    # and they hold for the segments themselves (eq. 10, 12)
    err = ev.squared_errors(m, res.segments.vectors)
    assert err["projection"].mean() == pytest.approx(mse_p, rel=1e-9)
    assert err["total"].mean() == pytest.approx(mse_p + m.inertia_ / n, rel=1e-9)


def test_evaluation_reports_tables_for_both_segmenters_and_both_sets(
    run: ev.EvaluationRun,
) -> None:
    r = run.result
    assert r["test"]["segments"] > 0
    assert r["train"]["segments"] == run.model.n_segments_
    for key in ("median_rms_deg", "projection_median_rms_deg"):
        assert r["test"][key] > 0
    # reconstruction from f coefficients beats reconstruction from a centroid
    assert r["test"]["projection_median_rms_deg"] < r["test"]["median_rms_deg"]
    seg2, seg1 = r["tables"]["seg2"], r["tables"]["seg1"]
    assert seg1["segments"] > 0
    # --train is the training set: the SEG-2 table is the model's own
    np.testing.assert_allclose(
        [row["mse_p"] for row in seg2["table1"]],
        [row["mse_p"] for row in run.model.training_metrics["table1"]],
        rtol=1e-9,
        atol=1e-6,  # beyond the rank of a small training set both are rounding noise
    )
    assert {row["f"] for row in seg1["table1"]} == {10, 20, 30, 40}
    text = format_text(r)
    for needle in ("Table 1.", "Table 2.", "Table 3.", "median RMS error", "ROC AUC"):
        assert needle in text


def test_batch_classification_agrees_with_the_evaluation(
    run: ev.EvaluationRun, trained: tuple[TrainingResult, list[Any], list[Any]]
) -> None:
    # what `streamprim classify` prints is what the evaluation measured, segment by segment
    te = trained[2]
    msgs = [m for i in te for m in classify_recording(i.recording, run.model)]
    assert len(msgs) == run.result["test"]["segments"]
    np.testing.assert_allclose(
        sorted(m.reconstruction_rms_deg for m in msgs),
        sorted(run.result["test"]["rms_deg"]),
        rtol=1e-9,
    )
    known = np.mean([m.known for m in msgs])
    assert known == pytest.approx(run.result["test"]["known_fraction"])
    # the agreement of clusters and stimuli is that of these segments' clusters
    stimuli = [i.stimulus for i in te for _ in classify_recording(i.recording, run.model)]
    expected = ev.cluster_agreement(stimuli, [m.cluster for m in msgs])
    assert run.result["test"]["cluster_agreement"] == pytest.approx(expected, abs=1e-12)


def test_unknown_movements_are_told_apart_by_distance(run: ev.EvaluationRun) -> None:
    ur = run.result["beyond"]["unknown_rejection"]
    assert ur["available"]
    assert len(ur["unknown_stimuli"]) == 3
    assert ur["unknown_segments"] == len(ur["unknown_distances"])
    assert ur["known_segments"] == len(ur["known_distances"])
    assert ur["auc"] == pytest.approx(_auc(ur["known_distances"], ur["unknown_distances"]))
    assert ur["auc"] > 0.5  # better than chance on this corpus
    # a model that never saw a movement finds it farther away than ones it knows
    assert ur["unknown_distance_median"] > ur["known_distance_median"]


def test_position_correction_is_measured_with_and_without(run: ev.EvaluationRun) -> None:
    rows = run.result["beyond"]["position_correction"]["rows"]
    assert {r["mode"] for r in rows} == {"none", "midpoint", "endpoints"}
    for r in rows:
        assert r["test_median_rms_deg"] > 0


def test_report_writes_the_figures_and_an_index(run: ev.EvaluationRun, tmp_path: Path) -> None:
    index = write_report(run, tmp_path / "report")
    page = index.read_text()
    for name in (
        "fig5_z.png",
        "fig6_eigenvalues.png",
        "fig7_eigenvectors.png",
        "fig8_segment.png",
        "fig9_movement.png",
        "fig11_histograms.png",
        "roc_unknown.png",
        "position_correction.png",
    ):
        png = tmp_path / "report" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert f'src="{name}"' in page
    assert (tmp_path / "report" / "evaluation.json").is_file()
