"""Configuration: file < environment < flags, resolved once; every key documented."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from streamprim.errors import ConfigError
from streamprim.service.clock import ManualClock, Pacer, parse_speed
from streamprim.service.config import KEYS, resolve

DOCS = Path(__file__).parents[1] / "docs" / "configuration.md"

TWO = """
model = "m.npz"
[broker]
url = "mqtt://file-host:1884"
username = "ops"
[publish]
queue_size = 50
spool_dir = "/tmp/spool"
angles = true
[serial]
baud = 57600
[[tracker]]
id = "left"
port = "/dev/ttyUSB0"
[[tracker]]
id = "right"
port = "/dev/ttyUSB1"
stations = 3
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "streamprim.toml"
    p.write_text(text)
    return p


def test_defaults_work_with_the_emulator_and_a_local_broker() -> None:
    cfg = resolve({}, {})
    assert cfg.broker.url == "mqtt://localhost:1883"
    assert cfg.broker.protocol == "5"
    assert [(t.id, t.port, t.stations, t.baud) for t in cfg.trackers] == [
        ("arm1", "/dev/fastrak", 4, 115200)
    ]
    assert cfg.publish.queue_size == 10_000
    assert cfg.publish.spool_dir is None


def test_file_then_environment_then_flags(tmp_path: Path) -> None:
    conf = write(tmp_path, TWO)
    cfg = resolve({}, {}, conf)
    assert [t.id for t in cfg.trackers] == ["left", "right"]
    assert cfg.trackers[1].stations == 3
    assert cfg.trackers[0].baud == 57600
    assert cfg.trackers[0].model == "m.npz"
    assert cfg.broker.url == "mqtt://ops@file-host:1884"
    assert cfg.publish.angles is True
    assert cfg.publish.spool_dir == Path("/tmp/spool")

    env = {
        "STREAMPRIM_BROKER": "mqtt://env-host",
        "STREAMPRIM_QUEUE_SIZE": "70",
        "STREAMPRIM_TRACKER": "right",
        "STREAMPRIM_BROKER_PASSWORD": "pw",
    }
    cfg = resolve({}, env, conf)
    assert (cfg.broker.host, cfg.broker.port, cfg.broker.password) == ("env-host", 1883, "pw")
    assert cfg.broker.username == "ops"  # the file's username still applies
    assert cfg.publish.queue_size == 70
    assert [t.id for t in cfg.trackers] == ["right"]
    assert cfg.source["publish.queue_size"] == "env"

    cfg = resolve(
        {"--queue-size": "90", "--broker": "mqtts://flag-host", "--port": "/dev/ttyUSB9"}, env, conf
    )
    assert cfg.publish.queue_size == 90
    assert (cfg.broker.host, cfg.broker.tls, cfg.broker.port) == ("flag-host", True, 8883)
    assert [(t.id, t.port, t.stations) for t in cfg.trackers] == [("right", "/dev/ttyUSB9", 3)]
    assert cfg.source["broker.url"] == "flag"


def test_password_file_and_secrets_stay_out_of_errors(tmp_path: Path) -> None:
    pw = tmp_path / "pw"
    pw.write_text("hunter2\n")
    cfg = resolve({"--password-file": str(pw)}, {"STREAMPRIM_BROKER_PASSWORD": "other"})
    assert cfg.broker.password == "hunter2"
    assert "hunter2" not in repr(cfg)
    with pytest.raises(ConfigError, match="password_file") as ei:
        resolve({"--password-file": str(tmp_path / "missing")}, {})
    assert "hunter2" not in str(ei.value)


@pytest.mark.parametrize(
    ("text", "env", "flags", "needle"),
    [
        ("[broker]\nurll = 'x'\n", {}, {}, r"unknown key broker\.urll"),
        ("[brokr]\n", {}, {}, "unknown key or section 'brokr'"),
        ("[publish]\nqueue_size = 'big'\n", {}, {}, r"publish\.queue_size: expected an integer"),
        ("[[tracker]]\nport = '/dev/x'\n", {}, {}, "missing 'id'"),
        ("[[tracker]]\nid = 'a/b'\n", {}, {}, "tracker #1.*invalid tracker id"),
        ("[[tracker]]\nid = 'a'\n[[tracker]]\nid = 'a'\n", {}, {}, "'a' is used twice"),
        ("[[tracker]]\nid = 'a'\ncolour = 1\n", {}, {}, "unknown key 'colour'"),
        (TWO, {"STREAMPRIM_TRACKER": "middle"}, {}, "'middle'.*defines left, right"),
        (TWO, {}, {"--port": "/dev/x"}, "select one with --tracker"),
        ("x = [", {}, {}, "not valid TOML"),
        ("", {"STREAMPRIM_QUEUE_SIZE": "-3"}, {}, "queue_size: expected >= 1"),
        ("", {"STREAMPRIM_MQTT_PROTOCOL": "4"}, {}, "one of 5, 3.1.1"),
        ("", {"STREAMPRIM_BROKER": "tcp://x"}, {}, "mqtt:// or mqtts://"),
        ("", {}, {"--stations": "5"}, "stations: expected 1..4"),
        ("", {"STREAMPRIM_ANGLES": "maybe"}, {}, "STREAMPRIM_ANGLES.*true or false"),
    ],
)
def test_bad_configuration_names_what_and_where(
    tmp_path: Path, text: str, env: dict[str, str], flags: dict[str, str], needle: str
) -> None:
    with pytest.raises(ConfigError, match=needle):
        resolve(flags, env, write(tmp_path, text))


def test_every_key_env_and_flag_is_documented() -> None:
    doc = DOCS.read_text()
    for key in KEYS:
        assert f"`{key.dotted}`" in doc, key.dotted
        if key.env:
            assert f"`{key.env}`" in doc, key.env
        if key.flag:
            assert f"`{key.flag}`" in doc, key.flag


def test_speed_and_pacing_on_an_injected_clock() -> None:
    assert parse_speed("max") is None
    assert parse_speed("10") == 10.0
    for bad in ("0", "-1", "fast", "nan"):
        with pytest.raises(ConfigError, match="--speed"):
            parse_speed(bad)

    async def pace(speed: float | None) -> list[float]:
        clock = ManualClock()
        p = Pacer(speed, clock)
        for t in (5.0, 5.5, 7.0, 7.0, 8.0):
            await p.wait_until(t)
        return clock.sleeps

    assert asyncio.run(pace(1.0)) == [0.5, 1.5, 1.0]
    assert asyncio.run(pace(2.0)) == [0.25, 0.75, 0.5]
    assert asyncio.run(pace(None)) == []  # --speed max takes no sleeps at all
