"""Batch segmentation: velocities, SEG-1, SEG-2, threshold choice, boundary scores."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from streamprim.errors import SegmentationError
from streamprim.primitives.filtering import causal, zero_phase
from streamprim.primitives.metrics_segmentation import (
    BoundaryScores,
    boundary_scores,
    combine,
    match_events,
    segment_times,
)
from streamprim.primitives.segmentation import (
    Seg1Params,
    Seg2Params,
    Segment,
    auto_seg2_threshold,
    calibrate_seg2_threshold,
    seg1,
    seg1_boundaries,
    seg2,
    seg2_closing,
    velocities,
    z_signal,
)

FS = 30.0


def strokes(
    spec: list[tuple[float, float, tuple[float, float, float, float]]],
    *,
    tail_s: float = 1.0,
    noise_deg: float = 0.0,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, list[tuple[float, float]]]:
    """Minimum-jerk strokes with holds: ``spec`` = [(hold before, duration, delta deg)].

    Returns ``t (n,)``, ``angles (n, 4)`` and the true stroke (start, end) times.
    """
    pos = np.array([20.0, 10.0, 0.0, 30.0])
    parts: list[np.ndarray] = []
    truth: list[tuple[float, float]] = []
    n = 0
    for hold, dur, delta in spec:
        h = round(hold * FS)
        parts.append(np.tile(pos, (h, 1)))
        n += h
        m = round(dur * FS)
        s = np.arange(1, m + 1) / m
        mj = 10 * s**3 - 15 * s**4 + 6 * s**5
        parts.append(pos + np.outer(mj, delta))
        truth.append(((n - 1) / FS, (n + m - 1) / FS))
        n += m
        pos = pos + np.asarray(delta)
    parts.append(np.tile(pos, (round(tail_s * FS), 1)))
    angles = np.vstack(parts)
    if noise_deg:
        angles = angles + np.random.default_rng(seed).normal(0.0, noise_deg, angles.shape)
    return np.arange(len(angles)) / FS, angles, truth


REACH = [
    (1.0, 1.0, (40.0, 20.0, 0.0, 30.0)),
    (0.6, 0.8, (-40.0, -20.0, 0.0, -30.0)),
    (0.5, 1.2, (60.0, 0.0, 20.0, 10.0)),
    (0.7, 0.9, (-60.0, 0.0, -20.0, -10.0)),
]


# -- velocities ---------------------------------------------------------------------------


def test_velocity_is_the_backward_difference_in_deg_per_s() -> None:
    x = np.array([[0.0, 0, 0, 0], [1, 2, 0, 0], [3, 2, 0, -1]])
    v = velocities(x, FS)
    np.testing.assert_array_equal(v, [[0, 0, 0, 0], [30, 60, 0, 0], [60, 0, 0, -30]])
    np.testing.assert_array_equal(z_signal(x, FS), [0, 30**2 + 60**2, 60**2 + 30**2])


# -- SEG-2 --------------------------------------------------------------------------------


def test_seg2_finds_each_stroke_and_no_rest() -> None:
    t, x, truth = strokes(REACH, noise_deg=0.2)
    segs = seg2(zero_phase(x), FS, Seg2Params(threshold=300.0))
    assert len(segs) == len(REACH)
    for seg, (t0, t1) in zip(segs, truth, strict=True):
        a, b = seg.times(t)
        assert t0 - 0.05 <= a <= t0 + 0.3  # starts once z exceeds the threshold
        assert t1 - 0.3 <= b <= t1 + 0.05
    scores = boundary_scores(segment_times(segs, t), truth, 0.3)
    assert scores.f1 == 1.0


def test_seg2_segments_do_not_overlap_and_rests_are_excluded() -> None:
    _t, x, _ = strokes(REACH, noise_deg=0.3, seed=4)
    y = causal(x)
    segs = seg2(y, FS, 300.0)
    z = z_signal(y, FS)
    for a, b in itertools.pairwise(segs):
        assert a.end <= b.start
    for s in segs:
        # every difference inside a segment is fast; the sample after it is slow
        assert np.all(z[s.start + 1 : s.end] > 300.0)
        if s.end < len(z):
            assert z[s.end] <= 300.0


def test_seg2_on_a_still_signal_has_no_segment() -> None:
    x = np.tile([10.0, 20.0, 30.0, 40.0], (300, 1)) + np.random.default_rng(1).normal(
        0, 0.2, (300, 4)
    )
    assert seg2(causal(x), FS) == []
    assert seg2(np.zeros((1, 4)), FS) == []


def test_seg2_drops_bursts_shorter_than_the_minimum() -> None:
    _, x, _ = strokes([(1.0, 0.1, (5.0, 5.0, 0.0, 0.0)), (1.0, 1.0, (40.0, 0.0, 0.0, 30.0))])
    segs = seg2(x, FS, Seg2Params(threshold=100.0, min_duration_s=0.3))
    assert len(segs) == 1
    assert segs[0].length >= 9


def test_seg2_drops_noise_bursts_that_move_too_little() -> None:
    # a 0.6 s circular wobble of 3 deg in two DOFs during a rest: fast enough (z stays high)
    # and long enough, but it goes nowhere
    _, x, _ = strokes([(1.0, 1.0, (40.0, 0.0, 0.0, 30.0))], tail_s=3.0)
    k = np.arange(19)
    x[80 + k, 1] += 1.5 * (1 - np.cos(2 * np.pi * k / 6))
    x[80 + k, 2] += 1.5 * np.sin(2 * np.pi * k / 6)
    loose = seg2(x, FS, Seg2Params(threshold=100.0, min_amplitude_deg=0.0))
    strict = seg2(x, FS, Seg2Params(threshold=100.0, min_amplitude_deg=10.0))
    assert len(loose) == 2
    assert strict == loose[:1]


def test_seg2_cuts_long_movement_at_its_slowest_samples() -> None:
    # A continuous circle-like movement never rests: SEG-2 must bound the segments.
    t = np.arange(int(12 * FS)) / FS
    speed = 1.0 + 0.6 * np.cos(2 * np.pi * 0.4 * t)  # slowest at 1.25 s, 3.75 s, ...
    phase = np.cumsum(speed) / FS
    x = np.column_stack([40 * np.sin(phase), 40 * np.cos(phase), 10 * np.sin(phase), 30 + 0 * t])
    p = Seg2Params(threshold=50.0, min_duration_s=0.5, max_duration_s=3.0)
    min_len, max_len = p.samples(FS)
    closing = seg2_closing(x, FS, p)
    segs = [s for s, _ in closing]
    assert len(segs) >= 4
    assert all(min_len <= s.length <= max_len for s in segs)
    z = z_signal(x, FS)
    for seg, closed_at in closing[:-1]:
        assert seg.end <= closed_at <= seg.start + max_len
        # the cut sits at the slowest sample of its window
        window = z[seg.start + min_len : seg.start + max_len + 1]
        assert z[seg.end] == window.min()
        assert abs(t[seg.end] % 2.5 - 1.25) < 0.2
    # the last one is still moving at the end: it ends with the signal
    assert closing[-1][0].end == len(x)
    assert closing[-1][1] == len(x)


def test_seg2_closed_at_is_the_first_slow_sample() -> None:
    _, x, _ = strokes(REACH)
    for seg, closed_at in seg2_closing(x, FS, 300.0):
        assert closed_at == seg.end


def test_seg2_params_validate_units() -> None:
    with pytest.raises(SegmentationError, match=r"threshold.*\(deg/s\)\^2"):
        Seg2Params(threshold=-1.0)
    with pytest.raises(SegmentationError, match="max_duration_s"):
        Seg2Params(min_duration_s=1.0, max_duration_s=1.0).samples(FS)
    with pytest.raises(SegmentationError, match="fs"):
        seg2(np.zeros((10, 4)), 0.0)
    with pytest.raises(SegmentationError, match=r"\(n, 4\)"):
        seg2(np.zeros(10), FS)
    assert Seg2Params(min_duration_s=0.01).samples(FS)[0] == 4  # enough to resample


def test_segment_is_end_exclusive_and_validated() -> None:
    s = Segment(3, 10)
    assert s.length == 7
    assert s.duration_s(FS) == pytest.approx(7 / 30)
    with pytest.raises(SegmentationError, match="start < end"):
        Segment(5, 5)


# -- threshold choice ---------------------------------------------------------------------


def _recordings(k: int) -> tuple[list[np.ndarray], list[int]]:
    rng = np.random.default_rng(k)
    recs, reps = [], []
    for i in range(k):
        r = 1 + i % 4
        spec = [
            (
                float(rng.uniform(0.4, 1.0)),
                float(rng.uniform(0.6, 1.4)),
                tuple(rng.normal(0, 35, 4)),
            )
            for _ in range(r)
        ]
        _, x, _ = strokes(spec, noise_deg=0.3, seed=i)  # type: ignore[arg-type]
        recs.append(causal(x))
        reps.append(r)
    return recs, reps


def test_calibrated_threshold_gives_as_many_segments_as_repetitions() -> None:
    recs, reps = _recordings(8)
    thr = calibrate_seg2_threshold(recs, reps, FS)
    assert 1.0 <= thr <= 1e6
    counts = [len(seg2(r, FS, thr)) for r in recs]
    assert counts == reps


def test_automatic_threshold_separates_rest_from_movement() -> None:
    recs, reps = _recordings(8)
    thr = auto_seg2_threshold(recs, FS)
    counts = [len(seg2(r, FS, thr)) for r in recs]
    assert sum(abs(c - r) for c, r in zip(counts, reps, strict=True)) <= 1


def test_automatic_threshold_never_drops_below_a_fraction_of_movement() -> None:
    # noise-free: the rest noise floor is 0, so the threshold is 1 % of the movement level
    _, x, _ = strokes(REACH)
    thr = auto_seg2_threshold([x], FS)
    z = z_signal(x, FS)
    assert 0.005 * np.median(z[z > 1.0]) < thr < 0.02 * np.median(z[z > 1.0])
    assert len(seg2(x, FS, thr)) == len(REACH)
    with pytest.raises(SegmentationError, match="movement"):
        auto_seg2_threshold([np.zeros((50, 4))], FS)


def test_calibration_rejects_mismatched_counts() -> None:
    recs, reps = _recordings(2)
    with pytest.raises(SegmentationError, match="2 recordings and 1 counts"):
        calibrate_seg2_threshold(recs, reps[:1], FS)


# -- SEG-1 --------------------------------------------------------------------------------


def test_seg1_cuts_at_coinciding_reversals() -> None:
    # back and forth in two DOFs at once, no rest: every reversal is a boundary
    t = np.arange(int(8 * FS)) / FS
    x = np.column_stack(
        [30 * np.sin(2 * np.pi * 0.5 * t), 20 * np.sin(2 * np.pi * 0.5 * t + 0.2), 0 * t, 0 * t]
    ) + np.random.default_rng(0).normal(0, 0.2, (len(t), 4))
    y = zero_phase(x)
    b = np.array(seg1_boundaries(y, FS))
    # reversals of the first DOF at 0.5, 1.5, 2.5, ... s; the second DOF is 64 ms earlier
    expected = np.arange(0.5, 7.6, 1.0)
    assert len(b) == len(expected)
    assert np.all(np.abs(t[b] - expected) < 0.12)
    segs = seg1(y, FS)
    assert len(segs) == len(expected) - 1
    for a, c in itertools.pairwise(segs):
        assert a.end - 1 == c.start  # consecutive segments share the boundary sample


def test_seg1_finds_nothing_in_a_circle() -> None:
    # The paper's example: tracing a circle, the DOFs' ZVCs never coincide (a quarter
    # period apart, 500 ms > 300 ms), so SEG-1 finds no boundary.
    t = np.arange(int(10 * FS)) / FS
    x = np.column_stack(
        [30 * np.sin(2 * np.pi * 0.5 * t), 30 * np.cos(2 * np.pi * 0.5 * t), 0 * t, 0 * t]
    )
    assert seg1_boundaries(x, FS) == []
    assert seg1(x, FS) == []


def test_seg1_ignores_small_oscillations_and_drops_rests() -> None:
    t, x, truth = strokes(REACH, noise_deg=0.2, seed=2)
    y = zero_phase(x)
    segs = seg1(y, FS, Seg1Params(movement_threshold_deg=5.0))
    # Rests longer than 300 ms give two boundaries each (end of one stroke, start of the
    # next); the still stretch between them is dropped, and the noise wiggles inside the
    # rests are not significant movement: one segment per stroke.
    for s in segs:
        piece = y[s.start : s.end]
        assert np.max(piece.max(axis=0) - piece.min(axis=0)) >= 5.0
    assert len(segs) == len(truth)
    assert boundary_scores(segment_times(segs, t), truth, 0.15).f1 == 1.0


def test_seg1_params_validate() -> None:
    with pytest.raises(SegmentationError, match="coincidence_s"):
        Seg1Params(coincidence_s=0.0)
    with pytest.raises(SegmentationError, match="min_dofs"):
        Seg1Params(min_dofs=0)


# -- boundary scores ----------------------------------------------------------------------


def test_boundary_scores_match_starts_and_ends_within_tolerance() -> None:
    true = [(1.0, 2.0), (3.0, 4.0)]
    assert boundary_scores(true, true).f1 == 1.0
    pred = [(1.1, 2.1), (3.5, 4.0), (6.0, 7.0)]
    s = boundary_scores(pred, true, 0.15)
    assert (s.matched, s.predicted, s.true) == (3, 6, 4)
    assert s.precision == pytest.approx(0.5)
    assert s.recall == pytest.approx(0.75)
    assert s.f1 == pytest.approx(0.6)
    assert s.mean_signed_error_s == pytest.approx(0.2 / 3)
    # a known lag removed by offset_s
    assert boundary_scores([(1.25, 2.25)], [(1.0, 2.0)], 0.15, offset_s=0.25).f1 == 1.0
    assert boundary_scores([], true).f1 == 0.0


def test_matching_is_one_to_one_and_maximal() -> None:
    assert match_events([1.0, 1.1], [1.05], 0.1) == [(0, 0)]
    assert len(match_events([0.9, 1.2], [1.0, 1.3], 0.15)) == 2


def test_combine_pools_counts() -> None:
    a = boundary_scores([(1.0, 2.0)], [(1.0, 2.0)])
    b = boundary_scores([(5.0, 6.0)], [(1.0, 2.0)])
    c = combine([a, b])
    assert isinstance(c, BoundaryScores)
    assert (c.matched, c.predicted, c.true) == (2, 4, 4)
    assert c.f1 == pytest.approx(0.5)


# -- on the corpus's true joint angles ----------------------------------------------------


@pytest.fixture(scope="module")
def corpus_truth() -> list[tuple[int, np.ndarray, np.ndarray, list[tuple[float, float]]]]:
    from streamprim.corpus import generate_item

    items = [generate_item(s, m) for s, m in [(1, 2), (3, 7), (6, 11), (8, 16), (11, 20)]]
    return [(it.repetitions, it.truth_t, it.truth_angles, it.boundaries) for it in items]


def test_seg2_gives_one_segment_per_repetition_on_the_corpus(
    corpus_truth: list[tuple[int, np.ndarray, np.ndarray, list[tuple[float, float]]]],
) -> None:
    from streamprim.primitives.filtering import butterworth_sos, group_delay_s

    delay = float(group_delay_s(butterworth_sos(), [0.05], FS)[0])
    scores = []
    for reps, t, x, truth in corpus_truth:
        segs = seg2(causal(x), FS)
        assert len(segs) == reps
        scores.append(boundary_scores(segment_times(segs, t), truth, 0.15, offset_s=delay))
    pooled = combine(scores)
    assert pooled.f1 >= 0.8
    assert abs(pooled.mean_signed_error_s) < 0.05  # late by the filter's delay, no more


def test_paper_calibration_on_the_corpus_matches_repetition_counts(
    corpus_truth: list[tuple[int, np.ndarray, np.ndarray, list[tuple[float, float]]]],
) -> None:
    angles = [causal(x) for _, _, x, _ in corpus_truth]
    reps = [r for r, _, _, _ in corpus_truth]
    thr = calibrate_seg2_threshold(angles, reps, FS)
    assert [len(seg2(a, FS, thr)) for a in angles] == reps


def test_seg1_finds_the_repetitions_boundaries_among_its_finer_cuts(
    corpus_truth: list[tuple[int, np.ndarray, np.ndarray, list[tuple[float, float]]]],
) -> None:
    # SEG-1 cuts at coinciding reversals inside a repetition too (finer than repetitions),
    # but every repetition's start and end are among its boundaries.
    scores = []
    for _, t, x, truth in corpus_truth:
        segs = seg1(zero_phase(x), FS)
        scores.append(boundary_scores(segment_times(segs, t), truth, 0.15))
    pooled = combine(scores)
    assert pooled.recall >= 0.9
    assert pooled.predicted > pooled.true
