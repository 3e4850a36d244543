"""Where the broker is and how to talk to it: ``mqtt://`` / ``mqtts://`` URLs, credentials.

:class:`BrokerSettings` is a frozen object resolved once at the edge (flags, environment,
config file); nothing below reads the environment. Its ``repr`` and :meth:`redacted` never
show the password, so it can be logged.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import re
import socket
import ssl
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal
from urllib.parse import unquote, urlsplit

from streamprim.errors import BrokerError, ConfigError

if TYPE_CHECKING:
    import aiomqtt

log = logging.getLogger(__name__)

DEFAULT_URL = "mqtt://localhost:1883"
Protocol = Literal["5", "3.1.1"]

# Nagle's algorithm holds a small PUBLISH back until the previous segment's ACK arrives;
# with the peer's delayed ACK that costs up to ~40 ms on loopback. Set on every socket.
NODELAY_OPTION: tuple[int, int, int] = (socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


@dataclass(frozen=True)
class BrokerSettings:
    """How to reach one MQTT broker.

    ``host``/``port``: where; ``tls``: ``mqtts://`` (TLS, default port 8883);
    ``username``/``password``: credentials (``password`` is excluded from ``repr``);
    ``protocol``: ``"5"`` (default) or ``"3.1.1"``; ``keepalive_s``: MQTT keepalive (s);
    ``ca_file``: CA bundle for TLS (system store when None); ``cert_file``/``key_file``:
    a TLS client certificate and its key (``key_file`` None: the key is in ``cert_file``);
    ``tls_insecure``: skip the host-name check (tests with self-signed certificates only);
    ``connect_timeout_s``: how long one connection attempt may take (s);
    ``connect_retries``: how many more attempts a command that needs the broker at once
    (``replay``) makes, with backoff, before it gives up (the live daemon never gives up).
    """

    host: str = "localhost"
    port: int = 1883
    tls: bool = False
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    protocol: Protocol = "5"
    keepalive_s: int = 30
    ca_file: Path | None = None
    cert_file: Path | None = None
    key_file: Path | None = None
    tls_insecure: bool = False
    connect_timeout_s: float = 5.0
    connect_retries: int = 2

    @classmethod
    def from_url(
        cls,
        url: str,
        *,
        username: str | None = None,
        password: str | None = None,
        **kw: Any,
    ) -> BrokerSettings:
        """Parse ``mqtt://[user[:password]@]host[:port]`` or ``mqtts://...``.

        Explicit ``username``/``password`` win over those in the URL.
        """
        if not isinstance(url, str):
            raise ConfigError(f"broker URL: expected a string, got {type(url).__name__}")
        try:
            parts = urlsplit(url)
            parts.hostname  # noqa: B018 (parsing the host can raise too)
        except ValueError as exc:
            raise ConfigError(f"broker URL {redact_url(url)!r}: cannot be parsed ({exc})") from None
        if parts.scheme not in ("mqtt", "mqtts"):
            raise ConfigError(
                f"broker URL {redact_url(url)!r}: expected scheme mqtt:// or mqtts://, "
                f"got {parts.scheme + '://' if parts.scheme else 'none'}"
            )
        if not parts.hostname:
            raise ConfigError(f"broker URL {redact_url(url)!r}: no host name")
        if parts.path not in ("", "/") or parts.query or parts.fragment:
            raise ConfigError(
                f"broker URL {redact_url(url)!r}: expected no path or query after host:port"
            )
        try:
            port = parts.port
        except ValueError as exc:
            raise ConfigError(f"broker URL {redact_url(url)!r}: bad port ({exc})") from exc
        tls = parts.scheme == "mqtts"
        return cls(
            host=parts.hostname,
            port=port if port is not None else (8883 if tls else 1883),
            tls=tls,
            username=username
            if username is not None
            else (unquote(parts.username) if parts.username else None),
            password=password
            if password is not None
            else (unquote(parts.password) if parts.password else None),
            **kw,
        )

    def tls_context(self) -> ssl.SSLContext:
        """The TLS context of ``mqtts://``: the CA (or the system's), the client certificate.

        Raises :class:`ConfigError` naming the file that cannot be read or used.
        """
        try:
            ctx = ssl.create_default_context(cafile=str(self.ca_file) if self.ca_file else None)
        except (OSError, ssl.SSLError) as exc:
            raise ConfigError(f"broker.ca_file {self.ca_file}: {_file_problem(exc)}") from None
        if self.cert_file is not None:
            try:
                ctx.load_cert_chain(
                    str(self.cert_file), str(self.key_file) if self.key_file else None
                )
            except (OSError, ssl.SSLError) as exc:
                files = f"{self.cert_file}" + (f" / {self.key_file}" if self.key_file else "")
                raise ConfigError(
                    f"broker.cert_file/key_file {files}: {_file_problem(exc)}"
                ) from None
        if self.tls_insecure:
            ctx.check_hostname = False
            ctx.verify_mode = ssl.CERT_NONE
        return ctx

    def check(self) -> BrokerSettings:
        """Check what can be checked before connecting (the TLS files); returns self."""
        if not self.tls:
            given = [
                n for n in ("ca_file", "cert_file", "key_file") if getattr(self, n) is not None
            ]
            if given:
                raise ConfigError(
                    f"broker.{given[0]} is given, but the broker URL {self.url} is not TLS: "
                    "use mqtts://"
                )
            return self
        if self.key_file is not None and self.cert_file is None:
            raise ConfigError("broker.key_file is given without broker.cert_file")
        self.tls_context()
        return self

    @property
    def url(self) -> str:
        """The URL without credentials (safe to log)."""
        scheme = "mqtts" if self.tls else "mqtt"
        user = f"{self.username}@" if self.username else ""
        return f"{scheme}://{user}{self.host}:{self.port}"

    def redacted(self) -> str:
        return self.url

    def client(
        self,
        *,
        identifier: str | None = None,
        will: aiomqtt.Will | None = None,
        clean_start: bool = True,
        session_expiry_s: int | None = None,
        max_inflight: int | None = None,
        queue_type: type[asyncio.Queue[Any]] | None = None,
    ) -> aiomqtt.Client:
        """A fresh, unconnected aiomqtt client (use it as ``async with``).

        TCP_NODELAY is set on its socket. ``clean_start=False`` with
        ``session_expiry_s`` asks the broker to keep the session (subscriptions and
        queued QoS 1 messages) while the client is away. ``queue_type``: the class of
        its incoming-message queue (aiomqtt's default: ``asyncio.Queue``).
        """
        import aiomqtt
        import paho.mqtt.client as paho
        from paho.mqtt.packettypes import PacketTypes
        from paho.mqtt.properties import Properties

        v5 = self.protocol == "5"
        props = None
        if v5 and session_expiry_s:
            props = Properties(PacketTypes.CONNECT)  # type: ignore[no-untyped-call]
            props.SessionExpiryInterval = int(session_expiry_s)
        tls_context = self.tls_context() if self.tls else None
        kwargs: dict[str, Any] = {}
        if v5:
            kwargs["clean_start"] = clean_start
        else:
            kwargs["clean_session"] = clean_start
        client = aiomqtt.Client(
            self.host,
            self.port,
            username=self.username,
            password=self.password,
            identifier=identifier,
            protocol=aiomqtt.ProtocolVersion.V5 if v5 else aiomqtt.ProtocolVersion.V311,
            will=will,
            keepalive=self.keepalive_s,
            timeout=self.connect_timeout_s,
            properties=props,
            tls_context=tls_context,
            max_inflight_messages=max_inflight,
            socket_options=[NODELAY_OPTION],
            queue_type=queue_type,
            **kwargs,
        )
        # aiomqtt applies socket_options after connect() returns; set NODELAY as soon as
        # paho opens the socket too, so the CONNECT itself is not delayed.
        inner: paho.Client = client._client
        opened = inner.on_socket_open

        def on_socket_open(c: paho.Client, userdata: Any, sock: Any) -> None:
            raw = getattr(sock, "setsockopt", None)
            if raw is not None:
                sock.setsockopt(*NODELAY_OPTION)
            if opened is not None:
                opened(c, userdata, sock)

        inner.on_socket_open = on_socket_open
        with contextlib.suppress(RuntimeError):  # no loop running: installed on the next
            quiet_closed_socket_race(asyncio.get_running_loop())
        return client


def quiet_closed_socket_race(loop: asyncio.AbstractEventLoop) -> None:
    """Keep aiomqtt's closed-socket race out of the error log of ``loop``.

    aiomqtt (2.5) asks the loop, from paho's callback, to watch the socket for writing on
    a later turn; when the connection closes in between (a disconnect, a broker restart,
    a daemon stopping many trackers at once), that later ``add_writer`` (or ``add_reader``)
    meets a closed descriptor and the loop logs "Exception in callback" with an ``EBADF``
    traceback, though nothing was lost: the socket it wanted to watch is gone. That case
    alone becomes one debug line; every other exception goes to the handler there was
    before (or the loop's default). Installed once per loop by :meth:`BrokerSettings.client`.
    """
    previous = loop.get_exception_handler()
    if getattr(previous, "_streamprim_closed_socket", False):
        return

    def handler(lp: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        exc = context.get("exception")
        cb = getattr(context.get("handle"), "_callback", None)
        if (
            isinstance(exc, OSError)
            and exc.errno == errno.EBADF
            and getattr(cb, "__self__", None) is lp
            and getattr(cb, "__name__", "") in ("add_writer", "add_reader")
        ):
            log.debug("a socket closed before the loop could watch it (%s): ignored", exc)
            return
        if previous is not None:
            previous(lp, context)
        else:
            lp.default_exception_handler(context)

    handler._streamprim_closed_socket = True  # type: ignore[attr-defined]
    loop.set_exception_handler(handler)


def socket_has_nodelay(client: aiomqtt.Client) -> bool:
    """Whether the connected client's TCP socket has TCP_NODELAY set."""
    sock = client._client.socket()
    if not isinstance(sock, socket.socket):
        return False
    return bool(sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY))


_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:/{1,2}")


def redact_url(url: str) -> str:
    """``url`` with any password replaced by ``***``, however malformed the URL is.

    The user information is what comes before the last ``@`` (after a scheme and its
    slashes, if any); everything in it after the first ``:`` is the password. So
    ``mqtt://u:pw@h``, ``mqtt:/u:pw@h`` and ``u:pw@h:1883`` all become ``...u:***@h...``.
    """
    if not isinstance(url, str) or "@" not in url:
        return url
    head, _, tail = url.rpartition("@")
    m = _SCHEME.match(head)
    scheme, userinfo = (head[: m.end()], head[m.end() :]) if m else ("", head)
    user, colon, _password = userinfo.partition(":")
    return f"{scheme}{user}{':***' if colon else ''}@{tail}"


def _file_problem(exc: BaseException) -> str:
    if isinstance(exc, ssl.SSLError):  # a subclass of OSError: the file is there but wrong
        return f"not usable: {exc}"
    if isinstance(exc, OSError) and exc.strerror:
        return f"cannot read: {exc.strerror}"
    return f"not usable: {exc}"


def is_auth_refusal(exc: BaseException) -> bool:
    """Whether a connection error is the broker refusing our credentials (not retryable)."""
    import aiomqtt.exceptions as aexc

    if not isinstance(exc, aexc.MqttConnectError):
        return False
    rc = exc.rc
    value = getattr(rc, "value", rc)
    # MQTT 3.1.1: 4 bad user name or password, 5 not authorised.
    # MQTT 5: 0x86 bad user name or password, 0x87 not authorised, 0x8C bad auth method.
    return value in (4, 5, 0x86, 0x87, 0x8C)


def describe_connect_error(settings: BrokerSettings, exc: BaseException) -> BrokerError:
    """A :class:`BrokerError` naming the broker (without secrets) and the reason."""
    if is_auth_refusal(exc):
        who = f"user {settings.username!r}" if settings.username else "anonymous client"
        return BrokerError(f"broker {settings.url} refused the credentials of {who}: {exc}")
    return BrokerError(f"cannot connect to broker {settings.url}: {exc}")
