"""Subscribe to streamprim topics: validated events, automatic reconnection, durable sessions.

:class:`Subscriber` yields :class:`SegmentEvent`, :class:`StatusEvent`, :class:`ModelEvent`
and :class:`ConnectionEvent` objects from :meth:`Subscriber.events`, an async iterator that
reconnects by itself (exponential backoff) and never ends on a broker restart. Every segment
is validated with :meth:`SegmentMessage.from_dict`; a malformed message is logged, counted in
:attr:`Subscriber.malformed` and skipped, never raised.

With a ``client_id`` the session is durable: the broker keeps the subscription and queues
QoS 1 segments while the subscriber is away (MQTT 5: clean start off and a session expiry of
``session_expiry_s``; MQTT 3.1.1: clean session off), so they reach it when it comes back.

Segments may arrive twice (at least once delivery, e.g. after the publisher's reconnect);
with ``dedup`` (default) a copy with the same tracker, ``seq``, ``t_start`` and ``t_end`` as
one already seen is dropped.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import OrderedDict
from collections.abc import AsyncIterator, Iterable
from dataclasses import dataclass
from typing import Any

from streamprim.errors import BrokerError, ConfigError, MessageError
from streamprim.messages import SegmentMessage, parse_payload
from streamprim.publish.broker import BrokerSettings, describe_connect_error, is_auth_refusal
from streamprim.publish.ratelimit import RateLimitedLog
from streamprim.publish.topics import Kind, Topic, TopicFilter

log = logging.getLogger(__name__)

DEDUP_PER_TRACKER = 4096
DEDUP_TRACKERS = 256


@dataclass(frozen=True)
class SegmentEvent:
    topic: Topic
    message: SegmentMessage
    received_at: float  # Unix time
    received_mono: float  # time.perf_counter() at receipt, for latency measurements


@dataclass(frozen=True)
class StatusEvent:
    topic: Topic
    status: dict[str, Any]
    retained: bool

    @property
    def state(self) -> str:
        return str(self.status.get("state"))


@dataclass(frozen=True)
class ModelEvent:
    topic: Topic
    card: dict[str, Any]
    retained: bool


@dataclass(frozen=True)
class AnglesEvent:
    topic: Topic
    payload: dict[str, Any]


@dataclass(frozen=True)
class ConnectionEvent:
    connected: bool
    url: str
    reason: str = ""


Event = SegmentEvent | StatusEvent | ModelEvent | AnglesEvent | ConnectionEvent


class Subscriber:
    """Subscribe to ``streamprim/<tracker>/<kind>`` for each kind in ``kinds``.

    ``tracker``: one id or ``"+"`` for all. ``client_id``: None for a throw-away session;
    an id for a durable one. ``backoff_s``/``backoff_max_s``: reconnect delays (s).
    ``share``: an MQTT 5 shared-subscription group for the segments, so that several
    subscribers with the same group split the stream between them (each segment reaches one).
    """

    def __init__(
        self,
        broker: BrokerSettings,
        *,
        tracker: str = "+",
        kinds: Iterable[Kind] = ("segment", "status"),
        client_id: str | None = None,
        session_expiry_s: int = 7 * 24 * 3600,
        dedup: bool = True,
        backoff_s: float = 0.05,
        backoff_max_s: float = 5.0,
        share: str | None = None,
    ) -> None:
        self.broker = broker
        if share is not None and broker.protocol != "5":
            raise ConfigError("shared subscriptions (share group) need MQTT 5, not 3.1.1")
        # only segments are shared out; every member still sees each tracker's status
        self.filters = [TopicFilter(tracker, k, share if k == "segment" else None) for k in kinds]
        self.client_id = client_id
        self.session_expiry_s = session_expiry_s
        self.dedup = dedup
        self.backoff_s = backoff_s
        self.backoff_max_s = backoff_max_s
        self.malformed = 0
        self._malformed_log = RateLimitedLog(log)
        self.duplicates = 0
        self.received = 0
        # per tracker, the last DEDUP_PER_TRACKER segments seen; at most DEDUP_TRACKERS
        # trackers (least recently heard from forgotten first): memory stays bounded
        # whatever ids and seqs a stranger publishes
        self._seen: OrderedDict[str, OrderedDict[int, tuple[float, float]]] = OrderedDict()
        self._subscribed = asyncio.Event()

    @property
    def subscribed(self) -> asyncio.Event:
        """Set while connected and subscribed (cleared on a disconnect)."""
        return self._subscribed

    def _is_duplicate(self, msg: SegmentMessage) -> bool:
        seen = self._seen.get(msg.tracker)
        if seen is None:
            seen = self._seen[msg.tracker] = OrderedDict()
            while len(self._seen) > DEDUP_TRACKERS:
                self._seen.popitem(last=False)
        else:
            self._seen.move_to_end(msg.tracker)
        key = (msg.t_start, msg.t_end)
        if seen.get(msg.seq) == key:
            return True
        seen[msg.seq] = key
        seen.move_to_end(msg.seq)
        while len(seen) > DEDUP_PER_TRACKER:
            seen.popitem(last=False)
        return False

    def decode(self, topic_str: str, payload: bytes, retained: bool) -> Event | None:
        """Validate one received message; None (logged, counted) if malformed or a copy."""
        try:
            topic = Topic.parse(topic_str)
            if topic.kind == "segment":
                msg = SegmentMessage.from_json(payload)
                if msg.tracker != topic.tracker:
                    raise MessageError(
                        f"field 'tracker' is {msg.tracker!r} but the topic says {topic.tracker!r}"
                    )
                if self.dedup and self._is_duplicate(msg):
                    self.duplicates += 1
                    return None
                return SegmentEvent(topic, msg, time.time(), time.perf_counter())
            obj = parse_payload(payload, what=f"{topic.kind} message")
            if topic.kind == "status":
                if obj.get("state") not in ("online", "offline"):
                    raise MessageError(
                        "field 'state': expected 'online' or 'offline', got "
                        f"{str(obj.get('state'))[:40]!r}"
                    )
                return StatusEvent(topic, obj, retained)
            if topic.kind == "model":
                return ModelEvent(topic, obj, retained)
            return AnglesEvent(topic, obj)
        except MessageError as exc:
            self.malformed += 1
            # one warning per message, at most 10 per 10 s (a flood is then counted)
            self._malformed_log("skipping malformed message on %.200s: %s", topic_str, exc)
            return None

    async def events(self) -> AsyncIterator[Event]:
        """Received events, forever (until the consumer stops iterating).

        Raises :class:`BrokerError` only when the broker refuses the credentials on the
        first connection (retrying cannot help); every other failure is retried.
        """
        import aiomqtt

        backoff = self.backoff_s
        ever = False
        down_logged = False
        while True:
            client = self.broker.client(
                identifier=self.client_id,
                clean_start=self.client_id is None,
                session_expiry_s=self.session_expiry_s if self.client_id else None,
                queue_type=_Inbox,
            )
            try:
                async with client:
                    for f in self.filters:
                        await client.subscribe(str(f), qos=1)
                    self._subscribed.set()
                    backoff = self.backoff_s
                    if down_logged or not ever:
                        log.info(
                            "subscribed to %s on %s",
                            ", ".join(map(str, self.filters)),
                            self.broker.url,
                        )
                    ever, down_logged = True, False
                    yield ConnectionEvent(True, self.broker.url)
                    async for m in _incoming(client):
                        self.received += 1
                        payload = (
                            m.payload
                            if isinstance(m.payload, bytes)
                            else (str(m.payload).encode() if m.payload is not None else b"")
                        )
                        ev = self.decode(m.topic.value, payload, bool(m.retain))
                        if ev is not None:
                            yield ev
            except aiomqtt.MqttError as exc:
                self._subscribed.clear()
                if is_auth_refusal(exc) and not ever:
                    raise describe_connect_error(self.broker, exc) from None
                if not down_logged:
                    log.warning(
                        "broker %s %s: %s; reconnecting",
                        self.broker.url,
                        "lost" if ever else "unreachable",
                        exc,
                    )
                    down_logged = True
                    if ever:
                        yield ConnectionEvent(False, self.broker.url, str(exc))
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2, self.backoff_max_s)


class _Inbox(asyncio.Queue[Any]):
    """A subscriber client's incoming queue, which wakes its one consumer itself."""

    waiter: asyncio.Future[None] | None = None

    def put_nowait(self, item: Any) -> None:
        super().put_nowait(item)
        w = self.waiter
        if w is not None and not w.done():
            w.set_result(None)


async def _incoming(client: Any) -> AsyncIterator[Any]:
    """The client's received messages, like ``client.messages``, a loop turn sooner.

    aiomqtt's iterator starts a task per message to wait on the queue and the disconnect
    together, and the message reaches the consumer three event-loop turns after paho
    handed it over (measured: 0.36 ms of the 0.9 ms from socket to subscriber here). The
    :class:`_Inbox` wakes the consumer directly: one turn. Messages received before a
    disconnect are all handed out before the :class:`aiomqtt.MqttError`. Uses aiomqtt 2's
    internals (the queue and the disconnect future); without them, ``client.messages``.
    """
    import aiomqtt

    inbox = getattr(client, "_queue", None)
    disconnected = getattr(client, "_disconnected", None)
    if not isinstance(inbox, _Inbox) or not isinstance(disconnected, asyncio.Future):
        async for m in client.messages:
            yield m
        return
    loop = asyncio.get_running_loop()
    while True:
        while not inbox.empty():
            yield inbox.get_nowait()
        if disconnected.done():
            raise aiomqtt.MqttError(
                "Disconnected during message iteration"
            ) from disconnected.exception()
        waiter: asyncio.Future[None] = loop.create_future()

        def wake(_: asyncio.Future[None], waiter: asyncio.Future[None] = waiter) -> None:
            if not waiter.done():
                waiter.set_result(None)

        inbox.waiter = waiter
        disconnected.add_done_callback(wake)
        try:
            await waiter
        finally:
            inbox.waiter = None
            disconnected.remove_done_callback(wake)


async def collect_segments(
    broker: BrokerSettings, tracker: str, count: int, *, within_s: float = 10.0
) -> list[SegmentMessage]:
    """Receive ``count`` segments from ``tracker`` (a convenience for scripts and benchmarks)."""
    sub = Subscriber(broker, tracker=tracker, kinds=("segment",))
    out: list[SegmentMessage] = []

    async def run() -> None:
        async for ev in sub.events():
            if isinstance(ev, SegmentEvent):
                out.append(ev.message)
                if len(out) >= count:
                    return

    try:
        await asyncio.wait_for(run(), within_s)
    except TimeoutError as exc:
        raise BrokerError(
            f"received {len(out)} of {count} segments from {broker.url} within {within_s} s"
        ) from exc
    return out
