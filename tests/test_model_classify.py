"""Classifying segments and rebuilding trajectories from messages."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from streamprim.corpus import generate_item
from streamprim.errors import ModelError, SegmentationError
from streamprim.kinematics import recording_angles
from streamprim.messages import SegmentMessage
from streamprim.primitives.classify import Classifier, classify_angles, classify_recording
from streamprim.primitives.filtering import causal
from streamprim.primitives.model import OnlineSettings, PrimitiveModel
from streamprim.primitives.reconstruction import reconstruct_movement, trajectory_from_message
from streamprim.primitives.segmentation import Seg2Params, seg2
from streamprim.primitives.vectors import vectorise

SCHEMA = json.loads(
    (Path(__file__).parents[1] / "docs" / "schema" / "segment.schema.json").read_text()
)
FS = 30.0


def _mj(n: int) -> np.ndarray:
    u = np.linspace(0, 1, n)
    return 10 * u**3 - 15 * u**4 + 6 * u**5


def _poses(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    return rng.uniform([0, 0, -30, 10], [90, 40, 30, 120]), rng.uniform(
        [0, 0, -30, 10], [90, 40, 30, 120]
    )


def movement(seed: int, strokes: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """A stream at 30 Hz: rests of 1 s between min-jerk strokes of 0.7-1.3 s."""
    rng = np.random.default_rng(seed)
    pose = rng.uniform([0, 0, -30, 10], [90, 40, 30, 120])
    parts = [np.tile(pose, (30, 1))]
    for _ in range(strokes):
        goal = rng.uniform([0, 0, -30, 10], [90, 40, 30, 120])
        n = int(rng.integers(21, 40))
        parts.append(pose + (goal - pose) * _mj(n)[1:, None])
        parts.append(np.tile(goal, (30, 1)))
        pose = goal
    a = np.concatenate(parts)
    return np.arange(a.shape[0]) / FS, a


@pytest.fixture(scope="module")
def model() -> PrimitiveModel:
    rng = np.random.default_rng(0)
    vecs = []
    for _ in range(60):
        a, b = _poses(rng)
        vecs.append(vectorise(a + (b - a) * _mj(int(rng.integers(20, 40)))[:, None]))
    settings = OnlineSettings(
        fs_hz=FS, segmenter="seg2", segmenter_params={"threshold": 50.0}, threshold_rule="given"
    )
    return PrimitiveModel(components=8, clusters=6, settings=settings).fit(np.array(vecs))


def test_a_segment_becomes_a_complete_message(model: PrimitiveModel) -> None:
    t, a = movement(1, strokes=1)
    seg = slice(29, 29 + 30)
    msg = Classifier(model).classify(t[seg], a[seg], tracker="arm1", seq=7, source="x.csv")
    jsonschema.validate(msg.to_dict(), SCHEMA)
    assert SegmentMessage.from_json(msg.to_json()) == msg
    assert (msg.tracker, msg.seq, msg.source, msg.published_at) == ("arm1", 7, "x.csv", None)
    assert msg.model == model.model_id
    assert msg.segmenter == "seg2"
    assert msg.n_samples == 30
    assert msg.fs_hz == pytest.approx(FS)
    assert msg.t_start == t[29]
    assert msg.t_end == t[58]
    assert msg.start_angles == tuple(a[29])
    assert msg.end_angles == tuple(a[58])
    assert len(msg.coefficients) == 8
    p = model.project(vectorise(a[seg], t=t[seg]))
    np.testing.assert_allclose(msg.coefficients, p, atol=1e-9)
    assert msg.cluster == model.nearest(p)[0]
    assert msg.known == (msg.distance <= model.known_threshold)


def test_bad_segments_and_tracker_ids_are_refused(model: PrimitiveModel) -> None:
    clf = Classifier(model)
    t, a = movement(1, strokes=1)
    with pytest.raises(SegmentationError, match="too short"):
        clf.classify(t[:3], a[:3])
    with pytest.raises(SegmentationError, match=r"\(m, 4\)"):
        clf.classify(t[:10], a[:9])
    with pytest.raises(Exception, match="invalid tracker id"):
        clf.classify(t[:10], a[:10], tracker="a/b")


def test_classify_angles_runs_the_model_s_segmenter(model: PrimitiveModel) -> None:
    t, a = movement(2, strokes=4)
    msgs = classify_angles(t, a, model, filtered=True)
    segs = seg2(a, FS, Seg2Params(threshold=50.0))
    assert len(msgs) == len(segs) == 4
    assert [m.seq for m in msgs] == [0, 1, 2, 3]
    assert [(m.t_start, m.t_end) for m in msgs] == [(t[s.start], t[s.end - 1]) for s in segs]
    # unfiltered input goes through the causal filter first
    raw = classify_angles(t, a, model)
    filt = causal(a, model.settings.sos())
    assert [(m.t_start, m.t_end) for m in raw] == [
        (t[s.start], t[s.end - 1]) for s in seg2(filt, FS, Seg2Params(threshold=50.0))
    ]


def test_classify_recording_is_the_online_path(model: PrimitiveModel) -> None:
    item = generate_item(1, 3)
    msgs = classify_recording(item.recording, model, tracker="t1", source="s01-m03")
    t, raw = recording_angles(item.recording)
    filt = causal(raw, model.settings.sos())
    segs = seg2(filt, FS, model.settings.segmenter_object())
    assert len(msgs) == len(segs) > 0
    for m, s in zip(msgs, segs, strict=True):
        assert (m.t_start, m.t_end, m.n_samples) == (t[s.start], t[s.end - 1], s.length)
        np.testing.assert_array_equal(m.start_angles, filt[s.start])
        assert m.tracker == "t1"


def test_trajectory_from_a_message_rebuilds_the_segment(model: PrimitiveModel) -> None:
    t, a = movement(3, strokes=2)
    msg = classify_angles(t, a, model, filtered=True)[0]
    i0 = round(msg.t_start * FS)
    orig = a[i0 : i0 + msg.n_samples]  # type: ignore[operator]
    tt, ang = trajectory_from_message(msg, model)
    assert tt.shape == (msg.n_samples,)
    assert (tt[0], tt[-1]) == (msg.t_start, msg.t_end)
    # from the f coefficients: close; from the centroid: exactly the message's error
    assert np.sqrt(np.mean((ang - orig) ** 2)) < 1.0
    _, cen = trajectory_from_message(msg, model, source="centroid")
    assert np.sqrt(np.mean((cen - orig) ** 2)) == pytest.approx(
        msg.reconstruction_rms_deg, rel=1e-6
    )
    t500, a500 = trajectory_from_message(msg, model, fs=500.0)
    assert np.median(np.diff(t500)) == pytest.approx(1 / 500, rel=0.01)
    np.testing.assert_allclose(a500[[0, -1]], ang[[0, -1]], atol=1e-9)


def test_a_message_of_another_model_is_refused(model: PrimitiveModel) -> None:
    t, a = movement(3, strokes=1)
    msg = classify_angles(t, a, model, filtered=True)[0]
    with pytest.raises(ModelError, match="classified with model 'sp-other'"):
        trajectory_from_message(replace(msg, model="sp-other"), model)
    with pytest.raises(ModelError, match="coefficients"):
        trajectory_from_message(replace(msg, coefficients=(1.0, 2.0)), model)


def test_position_correction_needs_and_uses_the_message_s_poses(model: PrimitiveModel) -> None:
    rng = np.random.default_rng(5)
    vecs = []
    for _ in range(40):
        a, b = _poses(rng)
        vecs.append(vectorise(a + (b - a) * _mj(30)[:, None]))
    pc = PrimitiveModel(
        components=6, clusters=4, position_correction="endpoints", settings=model.settings
    ).fit(np.array(vecs))
    t, a = movement(4, strokes=1)
    msg = classify_angles(t, a, pc, filtered=True)[0]
    _, ang = trajectory_from_message(msg, pc, source="centroid")
    np.testing.assert_allclose(ang[0], msg.start_angles, atol=1e-9)
    np.testing.assert_allclose(ang[-1], msg.end_angles, atol=1e-9)
    with pytest.raises(ModelError, match="needs start_angles and end_angles"):
        trajectory_from_message(replace(msg, start_angles=None), pc)


def test_a_whole_movement_is_its_segments_in_sequence(model: PrimitiveModel) -> None:
    t, a = movement(6, strokes=3)
    msgs = classify_angles(t, a, model, filtered=True)
    _tt, rec = reconstruct_movement(list(reversed(msgs)), model, t=t)
    assert np.isnan(rec[0]).all()  # before the first segment: nothing
    inside = (t >= msgs[0].t_start) & (t <= msgs[-1].t_end)
    assert not np.isnan(rec[inside]).any()
    # the rests between strokes are held still in the original: the straight line between
    # one segment's end and the next one's start is close to them
    err = np.sqrt(np.nanmean((rec[inside] - a[inside]) ** 2))
    assert err < 2.0
    _, held = reconstruct_movement(msgs, model, t=t, gaps="hold")
    _, gaps = reconstruct_movement(msgs, model, t=t, gaps="nan")
    between = (t > msgs[0].t_end) & (t < msgs[1].t_start)
    assert np.isnan(gaps[between]).all()
    _, first = trajectory_from_message(msgs[0], model)
    np.testing.assert_allclose(held[between], np.tile(first[-1], (between.sum(), 1)))
    grid, _ = reconstruct_movement(msgs, model, fs=100.0)
    assert grid[0] == msgs[0].t_start
    assert np.median(np.diff(grid)) == pytest.approx(0.01, rel=0.01)
