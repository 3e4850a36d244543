"""Hostile messages on a real Mosquitto: every subscriber logs, counts and skips them.

Whoever can publish on ``streamprim/#`` can leave a retained payload there that every
subscriber receives at start-up. None of ``listen``, ``health`` and ``mirror`` may die of
one, however it is built (100,000 nested brackets, numbers that overflow or allocate
gigabytes, a segment of another model); each goes on with the valid messages after it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import Mosquitto
from test_sim_support import small_model

from streamprim.messages import SegmentMessage

pytestmark = pytest.mark.broker

NESTED = b"[" * 100_000


def publish(broker: Mosquitto, topic: str, payload: bytes | str, *, retain: bool = False) -> None:
    import paho.mqtt.client as paho

    c = paho.Client(paho.CallbackAPIVersion.VERSION2, protocol=paho.MQTTv5)
    c.connect("127.0.0.1", broker.port)
    c.loop_start()
    try:
        c.publish(topic, payload, qos=1, retain=retain).wait_for_publish(5)
    finally:
        c.loop_stop()
        c.disconnect()


def segment(tracker: str, model: str, *, seq: int = 0, f: int = 10, **kw: Any) -> dict[str, Any]:
    d = SegmentMessage(
        tracker=tracker,
        seq=seq,
        t_start=1.0,
        t_end=2.0,
        cluster=0,
        distance=1.0,
        known=True,
        coefficients=(0.0,) * f,
        reconstruction_rms_deg=1.0,
        model=model,
        segmenter="seg2",
        n_samples=31,
        fs_hz=30.0,
    ).to_dict()
    d.update(kw)
    return d


def streamprim(*args: str) -> subprocess.Popen[str]:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.Popen(
        [sys.executable, "-m", "streamprim", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def read_until(proc: subprocess.Popen[str], marker: str) -> str:
    seen: list[str] = []
    assert proc.stderr is not None
    for line in proc.stderr:
        seen.append(line)
        if marker in line:
            return "".join(seen)
    proc.wait(timeout=10)
    pytest.fail(f"exited (rc {proc.returncode}) before {marker!r}:\n" + "".join(seen))


def finish(proc: subprocess.Popen[str], timeout: float = 60) -> tuple[str, str]:
    """Wait for the process to end, then read the rest of its output.

    Through the same text streams :func:`read_until` read from (``communicate`` would read
    the pipes underneath and lose what those streams had buffered already). The outputs
    are a few kB, far below a pipe's capacity, so waiting first cannot deadlock.
    """
    try:
        proc.wait(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.stdout is not None
    assert proc.stderr is not None
    return proc.stdout.read(), proc.stderr.read()


def test_listen_survives_retained_nested_payloads(mosquitto: Mosquitto) -> None:
    for kind in ("status", "segment", "model"):
        publish(mosquitto, f"streamprim/arm1/{kind}", NESTED, retain=True)
    proc = streamprim(
        "listen", "--broker", mosquitto.url, "--tracker", "arm1", "--count", "1", "--json"
    )
    try:
        early = read_until(proc, "subscribed to")
        # the retained garbage arrives right after the subscription; then a valid segment
        publish(mosquitto, "streamprim/arm1/segment", json.dumps(segment("arm1", "m")))
        out, err = finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = early + err
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    assert "nested deeper than 16 levels" in err
    assert json.loads(out.splitlines()[-1])["tracker"] == "arm1"
    assert "skipped 2 malformed messages" in err  # the status and the segment (model: not read)


def test_health_survives_a_retained_nested_status(mosquitto: Mosquitto) -> None:
    publish(mosquitto, "streamprim/arm1/status", NESTED, retain=True)
    res = subprocess.run(
        [sys.executable, "-m", "streamprim", "health", "--broker", mosquitto.url,
         "--tracker", "arm1", "--timeout", "2"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert res.returncode == 1
    assert "Traceback" not in res.stderr
    assert "no retained status from tracker 'arm1'" in res.stderr
    status = {"schema": "streamprim.status/1", "tracker": "arm1", "state": "online",
              "at": time.time()}  # fmt: skip
    publish(mosquitto, "streamprim/arm1/status", json.dumps(status), retain=True)
    res = subprocess.run(
        [sys.executable, "-m", "streamprim", "health", "--broker", mosquitto.url,
         "--tracker", "arm1", "--timeout", "5"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("arm1: online")


@pytest.mark.slow
def test_mirror_logs_counts_and_skips_every_bad_message(
    mosquitto: Mosquitto, tmp_path: Path
) -> None:
    model_file = tmp_path / "small.npz"
    model = small_model(model_file)
    mid = model.model_id
    publish(mosquitto, "streamprim/arm3/model", NESTED, retain=True)
    publish(mosquitto, "streamprim/arm3/segment", NESTED, retain=True)
    proc = streamprim(
        "mirror", "--broker", mosquitto.url, "--tracker", "arm3", "--model", str(model_file),
        "--count", "1", "--speed", "10", "--seconds", "60", "--json",
    )  # fmt: skip
    try:
        early = read_until(proc, "mirroring tracker")
        hostile = [
            segment("arm3", mid, seq=5, n_samples=1_000_000_000),
            segment("arm3", mid, seq=10**30),
            segment("arm3", mid, seq=5, t_end=1e7, duration_s=1e7 - 1.0),
            segment("arm3", mid, seq=5, n_samples=0),
            segment("arm3", mid, seq=5, fs_hz=0),
        ]
        unplayable = [
            segment("arm3", "sp-0123456789ab", seq=6),  # another model
            segment("arm3", mid, seq=7, f=3),  # the wrong number of coefficients
        ]
        for d in [*hostile, *unplayable]:
            publish(mosquitto, "streamprim/arm3/segment", json.dumps(d))
        publish(mosquitto, "streamprim/arm3/segment", json.dumps(segment("arm3", mid, seq=0)))
        out, err = finish(proc, 90)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = early + err
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    lines = [json.loads(line) for line in out.splitlines()]
    summary = next(ln["summary"] for ln in lines if "summary" in ln)
    assert [ln["played"]["seq"] for ln in lines if "played" in ln] == [0]
    assert summary["malformed"] == 2 + len(hostile)  # the retained card and segment, the five
    assert summary["rejected"] == len(unplayable)
    assert "classified with model 'sp-0123456789ab'" in err
    assert "3 coefficients, the model has 10" in err
