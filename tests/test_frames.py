"""FrameAssembler: station samples -> frames, chunk invariant, missing stations reported."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from streamprim.errors import RecordingError
from streamprim.recordings import Frames, Recording
from streamprim.stages.frames import AssembledFrames, FrameAssembler, IncompleteFrame


def stream(n_frames: int = 20, drop: tuple[int, ...] = (), seed: int = 1) -> Recording:
    """Four stations at a shared 120 Hz cycle, optionally with rows dropped."""
    rng = np.random.default_rng(seed)
    m = 4 * n_frames
    t = np.arange(m) / 120.0
    keep = np.ones(m, dtype=bool)
    keep[list(drop)] = False
    q = rng.normal(size=(m, 4))
    return Recording(
        t=t[keep],
        station=np.tile(np.arange(1, 5), n_frames).astype(np.int8)[keep],
        xyz=rng.normal(0, 20, (m, 3))[keep],
        orientation=(q / np.linalg.norm(q, axis=1, keepdims=True))[keep],
        orientation_kind="quaternion",
    )


def feed(rec: Recording, cuts: list[int]) -> tuple[Frames, list[IncompleteFrame]]:
    asm = FrameAssembler(4, "quaternion")
    out: list[AssembledFrames] = []
    edges = [0, *sorted(cuts), len(rec)]
    for a, b in itertools.pairwise(edges):
        ori = rec.orientation[a:b] if rec.orientation is not None else None
        out.append(asm.push(rec.t[a:b], rec.station[a:b], rec.xyz[a:b], ori))
    out.append(asm.flush())
    frames = Frames.concatenate([o.frames for o in out])
    inc = [i for o in out for i in o.incomplete]
    assert asm.frames_out == len(frames)
    assert asm.incomplete_count == len(inc)
    return frames, inc


def same_frames(a: Frames, b: Frames, kind: str | None = "quaternion") -> None:
    """The same frames; with orientation unless ``kind`` is None (then neither has any)."""
    assert np.array_equal(a.t, b.t)
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.station_t, b.station_t)
    if kind is None:
        assert a.orientation is None
        assert b.orientation is None
        return
    assert a.orientation is not None
    assert b.orientation is not None
    assert np.array_equal(a.orientation, b.orientation)


def test_agrees_with_recording_frames_on_a_clean_stream() -> None:
    rec = stream()
    frames, inc = feed(rec, [])
    assert inc == []
    same_frames(frames, rec.frames())
    assert frames.positions.shape == (20, 4, 3)
    np.testing.assert_allclose(frames.station_t[:, 3] - frames.t, 3 / 120)


def test_missing_station_is_reported_not_merged() -> None:
    rec = stream(drop=(9, 20, 21, 79))  # frame 2 lacks station 2; frame 5 lacks 1 and 2
    frames, inc = feed(rec, [])
    assert len(frames) == 20 - 3
    assert [(i.stations, i.missing) for i in inc] == [
        ((1, 3, 4), (2,)),
        ((3, 4), (1, 2)),
        ((1, 2, 3), (4,)),  # the stream ended mid-frame: reported by flush
    ]
    assert inc[0].t == rec.t[8]
    # no complete frame holds rows of two different cycles
    np.testing.assert_allclose(frames.station_t[:, 3] - frames.t, 3 / 120)


def test_a_repeated_station_closes_the_group() -> None:
    asm = FrameAssembler(2)
    out = asm.push([0, 0.1, 0.2, 0.3, 0.4], [1, 1, 2, 2, 1], np.zeros((5, 3)))
    assert len(out.frames) == 1
    assert out.frames.t.tolist() == [0.1]
    assert [i.stations for i in out.incomplete] == [(1,), (2,)]
    assert asm.pending == 1


@settings(max_examples=50, deadline=None)
@given(
    drop=st.lists(st.integers(0, 79), max_size=8, unique=True),
    cuts=st.lists(st.integers(0, 80), max_size=10),
)
def test_chunk_invariance(drop: list[int], cuts: list[int]) -> None:
    rec = stream(drop=tuple(drop))
    cuts = [c for c in cuts if c <= len(rec)]
    whole, inc_whole = feed(rec, [])
    chunked, inc_chunked = feed(rec, cuts)
    one_by_one, inc_one = feed(rec, list(range(1, len(rec))))
    same_frames(whole, chunked)
    same_frames(whole, one_by_one)
    assert inc_whole == inc_chunked == inc_one


def test_push_sample_as_a_driver_delivers() -> None:
    asm = FrameAssembler()
    got = [asm.push_sample(i / 120, i % 4 + 1, (i, 0, 0)) for i in range(8)]
    assert [len(g.frames) for g in got] == [0, 0, 0, 1, 0, 0, 0, 1]
    np.testing.assert_array_equal(got[7].frames.positions[0, :, 0], [4, 5, 6, 7])


def test_bad_samples_raise_and_leave_state_alone() -> None:
    asm = FrameAssembler(4)
    asm.push([0.0, 0.01], [1, 2], np.zeros((2, 3)))
    with pytest.raises(RecordingError, match=r"station must be an integer 1..4; got 5"):
        asm.push([0.02], [5], np.zeros((1, 3)))
    with pytest.raises(RecordingError, match="shape"):
        asm.push([0.02], [3], np.zeros((1, 2)))
    assert asm.pending == 2
    out = asm.push([0.02, 0.03], [3, 4], np.zeros((2, 3)))
    assert len(out.frames) == 1
    with pytest.raises(RecordingError, match="orientation"):
        FrameAssembler(4, "euler").push([0.0], [1], np.zeros((1, 3)))
    with pytest.raises(RecordingError, match="stations"):
        FrameAssembler(5)


def test_reset_and_clone() -> None:
    asm = FrameAssembler(3)
    asm.push([0, 1], [1, 2], np.zeros((2, 3)))
    twin = asm.clone()
    assert twin.pending == 0
    assert twin.stations == 3
    asm.reset()
    assert asm.pending == 0
    assert asm.frames_out == 0
    assert asm.flush().incomplete == ()


@pytest.mark.parametrize("kind", [None, "euler", "quaternion"])
def test_sample_by_sample_equals_whole_with_dropped_rows(kind: str | None) -> None:
    # the per-sample path (live: one record per call) and the array path give the same
    # frames and the same incomplete groups, also across a switch between the two
    rec = stream(30, drop=(3, 9, 10, 40, 77, 78, 79, 101))
    ori = rec.orientation
    assert ori is not None
    if kind == "euler":
        ori = ori[:, :3]
    use = None if kind is None else ori
    whole = FrameAssembler(4, kind)  # type: ignore[arg-type]
    ref = whole.push(rec.t, rec.station, rec.xyz, use)
    ref_inc = list(ref.incomplete) + list(whole.flush().incomplete)
    one = FrameAssembler(4, kind)  # type: ignore[arg-type]
    outs = []
    i = 0
    while i < len(rec):
        if i == 60:
            # a large chunk in the middle goes through the array path
            outs.append(
                one.push(
                    rec.t[60:97],
                    rec.station[60:97],
                    rec.xyz[60:97],
                    None if use is None else use[60:97],
                )
            )
            i = 97
            continue
        o = None if use is None else use[i]
        if i % 7 == 3:
            outs.append(
                one.push(
                    rec.t[i : i + 1],
                    rec.station[i : i + 1],
                    rec.xyz[i : i + 1],
                    None if use is None else use[i : i + 1],
                )
            )
        elif i % 11 == 5:
            outs.append(one.push_sample(float(rec.t[i]), int(rec.station[i]), rec.xyz[i], o))
        else:
            outs.append(one.push_sample(rec.t[i], rec.station[i], rec.xyz[i], o))
        i += 1
    outs.append(one.flush())
    frames = Frames.concatenate([o.frames for o in outs if len(o.frames)])
    inc = [x for o in outs for x in o.incomplete]
    same_frames(frames, ref.frames, kind)
    assert inc == ref_inc
    assert one.frames_out == whole.frames_out
    assert one.incomplete_count == whole.incomplete_count


@pytest.mark.parametrize("kind", [None, "euler", "quaternion"])
def test_frame_by_frame_chunks_equal_whole(kind: str | None) -> None:
    # a live read returns one cycle's records: 4-record chunks, aligned to frames until a
    # dropped record shifts them (then a chunk spans two groups)
    rec = stream(12, drop=(21,))
    ori = rec.orientation
    assert ori is not None
    use = None if kind is None else (ori[:, :3] if kind == "euler" else ori)
    whole = FrameAssembler(4, kind)  # type: ignore[arg-type]
    ref = whole.push(rec.t, rec.station, rec.xyz, use)
    asm = FrameAssembler(4, kind)  # type: ignore[arg-type]
    outs = []
    for a in range(0, len(rec), 4):
        t, sta, xyz = (
            rec.t[a : a + 4].copy(),
            rec.station[a : a + 4].copy(),
            rec.xyz[a : a + 4].copy(),
        )
        o = None if use is None else use[a : a + 4].copy()
        outs.append(asm.push(t, sta, xyz, o))
        # the frames are the assembler's own: a reader that reuses its buffers changes nothing
        t[:] = -1.0
        xyz[:] = -1.0
        if o is not None:
            o[:] = -1.0
    same_frames(Frames.concatenate([x.frames for x in outs]), ref.frames, kind)
    assert [i for x in outs for i in x.incomplete] == list(ref.incomplete)
    assert asm.frames_out == len(ref.frames) == 11
