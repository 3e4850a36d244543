"""The receivers' attitudes: mounts calibrated without ground truth, angles from them, the
anatomical elbow branch, and the calibration file that keeps them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from streamprim.corpus import generate_item
from streamprim.errors import KinematicsError
from streamprim.kinematics import Calibration
from streamprim.kinematics.model import Anthropometry, forward
from streamprim.kinematics.receivers import ReceiverMounts
from streamprim.recordings import Recording
from streamprim.stages.ik import IKChunk, OnlineIK, recording_ik


def wrapped(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.asarray((a - b + 180.0) % 360.0 - 180.0)


def positions_only(rec: Recording) -> Recording:
    return Recording(t=rec.t, station=rec.station, xyz=rec.xyz, metadata=rec.metadata)


def test_the_rigid_fit_finds_the_arm_from_positions_and_attitudes() -> None:
    """On a corpus recording (sensors anywhere around the bone, receivers mounted at random
    angles), the calibration's rigid fit finds the upper arm's length, and the angles from
    the attitudes match the truth far better than the positions alone do for humeral
    rotation."""
    item = generate_item(7, 14, seed=0)
    assert item.anthropometry is not None
    chunk, calib = recording_ik(item.recording)
    assert chunk.from_attitudes
    rcv = calib.receivers
    assert rcv is not None
    assert rcv.upper_arm_cm == pytest.approx(item.anthropometry.upper_arm_cm, abs=0.5)
    assert rcv.residual_cm < 0.5
    rms = np.sqrt(np.mean(wrapped(chunk.angles, item.truth_angles) ** 2, axis=0))
    assert np.all(rms[:3] < 0.5), rms
    pos, _ = recording_ik(positions_only(item.recording))
    rms_pos = np.sqrt(np.mean(wrapped(pos.angles, item.truth_angles) ** 2, axis=0))
    assert rms[2] < 0.25 * rms_pos[2], (rms, rms_pos)


def test_the_shoulder_comes_from_station_1_every_frame() -> None:
    """With the attitudes, each frame's shoulder centre is station 1's position less its
    offset turned by its attitude: it follows the true shoulder's drift within a few mm."""
    item = generate_item(4, 8, seed=0)
    assert item.truth_shoulder is not None
    chunk, _ = recording_ik(item.recording)
    assert chunk.from_attitudes
    err = np.linalg.norm(chunk.shoulder_cm - item.truth_shoulder, axis=1)
    assert np.median(err) < 0.5, np.median(err)


def test_attitude_angles_are_the_same_whole_or_in_chunks() -> None:
    """The attitudes are aligned to the frame time and solved frame by frame: feeding the
    frames whole, in chunks or one at a time gives the same angles to the bit."""
    item = generate_item(2, 5, seed=0)
    _, calib = recording_ik(item.recording)
    assert calib.receivers is not None
    frames = item.recording.frames()
    whole = OnlineIK(calib).process_detailed(frames)
    for step in (1, 7):
        stage = OnlineIK(calib)
        parts = []
        for a in range(0, len(frames), step):
            idx = np.arange(a, min(a + step, len(frames)))
            sub = type(frames)(
                t=frames.t[idx],
                positions=frames.positions[idx],
                station_t=frames.station_t[idx],
                orientation=None if frames.orientation is None else frames.orientation[idx],
                orientation_kind=frames.orientation_kind,
            )
            parts.append(stage.process_detailed(sub))
        got = IKChunk.concatenate(parts)
        assert np.array_equal(got.angles, whole.angles), step
        assert np.array_equal(got.shoulder_cm, whole.shoulder_cm), step


def test_a_calibration_with_receivers_round_trips(tmp_path: Path) -> None:
    """The calibration file keeps the mounts; given back, it reproduces the angles exactly;
    a damaged mount is refused naming the field."""
    item = generate_item(3, 2, seed=0)
    chunk, calib = recording_ik(item.recording)
    path = tmp_path / "arm.json"
    calib.save(path)
    again = Calibration.load(path)
    assert again.receivers == calib.receivers
    stage = OnlineIK(again)
    out = IKChunk.concatenate([stage.process_detailed(item.recording.frames()), stage.flush()])
    assert np.array_equal(out.angles, chunk.angles)
    d = calib.to_dict()
    d["receivers"]["upper_arm_mount"] = [[1, 0, 0], [0, 1, 0], [0, 0, 2]]
    with pytest.raises(KinematicsError, match="receivers"):
        Calibration.from_dict(d, source="bad.json")
    d = calib.to_dict()
    d["receivers"]["bogus"] = 1
    with pytest.raises(KinematicsError, match="bogus"):
        Calibration.from_dict(d, source="bad.json")


def test_attitudes_that_do_not_follow_the_arm_are_not_used(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Orientation columns that are not the receivers' attitudes (here: shuffled in time)
    fail the rigid fit: the calibration says why and the angles come from the positions."""
    item = generate_item(5, 9, seed=0)
    rec = item.recording
    assert rec.orientation is not None
    rng = np.random.default_rng(0)
    shuffled = Recording(
        t=rec.t,
        station=rec.station,
        xyz=rec.xyz,
        orientation=rec.orientation[rng.permutation(len(rec))],
        orientation_kind=rec.orientation_kind,
        metadata=rec.metadata,
    )
    with caplog.at_level("WARNING"):
        chunk, calib = recording_ik(shuffled)
    assert calib.receivers is None
    assert not chunk.from_attitudes
    assert "do not ride rigidly" in caplog.text
    pos, _ = recording_ik(positions_only(rec))
    assert np.array_equal(chunk.angles, pos.angles)


def test_the_receivers_mounts_reject_a_non_rotation() -> None:
    with pytest.raises(KinematicsError, match="rotation"):
        ReceiverMounts(
            upper_arm=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0)),
            forearm_axes=((0.0, 0.0, 1.0), (0.0, 0.0, 1.0)),
        )
    with pytest.raises(KinematicsError, match="unit vectors"):
        ReceiverMounts(
            upper_arm=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
            forearm_axes=((0.0, 0.0, 2.0), (0.0, 0.0, 1.0)),
        )


# ------------------------------------------------------------------ the elbow's branch


def test_calibration_keeps_the_arm_whose_elbow_bends_forwards() -> None:
    """Sensors strapped on the side away from the default placement: the calibration's fit
    can land on the mirror arm (straps on the other side, elbow bent backwards, humerus half
    a turn round), which fits the positions exactly as well. It keeps the anatomical one
    (this recording came out bent backwards for its whole length before)."""
    item = generate_item(8, 1, seed=0)
    chunk, _ = recording_ik(positions_only(item.recording))
    truth = item.truth_angles
    wrong = (chunk.angles[:, 3] < -10.0) & (truth[:, 3] > 10.0)
    assert not wrong.any(), float(np.mean(wrong))
    rms = np.sqrt(np.mean(wrapped(chunk.angles, truth) ** 2, axis=0))
    assert np.all(rms < [2.0, 3.0, 5.0, 5.0]), rms


def test_a_frame_bent_backwards_is_solved_as_its_mirror() -> None:
    """Sensors 2 mm from the bone's axis: a frame's mirror pose (humerus half a turn round,
    elbow bent the other way) fits its positions about as well as the true one, and the
    closed-form start picks either (3 % of these frames came out bent backwards). No frame
    does now, with the shoulder tracked or not."""
    from dataclasses import replace

    from streamprim.kinematics.inverse import IKSolver

    n = 2000
    t = np.arange(n) / 30.0
    angles = np.column_stack(
        [
            40 + 30 * np.sin(t),
            15 + 10 * np.sin(0.7 * t),
            20 * np.sin(0.5 * t),
            60 + 55 * np.sin(1.3 * t),
        ]
    )
    r = 0.2
    offs = ((r, 0.0, 15.0), (0.0, r, 13.0), (-r, 0.0, 24.0), (0.0, -r, 36.0))
    anth = Anthropometry(30.0, 26.0, 19.0, offs)
    shoulder = (25.0, 12.0, -15.0)
    sensors = forward(angles, anth, shoulder=shoulder).sensors
    sensors = sensors + np.random.default_rng(5).normal(0, 0.15, sensors.shape)
    for tracked in (True, False):
        calib = Calibration(shoulder, anth)
        calib = replace(calib, tracking=replace(calib.tracking, enabled=tracked))
        got = IKSolver(calib).solve(sensors, t).angles
        assert not np.any((got[:, 3] < -10.0) & (angles[:, 3] > 10.0)), tracked
        assert np.sqrt(np.mean(wrapped(got[:, 3], angles[:, 3]) ** 2)) < 2.0


def test_a_short_clip_calibrates_at_its_end_and_says_how_well() -> None:
    """A 3 s clip: the stage waits for its calibration window, and at the end of the data
    calibrates on what the clip has (the shoulder located to its posterior sd)."""
    item = generate_item(1, 7, seed=0)
    rec = item.recording
    keep = rec.t < rec.t[0] + 3.0
    keep &= np.arange(len(rec)) < (np.count_nonzero(keep) // 4) * 4
    short = Recording(
        t=rec.t[keep],
        station=rec.station[keep],
        xyz=rec.xyz[keep],
        orientation=None if rec.orientation is None else rec.orientation[keep],
        orientation_kind=rec.orientation_kind,
        metadata=rec.metadata,
    )
    stage = OnlineIK()
    assert len(stage.process_detailed(short.frames())) == 0
    out = stage.flush()
    assert len(out) == len(short.frames())
    assert stage.calibration_ is not None
    assert stage.calibration_.duration_s < 3.0
    assert stage.calibration_.shoulder_sd_cm is not None


def test_without_station_alignment_the_attitudes_are_not_calibrated() -> None:
    """The rigid fit takes each frame's stations at one time; unaligned, their stagger skewed
    the forearm's axis by tens of degrees (er 58 deg off on this recording): the stage then
    calibrates and solves from the positions, which stay within a few degrees."""
    item = generate_item(3, 4, seed=0)
    stage = OnlineIK(align_stations=False)
    out = IKChunk.concatenate([stage.process_detailed(item.recording.frames()), stage.flush()])
    assert stage.calibration_ is not None
    assert stage.calibration_.receivers is None
    assert not out.from_attitudes
    rms = np.sqrt(np.mean(wrapped(out.angles, item.truth_angles) ** 2, axis=0))
    assert np.all(rms < 5.0), rms


def test_fast_movement_with_a_hand_that_never_turns_at_the_wrist() -> None:
    """Up to 500 deg/s at the shoulder and 630 at the elbow, on a 30 Hz-per-station stream
    whose hand is rigid on the forearm: the wrist's pivot is not seen at all, and the fit
    once put the wrist far along it from the stations' interpolation alone (the forearm's
    axis 27 deg off, er 27-57 deg wrong). The prior's wrist stands, and the angles hold."""
    from fastrak.orientation import matrix_to_quaternion

    rng = np.random.default_rng(0)
    w = 10.0
    ticks = np.arange(12 * 30 * 4)
    t = ticks / 120.0
    station = ticks % 4

    def angles_at(tt: np.ndarray) -> np.ndarray:
        return np.column_stack(
            [
                60 + 50 * np.sin(w * tt),
                20 + 15 * np.sin(0.7 * w * tt),
                20 * np.sin(0.5 * w * tt),
                70 + 50 * np.sin(1.3 * w * tt),
            ]
        )

    pose = forward(angles_at(t), Anthropometry(), shoulder=(25.0, 12.0, -15.0))
    xyz = pose.sensors[ticks, station] + rng.normal(0, 0.1, (ticks.size, 3))
    seg = np.where((station == 0)[:, None, None], pose.r_shoulder, pose.r_forearm)
    q = matrix_to_quaternion(seg) + rng.normal(0, 0.0013, (ticks.size, 4))
    rec = Recording(
        t=t,
        station=(station + 1).astype(np.int8),
        xyz=xyz,
        orientation=q / np.linalg.norm(q, axis=1, keepdims=True),
        orientation_kind="quaternion",
    )
    chunk, calib = recording_ik(rec)
    assert chunk.from_attitudes
    assert calib.receivers is not None
    rms = np.sqrt(np.mean(wrapped(chunk.angles, angles_at(t[::4])) ** 2, axis=0))
    assert np.all(rms < 2.0), rms
