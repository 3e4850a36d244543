"""Deployment files: what can be checked without Docker, udev or a running systemd.

The compose file and the Dockerfile are parsed and every ``streamprim ...`` command they run
is parsed by the real command-line parser (so a renamed flag or subcommand fails here, not
on an operator's host); the Mosquitto config is started on a real Mosquitto; the systemd
unit is checked by ``systemd-analyze verify`` where available; the udev rule's syntax and
the keys an operator relies on are checked.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import os
import re
import shlex
import shutil
import socket
import subprocess
import sys
import threading
import tomllib
from pathlib import Path
from typing import Any

import pytest
import yaml
from conftest import free_port, require_mosquitto, wait_until

from streamprim.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCKER = ROOT / "docker"
COMPOSE = DOCKER / "compose.yaml"
DOCKERFILE = DOCKER / "Dockerfile"
MOSQUITTO_CONF = DOCKER / "mosquitto.conf"
ENTRYPOINT = DOCKER / "mosquitto-entrypoint.sh"
UNIT = ROOT / "drivers" / "systemd" / "streamprim.service"
UNIT_CONFIG = ROOT / "drivers" / "systemd" / "streamprim.toml"
UDEV = ROOT / "drivers" / "udev" / "99-fastrak.rules"

_DEFAULT = re.compile(r"\$\{(\w+)(?::?-([^}]*))?\}")
_SHELL_OPS = {"&", "&&", ";", "||", "|"}


def interpolate(s: str) -> str:
    """Compose-style ``${VAR:-default}`` -> default (``$$`` -> ``$``), as with an empty env."""
    return _DEFAULT.sub(lambda m: m.group(2) or "", s).replace("$$", "$")


def assert_streamprim_command(argv: list[str], where: str) -> None:
    """``argv`` (without the leading ``streamprim``) parses as a real subcommand."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        pytest.fail(f"{where}: `streamprim {shlex.join(argv)}` does not parse (exit {exc.code})")
    assert getattr(args, "_run", None) is not None, f"{where}: no subcommand in {argv}"


def commands_in_shell(script: str) -> list[list[str]]:
    """The ``streamprim ...`` commands of a simple shell script (no nesting)."""
    tokens = shlex.split(script.replace(";", " ; "), posix=True)
    out: list[list[str]] = []
    current: list[str] = []
    for tok in [*tokens, ";"]:
        if tok in _SHELL_OPS:
            if current and current[0] == "exec":
                current = current[1:]
            if current and current[0] == "streamprim":
                out.append(current[1:])
            current = []
        else:
            current.append(tok)
    return out


# ---------------------------------------------------------------------------- compose


@pytest.fixture(scope="module")
def compose() -> dict[str, object]:
    data = yaml.safe_load(COMPOSE.read_text())
    assert isinstance(data, dict)
    return data


def _services(compose: dict[str, object]) -> dict[str, dict[str, object]]:
    services = compose["services"]
    assert isinstance(services, dict)
    return services


def test_compose_has_broker_daemon_and_optional_profiles(compose: dict[str, object]) -> None:
    services = _services(compose)
    assert {"mosquitto", "streamprim", "emulator", "listener"} <= set(services)
    # broker and daemon start by default; emulator and listener only with their profile
    assert "profiles" not in services["mosquitto"]
    assert "profiles" not in services["streamprim"]
    assert services["emulator"]["profiles"] == ["emulator"]
    assert services["listener"]["profiles"] == ["listener"]
    # the broker mounts this directory's config, which exists
    mounts = [interpolate(v) for v in services["mosquitto"]["volumes"]]  # type: ignore[attr-defined]
    conf_mount = next(m for m in mounts if m.endswith("/mosquitto/config/mosquitto.conf:ro"))
    assert (DOCKER / conf_mount.split(":")[0]).resolve() == MOSQUITTO_CONF
    # the daemon gets the serial device and the dialout group, waits for a healthy broker
    daemon = services["streamprim"]
    assert [interpolate(d) for d in daemon["devices"]] == ["/dev/fastrak:/dev/fastrak"]  # type: ignore[attr-defined]
    assert [interpolate(str(g)) for g in daemon["group_add"]] == ["20"]  # type: ignore[attr-defined]
    assert daemon["depends_on"] == {"mosquitto": {"condition": "service_healthy"}}
    assert "healthcheck" in daemon
    # every streamprim service builds this repository's Dockerfile
    for name in ("streamprim", "emulator", "listener"):
        build = services[name]["build"]
        assert (COMPOSE.parent / build["context"] / build["dockerfile"]).resolve() == DOCKERFILE  # type: ignore[index]


def _compose_commands(compose: dict[str, object]) -> list[tuple[str, list[str]]]:
    found: list[tuple[str, list[str]]] = []
    for name, svc in _services(compose).items():
        if svc.get("image", "").startswith("streamprim"):  # type: ignore[attr-defined]
            entry = svc.get("entrypoint")
            command = [interpolate(str(c)) for c in svc.get("command", [])]  # type: ignore[attr-defined]
            if entry is None:  # the image's ENTRYPOINT is streamprim
                found.append((f"compose service {name}", command))
            else:
                assert entry == ["sh", "-c"], f"service {name}: unexpected entrypoint {entry}"
                for argv in commands_in_shell(" ".join(command)):
                    found.append((f"compose service {name} (sh -c)", argv))
        health = svc.get("healthcheck", {})
        test = health.get("test") if isinstance(health, dict) else None
        if test and test[0] == "CMD" and test[1] == "streamprim":
            found.append((f"compose healthcheck of {name}", [interpolate(t) for t in test[2:]]))
    return found


def test_every_compose_command_is_a_real_subcommand(compose: dict[str, object]) -> None:
    commands = _compose_commands(compose)
    subcommands = {
        argv[next(i for i, a in enumerate(argv) if not a.startswith("-"))] for _, argv in commands
    }
    assert {"run", "emulate", "listen", "health"} <= subcommands
    for where, argv in commands:
        assert_streamprim_command(argv, where)


# ---------------------------------------------------------------------------- Dockerfile


def _dockerfile_instructions() -> list[tuple[str, str]]:
    text = DOCKERFILE.read_text().replace("\\\n", " ")
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def test_dockerfile_runtime_image() -> None:
    ins = _dockerfile_instructions()
    froms = [rest for word, rest in ins if word == "FROM"]
    assert all(f.split()[0] == "python:3.11-slim" for f in froms), froms
    # the last stage runs as an unprivileged user in group dialout
    runtime = ins[max(i for i, (w, _) in enumerate(ins) if w == "FROM") :]
    users = [rest for word, rest in runtime if word == "USER"]
    assert users, "the runtime stage sets no USER"
    assert users[-1] not in ("root", "0")
    runs = " ".join(rest for word, rest in runtime if word == "RUN")
    assert f"useradd --system --gid {users[-1]} --groups dialout" in runs
    env = " ".join(rest for word, rest in runtime if word == "ENV")
    assert "MUJOCO_GL=egl" in env
    for lib in ("libegl1", "libgl1-mesa-dri", "libopengl0"):  # what MuJoCo's EGL backend loads
        assert lib in runs, f"{lib} not installed in the runtime image"


def test_dockerfile_copies_what_the_wheel_build_needs() -> None:
    """A new package directory in pyproject.toml must also reach the build stage."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    needed = {"pyproject.toml", project["project"]["readme"], "LICENSE"}
    needed |= {d for d in project["tool"]["setuptools"]["package-dir"].values() if d != "."}
    needed |= {p.split(".")[0] for p in project["tool"]["setuptools"]["packages"]} - {"fastrak"}
    copied: set[str] = set()
    for word, rest in _dockerfile_instructions():
        if word == "COPY" and not rest.startswith("--from"):
            copied.update(p.rstrip("/") for p in rest.split()[:-1])
    missing = {n for n in needed if not any(n == c or n.startswith(c + "/") for c in copied)}
    assert not missing, f"Dockerfile does not COPY {sorted(missing)}"
    for c in copied:
        assert (ROOT / c).exists(), f"Dockerfile copies {c}, which does not exist"
    ignore = (DOCKER / "Dockerfile.dockerignore").read_text().splitlines()
    for c in copied:
        assert f"!{c}" in ignore or f"!{c}/**" in ignore, f"{c} is excluded by the dockerignore"


def test_every_dockerfile_command_is_a_real_subcommand() -> None:
    ins = _dockerfile_instructions()
    entry = next(json.loads(rest) for word, rest in ins if word == "ENTRYPOINT")
    cmd = next(json.loads(rest) for word, rest in reversed(ins) if word == "CMD")
    assert entry == ["streamprim"]
    assert_streamprim_command(cmd, "Dockerfile CMD")
    health = next(rest for word, rest in ins if word == "HEALTHCHECK")
    health_cmd = json.loads(health[health.index("CMD") + 3 :].strip())
    assert health_cmd[0] == "streamprim"
    assert_streamprim_command(health_cmd[1:], "Dockerfile HEALTHCHECK")


# ---------------------------------------------------------------------------- Mosquitto


def test_the_shipped_broker_is_secured_by_default(compose: dict[str, object]) -> None:
    """Authentication on, and the port published on the host's loopback only by default."""
    text = MOSQUITTO_CONF.read_text()
    active = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    assert "allow_anonymous false" in active
    assert "allow_anonymous true" not in active
    assert "password_file /mosquitto/secrets/passwd" in active
    services = _services(compose)
    broker = services["mosquitto"]
    assert broker["entrypoint"] == ["/bin/sh", "/mosquitto-entrypoint.sh"]
    mounts = [interpolate(v) for v in broker["volumes"]]  # type: ignore[attr-defined]
    script = next(m for m in mounts if m.endswith(":/mosquitto-entrypoint.sh:ro"))
    assert (DOCKER / script.split(":")[0]).resolve() == ENTRYPOINT
    assert "mqtt-secrets:/mosquitto/secrets" in mounts
    assert [interpolate(p) for p in broker["ports"]] == ["127.0.0.1:1883:1883"]  # type: ignore[attr-defined]
    # the broker's own health check authenticates too
    assert "-u streamprim" in " ".join(broker["healthcheck"]["test"])  # type: ignore[index]
    # every streamprim service has the account, through a file on the read-only volume
    for name in ("streamprim", "emulator", "listener"):
        svc = services[name]
        env = svc["environment"]
        assert env["STREAMPRIM_BROKER_USERNAME"] == "streamprim", name  # type: ignore[index]
        pw_file = env["STREAMPRIM_BROKER_PASSWORD_FILE"]  # type: ignore[index]
        assert pw_file == "/run/secrets/mqtt/streamprim.password", name
        assert "mqtt-secrets:/run/secrets/mqtt:ro" in svc["volumes"], name  # type: ignore[operator]
    assert "mqtt-secrets" in compose["volumes"]  # type: ignore[operator]


def _paho(port: int, user: str | None = None, password: str | None = None) -> tuple[Any, Any]:
    """Connect with paho; (client, the CONNACK reason code)."""
    import paho.mqtt.client as paho

    got: list[Any] = []
    done = threading.Event()
    c = paho.Client(paho.CallbackAPIVersion.VERSION2, protocol=paho.MQTTv5)
    if user is not None:
        c.username_pw_set(user, password)

    def on_connect(client: Any, userdata: Any, flags: Any, rc: Any, props: Any = None) -> None:
        got.append(rc)
        done.set()

    c.on_connect = on_connect
    c.connect("127.0.0.1", port)
    c.loop_start()
    assert done.wait(5), "no CONNACK"
    return c, got[0]


@pytest.mark.broker
def test_the_shipped_broker_refuses_anonymous_clients_and_keeps_retained_messages(
    compose: dict[str, object],
) -> None:
    """docker/mosquitto-entrypoint.sh on the real Mosquitto with the shipped config, moved
    only to a free port and a temporary directory: it creates the account at the first
    start, refuses an anonymous client and a wrong password, accepts the account, keeps a
    retained message and the same password across a restart."""
    require_mosquitto()
    import tempfile

    # Started as root, Mosquitto drops to its own user: the directory must be reachable
    # by it (pytest's tmp_path is private to root).
    work = Path(tempfile.mkdtemp(prefix="streamprim-broker-"))
    work.chmod(0o755)
    try:
        health = _services(compose)["mosquitto"]["healthcheck"]["test"]  # type: ignore[index]
        assert health[0] == "CMD-SHELL"
        _run_the_shipped_broker(work, interpolate(health[1]))
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _run_the_shipped_broker(work: Path, health_cmd: str) -> None:
    port = free_port()
    data, secrets = work / "data", work / "secrets"
    data.mkdir()
    data.chmod(0o777)
    text = MOSQUITTO_CONF.read_text()
    assert "\nlistener 1883\n" in text
    assert "persistence_location /mosquitto/data/" in text
    conf = work / "mosquitto.conf"
    conf.write_text(
        text.replace("\nlistener 1883\n", f"\nlistener {port} 127.0.0.1\n")
        .replace("/mosquitto/data/", f"{data}/")
        .replace("/mosquitto/secrets/", f"{secrets}/")
    )
    env = {
        **os.environ,
        "MOSQUITTO_CONFIG": str(conf),
        "MOSQUITTO_SECRETS": str(secrets),
        "MOSQUITTO_BIN": shutil.which("mosquitto") or "/usr/sbin/mosquitto",
    }

    def start() -> subprocess.Popen[bytes]:
        proc = subprocess.Popen(
            ["/bin/sh", str(ENTRYPOINT)], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
        )

        def listening() -> bool:
            assert proc.poll() is None, proc.stdout.read().decode() if proc.stdout else ""
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                    return True
            except OSError:
                return False

        wait_until(listening, 10, "mosquitto to listen with docker/mosquitto.conf")
        return proc

    proc = start()
    try:
        password = (secrets / "streamprim.password").read_text().strip()
        assert len(password) == 32
        assert password not in (secrets / "passwd").read_text()  # stored hashed
        assert (secrets / "passwd").stat().st_mode & 0o077 == 0
        c, rc = _paho(port)
        assert rc.is_failure, str(rc)  # anonymous: refused
        assert "authori" in str(rc).lower(), str(rc)
        c.loop_stop()
        c, rc = _paho(port, "streamprim", "wrong")
        assert rc.is_failure, str(rc)
        c.loop_stop()
        pub, rc = _paho(port, "streamprim", password)
        assert not rc.is_failure, str(rc)
        pub.publish(
            "streamprim/arm1/status", b'{"state":"online"}', qos=1, retain=True
        ).wait_for_publish(5)
        pub.loop_stop()
        pub.disconnect()
    finally:
        proc.terminate()
        proc.wait(5)
    proc = start()  # the second start keeps the account and the retained message
    try:
        assert (secrets / "streamprim.password").read_text().strip() == password
        got: list[bytes] = []
        sub, rc = _paho(port, "streamprim", password)
        assert not rc.is_failure, str(rc)
        sub.on_message = lambda c, u, m: got.append(m.payload)
        sub.subscribe("streamprim/+/status", qos=1)
        wait_until(lambda: bool(got), 5, "the retained status")
        sub.loop_stop()
        sub.disconnect()
        assert got == [b'{"state":"online"}']
        # the broker's compose health check, moved to this port and directory, passes
        cmd = health_cmd.replace("/mosquitto/secrets/", f"{secrets}/").replace(
            "-h localhost", f"-h 127.0.0.1 -p {port}"
        )
        hc = subprocess.run(["sh", "-c", cmd], capture_output=True, text=True, timeout=30)
        assert hc.returncode == 0, hc.stdout + hc.stderr
        # and streamprim's own client, with the password file, as the compose services do
        res = subprocess.run(
            [sys.executable, "-m", "streamprim", "health", "--broker",
             f"mqtt://127.0.0.1:{port}", "--tracker", "arm1", "--timeout", "3"],
            capture_output=True, text=True, timeout=60,
            env={**os.environ, "STREAMPRIM_BROKER_USERNAME": "streamprim",
                 "STREAMPRIM_BROKER_PASSWORD_FILE": str(secrets / "streamprim.password")},
        )  # fmt: skip
        assert res.returncode == 0, res.stderr
        assert res.stdout.startswith("arm1: online")
        res = subprocess.run(
            [sys.executable, "-m", "streamprim", "health", "--broker",
             f"mqtt://127.0.0.1:{port}", "--tracker", "arm1", "--timeout", "3"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert res.returncode == 1
        assert "refused the credentials of anonymous client" in res.stderr
    finally:
        proc.terminate()
        proc.wait(5)


# ---------------------------------------------------------------------------- systemd


def parse_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """A systemd unit file as section -> key -> values (keys may repeat)."""
    sections: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] | None = None
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], {})
            continue
        assert current is not None, f"line {n}: key outside a section: {raw!r}"
        key, eq, value = line.partition("=")
        assert eq, f"line {n}: not KEY=VALUE: {raw!r}"
        assert key.strip().isidentifier(), f"line {n}: bad key: {raw!r}"
        current.setdefault(key.strip(), []).append(value.strip())
    return sections


def test_systemd_unit_keys_and_command() -> None:
    unit = parse_unit(UNIT.read_text())
    assert set(unit) == {"Unit", "Service", "Install"}
    after = " ".join(unit["Unit"]["After"]).split()
    assert {"network-online.target", "mosquitto.service"} <= set(after)
    assert "network-online.target" in " ".join(unit["Unit"]["Wants"])
    svc = unit["Service"]
    assert svc["Restart"] == ["on-failure"]
    assert svc["User"] == ["streamprim"]
    assert "dialout" in " ".join(svc["SupplementaryGroups"]).split()
    (exec_start,) = svc["ExecStart"]
    argv = shlex.split(exec_start)
    assert argv[0].endswith("/streamprim")
    assert argv[0].startswith("/"), "systemd needs an absolute ExecStart path"
    assert_streamprim_command(argv[1:], "systemd ExecStart")
    assert argv[argv.index("--config") + 1] == "/etc/streamprim/streamprim.toml"
    assert unit["Install"]["WantedBy"] == ["multi-user.target"]


def test_systemd_analyze_verify_accepts_the_unit(tmp_path: Path) -> None:
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze not installed")
    # the unit with ExecStart pointed at this environment's streamprim (the only change)
    exe = Path(sys.executable).with_name("streamprim")
    text = UNIT.read_text().replace("/opt/streamprim/bin/streamprim", str(exe))
    copy = tmp_path / "streamprim.service"
    copy.write_text(text)
    res = subprocess.run([analyze, "verify", str(copy)], capture_output=True, text=True, timeout=60)
    problems = [
        line
        for line in (res.stdout + res.stderr).splitlines()
        if "streamprim.service" in line or "Unknown" in line or "assignment" in line
    ]
    assert res.returncode == 0, res.stdout + res.stderr
    assert not problems, res.stdout + res.stderr


# ---------------------------------------------------------------------------- udev

_UDEV_TOKEN = re.compile(
    r'\s*(?P<key>[A-Z_]+)(?:\{(?P<attr>[^}]+)\})?\s*(?P<op>==|!=|\+=|-=|:=|=)\s*"(?P<val>[^"]*)"\s*(?:,|$)'
)
_UDEV_MATCH_KEYS = {
    "SUBSYSTEM",
    "SUBSYSTEMS",
    "ATTRS",
    "ATTR",
    "KERNEL",
    "KERNELS",
    "ENV",
    "ACTION",
}
_UDEV_ASSIGN_KEYS = {"SYMLINK", "GROUP", "MODE", "OWNER", "ENV", "TAG", "RUN"}


def parse_udev_rules(text: str) -> list[list[tuple[str, str | None, str, str]]]:
    rules = []
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        tokens, pos = [], 0
        while pos < len(line):
            m = _UDEV_TOKEN.match(line, pos)
            assert m, f"99-fastrak.rules line {n}: cannot parse at column {pos}: {line[pos:]!r}"
            key, op = m["key"], m["op"]
            allowed = _UDEV_MATCH_KEYS if op in ("==", "!=") else _UDEV_ASSIGN_KEYS
            assert key in allowed, f"line {n}: {key}{op} is not a valid udev key here"
            tokens.append((key, m["attr"], op, m["val"]))
            pos = m.end()
        rules.append(tokens)
    return rules


def test_udev_rule_gives_a_stable_dialout_name() -> None:
    rules = parse_udev_rules(UDEV.read_text())
    assert len(rules) == 1, "exactly one active rule (the others are commented examples)"
    (rule,) = rules
    d = {(k, a, op): v for k, a, op, v in rule}
    assert d[("SUBSYSTEM", None, "==")] == "tty"
    for attr in ("idVendor", "idProduct", "serial"):
        assert ("ATTRS", attr, "==") in d, f"the rule must match ATTRS{{{attr}}}"
    assert re.fullmatch(r"[0-9a-f]{4}", d[("ATTRS", "idVendor", "==")])
    assert d[("SYMLINK", None, "+=")] == "fastrak"
    assert d[("GROUP", None, "=")] == "dialout"
    assert d[("MODE", None, "=")] == "0660"
    assert d[("ENV", "ID_MM_DEVICE_IGNORE", "=")] == "1"
    # the commented example for a second tracker parses too, once uncommented
    examples = [
        line[2:] for line in UDEV.read_text().splitlines() if line.startswith("# SUBSYSTEM==")
    ]
    assert examples
    for e in examples:
        assert parse_udev_rules(e)


# ---------------------------------------------------------------------------- health


class _PublisherThread:
    """A real TrackerPublisher (the daemon's MQTT side) on its own event-loop thread."""

    def __init__(self, url: str, tracker: str) -> None:
        self.url, self.tracker = url, tracker
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)
        self._thread.start()
        self._stop = threading.Event()
        self._done: concurrent.futures.Future[None] | None = None

    def start(self) -> None:
        from streamprim.publish.broker import BrokerSettings
        from streamprim.publish.publisher import TrackerPublisher

        ready = threading.Event()

        async def main() -> None:
            async with TrackerPublisher(BrokerSettings.from_url(self.url), self.tracker) as pub:
                await pub.wait_connected(5)
                ready.set()
                await asyncio.to_thread(self._stop.wait)

        self._done = asyncio.run_coroutine_threadsafe(main(), self._loop)
        assert ready.wait(15), "the publisher did not connect"

    def stop(self) -> None:
        self._stop.set()
        assert self._done is not None
        self._done.result(15)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5)
        self._loop.close()


def _health(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    from streamprim.cli import main

    rc = main(["-q", "health", *args])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.broker
def test_health_follows_the_daemons_retained_status(
    mosquitto: object, capsys: pytest.CaptureFixture[str]
) -> None:
    url = mosquitto.url  # type: ignore[attr-defined]
    # nothing published yet: unhealthy, and the reason says so
    rc, _, err = _health(capsys, "--broker", url, "--tracker", "arm1", "--timeout", "1")
    assert rc == 1
    assert "no retained status from tracker 'arm1'" in err
    daemon = _PublisherThread(url, "arm1")
    daemon.start()
    try:
        rc, out, err = _health(capsys, "--broker", url, "--tracker", "arm1", "--timeout", "5")
        assert rc == 0, err
        assert out.startswith("arm1: online")
        rc, out, _ = _health(capsys, "--broker", url, "--tracker", "+", "--timeout", "5")
        assert rc == 0
        assert out.splitlines()[0].startswith("arm1: online")
    finally:
        daemon.stop()
    # the daemon left: its retained status is now offline
    rc, _, err = _health(capsys, "--broker", url, "--tracker", "arm1", "--timeout", "5")
    assert rc == 1
    assert "tracker 'arm1' is offline" in err


def test_health_reports_an_unreachable_broker(capsys: pytest.CaptureFixture[str]) -> None:
    url = f"mqtt://user:secret@127.0.0.1:{free_port()}"
    rc, _, err = _health(capsys, "--broker", url, "--tracker", "arm1", "--timeout", "0.5")
    assert rc == 1
    assert "cannot reach the broker mqtt://user@127.0.0.1:" in err
    assert "secret" not in err


def test_example_config_file_resolves_with_the_daemons_loader(tmp_path: Path) -> None:
    from streamprim.service.config import resolve

    cfg = resolve({}, {}, UNIT_CONFIG)
    assert [t.id for t in cfg.trackers] == ["arm1"]
    assert cfg.trackers[0].port == "/dev/fastrak"
    assert cfg.broker.url == "mqtt://localhost:1883"
    # the commented second tracker is valid too, once uncommented
    text = UNIT_CONFIG.read_text().replace("# [[tracker]]", "[[tracker]]")
    text = text.replace('# id = "arm2"', 'id = "arm2"').replace("# port = ", "port = ")
    two = tmp_path / "two.toml"
    two.write_text(text)
    assert [t.id for t in resolve({}, {}, two).trackers] == ["arm1", "arm2"]


@pytest.mark.broker
def test_health_with_the_config_file_needs_every_tracker_online(
    mosquitto: object, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    url = mosquitto.url  # type: ignore[attr-defined]
    conf = tmp_path / "streamprim.toml"
    conf.write_text(
        f'[broker]\nurl = "{url}"\n'
        '[[tracker]]\nid = "arm1"\nport = "/dev/null"\n'
        '[[tracker]]\nid = "arm2"\nport = "/dev/null"\n'
    )
    daemon = _PublisherThread(url, "arm1")
    daemon.start()
    try:
        rc, _, err = _health(capsys, "--config", str(conf), "--timeout", "1")
        assert rc == 1
        assert "no retained status from tracker 'arm2'" in err
        assert "arm1" not in err
        rc, out, err = _health(capsys, "--config", str(conf), "--tracker", "arm1")
        assert rc == 0, err
        assert out.startswith("arm1: online")
    finally:
        daemon.stop()


def test_the_wheel_lists_every_package_directory() -> None:
    """The image (and any non-editable install) gets only the packages pyproject lists."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    listed = set(project["tool"]["setuptools"]["packages"])
    dirs = project["tool"]["setuptools"]["package-dir"]
    for name, top in (("streamprim", ROOT / "streamprim"), ("fastrak", ROOT / dirs["fastrak"])):
        for init in top.rglob("__init__.py"):
            rel = init.parent.relative_to(top)
            if "__pycache__" in rel.parts:
                continue
            pkg = ".".join((name, *rel.parts))
            assert pkg in listed, f"package {pkg} ({init.parent}) is not in pyproject's packages"
