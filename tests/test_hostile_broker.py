"""Broker settings at the edge: TLS client certificates, the connect timeout and retries.

Against a real Mosquitto: one that requires TLS client certificates (made here with the
openssl command), and one that starts only after the client does.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import Mosquitto, free_port, require_mosquitto

from streamprim.errors import ConfigError
from streamprim.service.config import resolve

pytestmark = pytest.mark.broker


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def make_pki(d: Path) -> None:
    """A CA, a server certificate for 127.0.0.1 and a client certificate, all EC P-256."""
    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")
    _openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.crt", "-days", "2",
             "-subj", "/CN=streamprim test CA", cwd=d)  # fmt: skip
    (d / "server.ext").write_text("subjectAltName=IP:127.0.0.1\n")
    for name, cn in (("server", "127.0.0.1"), ("client", "arm-host")):
        _openssl("req", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj",
                 f"/CN={cn}", cwd=d)  # fmt: skip
        extra = ["-extfile", "server.ext"] if name == "server" else []
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.crt", "-CAkey", "ca.key",
                 "-CAcreateserial", "-out", f"{name}.crt", "-days", "2", *extra, cwd=d)  # fmt: skip


@pytest.fixture
def tls_broker(tmp_path: Path) -> Mosquitto:
    require_mosquitto()
    if shutil.which("openssl") is None:
        pytest.fail("the openssl command is needed to make the test certificates")
    pki = tmp_path / "pki"
    pki.mkdir()
    make_pki(pki)
    broker = Mosquitto(
        workdir=tmp_path,
        allow_anonymous=False,
        extra_conf=(
            f"cafile {pki}/ca.crt\ncertfile {pki}/server.crt\nkeyfile {pki}/server.key\n"
            "require_certificate true\nuse_identity_as_username true\n"
        ),
    )
    broker.start()
    return broker


@pytest.mark.slow
def test_health_and_listen_with_a_tls_client_certificate(
    tls_broker: Mosquitto, tmp_path: Path
) -> None:
    pki = tmp_path / "pki"
    url = f"mqtts://127.0.0.1:{tls_broker.port}"
    try:
        import paho.mqtt.client as paho

        c = paho.Client(paho.CallbackAPIVersion.VERSION2, protocol=paho.MQTTv5)
        c.tls_set(str(pki / "ca.crt"), str(pki / "client.crt"), str(pki / "client.key"))
        c.connect("127.0.0.1", tls_broker.port)
        c.loop_start()
        status = {"schema": "streamprim.status/1", "tracker": "arm1", "state": "online",
                  "at": time.time()}  # fmt: skip
        c.publish(
            "streamprim/arm1/status", json.dumps(status), qos=1, retain=True
        ).wait_for_publish(5)
        c.loop_stop()
        c.disconnect()
        base = [sys.executable, "-m", "streamprim", "health", "--broker", url, "--tracker", "arm1",
                "--timeout", "3", "--ca-file", str(pki / "ca.crt")]  # fmt: skip
        ok = subprocess.run(
            [*base, "--cert-file", str(pki / "client.crt"), "--key-file", str(pki / "client.key")],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert ok.returncode == 0, ok.stderr
        assert ok.stdout.startswith("arm1: online")
        # the same certificate through the environment, for listen
        env = {
            **__import__("os").environ,
            "STREAMPRIM_BROKER_CA_FILE": str(pki / "ca.crt"),
            "STREAMPRIM_BROKER_CERT_FILE": str(pki / "client.crt"),
            "STREAMPRIM_BROKER_KEY_FILE": str(pki / "client.key"),
        }
        listen = subprocess.run(
            [sys.executable, "-m", "streamprim", "listen", "--broker", url, "--tracker", "arm1",
             "--seconds", "3", "--json"],
            capture_output=True, text=True, timeout=60, env=env,
        )  # fmt: skip
        assert listen.returncode == 0, listen.stderr
        assert json.loads(listen.stdout.splitlines()[0])["state"] == "online"
        # without a client certificate the broker ends the handshake
        refused = subprocess.run(base, capture_output=True, text=True, timeout=60)
        assert refused.returncode == 1
        assert "Traceback" not in refused.stderr
        assert "unhealthy" in refused.stderr
    finally:
        tls_broker.stop()


def test_connect_settings_are_resolved_and_checked() -> None:
    cfg = resolve({"--connect-timeout": "1.5", "--connect-retries": "7"}, {})
    assert cfg.broker.connect_timeout_s == 1.5
    assert cfg.broker.connect_retries == 7
    cfg = resolve({}, {"STREAMPRIM_BROKER_CONNECT_TIMEOUT": "9"})
    assert cfg.broker.connect_timeout_s == 9.0
    assert cfg.broker.connect_retries == 2
    for flags in ({"--connect-timeout": "0"}, {"--connect-timeout": "nan"},
                  {"--connect-retries": "-1"}, {"--connect-retries": "x"}):  # fmt: skip
        with pytest.raises(ConfigError, match="connect_"):
            resolve(flags, {})


def _replay(recording: Path, url: str, *flags: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "streamprim", "replay", str(recording), "--broker", url,
         "--tracker", "late", "--speed", "max", *flags],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from streamprim.corpus import generate_item
    from streamprim.recordings import write_recording

    path = tmp_path_factory.mktemp("rec") / "s01-m02.csv"
    write_recording(path, generate_item(1, 2).recording)
    return path


def test_replay_gives_up_after_its_attempts(recording: Path) -> None:
    url = f"mqtt://127.0.0.1:{free_port()}"
    proc = _replay(recording, url, "--connect-timeout", "0.5", "--connect-retries", "1")
    _, err = proc.communicate(timeout=120)  # a replay that never gave up would hang here
    assert proc.returncode == 1
    m = re.search(rf"cannot connect to broker {re.escape(url)}: (\d+) attempts failed within", err)
    assert m, err
    assert int(m.group(1)) >= 2  # 1 + retries at least (a refused connection is retried fast)
    assert "--connect-retries" in err
    assert "Traceback" not in err


@pytest.mark.slow
def test_replay_waits_for_a_broker_that_starts_late(recording: Path, tmp_path: Path) -> None:
    """What gave up with the fixed 3 s (as under load): the broker answers 3.5 s after the
    replay's first attempt failed; with an 8 s connect timeout the replay waits for it."""
    require_mosquitto()
    broker = Mosquitto(workdir=tmp_path)
    url = f"mqtt://127.0.0.1:{broker.port}"
    proc = _replay(recording, url, "--connect-timeout", "8", "--connect-retries", "3")
    seen = []
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            seen.append(line)
            if "unreachable" in line:
                break
        threading.Event().wait(3.5)
        broker.start()
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        broker.stop()
    assert proc.returncode == 0, "".join(seen) + err
