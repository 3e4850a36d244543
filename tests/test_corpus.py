"""The synthetic imitation corpus: determinism, structure, sensor timing, files, CLI."""

from __future__ import annotations

import filecmp
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from streamprim import corpus
from streamprim.corpus import CYCLE_HZ, STIMULI, CorpusItem, generate, generate_item
from streamprim.errors import ConfigError, RecordingError
from streamprim.kinematics import forward, in_range
from streamprim.recordings import read_recording


@pytest.fixture(scope="module")
def full() -> list[CorpusItem]:
    """The default corpus (11 x 20), in memory."""
    return generate()


def same_item(a: CorpusItem, b: CorpusItem) -> None:
    assert a.name == b.name
    assert a.repetitions == b.repetitions
    assert np.array_equal(a.recording.t, b.recording.t)
    assert np.array_equal(a.recording.station, b.recording.station)
    assert np.array_equal(a.recording.xyz, b.recording.xyz)
    assert np.array_equal(a.truth_t, b.truth_t)
    assert np.array_equal(a.truth_angles, b.truth_angles)
    assert a.truth_shoulder is not None
    assert b.truth_shoulder is not None
    assert np.array_equal(a.truth_shoulder, b.truth_shoulder)
    assert a.boundaries == b.boundaries
    assert a.strokes == b.strokes
    assert a.anthropometry == b.anthropometry


def test_deterministic_and_items_stand_alone() -> None:
    small = generate(subjects=2, stimuli=3, seed=5)
    assert [it.name for it in small] == [
        "s01-m01", "s01-m02", "s01-m03", "s02-m01", "s02-m02", "s02-m03",
    ]  # fmt: skip
    for it in small:
        same_item(it, generate_item(it.subject, it.stimulus, seed=5))
    other = generate_item(1, 1, seed=6)
    assert not np.array_equal(other.recording.xyz[:50], small[0].recording.xyz[:50])


def test_counts_and_catalogue(full: list[CorpusItem]) -> None:
    assert len(full) == 220
    assert len(STIMULI) == 20
    assert len({s.name for s in STIMULI}) == 20
    assert [s.id for s in STIMULI] == list(range(1, 21))
    assert all(3.0 <= s.duration_s <= 5.0 for s in STIMULI)
    reps = [it.repetitions for it in full]
    assert set(reps) == {1, 2, 3, 4}
    for it in full:
        assert len(it.boundaries) == it.repetitions
        assert it.stimulus_name == STIMULI[it.stimulus - 1].name
    # subjects differ in their arms
    lengths = {corpus.subject_traits(s).anthropometry.upper_arm_cm for s in range(1, 12)}
    assert len(lengths) == 11


def test_boundaries_holds_and_strokes(full: list[CorpusItem]) -> None:
    for it in full:
        t = it.truth_t
        b = np.array(it.boundaries)
        assert b[0, 0] >= 0.8  # a lead-in hold
        assert b[-1, 1] <= t[-1] - 0.7  # a trailing hold
        assert np.all(b[:, 1] > b[:, 0])
        dur = b[:, 1] - b[:, 0]
        assert np.all((dur > 2.0) & (dur < 7.0)), (it.name, dur)
        assert np.all(b[1:, 0] - b[:-1, 1] >= 0.5)  # holds between repetitions
        s = np.array(it.strokes)
        assert len(s) >= 3 * it.repetitions
        inside = (s[:, None, 0] >= b[None, :, 0]) & (s[:, None, 1] <= b[None, :, 1] + 1e-9)
        assert np.all(inside.sum(axis=1) == 1)  # every stroke within one repetition
        assert np.isclose(s[:, 1].max(), b[-1, 1])


def test_holds_are_still_and_repetitions_keep_moving(full: list[CorpusItem]) -> None:
    for it in full[::7]:
        t, a = it.truth_t, it.truth_angles
        moving = np.zeros(len(t), dtype=bool)
        for s, e in it.boundaries:
            moving |= (t >= s) & (t <= e)
        # outside the repetitions the true pose is exactly still (each hold on its own)
        edges = np.flatnonzero(np.diff(moving.astype(int)))
        for seg in np.split(np.arange(len(t)), edges + 1):
            if not moving[seg[0]]:
                assert np.ptp(a[seg], axis=0).max() < 1e-9, it.name
        # inside, the arm never stops: SEG-2 sees one segment per repetition
        speed = np.linalg.norm(np.gradient(a, t, axis=0), axis=1)
        for s, e in it.boundaries:
            m = (t >= s) & (t <= e)
            sp = speed[m]
            hi = np.flatnonzero(sp > 0.2 * sp.max())
            assert sp[hi[0] : hi[-1] + 1].min() > 5.0, (it.name, s)


def test_poses_in_range_away_from_singularity_and_in_front_of_transmitter(
    full: list[CorpusItem],
) -> None:
    for it in full:
        assert in_range(it.truth_angles, margin_deg=2.9).all(), it.name
        assert np.abs(it.truth_angles[:, 1]).max() <= 70.0 + 1e-9
        # the FASTRAK's +X hemisphere: sensor positions are never ambiguous
        assert it.recording.xyz[:, 0].min() > 0.0, it.name


def test_station_timing_is_one_shared_120hz_cycle() -> None:
    it = generate_item(4, 9)
    rec = it.recording
    assert rec.station[:8].tolist() == [1, 2, 3, 4, 1, 2, 3, 4]
    fr = rec.frames()
    assert np.array_equal(fr.t, it.truth_t)
    for k in range(4):
        np.testing.assert_allclose(fr.station_t[:, k] - fr.t, k / CYCLE_HZ, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.diff(fr.t), 4 / CYCLE_HZ, rtol=0, atol=1e-12)


def test_sensors_are_forward_kinematics_plus_noise_vibration_and_drift() -> None:
    it = generate_item(2, 13)
    assert it.anthropometry is not None
    assert it.truth_shoulder is not None
    fr = it.recording.frames()
    # station 1 is measured at the frame time: compare with FK of the truth there
    true1 = forward(it.truth_angles, it.anthropometry, shoulder=it.truth_shoulder).sensors[:, 0]
    err = np.linalg.norm(fr.positions[:, 0] - true1, axis=1)
    assert 0.05 < np.sqrt(np.mean(err**2)) < 0.4  # mm-level noise and vibration
    assert err.max() < 1.5
    # the shoulder drifts slowly, by a few cm at most
    drift = np.linalg.norm(it.truth_shoulder - it.truth_shoulder[0], axis=1)
    assert 0.05 < drift.max() < 8.0
    step = np.linalg.norm(np.diff(it.truth_shoulder, axis=0), axis=1)
    assert step.max() < 0.05  # cm per frame: slow


def test_fastener_vibration_rings_while_the_arm_moves() -> None:
    # 4th differences at 30 Hz pass 8-14 Hz ringing (gain ~9) and white noise (gain ~8.4)
    # but not the movement itself (minimum-jerk snap is tiny): the finger sensor's
    # high-frequency content rises while the arm moves and falls back in the holds
    ratios = []
    for s, m in [(1, 1), (2, 13), (5, 5), (7, 16), (11, 20)]:
        it = generate_item(s, m)
        fr = it.recording.frames()
        t = it.truth_t
        moving = np.zeros(len(t), dtype=bool)
        for a, b in it.boundaries:
            moving |= (t >= a) & (t <= b)
        d4 = np.diff(fr.positions[:, 3], n=4, axis=0)
        mm = moving[2:-2]
        ratios.append(np.std(d4[mm]) / np.std(d4[~mm]))
    assert np.median(ratios) > 1.3, ratios


def test_files_read_back_and_are_byte_identical_for_a_seed(tmp_path: Path) -> None:
    items = generate(tmp_path / "a", subjects=1, stimuli=3, seed=2)
    generate(tmp_path / "b", subjects=1, stimuli=3, seed=2)
    names = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert names == sorted(
        ["corpus.json"]
        + [f"s01-m0{i}{ext}" for i in (1, 2, 3) for ext in (".csv", ".json", ".truth.csv")]
    )
    _, mismatch, errors = filecmp.cmpfiles(tmp_path / "a", tmp_path / "b", names, shallow=False)
    assert mismatch == errors == []
    loaded = corpus.load_corpus(tmp_path / "a")
    for a, b in zip(items, loaded, strict=True):
        same_item(a, b)
        assert b.recording_path == tmp_path / "a" / f"{a.name}.csv"
        rec = read_recording(tmp_path / "a" / f"{a.name}.csv")
        assert rec.metadata["stimulus"] == f"m{a.stimulus:02d}"
    man = json.loads((tmp_path / "a" / "corpus.json").read_text())
    assert man["recordings"] == 3
    assert man["total_repetitions"] == sum(it.repetitions for it in items)
    assert [s["name"] for s in man["stimulus_catalogue"]] == [s.name for s in STIMULI[:3]]


def test_output_directory_rules(tmp_path: Path) -> None:
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="not empty"):
        generate(junk, subjects=1, stimuli=1)
    assert (junk / "notes.txt").read_text() == "mine"
    # an earlier corpus is replaced, stale items removed, other files kept
    out = tmp_path / "c"
    generate(out, subjects=1, stimuli=3)
    (out / "README").write_text("keep me")
    generate(out, subjects=1, stimuli=1)
    assert not (out / "s01-m03.csv").exists()
    assert (out / "README").exists()
    assert len(corpus.load_corpus(out)) == 1
    with pytest.raises(ConfigError, match="stimuli"):
        generate(subjects=1, stimuli=21)
    with pytest.raises(ConfigError, match="subjects"):
        generate(subjects=0)
    with pytest.raises(RecordingError, match="no corpus manifest"):
        corpus.load_corpus(junk)


def _streamprim() -> list[str]:
    exe = Path(sys.executable).parent / "streamprim"
    found = str(exe) if exe.exists() else shutil.which("streamprim")
    assert found, "the streamprim console script is not installed"
    return [found]


def test_cli(tmp_path: Path) -> None:
    out = tmp_path / "cli"
    r = subprocess.run(
        [*_streamprim(), "corpus", "--out", str(out), "--subjects", "2", "--stimuli", "2",
         "--seed", "1"],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "wrote 4 recordings" in r.stdout
    assert "repetitions" in r.stdout
    items = corpus.load_corpus(out)
    same_item(items[3], generate_item(2, 2, seed=1))
    r = subprocess.run(
        [*_streamprim(), "corpus", "--out", str(out), "--stimuli", "21"],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert r.returncode == 1
    assert "stimuli must be an integer 1..20; got 21" in r.stderr
    r = subprocess.run(
        [*_streamprim(), "corpus", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert r.returncode == 0
    assert "--subjects" in r.stdout
