"""`streamprim listen`, `replay` and `run` as a user runs them: subprocesses, a real broker."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import jsonschema
import pytest
from conftest import Mosquitto, wait_until
from service_support import Proc

from streamprim.messages import SegmentMessage

ROOT = Path(__file__).parents[1]
SCHEMA = json.loads((ROOT / "docs" / "schema" / "segment.schema.json").read_text())


def seg(seq: int, tracker: str = "arm1") -> SegmentMessage:
    return SegmentMessage(
        tracker=tracker,
        seq=seq,
        t_start=1.0 + seq,
        t_end=1.5 + seq,
        cluster=2,
        distance=1.0,
        known=True,
        coefficients=(1.0, 2.0),
        reconstruction_rms_deg=0.5,
        model="m",
        segmenter="seg2",
    )


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    started: list[Proc] = []
    yield started
    for pr in started:
        if pr.p.poll() is None:
            pr.p.kill()
            pr.p.wait()


def pub(broker: Mosquitto, topic: str, payload: str, *, retain: bool = False) -> None:
    cmd = ["mosquitto_pub", "-p", str(broker.port), "-q", "1", "-t", topic, "-m", payload]
    subprocess.run([*cmd, "-r"] if retain else cmd, check=True, timeout=10)


@pytest.mark.broker
def test_listen_prints_json_skips_malformed_and_exits_0_on_sigint(
    mosquitto: Mosquitto, procs: list[Proc]
) -> None:
    pub(
        mosquitto,
        "streamprim/arm1/status",
        json.dumps({"state": "online", "frames": 9}),
        retain=True,
    )
    lp = Proc("listen", "--broker", mosquitto.url, "--json")
    procs.append(lp)
    # the retained status arrives once the subscription is in place
    wait_until(lambda: any('"online"' in ln for ln in lp.lines), 15, "listen to subscribe")
    pub(mosquitto, "streamprim/arm1/segment", "{not json")
    pub(mosquitto, "streamprim/arm1/segment", json.dumps({**seg(0).to_dict(), "known": "?"}))
    pub(mosquitto, "streamprim/arm1/segment", seg(1).to_json())
    pub(mosquitto, "streamprim/arm2/segment", seg(2, tracker="arm2").to_json())
    pub(mosquitto, "streamprim/arm1/segment", seg(1).to_json())  # a duplicate
    pub(mosquitto, "streamprim/arm1/status", json.dumps({"state": "offline"}))
    wait_until(lambda: any('"offline"' in ln for ln in lp.lines), 10, "the offline status")
    assert lp.stop() == 0
    objs = [json.loads(ln) for ln in lp.lines]
    segs = [o for o in objs if o.get("schema") == "streamprim.segment/1"]
    for o in segs:
        jsonschema.validate(o, SCHEMA)
    assert [(o["tracker"], o["seq"]) for o in segs] == [("arm1", 1), ("arm2", 2)]
    assert [o["state"] for o in objs if "state" in o] == ["online", "offline"]
    assert "skipping malformed message on streamprim/arm1/segment" in lp.stderr
    assert "not valid JSON" in lp.stderr
    assert "field 'known'" in lp.stderr


@pytest.mark.broker
def test_listen_table_and_durable_client_id(mosquitto: Mosquitto, procs: list[Proc]) -> None:
    first = Proc(
        "listen",
        "--broker",
        mosquitto.url,
        "--tracker",
        "arm1",
        "--client-id",
        "cli-durable",
        "--no-status",
        "--count",
        "1",
    )
    procs.append(first)
    # subscribe, receive one, exit: the session stays on the broker
    wait_until(lambda: "subscribed to" in first.stderr, 15, "listen to subscribe")
    pub(mosquitto, "streamprim/arm1/segment", seg(0).to_json())
    assert first.wait() == 0
    for i in (1, 2, 3):  # published while nobody listens
        pub(mosquitto, "streamprim/arm1/segment", seg(i).to_json())
    again = Proc(
        "listen",
        "--broker",
        mosquitto.url,
        "--tracker",
        "arm1",
        "--client-id",
        "cli-durable",
        "--no-status",
        "--count",
        "3",
    )
    procs.append(again)
    assert again.wait() == 0
    assert first.lines[0].split()[:2] == ["tracker", "seq"]  # the table header
    rows = [ln.split() for ln in again.lines[1:]]
    assert [(r[0], int(r[1])) for r in rows] == [("arm1", 1), ("arm1", 2), ("arm1", 3)]


@pytest.mark.broker
def test_listen_bad_input_is_a_clear_error(mosquitto: Mosquitto) -> None:
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "streamprim",
            "listen",
            "--broker",
            mosquitto.url,
            "--tracker",
            "a/b",
        ],
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert res.returncode == 1
    assert "invalid tracker id 'a/b'" in res.stderr
    res = subprocess.run(
        [sys.executable, "-m", "streamprim", "listen", "--broker", "http://x"],
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert res.returncode == 1
    assert "mqtt:// or mqtts://" in res.stderr


@pytest.mark.broker
def test_run_with_an_unreachable_port_is_a_clear_error(
    mosquitto: Mosquitto, tmp_path: Path
) -> None:
    from service_support import model_path

    missing = tmp_path / "no-such-tty"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "streamprim",
            "run",
            "--port",
            str(missing),
            "--broker",
            mosquitto.url,
            "--model",
            str(model_path()),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 1
    assert f"cannot open serial port '{missing}'" in res.stderr
    assert "Traceback" not in res.stderr


@pytest.mark.broker
def test_run_with_refused_credentials_stops_before_opening_the_port(tmp_path: Path) -> None:
    from service_support import model_path

    passwd = tmp_path / "passwd"
    subprocess.run(["mosquitto_passwd", "-c", "-b", str(passwd), "ops", "right"], check=True)
    broker = Mosquitto(
        workdir=tmp_path, allow_anonymous=False, extra_conf=f"password_file {passwd}\n"
    )
    broker.start()
    try:
        res = subprocess.run(
            [
                sys.executable,
                "-m",
                "streamprim",
                "run",
                "--port",
                str(tmp_path / "tty"),
                "--broker",
                f"mqtt://ops@127.0.0.1:{broker.port}",
                "--model",
                str(model_path()),
            ],
            capture_output=True,
            text=True,
            timeout=60,
            env={**os.environ, "STREAMPRIM_BROKER_PASSWORD": "wrong"},
        )
    finally:
        broker.stop()
    assert res.returncode == 1
    assert "refused the credentials of user 'ops'" in res.stderr
    assert "wrong" not in res.stderr
    assert "serial port" not in res.stderr  # the port was never opened
