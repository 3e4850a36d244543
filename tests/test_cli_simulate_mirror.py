"""`streamprim simulate` and `streamprim mirror`, as a user runs them.

The mirror tests go through a real Mosquitto: `streamprim replay` publishes a corpus
recording's segments, `streamprim mirror` (its own process) plays them on the arm and logs
every simulation step; the executed angles must follow each published segment's
reconstruction.
"""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import Mosquitto
from test_sim_support import small_model

from streamprim.cli import main
from streamprim.corpus import generate_item
from streamprim.messages import SegmentMessage
from streamprim.primitives.classify import classify_recording
from streamprim.primitives.model import PrimitiveModel
from streamprim.primitives.reconstruction import trajectory_from_message
from streamprim.recordings import write_recording


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("simcli")


@pytest.fixture(scope="module")
def model_file(workdir: Path) -> Path:
    path = workdir / "small.npz"
    small_model(path)
    return path


@pytest.fixture(scope="module")
def recording(workdir: Path) -> Path:
    """A corpus recording: subject 2 imitating stimulus 4 (a few repetitions)."""
    path = workdir / "s02-m04.csv"
    write_recording(path, generate_item(2, 4).recording)
    return path


def test_simulate_prints_tracking_and_reconstruction_errors(
    recording: Path, model_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["simulate", str(recording), "--model", str(model_file)]) == 0
    out = capsys.readouterr().out
    assert "tracking (simulated vs desired)" in out
    assert "reconstruction (desired vs recorded)" in out
    assert "gravity compensation on" in out
    assert main(["simulate", str(recording), "--model", str(model_file), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    from streamprim.recordings import read_recording

    msgs = classify_recording(read_recording(recording), PrimitiveModel.load(model_file))
    assert d["segments"] == len(msgs) >= 2
    assert [r["seq"] for r in d["per_segment"]] == [m.seq for m in msgs]
    assert set(d["tracking"]["rms_deg"]) == {"sfe", "saa", "hr", "er"}
    assert 0 < d["tracking"]["rms_overall_deg"] < 2.0
    assert 0 < d["reconstruction"]["rms_overall_deg"] < 30.0
    assert d["settings"]["gravity_compensation"] is True


def test_simulate_options_change_the_servo(
    recording: Path, model_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["simulate", str(recording), "--model", str(model_file), "--json"]
    assert main(args) == 0
    base_d = json.loads(capsys.readouterr().out)
    base = base_d["tracking"]["rms_overall_deg"]
    assert main([*args, "--no-gravity-compensation"]) == 0
    no_gc = json.loads(capsys.readouterr().out)
    assert no_gc["settings"]["gravity_compensation"] is False
    assert no_gc["tracking"]["rms_overall_deg"] > base
    assert main([*args, "--gain", "sfe=50:3", "--gain", "saa=50:3"]) == 0
    soft = json.loads(capsys.readouterr().out)
    assert soft["settings"]["gains"]["r_sfe"] == {"kp": 50.0, "kd": 3.0}
    assert soft["tracking"]["rms_deg"]["sfe"] > 1.5 * base_d["tracking"]["rms_deg"]["sfe"]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--size", "12x9"], "--size"),
        (["--render", "out.avi"], ".mp4 or .gif"),
        (["--gain", "wrist=1:1"], "unknown joint"),
        (["--model", "/nonexistent/model.npz"], "no such file"),
    ],
)
def test_simulate_bad_flags_are_clear_errors(
    recording: Path,
    model_file: Path,
    capsys: pytest.CaptureFixture[str],
    extra: list[str],
    message: str,
) -> None:
    assert main(["simulate", str(recording), "--model", str(model_file), *extra]) == 1
    assert message in capsys.readouterr().err


def test_simulate_missing_recording_names_the_file(
    tmp_path: Path, model_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "nope.csv"
    assert main(["simulate", str(missing), "--model", str(model_file)]) == 1
    assert str(missing) in capsys.readouterr().err


@pytest.mark.render
@pytest.mark.slow
def test_simulate_renders_a_gif(
    recording: Path, model_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "arm.gif"
    args = ["simulate", str(recording), "--model", str(model_file), "--json"]
    assert main([*args, "--render", str(out), "--fps", "2", "--size", "160x120"]) == 0
    d = json.loads(capsys.readouterr().out)
    from PIL import Image

    with Image.open(out) as im:
        assert im.size == (160, 120)
        assert im.n_frames >= 0.5 * d["render"]["frames"]  # identical frames merge
    assert d["render"]["frames"] == pytest.approx(d["simulated_s"] * 2, abs=1.5)


# --------------------------------------------------------------------- the live mirror
def _mirror(broker: Mosquitto, tracker: str, *args: str) -> subprocess.Popen[str]:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "streamprim",
            "mirror",
            "--broker",
            broker.url,
            "--tracker",
            tracker,
            *args,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def _wait_ready(proc: subprocess.Popen[str], marker: str = "mirroring tracker") -> str:
    """Read the mirror's stderr until it says ``marker`` (it is subscribed then)."""
    seen = []
    assert proc.stderr is not None
    for line in proc.stderr:
        seen.append(line)
        if marker in line:
            return "".join(seen)
    proc.wait(timeout=10)
    pytest.fail("mirror exited before subscribing:\n" + "".join(seen))


@pytest.mark.broker
@pytest.mark.render
@pytest.mark.slow
def test_replay_through_mosquitto_is_mirrored_on_the_arm(
    mosquitto: Mosquitto, recording: Path, tmp_path: Path
) -> None:
    """As a user runs them: replay and mirror with the shipped model; the mirror takes it
    from the tracker's retained model card."""
    from streamprim.recordings import read_recording
    from streamprim.resources import model_path

    model = PrimitiveModel.load(model_path())

    n = len(classify_recording(read_recording(recording), model))
    angles = tmp_path / "angles.csv"
    video = tmp_path / "mirror.gif"
    mirror = _mirror(
        mosquitto,
        "arm7",
        "--render",
        str(video),
        "--fps",
        "2",
        "--size",
        "160x120",
        "--count",
        str(n),
        "--speed",
        "25",
        "--angles",
        str(angles),
        "--json",
    )
    try:
        _wait_ready(mirror, "waiting for the model card")
        replay = subprocess.run(
            [
                sys.executable,
                "-m",
                "streamprim",
                "replay",
                str(recording),
                "--broker",
                mosquitto.url,
                "--tracker",
                "arm7",
                "--speed",
                "max",
                "--print",
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert replay.returncode == 0, replay.stderr
        published = [SegmentMessage.from_json(line) for line in replay.stdout.splitlines()]
        assert len(published) == n
        out, err = mirror.communicate(timeout=120)
    finally:
        if mirror.poll() is None:
            mirror.kill()
            mirror.wait()
    assert mirror.returncode == 0, err
    lines = [json.loads(line) for line in out.splitlines()]
    played = [ln["played"] for ln in lines if "played" in ln]
    summary = next(ln["summary"] for ln in lines if "summary" in ln)
    assert [p["seq"] for p in played] == [m.seq for m in published]
    assert summary["played"] == n
    assert summary["model"] == model.model_id
    from PIL import Image

    with Image.open(video) as im:  # rendered headless in the mirror's worker thread
        assert im.size == (160, 120)
        assert im.n_frames > 5
    log = np.genfromtxt(angles, delimiter=",", names=True)
    t, seq = log["t"], log["seq"].astype(int)
    actual = np.column_stack([log[f"actual_{j}"] for j in ("sfe", "saa", "hr", "er")])
    for p, msg in zip(played, published, strict=True):
        tt, want = trajectory_from_message(msg, model)
        sel = seq == msg.seq
        assert sel.sum() > 0.9 * msg.duration_s / 0.002
        ref = np.column_stack(
            [np.interp(t[sel] - p["play_start"] + msg.t_start, tt, want[:, j]) for j in range(4)]
        )
        rms = float(np.sqrt(np.mean((actual[sel] - ref) ** 2)))
        assert rms < 2.0, f"seq {msg.seq}: executed {rms:.2f} deg RMS from its message"
        # the segment moved the arm: a frozen arm cannot pass the check above
        assert np.ptp(ref, axis=0).max() > 5.0


async def _publish(url: str, topic: str, payload: str, *, retain: bool = False) -> None:
    import aiomqtt

    host, port = url.removeprefix("mqtt://").split(":")
    async with aiomqtt.Client(host, int(port)) as c:
        await c.publish(topic, payload, qos=1, retain=retain)


@pytest.mark.broker
def test_mirror_skips_a_segment_of_another_model(mosquitto: Mosquitto, model_file: Path) -> None:
    """Logged, counted and skipped (its coefficients would make a wrong movement), never
    the end of the mirror: the next segment of the right model plays."""
    model = PrimitiveModel.load(model_file)
    mirror = _mirror(
        mosquitto, "arm8", "--model", str(model_file), "--seconds", "60", "--count", "1",
        "--speed", "10", "--json",
    )  # fmt: skip
    try:
        early = _wait_ready(mirror)

        def msg(model_id: str, seq: int) -> SegmentMessage:
            return SegmentMessage(
                tracker="arm8",
                seq=seq,
                t_start=1.0,
                t_end=2.0,
                cluster=0,
                distance=1.0,
                known=True,
                coefficients=(1.0,) * 10,
                reconstruction_rms_deg=1.0,
                model=model_id,
                segmenter="seg2",
            )

        for m in (msg("sp-0123456789ab", 1), msg(model.model_id, 0)):
            asyncio.run(_publish(mosquitto.url, "streamprim/arm8/segment", m.to_json()))
        out, err = mirror.communicate(timeout=60)
    finally:
        if mirror.poll() is None:
            mirror.kill()
            mirror.wait()
    assert mirror.returncode == 0, early + err
    assert "sp-0123456789ab" in err
    assert "classified with model" in err
    summary = json.loads(out.splitlines()[-1])["summary"]
    assert summary["rejected"] == 1
    assert summary["played"] == 1


@pytest.mark.broker
def test_mirror_takes_its_model_from_the_retained_card(
    mosquitto: Mosquitto, tmp_path: Path
) -> None:
    """A card naming a model that is not here is a clear error, not a wrong movement."""
    card = {"schema": "streamprim.model/1", "tracker": "arm9", "id": "sp-feedfeedfeed", "f": 3}
    asyncio.run(_publish(mosquitto.url, "streamprim/arm9/model", json.dumps(card), retain=True))
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "streamprim",
            "mirror",
            "--broker",
            mosquitto.url,
            "--tracker",
            "arm9",
            "--seconds",
            "30",
            "--model-wait",
            "20",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1
    assert "sp-feedfeedfeed" in proc.stderr
    assert "--model" in proc.stderr


@pytest.mark.broker
def test_ctrl_c_stops_the_mirror_cleanly(mosquitto: Mosquitto, model_file: Path) -> None:
    import signal

    mirror = _mirror(mosquitto, "arm10", "--model", str(model_file))
    try:
        _wait_ready(mirror)
        mirror.send_signal(signal.SIGINT)
        _, err = mirror.communicate(timeout=30)
    finally:
        if mirror.poll() is None:
            mirror.kill()
            mirror.wait()
    assert mirror.returncode == 0, err
    assert "mirrored 0 segments of tracker arm10" in err
    assert "Traceback" not in err


def test_simulate_reads_a_raw_capture_as_replay_does(
    recording: Path, model_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from streamprim.recordings import read_recording
    from streamprim.service.sources import write_capture_of

    raw = tmp_path / "s02-m04.raw"
    write_capture_of(read_recording(recording), raw)
    assert main(["simulate", str(raw), "--model", str(model_file), "--json"]) == 0
    from_raw = json.loads(capsys.readouterr().out)
    assert main(["simulate", str(recording), "--model", str(model_file), "--json"]) == 0
    from_csv = json.loads(capsys.readouterr().out)
    assert [s["cluster"] for s in from_raw["per_segment"]] == [
        s["cluster"] for s in from_csv["per_segment"]
    ]
    assert from_raw["tracking"]["rms_overall_deg"] < 2.0
