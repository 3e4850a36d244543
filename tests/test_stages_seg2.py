"""IncrementalSeg2: the live detector gives exactly batch SEG-2's segments, as early as possible."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from streamprim.errors import SegmentationError
from streamprim.primitives.filtering import causal
from streamprim.primitives.segmentation import Seg2Params, seg2_closing
from streamprim.stages.filter import CausalButterworth
from streamprim.stages.seg2 import ClosedSegment, IncrementalSeg2

FS = 30.0


def stroke_stream(seed: int, n: int = 3000, noise_deg: float = 0.3) -> np.ndarray:
    """Random minimum-jerk strokes of random length and size between random holds (deg)."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n, 4))
    pos = rng.normal(0, 20, 4)
    i = 0
    while i < n:
        hold = int(rng.integers(1, 40))
        x[i : i + hold] = pos
        i += hold
        if i >= n:
            break
        m = int(rng.integers(4, 160))  # up to 5.3 s: some exceed max_duration
        target = pos + rng.normal(0, 40, 4)
        s = np.arange(1, m + 1) / m
        mj = 10 * s**3 - 15 * s**4 + 6 * s**5
        piece = pos + np.outer(mj, target - pos)
        x[i : i + m] = piece[: n - i]
        i += m
        pos = target
    return x + rng.normal(0, noise_deg, x.shape)


def run_stream(
    det: IncrementalSeg2, t: np.ndarray, x: np.ndarray, chunks: list[int] | int
) -> list[ClosedSegment]:
    out: list[ClosedSegment] = []
    n = len(t)
    if isinstance(chunks, int):
        bounds = [*range(0, n, chunks), n]
    else:
        bounds = sorted({0, n, *[c for c in chunks if c <= n]})
    for a, b in itertools.pairwise(bounds):
        out.extend(det.push(t[a:b], x[a:b]))
    out.extend(det.flush())
    return out


def as_tuples(segs: list[ClosedSegment]) -> list[tuple[int, int, int]]:
    return [(s.start, s.end, s.closed_at) for s in segs]


def batch_tuples(x: np.ndarray, params: Seg2Params) -> list[tuple[int, int, int]]:
    return [(s.start, s.end, c) for s, c in seg2_closing(x, FS, params)]


PARAMS = Seg2Params(threshold=300.0, min_duration_s=0.2, max_duration_s=2.0, min_amplitude_deg=5.0)


@pytest.fixture(scope="module")
def stream() -> tuple[np.ndarray, np.ndarray]:
    x = causal(stroke_stream(7))
    return np.arange(len(x)) / FS, x


@pytest.mark.parametrize("chunk", [1, 2, 3, 7, 64, 3000])
def test_stream_equals_batch_for_every_chunk_size(
    stream: tuple[np.ndarray, np.ndarray], chunk: int
) -> None:
    t, x = stream
    expected = batch_tuples(x, PARAMS)
    assert len(expected) > 20
    assert any(c > e for _, e, c in expected)  # some were cut at max_duration
    got = run_stream(IncrementalSeg2(PARAMS, FS), t, x, chunk)
    assert as_tuples(got) == expected
    for seg in got:
        # the segment carries its own samples, exactly
        assert np.array_equal(seg.t, t[seg.start : seg.end])
        assert np.array_equal(seg.angles, x[seg.start : seg.end])


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**20),
    n=st.integers(2, 600),
    cuts=st.lists(st.integers(0, 600), max_size=25),
    threshold=st.floats(20.0, 3000.0),
    min_s=st.floats(0.1, 0.6),
    span_s=st.floats(0.2, 3.0),
    amplitude=st.floats(0.0, 40.0),
)
def test_stream_equals_batch_on_generated_signals(
    seed: int,
    n: int,
    cuts: list[int],
    threshold: float,
    min_s: float,
    span_s: float,
    amplitude: float,
) -> None:
    x = causal(stroke_stream(seed, n=n, noise_deg=0.5))
    t = np.arange(n) / FS
    params = Seg2Params(threshold, min_s, min_s + span_s, amplitude)
    got = run_stream(IncrementalSeg2(params, FS), t, x, cuts)
    assert as_tuples(got) == batch_tuples(x, params)


def test_segments_come_out_on_the_sample_that_closes_them(
    stream: tuple[np.ndarray, np.ndarray],
) -> None:
    t, x = stream
    det = IncrementalSeg2(PARAMS, FS)
    for i in range(len(t)):
        for seg in det.push(t[i : i + 1], x[i : i + 1]):
            assert seg.closed_at == i  # no later than the sample that made it certain
            if seg.reason == "rest":
                assert seg.end == i  # the first slow sample: zero lookahead beyond it
            else:
                assert seg.reason == "max_duration"
                assert seg.start + det.max_samples == i


def test_memory_is_bounded_by_the_maximum_duration() -> None:
    # never resting: the open segment must not grow past max_samples + 1
    t = np.arange(int(60 * FS)) / FS
    x = np.column_stack([40 * np.sin(t), 40 * np.cos(1.3 * t), 20 * np.sin(0.7 * t), 30 + 0 * t])
    det = IncrementalSeg2(PARAMS, FS)
    held = []
    emitted = []
    for i in range(0, len(t), 5):
        emitted += det.push(t[i : i + 5], x[i : i + 5])
        held.append(det.open_length)
    assert max(held) <= det.max_samples + 1
    assert len(emitted) >= 60 / PARAMS.max_duration_s
    assert all(s.end - s.start <= det.max_samples for s in emitted)


def test_flush_ends_the_stream_and_reset_starts_another(
    stream: tuple[np.ndarray, np.ndarray],
) -> None:
    t, x = stream
    n = 1000
    while PARAMS.threshold >= float(np.sum(((x[n] - x[n - 1]) * FS) ** 2)):
        n += 1  # stop in the middle of a movement
    det = IncrementalSeg2(PARAMS, FS)
    pushed = det.push(t[:n], x[:n])
    assert det.open_start is not None
    tail = det.flush()
    assert [s.reason for s in tail] == ["flush"]
    assert tail[0].end == tail[0].closed_at == n
    assert as_tuples(pushed + tail) == batch_tuples(x[:n], PARAMS)
    with pytest.raises(SegmentationError, match="after flush"):
        det.push(t[n:], x[n:])
    det.reset()
    assert as_tuples(run_stream(det, t, x, 64)) == batch_tuples(x, PARAMS)
    twin = det.clone()
    assert twin.params == PARAMS
    assert as_tuples(run_stream(twin, t, x, 1000)) == batch_tuples(x, PARAMS)


def test_live_filter_then_detector_equals_batch_causal_then_seg2() -> None:
    raw = stroke_stream(11, n=1500)
    t = np.arange(len(raw)) / FS
    filt, det = CausalButterworth(), IncrementalSeg2(PARAMS, FS)
    got: list[ClosedSegment] = []
    for i in range(0, len(raw), 3):
        got += det.push(t[i : i + 3], filt.process(raw[i : i + 3]))
    got += det.flush()
    assert as_tuples(got) == batch_tuples(causal(raw), PARAMS)


def test_bad_pushes_raise_and_keep_the_state() -> None:
    t, x = np.arange(300) / FS, causal(stroke_stream(3, n=300))
    det = IncrementalSeg2(PARAMS, FS)
    out = det.push(t[:100], x[:100])
    with pytest.raises(SegmentationError, match=r"t \(5,\) and angles \(4, 4\)"):
        det.push(t[100:105], x[100:104])
    bad = x[100:110].copy()
    bad[2, 1] = np.nan
    with pytest.raises(SegmentationError, match="sample 102 is not finite"):
        det.push(t[100:110], bad)
    # one sample at a time, as live: a bad angle or a bad time
    with pytest.raises(SegmentationError, match="sample 100 is not finite"):
        det.push(t[100], bad[2])
    with pytest.raises(SegmentationError, match=r"sample 100 is not finite \(t=nan"):
        det.push(np.nan, x[100])
    assert det.push(np.zeros(0), np.zeros((0, 4))) == []
    out += det.push(t[100:], x[100:]) + det.flush()
    assert as_tuples(out) == batch_tuples(x, PARAMS)


def test_single_sample_push_accepts_scalar_time() -> None:
    det = IncrementalSeg2(PARAMS, FS)
    assert det.push(0.0, np.array([1.0, 2.0, 3.0, 4.0])) == []
    assert det.samples_seen == 1


# -- on the corpus, with the angles the live path computes ----------------------------------


@pytest.fixture(scope="module")
def corpus_streams() -> list[tuple[int, np.ndarray, np.ndarray]]:
    from streamprim.corpus import generate_item
    from streamprim.kinematics import recording_angles

    out = []
    for subject, stim in [(7, 14), (10, 19)]:
        item = generate_item(subject, stim)
        t, angles = recording_angles(item.recording)
        out.append((item.repetitions, t, causal(angles)))
    return out


@pytest.mark.parametrize("chunk", [1, 2, 3, 7, 64, 100_000])
def test_stream_equals_batch_on_corpus_recordings(
    corpus_streams: list[tuple[int, np.ndarray, np.ndarray]], chunk: int
) -> None:
    params = Seg2Params()  # the defaults the live service runs with
    for repetitions, t, x in corpus_streams:
        expected = batch_tuples(x, params)
        assert len(expected) == repetitions  # one segment per repetition, as calibrated
        got = run_stream(IncrementalSeg2(params, FS), t, x, chunk)
        assert as_tuples(got) == expected
        assert all(np.array_equal(s.angles, x[s.start : s.end]) for s in got)


def _as_tuples(segs: list[ClosedSegment]) -> list[tuple[object, ...]]:
    return [
        (s.start, s.end, s.closed_at, s.reason, s.t.tobytes(), s.angles.tobytes()) for s in segs
    ]


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), trackers=st.integers(1, 9))
def test_detectors_sharing_a_bank_step_together_as_each_would_alone(
    seed: int, trackers: int
) -> None:
    # the live service steps the detectors of all its trackers in one compiled call: each
    # must close exactly the segments (bits, closing sample, reason) it closes alone, also
    # while the bank grows, and with the trackers' own multi-sample pushes in between
    from streamprim.stages.seg2 import Seg2Bank, push_rows

    rng = np.random.default_rng(seed)
    streams = [causal(stroke_stream(seed + i, n=700)) for i in range(trackers)]
    alone = [IncrementalSeg2(PARAMS, FS) for _ in range(trackers)]
    banked = [IncrementalSeg2(PARAMS, FS) for _ in range(trackers)]
    bank = Seg2Bank(4, banked[0].max_samples)  # one slot: it grows as detectors join
    want: list[list[ClosedSegment]] = [[] for _ in range(trackers)]
    got: list[list[ClosedSegment]] = [[] for _ in range(trackers)]
    i = 0
    while i < 700:
        if rng.random() < 0.1:  # now and then a chunk of several samples, tracker by tracker
            k = int(rng.integers(2, 30))
            for j in range(trackers):
                t = np.arange(i, min(700, i + k)) / FS
                want[j] += alone[j].push(t, streams[j][i : i + k])
                got[j] += banked[j].push(t, streams[j][i : i + k])
            i += k
            continue
        if i == 50:
            for d in banked:
                bank.adopt(d)  # the state moves, mid-stream
        t = np.full(trackers, i / FS)
        x = np.ascontiguousarray(np.stack([s[i] for s in streams]))
        for j in range(trackers):
            want[j] += alone[j].push(t[j : j + 1], x[j : j + 1])
        for j, segs in enumerate(push_rows(banked, t, x)):
            got[j] += segs
        i += 1
    for j in range(trackers):
        want[j] += alone[j].flush()
        got[j] += banked[j].flush()
        assert _as_tuples(got[j]) == _as_tuples(want[j])
    reasons = {s.reason for w in want for s in w}
    assert {"rest", "flush"} & reasons
    assert "max_duration" in reasons or trackers < 3


def test_a_bank_refuses_a_detector_of_another_shape() -> None:
    from streamprim.stages.seg2 import Seg2Bank

    bank = Seg2Bank(4, IncrementalSeg2(fs=FS).max_samples)
    with pytest.raises(SegmentationError, match="max_samples"):
        bank.adopt(IncrementalSeg2(fs=60.0))
