"""`streamprim angles`: a recording in, one row of joint angles per frame out."""

from __future__ import annotations

import csv
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from streamprim.cli import main
from streamprim.corpus import CorpusItem, generate_item
from streamprim.kinematics import Calibration, forward, recording_angles
from streamprim.recordings import write_recording


def wrapped(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.asarray((a - b + 180.0) % 360.0 - 180.0)


def read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open() as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=np.float64)


@pytest.fixture(scope="module")
def item() -> CorpusItem:
    return generate_item(2, 5, seed=0)


@pytest.fixture(scope="module")
def rec_path(item: CorpusItem, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("angles") / "s02-m05.csv"
    write_recording(path, item.recording)
    return path


def test_angles_with_joints_and_saved_calibration(
    item: CorpusItem, rec_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, cal = tmp_path / "angles.csv", tmp_path / "arm.json"
    rc = main(["angles", str(rec_path), "-o", str(out), "--joints", "--save-calibration", str(cal)])
    assert rc == 0
    err = capsys.readouterr().err
    assert f"wrote {len(item.truth_t)} frames to {out}" in err
    assert "calibrated on the first" in err
    header, data = read_csv(out)
    assert header == [
        "t", "sfe", "saa", "hr", "er",
        "shoulder_x", "shoulder_y", "shoulder_z",
        "elbow_x", "elbow_y", "elbow_z",
        "wrist_x", "wrist_y", "wrist_z",
    ]  # fmt: skip
    assert data.shape == (len(item.truth_t), 14)
    np.testing.assert_array_equal(data[:, 0], item.truth_t)
    # the same as the library (to the 1e-6 deg the CSV keeps), and close to the truth
    _, angles = recording_angles(item.recording)
    np.testing.assert_allclose(data[:, 1:5], angles, atol=1e-6)
    rms = np.sqrt(np.mean(wrapped(data[:, 1:5], item.truth_angles) ** 2, axis=0))
    assert np.all(rms < [2.0, 2.5, 5.0, 3.0]), rms
    # joints: the arm the calibration found, in the body frame (origin: calibrated shoulder)
    calib = Calibration.load(cal)
    # the corpus has the receivers' attitudes: the joints are placed with the lengths the
    # receivers' rigid fit found
    assert calib.receivers is not None
    arm = replace(
        calib.anthropometry,
        upper_arm_cm=calib.receivers.upper_arm_cm,
        forearm_cm=calib.receivers.forearm_cm,
    )
    shoulder_body = data[:, 5:8]
    assert np.max(np.linalg.norm(shoulder_body, axis=1)) < 5.0  # drift: a few cm at most
    pose = forward(data[:, 1:5], arm, shoulder=shoulder_body)
    np.testing.assert_allclose(data[:, 8:11], pose.elbow, atol=1e-4)
    np.testing.assert_allclose(data[:, 11:14], pose.wrist, atol=1e-4)
    assert np.linalg.norm(data[0, 8:11] - data[0, 5:8]) == pytest.approx(arm.upper_arm_cm, abs=1e-4)
    # the true elbow in the same frame (origin at the true shoulder at t=0)
    true_elbow = forward(item.truth_angles, item.anthropometry).elbow
    assert np.sqrt(np.mean(np.sum((data[:, 8:11] - data[:, 5:8] - true_elbow) ** 2, axis=1))) < 1.5

    # the saved calibration, given back, reproduces the angles exactly
    out2 = tmp_path / "again.csv"
    assert main(["angles", str(rec_path), "-o", str(out2), "--calibration", str(cal)]) == 0
    assert f"calibration file {cal}" in capsys.readouterr().err
    header2, data2 = read_csv(out2)
    assert header2 == ["t", "sfe", "saa", "hr", "er"]
    np.testing.assert_array_equal(data2, data[:, :5])


def test_angles_to_stdout_with_skip_bad(rec_path: Path, tmp_path: Path) -> None:
    lines = rec_path.read_text().splitlines(keepends=True)
    first_data = next(i for i, ln in enumerate(lines) if ln[0].isdigit())
    bad = tmp_path / "bad.csv"
    # a garbled row: without --skip-bad the read fails naming line and field
    lines[first_data + 40] = "1.3,2,abc,1,2,1,0,0,0\n"
    bad.write_text("".join(lines))
    proc = subprocess.run(
        [sys.executable, "-m", "streamprim", "angles", str(bad), "-o", "-"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 1
    assert f"line {first_data + 41}" in proc.stderr
    assert "'x'" in proc.stderr
    proc = subprocess.run(
        [sys.executable, "-m", "streamprim", "angles", str(bad), "-o", "-", "--skip-bad"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "skipped 4 bad lines" in proc.stderr  # the bad row and the rest of its frame
    out_lines = proc.stdout.splitlines()
    assert out_lines[0] == "t,sfe,saa,hr,er"
    assert len(out_lines) == 1 + (len(lines) - first_data) // 4 - 1


def test_bad_calibration_file_is_one_clear_line(
    rec_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cal = tmp_path / "arm.json"
    cal.write_text('{"shoulder_cm": [1, 2]}')
    assert (
        main(["angles", str(rec_path), "-o", str(tmp_path / "x.csv"), "--calibration", str(cal)])
        == 1
    )
    err = capsys.readouterr().err
    assert f"streamprim angles: error: {cal}: field 'shoulder_cm' must be 3 numbers" in err
    assert not (tmp_path / "x.csv").exists()


def test_unwritable_output_is_a_clear_error(
    rec_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "no-such-dir" / "out.csv"
    assert main(["angles", str(rec_path), "-o", str(target)]) == 1
    assert f"cannot write {target}" in capsys.readouterr().err
