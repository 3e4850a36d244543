"""`streamprim demo`, the README's first command, as a user runs it: a subprocess.

One run with Mosquitto and the video (the default on this machine) is checked for what the
user reads (segments as they arrive, the summary) and what it leaves behind (the video,
segments.jsonl, summary.json), all consistent with each other. A second run uses the
embedded broker (what a fresh machine without Mosquitto gets) and is ended with Ctrl-C.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from conftest import missing

from streamprim.messages import SegmentMessage

ROOT = Path(__file__).resolve().parents[1]
SCHEMA = ROOT / "docs" / "schema" / "segment.schema.json"
ROW = re.compile(r"^\s*(\d+)\s+-?\d+\.\d+\s+\d+\.\d+\s+\d+\s+\d+\.\d+\s+(known|UNKNOWN)\s")

pytestmark = [pytest.mark.slow, pytest.mark.pty]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    env["PYTHONUNBUFFERED"] = "1"
    for var in ("STREAMPRIM_CONFIG", "STREAMPRIM_BROKER", "STREAMPRIM_MODEL"):
        env.pop(var, None)
    return env


def _demo(*args: str) -> list[str]:
    return [sys.executable, "-m", "streamprim", "demo", *args]


@pytest.mark.broker
@pytest.mark.render
def test_demo_streams_classifies_prints_and_renders(tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = subprocess.run(
        _demo("--seconds", "16", "--out", str(out)),
        capture_output=True,
        text=True,
        timeout=240,
        env=_env(),
        cwd=tmp_path,
    )
    assert res.returncode == 0, f"stdout:\n{res.stdout}\nstderr:\n{res.stderr}"
    text = res.stdout
    assert "Traceback" not in res.stderr, res.stderr
    # what it started, in words
    for line in ("  tracker   ", "  broker    mosquitto", "  model     ", "  video     "):
        assert line in text, f"missing {line!r} in:\n{text}"
    # each segment as a row as it arrived, seq 0, 1, 2, ...
    rows = [m for m in map(ROW.match, text.splitlines()) if m]
    seqs = [int(m.group(1)) for m in rows]
    assert len(seqs) >= 2, f"too few segments in 16 s:\n{text}"
    assert seqs == list(range(len(seqs)))
    # the summary agrees with the rows and with the files
    summary = json.loads((out / "summary.json").read_text())
    assert summary["segments"] == len(rows) == summary["segments_published"]
    assert summary["known"] + summary["unknown"] == len(rows)
    assert summary["known"] == sum(1 for m in rows if m.group(2) == "known")
    assert not summary["interrupted"]
    lat = summary["latency_ms"]
    assert lat["samples"] + len(lat["with_ik_calibration"]) == len(rows)
    assert lat["samples"] >= 1, "no segment closed after the IK's calibration"
    # Bounds far above what the demo gives on a 2-core machine shared with other work (p99
    # 1.9-7.9 ms; reconstruction median 2.6-6.1 deg; tracking 0.76-1.08 deg), far below
    # what a fault gives: a segment held back until the next one (seconds), a wrong
    # primitive or stretch (tens of degrees; the default model's test median is 5.3 deg,
    # the paper's 22.3 deg), an arm that does not follow its servos
    assert 0 < lat["p50"] <= lat["p99"] < 1000.0
    assert 0 < summary["reconstruction_rms_deg"]["median"] < 20.0
    assert summary["tracking"] is not None
    assert 0 < summary["tracking"]["rms_overall_deg"] < 5.0
    assert re.search(r"latency\s+p50 \d+\.\d ms, p99 \d+\.\d ms", text)
    assert re.search(r"tracking\s+\d+\.\d+ deg RMS", text)
    assert f"segments        {len(rows)} received of {len(rows)} published" in text
    # segments.jsonl: the messages the subscriber received, valid against the schema
    import jsonschema

    schema = json.loads(SCHEMA.read_text())
    lines = (out / "segments.jsonl").read_text().splitlines()
    assert len(lines) == len(rows)
    msgs = []
    for line in lines:
        d = json.loads(line)
        jsonschema.validate(d, schema)
        msg = SegmentMessage.from_dict(d)
        assert msg.tracker == "demo"
        assert msg.published_at is not None
        msgs.append(msg)
    assert [m.seq for m in msgs] == seqs
    # the summary's reconstruction figure is that of the messages received
    rms = [m.reconstruction_rms_deg for m in msgs]
    assert summary["reconstruction_rms_deg"]["median"] == pytest.approx(np.median(rms), rel=1e-12)
    # the video: where the summary says, several frames, and the arm moves in it
    video = Path(summary["video"])
    assert video.exists(), summary
    assert str(video) in text
    import imageio.v3 as iio

    frames = np.stack(list(iio.imiter(video)))
    assert frames.shape[0] >= 20, frames.shape
    assert frames.shape[-1] == 3
    diffs = np.abs(np.diff(frames.astype(np.int16), axis=0)).mean(axis=(1, 2, 3))
    assert (diffs > 0.05).sum() >= 5, "the video hardly changes: the arm does not move"


@pytest.mark.broker
def test_demo_on_the_embedded_broker_ends_cleanly_on_ctrl_c(tmp_path: Path) -> None:
    try:
        import amqtt  # noqa: F401
    except ImportError as exc:  # pragma: no cover - the demo extra installs it
        missing(f"amqtt cannot be imported ({exc})", "pip install -e '.[demo]'")
    out = tmp_path / "out"
    proc = subprocess.Popen(
        _demo("--seconds", "120", "--out", str(out), "--broker", "embedded", "--video", "none"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
        cwd=tmp_path,
    )
    lines: list[str] = []
    streaming = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("Streaming"):
                streaming.set()
        streaming.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert streaming.wait(120), "".join(lines)
        assert proc.poll() is None, "".join(lines)
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(10)
    err = proc.stderr.read() if proc.stderr else ""
    text = "".join(lines)
    assert rc == 0, f"exit {rc}\nstdout:\n{text}\nstderr:\n{err}"
    assert "Traceback" not in err, err
    assert "broker    embedded amqtt" in text
    assert "Summary (interrupted)" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True
    assert summary["segments"] == summary["segments_published"]


def test_the_demo_broker_sends_at_once_where_mosquitto_knows_how(tmp_path: Path) -> None:
    # set_tcp_nodelay (Mosquitto 2.0 on) keeps a subscriber's segments from waiting ~40 ms
    # behind a delayed ACK; an older Mosquitto refuses to start on a line it does not know
    import shutil

    from streamprim.cli.demo import mosquitto_version, nodelay_conf

    assert nodelay_conf((2, 0)) == "set_tcp_nodelay true\n"
    assert nodelay_conf((1, 6)) == ""
    assert nodelay_conf(()) == ""
    fake = tmp_path / "mosquitto"
    fake.write_text("#!/bin/sh\necho 'mosquitto version 1.6.9'\necho\necho 'Usage: ...'\n")
    fake.chmod(0o755)
    assert mosquitto_version(str(fake)) == ("mosquitto 1.6.9", (1, 6))
    real = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
    if Path(real).exists():
        line, numbers = mosquitto_version(real)
        assert line.startswith("mosquitto ")
        assert numbers >= (1, 0)
