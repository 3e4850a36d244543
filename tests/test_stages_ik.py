"""The online IK stage: chunk invariance, calibration buffering, batch equality, accuracy."""

from __future__ import annotations

import numpy as np
import pytest

from streamprim.corpus import generate_item
from streamprim.errors import KinematicsError
from streamprim.kinematics import (
    Anthropometry,
    Calibration,
    forward,
    joint_ranges_array,
    recording_angles,
)
from streamprim.recordings import Frames, Recording
from streamprim.stages.ik import DEFAULT_CALIBRATION_S, IKChunk, OnlineIK

CYCLE = 120.0


def wrapped(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.asarray((a - b + 180.0) % 360.0 - 180.0)


def motion(t: np.ndarray, seed: int, still_until: float = 0.0) -> np.ndarray:
    """Smooth random arm movement ``(n, 4)`` deg at times ``t``; held still before
    ``still_until`` s."""
    rng = np.random.default_rng(seed)
    mid = np.array([55.0, 20.0, 0.0, 60.0])
    amp = np.array([45.0, 22.0, 40.0, 50.0])
    tm = np.maximum(t - still_until, 0.0)
    a = np.tile(mid, (t.size, 1))
    for j in range(4):
        for _ in range(3):
            f, ph = rng.uniform(0.1, 0.6), rng.uniform(0, 2 * np.pi)
            a[:, j] += amp[j] / 2 * (np.sin(2 * np.pi * f * tm + ph) - np.sin(ph))
    r = joint_ranges_array()
    return np.clip(a, r[:, 0] + 1, r[:, 1] - 1)


def fastrak_recording(
    seconds: float, seed: int = 0, still_until: float = 0.0, noise_cm: float = 0.1
) -> tuple[Recording, np.ndarray, Anthropometry, np.ndarray]:
    """Four receivers on one 120 Hz cycle (station k sampled (k-1)/120 s after station 1),
    noise and a swaying shoulder. Returns the recording, true angles and shoulder at the
    frame times (station 1's), and the arm."""
    rng = np.random.default_rng(seed + 1000)
    frames = int(seconds * 30)
    ticks = np.arange(frames * 4)
    t = ticks / CYCLE
    angles = motion(t, seed, still_until)
    anth = Anthropometry.from_lengths(29.0, 25.0, 18.0)
    shoulder = np.array([25.0, 12.0, -16.0]) + np.outer(np.sin(2 * np.pi * t / 20), [1.5, 1.0, 0.8])
    sensors = forward(angles, anth, shoulder=shoulder).sensors
    station = ticks % 4
    xyz = sensors[ticks, station] + rng.normal(0, noise_cm, (ticks.size, 3))
    rec = Recording(t=t, station=(station + 1).astype(np.int8), xyz=xyz)
    return rec, angles[::4], anth, shoulder[::4]


def frames_slice(f: Frames, a: int, b: int) -> Frames:
    return Frames(t=f.t[a:b], positions=f.positions[a:b], station_t=f.station_t[a:b])


def run(stage: OnlineIK, frames: Frames, sizes: list[int] | None) -> IKChunk:
    """Feed whole (sizes None) or in chunks of the given sizes (cycled), then flush."""
    parts = []
    if sizes is None:
        parts.append(stage.process_detailed(frames))
    else:
        i, k = 0, 0
        while i < len(frames):
            step = sizes[k % len(sizes)]
            parts.append(stage.process_detailed(frames_slice(frames, i, i + step)))
            i += step
            k += 1
    parts.append(stage.flush())
    return IKChunk.concatenate(parts)


@pytest.fixture(scope="module")
def stream() -> tuple[Recording, np.ndarray, Anthropometry, np.ndarray]:
    return fastrak_recording(14.0, seed=2)


def test_output_identical_whole_chunked_and_one_frame_at_a_time(
    stream: tuple[Recording, np.ndarray, Anthropometry, np.ndarray],
) -> None:
    frames = stream[0].frames()
    whole = run(OnlineIK(), frames, None)
    assert len(whole) == len(frames)
    rng = np.random.default_rng(0)
    for sizes in ([len(frames) // 2 + 1], [1], rng.integers(1, 90, 40).tolist()):
        other = run(OnlineIK(), frames, sizes)
        for field in ("t", "angles", "shoulder_cm", "residual_cm"):
            assert np.array_equal(getattr(other, field), getattr(whole, field)), (sizes, field)


def test_recording_angles_is_exactly_the_online_stage(
    stream: tuple[Recording, np.ndarray, Anthropometry, np.ndarray],
) -> None:
    rec = stream[0]
    t, angles = recording_angles(rec)
    out = run(OnlineIK(), rec.frames(), [1])
    assert np.array_equal(t, out.t)
    assert np.array_equal(angles, out.angles)
    # and with a calibration file's calibration
    cal = Calibration((25.0, 12.0, -16.0), stream[2])
    t2, a2 = recording_angles(rec, cal)
    out2 = run(OnlineIK(cal), rec.frames(), [7])
    assert np.array_equal(a2, out2.angles)
    assert np.array_equal(t2, rec.frames().t)


def test_buffers_the_calibration_window_then_emits_everything(
    stream: tuple[Recording, np.ndarray, Anthropometry, np.ndarray],
) -> None:
    frames = stream[0].frames()
    stage = OnlineIK()
    n_window = int(np.searchsorted(frames.t, frames.t[0] + DEFAULT_CALIBRATION_S))
    t, a = stage.process(frames_slice(frames, 0, n_window))
    assert t.size == 0
    assert a.shape == (0, 4)
    assert not stage.calibrated
    assert stage.buffered == n_window
    t, a = stage.process(frames_slice(frames, n_window, n_window + 1))
    assert stage.calibrated
    assert stage.calibration_ is not None
    assert stage.calibration_.frames == n_window
    assert np.array_equal(t, frames.t[: n_window + 1])
    t, a = stage.process(frames_slice(frames, n_window + 1, n_window + 2))
    assert t.tolist() == [frames.t[n_window + 1]]


def test_a_given_calibration_emits_from_the_first_frame(
    stream: tuple[Recording, np.ndarray, Anthropometry, np.ndarray],
) -> None:
    rec, truth, anth, shoulder = stream
    frames = rec.frames()
    stage = OnlineIK(Calibration(tuple(shoulder[0]), anth))
    t, a = stage.process(frames_slice(frames, 0, 1))
    assert t.tolist() == [0.0]
    assert np.all(np.abs(wrapped(a[0], truth[0])) < 3.0)
    assert stage.flush().t.size == 0


def test_a_still_arm_delays_calibration_until_it_moves() -> None:
    rec, truth, _, _ = fastrak_recording(20.0, seed=4, still_until=11.0)
    frames = rec.frames()
    stage = OnlineIK()
    t, _ = stage.process(frames_slice(frames, 0, 12 * 30))
    assert t.size == 0  # still at 10 s: no calibration possible yet, retrying each second
    whole = run(OnlineIK(), frames, None)
    assert len(whole) == len(frames)
    cal = OnlineIK()
    run(cal, frames, [13])
    assert cal.calibration_ is not None
    assert cal.calibration_.duration_s > 11.0
    assert np.array_equal(run(OnlineIK(), frames, [13]).angles, whole.angles)
    rms = np.sqrt(np.mean(wrapped(whole.angles, truth) ** 2, axis=0))
    assert np.all(rms < [2.0, 2.0, 4.0, 2.0]), rms


def test_an_arm_that_never_moves_is_a_clear_error() -> None:
    rec, _, _, _ = fastrak_recording(6.0, seed=1, still_until=100.0)
    stage = OnlineIK()
    t, _ = stage.process(rec.frames())
    assert t.size == 0
    with pytest.raises(KinematicsError, match=r"cannot calibrate.*end of data after 6\.0 s"):
        stage.flush()
    long_still, _, _, _ = fastrak_recording(14.0, seed=1, still_until=100.0)
    with pytest.raises(KinematicsError, match=r"gave up after 12 s"):
        OnlineIK(calibration_s=10.0, max_calibration_s=12.0).process(long_still.frames())


def test_reset_and_clone_give_the_same_output(
    stream: tuple[Recording, np.ndarray, Anthropometry, np.ndarray],
) -> None:
    frames = stream[0].frames()
    stage = OnlineIK(calibration_s=6.0)
    first = run(stage, frames, [50])
    stage.reset()
    assert not stage.calibrated
    assert stage.buffered == 0
    again = run(stage, frames, [50])
    assert np.array_equal(first.angles, again.angles)
    twin = stage.clone()
    assert twin.calibration_s == 6.0
    assert not twin.calibrated
    assert np.array_equal(run(twin, frames, None).angles, first.angles)


def test_needs_four_stations() -> None:
    frames = Frames(t=np.zeros(2), positions=np.zeros((2, 3, 3)), station_t=np.zeros((2, 3)))
    with pytest.raises(KinematicsError, match=r"needs 4 stations per frame.*got 3"):
        OnlineIK().process(frames)


def test_station_time_alignment_reduces_the_error_of_fast_movement() -> None:
    """Stations sampled 8-25 ms after station 1: interpolating them to the frame time
    removes the lag error of fast movement (noise-free data, exact calibration)."""
    rec, truth, anth, shoulder = fastrak_recording(8.0, seed=6, noise_cm=0.0)
    cal = Calibration(tuple(shoulder[0]), anth)
    errs = {}
    for align in (True, False):
        out = run(OnlineIK(cal, align_stations=align), rec.frames(), None)
        errs[align] = np.sqrt(np.mean(wrapped(out.angles, truth) ** 2))
    assert errs[True] < 0.5 * errs[False], errs


# ------------------------------------------------------------------------------ corpus


@pytest.mark.parametrize(("subject", "stimulus"), [(1, 3), (4, 8), (7, 14), (10, 19)])
@pytest.mark.parametrize("attitudes", [True, False])
def test_corpus_angle_error_stays_small(subject: int, stimulus: int, attitudes: bool) -> None:
    """Regression bound on the online path (functional calibration, no ground truth used)
    against the corpus truth: noise, fastener vibration, shoulder drift, staggered
    stations, sensors anywhere from on the bone to 5 cm off it. With the receivers'
    attitudes (the corpus has them) and from positions alone. Measured medians over the
    whole corpus are in docs/kinematics.md; these bounds are about twice the measured values
    of these recordings (er with attitudes: the elbow's zero is a convention the corpus's
    rigid hand cannot show, see docs/kinematics.md)."""
    item = generate_item(subject, stimulus, seed=0)
    rec = item.recording
    if not attitudes:
        rec = Recording(t=rec.t, station=rec.station, xyz=rec.xyz, metadata=rec.metadata)
    t, angles = recording_angles(rec)
    assert np.array_equal(t, item.truth_t)
    rms = np.sqrt(np.mean(wrapped(angles, item.truth_angles) ** 2, axis=0))
    bound = [1.0, 1.0, 1.0, 8.0] if attitudes else [1.5, 6.0, 6.5, 6.0]
    assert np.all(rms < bound), rms


def test_no_frame_lands_in_a_wrong_minimum() -> None:
    """Every frame of a corpus recording, solved with its true calibration, fits its sensors
    to noise level (a wrong local minimum of the fit leaves cm residuals and tens of degrees
    of humeral rotation: this recording once had such frames)."""
    item = generate_item(6, 16, seed=0)
    assert item.truth_shoulder is not None
    cal = Calibration(tuple(item.truth_shoulder[0]), item.anthropometry)
    stage = OnlineIK(cal)
    out = IKChunk.concatenate([stage.process_detailed(item.recording.frames()), stage.flush()])
    assert out.residual_cm.max() < 0.6
    rms = np.sqrt(np.mean(wrapped(out.angles, item.truth_angles) ** 2, axis=0))
    assert np.all(rms < [1.0, 1.0, 3.0, 1.5]), rms


def test_the_live_case_of_many_stages_solves_together_as_each_stage_alone() -> None:
    # the live service solves one frame of every tracker in one call: each row must be
    # the stage's own process() of that frame, bit for bit, with its state (alignment,
    # shoulder filter, singular-pose hold) advanced the same way, over a whole stream
    from streamprim.stages.ik import can_solve_rows, solve_rows

    recs = [fastrak_recording(6.0, seed=s)[0] for s in (3, 4, 5)]
    calibs = []
    for r in recs:
        stage = OnlineIK()
        run(stage, r.frames(), None)
        assert stage.calibration_ is not None
        calibs.append(stage.calibration_)
    frames = [r.frames() for r in recs]
    alone = [OnlineIK(c) for c in calibs]
    together = [OnlineIK(c) for c in calibs]
    n = min(len(f) for f in frames)
    rows = 0
    for i in range(n):
        one = [frames_slice(f, i, i + 1) for f in frames]
        want = [stage.process(fr) for stage, fr in zip(alone, one, strict=True)]
        if all(can_solve_rows(stage) for stage in together):
            st_t = np.concatenate([fr.station_t for fr in one])
            got_a = solve_rows(
                together, st_t[:, 0].copy(), np.concatenate([fr.positions for fr in one]), st_t
            )
            assert got_a is not None
            got = (st_t[:, 0], got_a)
            rows += 1
        else:  # the first frame of a stream: each on its own, as push_many does
            assert i == 0
            got_rows = [stage.process(fr) for stage, fr in zip(together, one, strict=True)]
            got = (
                np.concatenate([g[0] for g in got_rows]),
                np.concatenate([g[1] for g in got_rows]),
            )
        assert got[0].tobytes() == np.concatenate([w[0] for w in want]).tobytes()
        assert got[1].tobytes() == np.concatenate([w[1] for w in want]).tobytes()
    assert rows == n - 1
    for a, b in zip(alone, together, strict=True):
        assert a._solver is not None
        assert b._solver is not None
        assert a._solver.state_.tobytes() == b._solver.state_.tobytes()
        assert a._solver.last_sfe_ == b._solver.last_sfe_


def test_the_live_case_leaves_a_bad_frame_to_the_stage_that_names_it() -> None:
    from streamprim.stages.ik import process_many, solve_rows

    rec = fastrak_recording(6.0, seed=3)[0]
    stage = OnlineIK()
    run(stage, rec.frames(), None)
    stages = [OnlineIK(stage.calibration_), OnlineIK(stage.calibration_)]
    f = rec.frames()
    for st_ in stages:
        st_.process(frames_slice(f, 0, 1))
    bad = frames_slice(f, 1, 2)
    bad = Frames(t=bad.t, positions=bad.positions.copy(), station_t=bad.station_t)
    bad.positions[0, 2, 1] = np.nan
    before = [s._prev_pos.copy() for s in stages if s._prev_pos is not None]
    st_t = np.concatenate([f.station_t[1:2], bad.station_t])
    pos = np.concatenate([f.positions[1:2], bad.positions])
    assert solve_rows(stages, st_t[:, 0].copy(), pos, st_t) is None  # nothing changed
    assert [s._prev_pos.tobytes() for s in stages if s._prev_pos is not None] == [
        b.tobytes() for b in before
    ]
    res = process_many(stages, [frames_slice(f, 1, 2), bad])
    assert isinstance(res[1], KinematicsError)
    assert not isinstance(res[0], KinematicsError)
