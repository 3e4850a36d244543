"""`streamprim import`: motion capture -> sensor recordings with the truth.

The round trip is what makes the truth trustworthy: a BVH built here from known joint
angles (the project's convention written as BVH channels, on a walking, turning trunk)
must import to exactly those angles, and to the sensor positions that forward kinematics
gives for the placement the importer reports.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import MOCAP, require_shared
from fastrak.orientation import quaternion_to_matrix

from streamprim.cli import main
from streamprim.kinematics.model import Anthropometry, forward, rotations
from streamprim.mocap import MocapError, compare_to_truth, import_clip, load_clips, read_truth
from streamprim.mocap.asf import parse_amc, parse_asf
from streamprim.mocap.bvh import parse_bvh
from streamprim.mocap.importer import ImportOptions
from streamprim.recordings import read_recording

QUIET = ImportOptions(sway_cm=0.0, noise_cm=0.0, noise_deg=0.0, shoulder_cm=(30.0, 15.0, -15.0))


def synth_bvh(
    angles: np.ndarray,
    *,
    twist: np.ndarray | None = None,
    left: np.ndarray | None = None,
    rate: float = 120.0,
) -> str:
    """A BVH in the body frame's axes (x forward, y right, z down) whose right arm takes
    ``angles`` (n, 4) [sfe, saa, hr, er]: RightArm's channels Y, X, Z are sfe, -saa, hr
    (``Ry(sfe)·Rx(-saa)·Rz(hr)``), RightForeArm's Y is er; the hand twists by ``twist``
    (deg) about the forearm. The left arm takes ``left`` mirrored (``S·R·S``: sfe, +saa,
    -hr). The root walks forward and turns: the trunk carries the arm."""
    n = len(angles)
    tw = np.zeros(n) if twist is None else twist
    lf = np.zeros((n, 4)) if left is None else left
    head = """HIERARCHY
ROOT Hips
{
 OFFSET 0 0 0
 CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
 JOINT Chest
 {
  OFFSET 0 0 -20
  CHANNELS 3 Zrotation Yrotation Xrotation
  JOINT RightShoulder
  {
   OFFSET 0 3 -15
   JOINT RightArm
   {
    OFFSET 0 15 0
    CHANNELS 3 Yrotation Xrotation Zrotation
    JOINT RightForeArm
    {
     OFFSET 0 0 30
     CHANNELS 3 Zrotation Xrotation Yrotation
     JOINT RightHand
     {
      OFFSET 0 0 26
      CHANNELS 3 Zrotation Yrotation Xrotation
      End Site
      {
       OFFSET 0 0 10
      }
     }
    }
   }
  }
  JOINT LeftShoulder
  {
   OFFSET 0 -3 -15
   JOINT LeftArm
   {
    OFFSET 0 -15 0
    CHANNELS 3 Yrotation Xrotation Zrotation
    JOINT LeftForeArm
    {
     OFFSET 0 0 30
     CHANNELS 3 Zrotation Xrotation Yrotation
     JOINT LeftHand
     {
      OFFSET 0 0 26
      CHANNELS 3 Zrotation Yrotation Xrotation
     }
    }
   }
  }
 }
}
MOTION
"""
    rows = []
    for i in range(n):
        s, a, r, e = angles[i]
        ls, la, lr, le = lf[i]
        vals = [
            *(10 + i * 0.2, 5.0, 0.0, 30.0 * np.sin(i / 60), 0.0, 0.0),
            *(5.0 * np.sin(i / 40), 0.0, 0.0),
            *(s, -a, r),
            *(0.0, 0.0, e),
            *(tw[i], 0.0, 0.0),
            *(ls, la, -lr),
            *(0.0, 0.0, le),
            *(0.0, 0.0, 0.0),
        ]
        rows.append(" ".join(f"{v:.10f}" for v in vals))
    return head + f"Frames: {n}\nFrame Time: {1 / rate:.10f}\n" + "\n".join(rows) + "\n"


def _angles(n: int, phase: float = 0.0) -> np.ndarray:
    t = np.arange(n) / 120.0 + phase
    er = np.clip(50 + 70 * np.sin(1.6 * t), 0.0, None)  # straight for a while
    return np.column_stack(
        [60 + 50 * np.sin(t), 20 + 25 * np.sin(0.7 * t), 40 * np.sin(1.3 * t), er]
    )


def _expected_sensors(rec_frames: object, angles: np.ndarray, anth: Anthropometry) -> np.ndarray:
    st = rec_frames.station_t  # type: ignore[attr-defined]
    ticks = np.rint(st * 120.0).astype(int)
    out = np.empty((*st.shape, 3))
    for k in range(4):
        out[:, k] = forward(angles[ticks[:, k]], anth, shoulder=(30.0, 15.0, -15.0)).sensors[:, k]
    return out


def test_round_trip_truth_and_sensors_match_forward_kinematics() -> None:
    ang = _angles(480)
    clip = parse_bvh(synth_bvh(ang), source="synth.bvh")
    it = import_clip(clip, "synth", QUIET)
    n = len(it.truth_t)
    assert n == 119  # (4 s - 3/120 s) at 30 Hz, + 1
    assert np.allclose(it.truth_t, np.arange(n) / 30.0)
    np.testing.assert_allclose(it.truth_angles, ang[::4][:n], atol=1e-5)
    # straight-elbow frames are there and still exact (hr from the humerus bone)
    assert (ang[::4][:n, 3] < 5).sum() > 10
    anth = Anthropometry.from_dict(it.info["anthropometry"])
    assert anth.upper_arm_cm == pytest.approx(30.0)
    assert anth.forearm_cm == pytest.approx(26.0)
    fr = it.recording.frames()
    np.testing.assert_allclose(fr.positions, _expected_sensors(fr, ang, anth), atol=2e-4)
    # stations 2..4 sampled 1/120 s apart within each 30 Hz frame
    np.testing.assert_allclose(np.diff(fr.station_t, axis=1), 1 / 120.0, atol=1e-12)
    # the true joint centres are forward kinematics too
    pose = forward(ang[::4][:n], anth, shoulder=(30.0, 15.0, -15.0))
    np.testing.assert_allclose(it.truth_elbow, pose.elbow, atol=1e-6)
    np.testing.assert_allclose(it.truth_wrist, pose.wrist, atol=1e-6)
    # orientation: the bone's frame times the mounting rotation
    mounts = np.array([s["mount_matrix"] for s in it.info["placement"]["sensors"]])
    r_sh, r_fa = rotations(ang[np.rint(fr.station_t * 120).astype(int)].reshape(-1, 4))
    r_sh, r_fa = r_sh.reshape(n, 4, 3, 3), r_fa.reshape(n, 4, 3, 3)
    assert it.recording.orientation is not None
    got = quaternion_to_matrix(it.recording.orientation.reshape(n, 4, 4))
    for k, seg in enumerate((r_sh, r_fa, r_fa, r_fa)):
        np.testing.assert_allclose(got[:, k], seg[:, k] @ mounts[k], atol=1e-5)


def test_default_placement_is_on_the_skin_and_on_axis_is_on_the_bone() -> None:
    clip = parse_bvh(synth_bvh(_angles(200)), source="synth.bvh")
    for on_axis, lo, hi in ((False, 1.5, 4.0), (True, 0.0, 0.5)):
        opts = ImportOptions(on_axis=on_axis)
        offs = np.array(
            import_clip(clip, "synth", opts).info["placement"]["sensors"][0]["offset_cm"]
        )
        off = np.hypot(offs[0], offs[1])
        assert lo <= off <= hi


def test_pronation_in_the_hand_joint_turns_the_forearm_sensors() -> None:
    ang = _angles(480)
    twist = 50.0 * np.sin(np.arange(480) / 70.0)
    clip = parse_bvh(synth_bvh(ang, twist=twist), source="synth.bvh")
    it = import_clip(clip, "synth", QUIET)
    # the angles do not see the twist (no DOF in the model) ...
    n = len(it.truth_t)
    np.testing.assert_allclose(it.truth_angles, ang[::4][:n], atol=1e-5)
    # found where it lives: in the hand joint, not in the forearm joint (a hinge)
    assert it.info["twist_range_deg"]["RightHand"] > 90
    assert it.info["twist_range_deg"]["RightForeArm"] < 1e-6
    # ... but station 2 turns about the forearm by it: its offset in the model's forearm
    # frame rotates about z by the twist (up to one constant)
    fr = it.recording.frames()
    ticks = np.rint(fr.station_t[:, 1] * 120).astype(int)
    pose = forward(
        ang[ticks], Anthropometry.from_dict(it.info["anthropometry"]), shoulder=(30.0, 15.0, -15.0)
    )
    local = np.einsum("nji,nj->ni", pose.r_forearm, fr.positions[:, 1] - pose.elbow)
    turn = np.degrees(np.arctan2(local[:, 1], local[:, 0]))
    d = (turn - twist[ticks] + 180) % 360 - 180
    assert np.ptp(d) < 1e-2


def test_left_arm_is_mirrored_into_the_right_arm_convention() -> None:
    right = _angles(300)
    left = _angles(300, phase=1.7)
    clip = parse_bvh(synth_bvh(right, left=left), source="synth.bvh")
    it_r = import_clip(clip, "synth", QUIET)
    it_l = import_clip(clip, "synth", ImportOptions(**{**QUIET.__dict__, "arm": "left"}))
    n = len(it_l.truth_t)
    np.testing.assert_allclose(it_r.truth_angles, right[::4][:n], atol=1e-5)
    np.testing.assert_allclose(it_l.truth_angles, left[::4][:n], atol=1e-5)
    anth = Anthropometry.from_dict(it_l.info["anthropometry"])
    fr = it_l.recording.frames()
    np.testing.assert_allclose(fr.positions, _expected_sensors(fr, left, anth), atol=2e-4)
    assert it_l.info["joints"]["upper"] == "LeftArm"


def test_same_seed_same_files_other_seed_other_placement(tmp_path: Path) -> None:
    bvh = tmp_path / "clip.bvh"
    bvh.write_text(synth_bvh(_angles(200)))
    for d, seed in (("a", "4"), ("b", "4"), ("c", "5")):
        assert main(["import", str(bvh), "--out", str(tmp_path / d), "--seed", seed]) == 0
    for f in ("clip.csv", "clip.truth.csv", "clip.json"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes()
    assert (tmp_path / "a" / "clip.csv").read_bytes() != (tmp_path / "c" / "clip.csv").read_bytes()
    # the truth does not depend on the seed, the sensors do
    ta, tc = (
        read_truth(tmp_path / "a" / "clip.truth.csv"),
        read_truth(tmp_path / "c" / "clip.truth.csv"),
    )
    np.testing.assert_allclose(ta.angles, tc.angles)
    rec = read_recording(tmp_path / "a" / "clip.csv")
    assert rec.orientation_kind == "quaternion"
    assert rec.metadata["placement"] == "skin"


def test_placement_file_sets_offsets_and_mounts(tmp_path: Path) -> None:
    bvh = tmp_path / "clip.bvh"
    bvh.write_text(synth_bvh(_angles(200)))
    sensors = [
        {"station": 1, "offset_cm": [0.0, 3.0, 15.0], "mount_deg": [0.0, 0.0, 0.0]},
        {"station": 2, "offset_cm": [0.0, 2.5, 13.0]},
        {"station": 3, "offset_cm": [1.0, 2.0, 24.0]},
        {"station": 4, "offset_cm": [0.0, 1.5, 10.0], "mount_deg": [90.0, 0.0, 0.0]},
    ]
    pf = tmp_path / "placement.json"
    pf.write_text(json.dumps({"format": "streamprim-placement", "version": 1, "sensors": sensors}))
    args = ["import", str(bvh), "--out", str(tmp_path / "o"), "--placement", str(pf)]
    assert main([*args, "--orientation", "euler", "--sway", "0"]) == 0
    info = json.loads((tmp_path / "o" / "clip.json").read_text())
    assert info["anthropometry"]["sensor_offsets_cm"][3] == pytest.approx([0.0, 1.5, 36.0])
    assert info["placement"]["sensors"][3]["mount_deg"] == pytest.approx([90.0, 0.0, 0.0])
    assert read_recording(tmp_path / "o" / "clip.csv").orientation_kind == "euler"
    sensors[2]["station"] = 2
    pf.write_text(json.dumps({"format": "streamprim-placement", "version": 1, "sensors": sensors}))
    assert main(args) == 2


def test_compare_to_truth_scores_what_it_says(tmp_path: Path) -> None:
    clip = parse_bvh(synth_bvh(_angles(480)), source="synth.bvh")
    it = import_clip(clip, "synth", QUIET)
    truth = read_truth_from(it, tmp_path)
    est = truth.angles.copy()
    est[:, 0] += 2.0
    est[:, 2] += 3.0
    flip = np.flatnonzero(truth.angles[:, 3] > 10)[:5]
    est[flip, 3] = -truth.angles[flip, 3]
    res = compare_to_truth(truth.t, est, truth, truth.elbow + np.array([0.0, 3.0, 4.0]))
    assert res["sfe"] == pytest.approx(2.0)
    assert res["saa"] == pytest.approx(0.0, abs=1e-5)
    assert res["hr"] == pytest.approx(3.0)
    assert res["elbow_cm"] == pytest.approx(5.0)
    assert res["wrong_branch"] == pytest.approx(5 / np.count_nonzero(truth.angles[:, 3] > 10))


def read_truth_from(it: object, tmp_path: Path):  # type: ignore[no-untyped-def]
    from streamprim.mocap.importer import write_imported

    write_imported(tmp_path, it)  # type: ignore[arg-type]
    return read_truth(tmp_path / "synth.truth.csv")


# ----------------------------------------------------------------------------- bad files

GOOD = synth_bvh(_angles(20))


def _bad(text: str, tmp_path: Path, name: str = "bad.bvh") -> MocapError:
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(MocapError) as ei:
        load_clips([p])
    assert str(p) in str(ei.value)
    return ei.value


def test_bad_bvh_files_name_file_and_line(tmp_path: Path) -> None:
    lines = GOOD.splitlines()
    motion = lines.index("MOTION")
    # truncated in the hierarchy, and in the frames
    e = _bad("\n".join(lines[:20]), tmp_path)
    assert "MOTION" in e.reason
    e = _bad("\n".join(lines[:-3]) + "\n", tmp_path)
    assert "cut short" in e.reason
    # wrong channel count: a value missing on one frame line
    bad = lines.copy()
    bad[motion + 5] = " ".join(bad[motion + 5].split()[:-1])
    e = _bad("\n".join(bad), tmp_path)
    assert e.line == motion + 6
    assert "expected 27 channel values" in e.reason
    # channel count that does not match the names
    e = _bad(
        GOOD.replace(
            "CHANNELS 3 Zrotation Yrotation Xrotation\n  JOINT Right",
            "CHANNELS 4 Zrotation Yrotation Xrotation\n  JOINT Right",
            1,
        ),
        tmp_path,
    )
    assert "JOINT" in e.reason
    assert e.line == 10  # the line where a channel name was expected
    # not a number
    bad = lines.copy()
    bad[motion + 4] = bad[motion + 4].replace("0.0000000000", "abc", 1)
    e = _bad("\n".join(bad), tmp_path)
    assert e.line == motion + 5
    assert "'abc'" in e.reason
    e = _bad(GOOD.replace("OFFSET 0 0 30", "OFFSET 0 nan 30", 1), tmp_path)
    assert "finite" in e.reason
    # absurd sizes
    e = _bad(GOOD.replace("Frames: 20", "Frames: 999999999"), tmp_path)
    assert "Frames" in e.reason
    e = _bad(GOOD.replace("Frame Time: 0.0083333333", "Frame Time: 1e9"), tmp_path)
    assert "Frame Time" in e.reason
    deep = "HIERARCHY\nROOT j0\n{\nOFFSET 0 0 0\n" + "".join(
        f"JOINT j{i}\n{{\nOFFSET 0 0 1\n" for i in range(1, 200)
    )
    e = _bad(deep, tmp_path)
    assert "nested deeper" in e.reason or "MOTION" in e.reason
    e = _bad(deep + "}\n" * 200 + "MOTION\nFrames: 1\nFrame Time: 0.01\n\n", tmp_path)
    assert "nested deeper" in e.reason


def test_files_over_the_size_limit_are_refused_unread(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import streamprim.mocap.clip as clip_mod

    monkeypatch.setattr(clip_mod, "MAX_FILE_BYTES", 1000)
    e = _bad(GOOD, tmp_path)
    assert "limit is 1000" in e.reason
    monkeypatch.undo()
    p = tmp_path / "binary.bvh"
    p.write_bytes(b"HIERARCHY\n\xff\xfe\x00")
    with pytest.raises(MocapError, match=r"binary\.bvh, line 2: not a text file"):
        load_clips([p])


def test_mixamo_names_and_units_in_metres() -> None:
    ang = _angles(200)
    text = synth_bvh(ang).replace("Right", "mixamorig:Right").replace("Left", "mixamorig:Left")
    it = import_clip(parse_bvh(text, source="m.bvh"), "m", QUIET)
    assert it.info["joints"]["upper"] == "mixamorig:RightArm"
    n = len(it.truth_t)
    np.testing.assert_allclose(it.truth_angles, ang[::4][:n], atol=1e-5)
    # the same skeleton in metres: the unit is inferred from the arm's size
    import re

    metres = re.sub(
        r"OFFSET (\S+) (\S+) (\S+)",
        lambda m: "OFFSET " + " ".join(f"{float(v) / 100:g}" for v in m.groups()),
        synth_bvh(ang),
    )
    it_m = import_clip(parse_bvh(metres, source="m.bvh"), "m", QUIET)
    assert it_m.info["length_units"] == "m"
    assert it_m.info["anthropometry"]["upper_arm_cm"] == pytest.approx(30.0)
    np.testing.assert_allclose(it_m.truth_angles, ang[::4][:n], atol=1e-5)


def test_unknown_joints_and_no_arm(tmp_path: Path) -> None:
    p = tmp_path / "clip.bvh"
    p.write_text(GOOD.replace("Right", "Port"))
    assert main(["import", str(p), "--out", str(tmp_path / "o")]) == 2
    args = ["import", str(p), "--out", str(tmp_path / "o")]
    assert (
        main([*args, "--joints", "upper=PortArm,forearm=PortForeArm,hand=PortHand,other=LeftArm"])
        == 0
    )
    assert main([*args, "--joints", "upper=PortArm,forearm=Nope,hand=PortHand"]) == 2
    # without other=, the other arm is found by the usual naming (Right/Left, _R/_L, ...)
    text = synth_bvh(_angles(200)).replace("Right", "Arm_R").replace("Left", "Arm_L")
    it = import_clip(
        parse_bvh(text, source="s.bvh"),
        "s",
        ImportOptions(
            **{
                **QUIET.__dict__,
                "joints": {"upper": "Arm_RArm", "forearm": "Arm_RForeArm", "hand": "Arm_RHand"},
            }
        ),
    )
    assert it.info["joints"]["other"] == "Arm_LArm"
    assert it.info["joints"]["trunk"] == "Chest"
    np.testing.assert_allclose(it.truth_angles, _angles(200)[::4][: len(it.truth_t)], atol=1e-5)
    assert main([*args, "--joints", "elbow=PortArm"]) == 2


def test_bad_asf_and_amc(tmp_path: Path) -> None:
    asf = require_shared(MOCAP / "cmu" / "07-walk.asf").read_text()
    amc = require_shared(MOCAP / "cmu" / "07_05-walk.amc").read_text()
    sk = parse_asf(asf, source="s.asf")
    with pytest.raises(MocapError, match=r"a\.amc, line 13: unknown bone 'rhumerusx'"):
        parse_amc(amc.replace("rhumerus", "rhumerusx", 1), sk, source="a.amc")
    with pytest.raises(
        MocapError, match=r"line 14: bone 'rradius' \(rx\): expected 1 numbers; got 2"
    ):
        parse_amc(amc.replace("rradius 56.1989", "rradius 56.1989 3", 1), sk, source="a.amc")
    with pytest.raises(MocapError, match=r"not a number: 'x'"):
        parse_amc(amc.replace("rradius 56.1989", "rradius x", 1), sk, source="a.amc")
    cut = "\n".join(amc.splitlines()[:20])
    with pytest.raises(MocapError, match=r"frame 1 lacks bone"):
        parse_amc(cut, sk, source="a.amc")
    with pytest.raises(MocapError, match=r"no :hierarchy"):
        parse_asf(asf[: asf.index(":hierarchy")], source="s.asf")
    with pytest.raises(MocapError, match=r"hierarchy: unknown bone 'rhandx'"):
        parse_asf(asf.replace("rwrist rhand rthumb", "rwrist rhandx rthumb"), source="s.asf")


def test_amc_finds_its_asf_by_the_cmu_naming(tmp_path: Path) -> None:
    src = require_shared(MOCAP / "cmu")
    (tmp_path / "07-walk.asf").write_text((src / "07-walk.asf").read_text())
    amc = tmp_path / "07_05-walk.amc"
    amc.write_text((src / "07_05-walk.amc").read_text())
    assert main(["import", str(amc), "--out", str(tmp_path / "o")]) == 0
    rec = read_recording(tmp_path / "o" / "07_05-walk.csv")
    assert rec.metadata["subject"] == "cmu-07"
    assert rec.metadata["label"] == "walk"
    # another trial of the same subject: the same straps (placement), its own noise
    other = tmp_path / "07_06-walk.amc"
    other.write_text(amc.read_text())
    assert main(["import", str(other), "--out", str(tmp_path / "o")]) == 0
    infos = [
        json.loads((tmp_path / "o" / f"{n}.json").read_text()) for n in ("07_05-walk", "07_06-walk")
    ]
    assert infos[0]["placement"] == infos[1]["placement"]
    assert infos[0]["shoulder_cm"] == infos[1]["shoulder_cm"]
    csvs = [
        (tmp_path / "o" / f"{n}.csv").read_text().split("t,station")[1]
        for n in ("07_05-walk", "07_06-walk")
    ]
    assert csvs[0] != csvs[1]
    (tmp_path / "07-walk.asf").unlink()
    assert main(["import", str(amc), "--out", str(tmp_path / "o")]) == 2


def test_cli_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["import", str(tmp_path / "none.bvh"), "--out", str(tmp_path / "o")]) == 2
    assert "none.bvh" in capsys.readouterr().err
    p = tmp_path / "clip.txt"
    p.write_text("x")
    assert main(["import", str(p), "--out", str(tmp_path / "o")]) == 2
    bvh = tmp_path / "clip.bvh"
    bvh.write_text(GOOD)
    with pytest.raises(SystemExit) as ei:
        main(["import", str(bvh), "--out", str(tmp_path / "o"), "--noise-cm", "-1"])
    assert ei.value.code == 2
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["import", str(bvh), "--out", str(blocker)]) == 2
    capsys.readouterr()
    (tmp_path / "ro").mkdir()
    (tmp_path / "ro" / "clip.csv").mkdir()  # the output path is taken by a directory
    assert main(["import", str(bvh), "--out", str(tmp_path / "ro")]) == 1
    assert "cannot write" in capsys.readouterr().err


# ------------------------------------------------------------------------ the shared set


def test_every_shared_file_parses_and_imports() -> None:
    root = require_shared(MOCAP)
    files = sorted((root / "bandai-namco-2").glob("*.bvh"))
    assert len(files) == 147
    cmu = [root / "cmu" / "07_05-walk.amc", root / "cmu" / "09_06-run.amc"]
    clips = load_clips([*files, *cmu])
    assert len(clips) == 149
    for name, clip in clips:
        it = import_clip(clip, name, ImportOptions(orientation="none"))
        a = it.truth_angles
        assert np.all(np.isfinite(a)), name
        assert a[:, 3].min() >= 0.0, name
        up = it.info["anthropometry"]["upper_arm_cm"]
        assert 20 < up < 40, name
        if name.startswith("dataset-2"):
            assert it.info["joints"]["trunk"] == "Chest"
            assert it.info["labels"]["content"] in name
        else:
            assert it.info["joints"]["trunk"] == "thorax"
            # CMU's forearm twist lives in rwrist
            assert it.info["twist_range_deg"]["rwrist"] > 5.0
    # the ASF/AMC conventions: the elbow's angle is rradius's one degree of freedom
    walk = dict(clips)["07_05-walk"]
    it = import_clip(walk, "07_05-walk", ImportOptions())
    rradius = walk.motion[:, walk.rot_cols[walk.index("rradius")][0]]
    np.testing.assert_allclose(it.truth_angles[:, 3], rradius[::4][: len(it.truth_t)], atol=1e-6)


def test_angles_truth_reports_the_errors_of_what_it_wrote(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bvh = tmp_path / "clip.bvh"
    bvh.write_text(synth_bvh(_angles(1200)))
    assert main(["import", str(bvh), "--out", str(tmp_path), "--sway", "0"]) == 0
    rec = tmp_path / "clip.csv"
    out = tmp_path / "angles.csv"
    capsys.readouterr()
    assert main(["angles", str(rec), "-o", str(out), "--joints", "--truth"]) == 0
    err = capsys.readouterr().err
    assert f"against {tmp_path / 'clip.truth.csv'}" in err
    # the figures are those of the written angles against the truth
    import re

    table = np.loadtxt(out, delimiter=",", skiprows=1)
    truth = read_truth(tmp_path / "clip.truth.csv")
    cal_free = compare_to_truth(table[:, 0], table[:, 1:5], truth)
    for key in ("sfe", "saa", "hr", "er"):
        m = re.search(rf"\b{key} ([0-9.]+) deg", err)
        assert m, err
        assert float(m.group(1)) == pytest.approx(cal_free[key], abs=0.006)
    assert re.search(r"elbow position [0-9.]+ cm", err)
    # an explicit truth file that is not one: input error
    bad = tmp_path / "bad.truth.csv"
    bad.write_text("t,x\n1,2\n")
    assert main(["angles", str(rec), "-o", str(out), "--truth", str(bad)]) == 1
    assert "expected the header" in capsys.readouterr().err
