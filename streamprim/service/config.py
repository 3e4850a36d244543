"""Service configuration: a TOML file, overridden by ``STREAMPRIM_*`` variables, overridden
by command-line flags, resolved ONCE at the edge into frozen objects.

Every key is declared in :data:`KEYS` (its TOML place, type, default, environment variable
and flag); ``docs/configuration.md`` documents the same table and a test keeps the two in
step. Nothing below the command line reads the environment: the commands call
:func:`resolve` and pass the resulting :class:`ServiceConfig` down.

Trackers: the file may list several ``[[tracker]]`` tables (each with its own ``id`` and
``port``). Without any, there is one tracker, from ``--tracker``/``STREAMPRIM_TRACKER`` and
``--port``/``STREAMPRIM_PORT``. With some, ``--tracker ID`` selects one of them and
``--port`` then overrides that one's port.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from streamprim.errors import ConfigError, MessageError
from streamprim.messages import validate_tracker_id
from streamprim.publish.broker import DEFAULT_URL, BrokerSettings, redact_url
from streamprim.publish.publisher import PublisherSettings

DEFAULT_PORT = "/dev/fastrak"
DEFAULT_TRACKER = "arm1"
DEFAULT_MODEL = "default"


@dataclass(frozen=True)
class Key:
    """One configuration key: ``section.name`` in TOML (``section`` "" for top level)."""

    section: str
    name: str
    kind: str  # "str", "int", "float", "bool", "path", "url", "choice"
    default: Any
    env: str | None
    flag: str | None
    help: str
    choices: tuple[str, ...] = ()

    @property
    def dotted(self) -> str:
        return f"{self.section}.{self.name}" if self.section else self.name


KEYS: tuple[Key, ...] = (
    Key(
        "",
        "model",
        "str",
        DEFAULT_MODEL,
        "STREAMPRIM_MODEL",
        "--model",
        "primitive model: a .npz file, or 'default' for the shipped model",
    ),
    Key(
        "",
        "record_dir",
        "path",
        None,
        "STREAMPRIM_RECORD_DIR",
        "--record-dir",
        "also write each tracker's station samples as a CSV recording <dir>/<tracker>.csv",
    ),
    Key(
        "broker",
        "url",
        "url",
        DEFAULT_URL,
        "STREAMPRIM_BROKER",
        "--broker",
        "mqtt://host:port or mqtts://host:port (TLS); may carry user:password@",
    ),
    Key(
        "broker",
        "username",
        "str",
        None,
        "STREAMPRIM_BROKER_USERNAME",
        "--username",
        "MQTT user name (overrides one in the URL)",
    ),
    Key(
        "broker",
        "password",
        "str",
        None,
        "STREAMPRIM_BROKER_PASSWORD",
        None,
        "MQTT password (no flag, so that it never shows in a process list)",
    ),
    Key(
        "broker",
        "password_file",
        "path",
        None,
        "STREAMPRIM_BROKER_PASSWORD_FILE",
        "--password-file",
        "file whose first line is the MQTT password",
    ),
    Key(
        "broker",
        "protocol",
        "choice",
        "5",
        "STREAMPRIM_MQTT_PROTOCOL",
        "--mqtt-protocol",
        "MQTT protocol version",
        ("5", "3.1.1"),
    ),
    Key(
        "broker",
        "ca_file",
        "path",
        None,
        "STREAMPRIM_BROKER_CA_FILE",
        "--ca-file",
        "CA certificates for mqtts:// (default: the system's)",
    ),
    Key(
        "broker",
        "cert_file",
        "path",
        None,
        "STREAMPRIM_BROKER_CERT_FILE",
        "--cert-file",
        "TLS client certificate (PEM) for mqtts://, for brokers that require one",
    ),
    Key(
        "broker",
        "key_file",
        "path",
        None,
        "STREAMPRIM_BROKER_KEY_FILE",
        "--key-file",
        "private key (PEM) of the client certificate (default: in the certificate file)",
    ),
    Key(
        "broker",
        "connect_timeout_s",
        "float",
        5.0,
        "STREAMPRIM_BROKER_CONNECT_TIMEOUT",
        "--connect-timeout",
        "how long one connection attempt may take, seconds",
    ),
    Key(
        "broker",
        "connect_retries",
        "int",
        2,
        "STREAMPRIM_BROKER_CONNECT_RETRIES",
        "--connect-retries",
        "further attempts (with backoff) before replay gives up on the broker; "
        "the live daemon never gives up",
    ),
    Key(
        "broker",
        "keepalive_s",
        "int",
        30,
        "STREAMPRIM_BROKER_KEEPALIVE",
        None,
        "MQTT keepalive, seconds",
    ),
    Key(
        "publish",
        "queue_size",
        "int",
        10_000,
        "STREAMPRIM_QUEUE_SIZE",
        "--queue-size",
        "segments held in memory per tracker while the broker is unreachable",
    ),
    Key(
        "publish",
        "spool_dir",
        "path",
        None,
        "STREAMPRIM_SPOOL_DIR",
        "--spool-dir",
        "directory for queue overflow, segments undelivered at shutdown, and the next seq",
    ),
    Key(
        "publish",
        "status_interval_s",
        "float",
        5.0,
        "STREAMPRIM_STATUS_INTERVAL",
        None,
        "how often the retained status is refreshed, seconds",
    ),
    Key(
        "publish",
        "flush_timeout_s",
        "float",
        10.0,
        "STREAMPRIM_FLUSH_TIMEOUT",
        "--flush-timeout",
        "how long shutdown may spend delivering the queue, seconds",
    ),
    Key(
        "publish",
        "angles",
        "bool",
        False,
        "STREAMPRIM_ANGLES",
        "--angles",
        "also publish batched joint angles on streamprim/<tracker>/angles (QoS 0)",
    ),
    Key(
        "publish",
        "angles_interval_s",
        "float",
        0.1,
        "STREAMPRIM_ANGLES_INTERVAL",
        None,
        "batching interval of the angles topic, seconds",
    ),
    Key(
        "publish",
        "client_id_prefix",
        "str",
        "streamprim",
        "STREAMPRIM_CLIENT_ID_PREFIX",
        None,
        "publisher client ids are <prefix>-<tracker>",
    ),
    Key(
        "serial",
        "baud",
        "int",
        115_200,
        "STREAMPRIM_BAUD",
        "--baud",
        "serial baud rate (a tracker's own 'baud' wins)",
    ),
    Key(
        "serial",
        "stations",
        "int",
        4,
        "STREAMPRIM_STATIONS",
        "--stations",
        "receivers on the arm (a tracker's own 'stations' wins)",
    ),
    Key(
        "serial",
        "watchdog_s",
        "float",
        2.0,
        "STREAMPRIM_WATCHDOG",
        None,
        "no complete record for this long re-initialises the tracker, seconds",
    ),
    Key(
        "tracker",
        "id",
        "str",
        DEFAULT_TRACKER,
        "STREAMPRIM_TRACKER",
        "--tracker",
        "tracker id (no '/', '+', '#'); with [[tracker]] tables: which one to run",
    ),
    Key(
        "tracker",
        "port",
        "str",
        DEFAULT_PORT,
        "STREAMPRIM_PORT",
        "--port",
        "serial device or URL (fastrak-sim://... for the in-process emulator)",
    ),
    Key(
        "tracker",
        "calibration",
        "path",
        None,
        "STREAMPRIM_CALIBRATION",
        "--calibration",
        "calibration file (default: calibrate from the first seconds of the stream)",
    ),
)
KEYS_BY_DOTTED = {k.dotted: k for k in KEYS}
MAX_CONFIG_BYTES = 1 << 20
"""Largest config file read (a real one is a few hundred bytes)."""
TRACKER_KEYS = ("id", "port", "baud", "stations", "calibration", "model")


@dataclass(frozen=True)
class TrackerConfig:
    """One tracker: its id, serial port (path or URL), line settings, calibration, model."""

    id: str
    port: str = DEFAULT_PORT
    baud: int = 115_200
    stations: int = 4
    calibration: Path | None = None
    model: str = DEFAULT_MODEL
    watchdog_s: float = 2.0


@dataclass(frozen=True)
class ServiceConfig:
    """Everything a command needs, resolved: broker, publishing, trackers, model."""

    broker: BrokerSettings
    publish: PublisherSettings
    trackers: tuple[TrackerConfig, ...]
    model: str = DEFAULT_MODEL
    record_dir: Path | None = None
    source: dict[str, str] = field(default_factory=dict, compare=False)
    # where each dotted key's value came from: "default", "file", "env" or "flag"


def _convert(key: Key, value: Any, where: str) -> Any:
    def bad(expected: str) -> ConfigError:
        if key.name == "password":
            shown = "***"
        elif key.kind == "url" and isinstance(value, str):
            shown = repr(redact_url(value))
        else:
            shown = repr(value)
        if len(shown) > 80:
            shown = f"{shown[:80]}... ({len(shown)} characters)"
        return ConfigError(f"{where}: {key.dotted}: expected {expected}, got {shown}")

    if value is None:
        return None
    kind = key.kind
    if kind in ("str", "url"):
        if not isinstance(value, str):
            raise bad("a string")
        return value
    if kind == "choice":
        value = str(value)
        if value not in key.choices:
            raise bad(f"one of {', '.join(key.choices)}")
        return value
    if kind == "path":
        if not isinstance(value, str | Path):
            raise bad("a path")
        return Path(value) if str(value) else None
    if kind == "bool":
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("1", "true", "yes", "on"):
            return True
        if isinstance(value, str) and value.lower() in ("0", "false", "no", "off", ""):
            return False
        raise bad("true or false")
    if kind == "int":
        if isinstance(value, bool):
            raise bad("an integer")
        try:
            out = int(value)
        except (TypeError, ValueError, OverflowError):
            raise bad("an integer") from None
        if isinstance(value, float) and value != out:
            raise bad("an integer")
        return out
    if kind == "float":
        if isinstance(value, bool):
            raise bad("a number")
        try:
            f = float(value)
        except (TypeError, ValueError, OverflowError):
            raise bad("a number") from None
        if not math.isfinite(f):
            raise bad("a finite number")
        return f
    raise AssertionError(kind)


def load_file(path: Path) -> dict[str, Any]:
    """Read and check a TOML config file: unknown sections and keys are errors."""
    try:
        with path.open("rb") as fh:
            raw = fh.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"config file {path}: cannot read: {exc.strerror or exc}") from exc
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError(f"config file {path}: larger than {MAX_CONFIG_BYTES} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        bad = raw[exc.start : exc.start + 1]
        raise ConfigError(
            f"config file {path}: not UTF-8 text (byte {exc.start}: {bad!r})"
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {path}: not valid TOML: {exc}") from exc
    except RecursionError:  # tomllib is pure Python: arrays nested thousands deep
        raise ConfigError(f"config file {path}: nested too deeply to be a config") from None
    sections = {k.section for k in KEYS if k.section not in ("", "tracker")}
    for name, value in data.items():
        if name == "tracker":
            if not isinstance(value, list) or not all(isinstance(t, dict) for t in value):
                raise ConfigError(f"config file {path}: 'tracker' must be [[tracker]] tables")
            for i, t in enumerate(value, 1):
                for tk in t:
                    if tk not in TRACKER_KEYS:
                        raise ConfigError(
                            f"config file {path}: tracker #{i}: unknown key {tk!r} "
                            f"(expected one of {', '.join(TRACKER_KEYS)})"
                        )
        elif name in sections:
            if not isinstance(value, dict):
                raise ConfigError(f"config file {path}: [{name}] must be a table")
            for kname in value:
                if f"{name}.{kname}" not in KEYS_BY_DOTTED:
                    known = [k.name for k in KEYS if k.section == name]
                    raise ConfigError(
                        f"config file {path}: unknown key {name}.{kname} "
                        f"(expected one of {', '.join(known)})"
                    )
        elif name not in KEYS_BY_DOTTED or KEYS_BY_DOTTED[name].section:
            raise ConfigError(
                f"config file {path}: unknown key or section {name!r} (expected "
                f"model, record_dir, [broker], [publish], [serial] or [[tracker]])"
            )
    return data


def resolve(
    flags: Mapping[str, Any] | None = None,
    env: Mapping[str, str] | None = None,
    config_file: Path | None = None,
    *,
    tracker_default: str = DEFAULT_TRACKER,
    read_text: Callable[[Path], str] = lambda p: p.read_text(encoding="utf-8"),
) -> ServiceConfig:
    """Resolve the configuration: defaults < file < environment < flags.

    ``flags`` maps a flag (``"--broker"``) to its value, None meaning "not given";
    ``env`` is the environment (``os.environ`` at the edge); ``config_file`` the TOML file
    (``--config``, else ``STREAMPRIM_CONFIG``, resolved by the caller).
    """
    flags = {k: v for k, v in (flags or {}).items() if v is not None}
    env = dict(env or {})
    data = load_file(config_file) if config_file is not None else {}
    values: dict[str, Any] = {}
    origin: dict[str, str] = {}
    file_where = f"config file {config_file}"

    for key in KEYS:
        if key.section == "tracker":
            continue
        v: Any = key.default
        src = "default"
        table = data if not key.section else data.get(key.section, {})
        if key.name in table:
            v, src = _convert(key, table[key.name], file_where), "file"
        if key.env and key.env in env:
            v, src = _convert(key, env[key.env], f"environment variable {key.env}"), "env"
        if key.flag and key.flag in flags:
            v, src = _convert(key, flags[key.flag], f"flag {key.flag}"), "flag"
        values[key.dotted] = v
        origin[key.dotted] = src

    # -- broker
    password = values["broker.password"]
    pw_file = values["broker.password_file"]
    if pw_file is not None:
        try:
            lines = read_text(pw_file).splitlines()
        except OSError as exc:
            raise ConfigError(
                f"broker.password_file {pw_file}: cannot read: {exc.strerror or exc}"
            ) from exc
        except UnicodeDecodeError:  # its content is never shown
            raise ConfigError(f"broker.password_file {pw_file}: not UTF-8 text") from None
        password = lines[0] if lines else ""
    _check_broker_numbers(values, origin)
    try:
        broker = BrokerSettings.from_url(
            values["broker.url"],
            username=values["broker.username"],
            password=password,
            protocol=values["broker.protocol"],
            ca_file=values["broker.ca_file"],
            cert_file=values["broker.cert_file"],
            key_file=values["broker.key_file"],
            keepalive_s=values["broker.keepalive_s"],
            connect_timeout_s=values["broker.connect_timeout_s"],
            connect_retries=values["broker.connect_retries"],
        ).check()
    except ConfigError as exc:
        src = origin["broker.url"]
        where = {
            "flag": "flag --broker",
            "env": "environment variable STREAMPRIM_BROKER",
            "file": file_where,
        }.get(src)
        raise ConfigError(f"{where}: {exc}" if where and "URL" in str(exc) else str(exc)) from None
    publish = PublisherSettings(
        queue_size=values["publish.queue_size"],
        spool_dir=values["publish.spool_dir"],
        status_interval_s=values["publish.status_interval_s"],
        flush_timeout_s=values["publish.flush_timeout_s"],
        angles=values["publish.angles"],
        angles_interval_s=values["publish.angles_interval_s"],
        client_id_prefix=values["publish.client_id_prefix"],
    )
    trackers = _trackers(data, values, flags, env, file_where, tracker_default, origin)
    return ServiceConfig(
        broker=broker,
        publish=publish,
        trackers=trackers,
        model=values["model"],
        record_dir=values["record_dir"],
        source=origin,
    )


def _check_broker_numbers(values: Mapping[str, Any], origin: Mapping[str, str]) -> None:
    timeout = values["broker.connect_timeout_s"]
    if not 0 < timeout <= 3600:
        raise ConfigError(
            f"broker.connect_timeout_s (from {origin['broker.connect_timeout_s']}): expected "
            f"0 < seconds <= 3600, got {timeout:g}"
        )
    retries = values["broker.connect_retries"]
    if not 0 <= retries <= 1000:
        raise ConfigError(
            f"broker.connect_retries (from {origin['broker.connect_retries']}): expected "
            f"0..1000, got {retries}"
        )
    keepalive = values["broker.keepalive_s"]
    if not 1 <= keepalive <= 65535:
        raise ConfigError(
            f"broker.keepalive_s (from {origin['broker.keepalive_s']}): expected 1..65535 "
            f"seconds, got {keepalive}"
        )


def _trackers(
    data: Mapping[str, Any],
    values: Mapping[str, Any],
    flags: Mapping[str, Any],
    env: Mapping[str, str],
    file_where: str,
    tracker_default: str,
    origin: dict[str, str],
) -> tuple[TrackerConfig, ...]:
    kid, kport, kcal = (KEYS_BY_DOTTED[f"tracker.{n}"] for n in ("id", "port", "calibration"))

    def pick(key: Key) -> tuple[Any, str] | None:
        if key.flag and key.flag in flags:
            return _convert(key, flags[key.flag], f"flag {key.flag}"), "flag"
        if key.env and key.env in env:
            return _convert(key, env[key.env], f"environment variable {key.env}"), "env"
        return None

    want_id, want_port, want_cal = pick(kid), pick(kport), pick(kcal)
    common = {
        "baud": values["serial.baud"],
        "stations": values["serial.stations"],
        "model": values["model"],
        "watchdog_s": values["serial.watchdog_s"],
    }
    tables = data.get("tracker", [])
    out: list[TrackerConfig] = []
    if not tables:
        tid = want_id[0] if want_id else tracker_default
        out.append(
            _tracker(
                {
                    "id": tid,
                    "port": want_port[0] if want_port else DEFAULT_PORT,
                    "calibration": want_cal[0] if want_cal else None,
                },
                common,
                "flags/environment",
            )
        )
        origin["tracker.id"] = want_id[1] if want_id else "default"
        return tuple(out)
    for i, t in enumerate(tables, 1):
        where = f"{file_where}: tracker #{i}"
        conv: dict[str, Any] = {}
        for name, v in t.items():
            key = KEYS_BY_DOTTED.get(f"tracker.{name}") or KEYS_BY_DOTTED.get(f"serial.{name}")
            if name == "model":
                key = KEYS_BY_DOTTED["model"]
            assert key is not None
            conv[name] = _convert(key, v, where)
        if "id" not in conv:
            raise ConfigError(f"{where}: missing 'id'")
        out.append(_tracker(conv, common, where))
    ids = [t.id for t in out]
    dup = {i for i in ids if ids.count(i) > 1}
    if dup:
        raise ConfigError(f"{file_where}: tracker id {sorted(dup)[0]!r} is used twice")
    if want_id:
        chosen = [t for t in out if t.id == want_id[0]]
        if not chosen:
            raise ConfigError(
                f"tracker {want_id[0]!r} (from {want_id[1]}) is not in {file_where}; "
                f"it defines {', '.join(ids)}"
            )
        out = chosen
    if want_port or want_cal:
        if len(out) != 1:
            raise ConfigError(
                f"--port/--calibration given but {file_where} defines {len(out)} trackers "
                f"({', '.join(ids)}): select one with --tracker"
            )
        t0 = out[0]
        out = [
            TrackerConfig(
                id=t0.id,
                port=want_port[0] if want_port else t0.port,
                baud=t0.baud,
                stations=t0.stations,
                calibration=want_cal[0] if want_cal else t0.calibration,
                model=t0.model,
                watchdog_s=t0.watchdog_s,
            )
        ]
    return tuple(out)


def _tracker(conv: Mapping[str, Any], common: Mapping[str, Any], where: str) -> TrackerConfig:
    merged = {**common, **{k: v for k, v in conv.items() if v is not None}}
    try:
        validate_tracker_id(merged["id"])
    except MessageError as exc:
        raise ConfigError(f"{where}: {exc}") from exc
    if not 1 <= merged["stations"] <= 4:
        raise ConfigError(f"{where}: stations: expected 1..4, got {merged['stations']}")
    if merged["baud"] <= 0:
        raise ConfigError(f"{where}: baud: expected a positive rate, got {merged['baud']}")
    return TrackerConfig(
        id=merged["id"],
        port=merged.get("port", DEFAULT_PORT),
        baud=merged["baud"],
        stations=merged["stations"],
        calibration=merged.get("calibration"),
        model=merged["model"],
        watchdog_s=merged["watchdog_s"],
    )


def config_file_from(flag: str | None, env: Mapping[str, str]) -> Path | None:
    """The config file: ``--config``, else ``STREAMPRIM_CONFIG``, else none."""
    value = flag or env.get("STREAMPRIM_CONFIG")
    return Path(value) if value else None


def describe(cfg: ServiceConfig) -> str:
    """One operator-readable line per tracker (no secrets)."""
    lines = [f"broker {cfg.broker.url} (MQTT {cfg.broker.protocol})"]
    for t in cfg.trackers:
        lines.append(
            f"tracker {t.id}: port {t.port} at {t.baud} baud, {t.stations} stations, "
            f"model {t.model}"
        )
    return "; ".join(lines)
