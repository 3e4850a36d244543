"""The real-motion benchmark (``peers_real_*``) at smoke size, on the shared motion capture.

What a reader of its figures relies on: no recording is on both sides of a split; the SEG-2
threshold is fitted on the training recordings only (the test recordings could move it);
every method is fitted on the same training segments and answers on the same test
segments; the pruned DTW 1-NN gives the brute force's neighbour; the tables hold what the
summaries say.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import MOCAP, require_shared

pytestmark = pytest.mark.slow  # the IK of 18 real clips, twice (~15 s)


@pytest.fixture(scope="module")
def smoke() -> Iterator[Any]:
    require_shared(MOCAP)
    mp = pytest.MonkeyPatch()
    mp.setenv("STREAMPRIM_BENCH_MODE", "smoke")
    from benchmarks import bench_peers_real as b

    try:
        yield b, b.real_recordings("smoke")
    finally:
        mp.undo()


def _angles(b: Any, rr: Any, mode: str, names: Any) -> list[np.ndarray]:
    by = {p.name: p for p in rr.processed[mode]}
    return [by[n].angles for n in names if by[n].angles.shape[0] >= 3]


def test_splits_are_by_recording_take_and_style(smoke: Any) -> None:
    b, rr = smoke
    assert len(rr.names) == 18
    assert set(rr.contents) == set(b.SMOKE_CONTENTS)
    take = dict(zip(rr.names, rr.take, strict=True))
    style = dict(zip(rr.names, rr.style, strict=True))
    sps = b.splits(rr, 1)
    assert [s.name for s in sps] == ["take", "style-1"]
    for sp in sps:
        assert not set(sp.train) & set(sp.test)
        assert sorted((*sp.train, *sp.test)) == sorted(rr.names)
    by_take, by_style = sps
    assert {take[n] for n in by_take.train} == {"002", "003"}
    assert {take[n] for n in by_take.test} == {"004"}
    assert not {style[n] for n in by_style.train} & {style[n] for n in by_style.test}


def test_seg2_threshold_comes_from_training_recordings_only(smoke: Any) -> None:
    from streamprim.primitives.segmentation import auto_seg2_threshold

    b, rr = smoke
    sp = b.splits(rr, 1)[0]
    for mode in b.MODES:
        seg = b.split_segments(rr, mode, sp)
        own = auto_seg2_threshold(_angles(b, rr, mode, sp.train), 30.0)
        everything = auto_seg2_threshold(_angles(b, rr, mode, rr.names), 30.0)
        assert seg.threshold == pytest.approx(own, rel=1e-9)
        # the test recordings would have moved it: the check above can tell
        assert abs(everything - own) > 1e-6 * own
        # segments come only from their own side
        assert set(seg.train.recording) <= set(sp.train)
        assert set(seg.test.recording) <= set(sp.test)
    # with one content left out, the fold's threshold ignores that content's recordings
    known = list(rr.contents[1:])
    seg = b.split_segments(rr, b.MODES[0], sp, known)
    content = dict(zip(rr.names, rr.content, strict=True))
    names = [n for n in sp.train if content[n] in known]
    assert seg.threshold == pytest.approx(
        auto_seg2_threshold(_angles(b, rr, b.MODES[0], names), 30.0), rel=1e-9
    )
    assert not {content[str(r)] for r in (*seg.train.recording, *seg.test.recording)} - set(known)


def test_pruned_dtw_is_the_brute_force_nearest_neighbour(smoke: Any) -> None:
    from tslearn.metrics import cdist_dtw, lb_envelope

    b, rr = smoke
    seg = b.split_segments(rr, b.MODES[0], b.splits(rr, 1)[0])
    xs, qs = seg.train.series(), seg.test.series()
    nn = b.PrunedDtw1NN().fit(xs, seg.train.stimulus)
    full = cdist_dtw(qs, xs, global_constraint="sakoe_chiba", sakoe_chiba_radius=b.DTW_RADIUS)
    lo, hi = lb_envelope(xs[0], radius=b.DTW_RADIUS)
    assert np.allclose(nn.lo[0], lo)
    assert np.allclose(nn.hi[0], hi)
    for i, q in enumerate(qs):
        j, d = nn.nearest(q)
        assert d == pytest.approx(full[i].min(), rel=1e-9)
        assert full[i, j] == pytest.approx(full[i].min(), rel=1e-9)
        assert np.all(nn.lower_bounds(q) <= full[i] + 1e-9)  # a true lower bound
    assert nn.evaluated_share < 1.0  # and it prunes


def test_smoke_run_every_method_sees_the_same_segments(smoke: Any, tmp_path: Path) -> None:
    b, rr = smoke
    res = b.bench_peers_real_classification(True, tmp_path)
    assert set(res["splits"]) == {f"{m} / {s}" for m in b.MODES for s in ("take", "style-1")}
    sps = {s.name: s for s in b.splits(rr, 1)}
    for key, d in res["splits"].items():
        mode, name = key.split(" / ")
        seg = b.split_segments(rr, mode, sps[name])
        assert d["vectors_sha256"] == {
            "train": b.vectors_hash(seg.train),
            "test": b.vectors_hash(seg.test),
        }
        assert not set(d["train_recordings"]) & set(d["test_recordings"])
        assert d["seg2_threshold"] == pytest.approx(seg.threshold)
        methods = d["methods"]
        assert set(methods) == {b.SP_CLUSTERS, b.SP_CENTROIDS, b.SK, b.DTW}
        for m in methods.values():
            assert m["train_segments"] == len(seg.train) == d["segments"]["train"]
            assert m["test_segments"] == len(seg.test) == d["segments"]["test"]
            assert 0.0 <= m["accuracy"] <= 1.0
    rows = [r for r in res["table"] if r["split"] == "take"]
    assert len(rows) == 2 * 4
    for r in rows:  # timed on the take split, streamprim far ahead of DTW
        assert r["us_per_classification"] > 0
    t = res["times_us"][b.MODES[0]]
    assert t[b.DTW] > 10 * t[b.SP_CLUSTERS]


def test_smoke_rejection_and_representation_tables(smoke: Any, tmp_path: Path) -> None:
    b, rr = smoke
    rej = b.bench_peers_real_rejection(True, tmp_path)
    for mode in b.MODES:
        folds = rej["folds"][mode]
        assert set(folds) <= set(rr.contents)
        assert len(folds) >= 2
        for r in (r for r in rej["table"] if r["ik"] == mode):
            aucs = [f["auc"][r["score"]] for f in folds.values()]
            assert r["mean_roc_auc"] == pytest.approx(float(np.mean(aucs)))
            assert 0.0 <= r["mean_roc_auc"] <= 1.0
    rep = b.bench_peers_real_representation(True, tmp_path)
    rows = [r for r in rep["table"] if r["ik"] == b.MODES[0]]
    fs = {r["f_params_per_segment"] for r in rows}
    assert fs
    assert fs <= set(b.GRID_F)
    for f in fs:
        proj = next(
            r
            for r in rows
            if r["representation"] == "streamprim: projection" and r["f_params_per_segment"] == f
        )
        near = [
            r
            for r in rows
            if r["representation"] == "streamprim: nearest primitive"
            and r["f_params_per_segment"] == f
        ]
        # the nearest primitive's reconstruction cannot beat the segment's own projection
        assert all(n["median_rms_deg"] >= proj["median_rms_deg"] - 1e-9 for n in near)
    v = b.bench_peers_real_verdict(True, tmp_path)
    assert len(v["table"]) == 6
    assert all(r["met"] in ("yes", "no", None) for r in v["table"])
