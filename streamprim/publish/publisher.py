"""Publish one tracker's segments, status, model card and angles over MQTT, losing nothing.

:class:`TrackerPublisher` is an async context manager. Inside it, :meth:`submit` hands over
a :class:`SegmentMessage` without blocking; a background task owns the connection:

* it connects (MQTT 5 by default, TCP_NODELAY), publishes the retained model card and an
  ``online`` status, and delivers queued segments at QoS 1, oldest first, a window of up to
  ``window`` in flight; a segment leaves the queue only when the broker has acknowledged it;
* when the broker goes away it reconnects with exponential backoff (``backoff_s`` up to
  ``backoff_max_s``) and redelivers, with the original ``seq``, everything not
  acknowledged (a segment may arrive twice; ``seq`` lets a subscriber drop the copy);
* the queue holds at most ``queue_size`` segments (in flight included). When it is full
  the oldest queued segment moves to the on-disk spool if ``spool_dir`` is set, or else is
  dropped, counted in the status (``dropped``) and logged: the gap then shows in ``seq``;
* leaving the context delivers what is queued (for up to ``flush_timeout_s``), publishes
  the retained ``offline`` status and disconnects. What is still undelivered then goes to
  the spool if there is one (and is delivered first by the next run), or is reported.

The connection's last will is the retained ``offline`` status, so subscribers learn of a
crash too.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
import zlib
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np

from streamprim.errors import BrokerError
from streamprim.messages import SegmentMessage, validate_tracker_id
from streamprim.publish.broker import BrokerSettings, describe_connect_error, is_auth_refusal
from streamprim.publish.spool import Spool
from streamprim.publish.topics import Topic

if TYPE_CHECKING:
    import aiomqtt

log = logging.getLogger(__name__)

STATUS_SCHEMA = "streamprim.status/1"
MODEL_SCHEMA = "streamprim.model/1"
ANGLES_SCHEMA = "streamprim.angles/1"


@dataclass(frozen=True)
class PublisherSettings:
    """How a tracker's publisher queues and paces.

    ``queue_size``: segments held in memory while undelivered (default 10,000: hours of
    movement at the usual one segment a second); ``spool_dir``: where overflow and
    undelivered segments go on disk (None: no spool, overflow drops the oldest);
    ``window``: QoS 1 publishes in flight at once; ``status_interval_s``: how often the
    retained status is refreshed (s); ``flush_timeout_s``: how long shutdown may spend
    delivering the queue (s); ``backoff_s`` / ``backoff_max_s``: reconnect delay, doubling
    from the first to the second (s); ``angles``: publish batched angles at QoS 0 every
    ``angles_interval_s``; ``client_id_prefix``: client ids are ``<prefix>-<tracker>``.
    """

    queue_size: int = 10_000
    spool_dir: Path | None = None
    window: int = 64
    status_interval_s: float = 5.0
    flush_timeout_s: float = 10.0
    backoff_s: float = 0.05
    backoff_max_s: float = 5.0
    angles: bool = False
    angles_interval_s: float = 0.1
    client_id_prefix: str = "streamprim"

    def __post_init__(self) -> None:
        from streamprim.errors import ConfigError

        if self.queue_size < 1:
            raise ConfigError(f"queue_size: expected >= 1, got {self.queue_size}")
        if self.window < 1:
            raise ConfigError(f"window: expected >= 1, got {self.window}")
        for name in (
            "status_interval_s",
            "flush_timeout_s",
            "backoff_s",
            "backoff_max_s",
            "angles_interval_s",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ConfigError(f"{name}: expected a positive number of seconds, got {v!r}")


@dataclass
class _Item:
    msg: SegmentMessage
    spool_offset: int | None = None  # set when the item came from the spool
    ack: asyncio.Event | None = None  # set when already written (fast path): its PUBACK


class TrackerPublisher:
    """The MQTT side of one tracker (see the module docstring).

    ``counters`` is called whenever a status is published and returns the pipeline's
    counters (``frames``, ``segments``, ``serial_faults``, ...); ``wall`` gives Unix time
    (injected so tests and replays can fix it).
    """

    def __init__(
        self,
        broker: BrokerSettings,
        tracker: str,
        settings: PublisherSettings | None = None,
        *,
        model_card: Mapping[str, Any] | None = None,
        counters: Callable[[], Mapping[str, Any]] | None = None,
        source: str | None = None,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.broker = broker
        self.tracker = validate_tracker_id(tracker)
        self.settings = settings or PublisherSettings()
        self.model_card = dict(model_card) if model_card is not None else None
        self._counters = counters
        self.source = source
        self._wall = wall
        self._queue: deque[_Item] = deque()
        self._inflight: list[_Item] = []
        self._sent_early: list[_Item] = []
        self._spool = Spool(self.settings.spool_dir, tracker) if self.settings.spool_dir else None
        self._angles: deque[tuple[np.ndarray, np.ndarray]] = deque()
        self._angles_n = 0
        self._wake = asyncio.Event()
        self._connected = asyncio.Event()
        self._closing = False
        self._status_due = True
        self._task: asyncio.Task[None] | None = None
        self._client: aiomqtt.Client | None = None
        self._fatal: BrokerError | None = None
        self.delivered = 0
        self.dropped = 0
        self.spooled = 0
        self.reconnects = 0
        self.connect_failures = 0  # attempts that failed before the first connection
        self.last_connect_error = ""
        self.last_delivered_seq: int | None = None
        self._started_at = wall()
        self._last_status = -math.inf
        self._status_phase = self.settings.status_interval_s * (
            zlib.crc32(self.tracker.encode()) / 2**32
        )
        self._last_angles = -math.inf
        self._drop_logged_at = -math.inf

    # ------------------------------------------------------------------ topics
    @property
    def segment_topic(self) -> Topic:
        return Topic.segment(self.tracker)

    @property
    def client_id(self) -> str:
        return f"{self.settings.client_id_prefix}-{self.tracker}"

    # ------------------------------------------------------------------ state
    @property
    def queue_depth(self) -> int:
        """Undelivered segments: queued, in flight and spooled."""
        spooled = len(self._spool) if self._spool is not None else 0
        inflight_mem = sum(1 for i in self._inflight if i.spool_offset is None)
        return len(self._queue) + inflight_mem + len(self._sent_early) + spooled

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    async def wait_connected(self, within_s: float | None = None) -> bool:
        """Wait up to ``within_s`` for a connection; return whether there is one.

        Raises the :class:`BrokerError` if the broker refused the credentials.
        """
        waiter = asyncio.ensure_future(self._connected.wait())
        task = self._task
        try:
            waits: set[asyncio.Future[Any]] = {waiter}
            if task is not None:
                waits.add(task)
            await asyncio.wait(waits, timeout=within_s, return_when=asyncio.FIRST_COMPLETED)
        finally:
            waiter.cancel()
        if self._fatal is not None:
            raise self._fatal
        return self._connected.is_set()

    def status_payload(self, state: str) -> dict[str, Any]:
        out: dict[str, Any] = {
            "schema": STATUS_SCHEMA,
            "tracker": self.tracker,
            "state": state,
            "at": self._wall(),
            "since": self._started_at,
        }
        if self._counters is not None:
            out.update(self._counters())
        out.update(
            queue_depth=self.queue_depth,
            delivered=self.delivered,
            dropped=self.dropped,
            reconnects=self.reconnects,
        )
        if self.source is not None:
            out["source"] = self.source
        if self.model_card is not None and "id" in self.model_card:
            out["model"] = self.model_card["id"]
        return out

    # ------------------------------------------------------------------ input
    def submit(self, msg: SegmentMessage) -> None:
        """Queue one segment for delivery (never blocks; see the full-queue policy)."""
        if msg.tracker != self.tracker:
            raise ValueError(f"segment for tracker {msg.tracker!r} sent to {self.tracker!r}")
        self._queue.append(_Item(msg))
        inflight = sum(1 for i in self._inflight if i.spool_offset is None)
        over = len(self._queue) + inflight - self.settings.queue_size
        if over > 0 and self._queue:
            evicted = [self._queue.popleft().msg for _ in range(min(over, len(self._queue)))]
            if self._spool is not None:
                self.spooled += self._spool.append(evicted)
            else:
                self.dropped += len(evicted)
                now = time.monotonic()
                # one line per 10 s of overflow, not one per segment
                if now - self._drop_logged_at >= 10.0:
                    self._drop_logged_at = now
                    log.error(
                        "tracker %s: queue full (%d segments); dropping the oldest, from seq "
                        "%d (%d dropped so far; set spool_dir to keep overflow on disk)",
                        self.tracker,
                        self.settings.queue_size,
                        evicted[0].seq,
                        self.dropped,
                    )
        self._send_early()
        self._wake.set()

    def _send_early(self) -> None:
        """Write a lone segment to the socket at once, from the caller's stack.

        When connected and nothing else is waiting, the segment is handed to paho and
        written before ``submit`` returns, instead of a few event-loop turns later (while
        the pipeline may already be busy with the next chunk). Its PUBACK is awaited by the
        sender task like any other. Uses aiomqtt 2's internals (the paho client and the
        pending-publish table), hence the checks: without them the normal path is taken.
        """
        client = self._client
        if (
            client is None
            or not self._connected.is_set()
            or len(self._queue) != 1
            or self._inflight
            or self._sent_early
            or (self._spool is not None and len(self._spool))
        ):
            return
        paho = getattr(client, "_client", None)
        pending = getattr(client, "_pending_publishes", None)
        if paho is None or not isinstance(pending, dict):
            return
        item = self._queue[0]
        payload = item.msg.with_publication(published_at=self._wall()).to_json()
        # Without a register-write callback paho writes the packet at once (its own path
        # for clients without an external loop); restoring the callback afterwards, and
        # registering a writer only if bytes are left (socket buffer full), leaves the
        # event loop's writer bookkeeping as aiomqtt expects it.
        reg = paho.on_socket_register_write
        paho.on_socket_register_write = None
        try:
            info = paho.publish(str(self.segment_topic), payload, 1, False)
        except Exception:  # any trouble: the sender task will do it the normal way
            return
        finally:
            paho.on_socket_register_write = reg
            if paho.want_write():
                paho._registered_write = False
                paho._call_socket_register_write()
        if info.rc != 0 or info.mid in pending:
            return
        item.ack = asyncio.Event()
        pending[info.mid] = item.ack
        self._queue.popleft()
        self._sent_early.append(item)

    def submit_angles(self, t: np.ndarray, angles: np.ndarray) -> None:
        """Buffer joint angles ``t`` (n,) s, ``angles`` (n, 4) deg for the angles topic.

        Only when ``settings.angles``; at most ~10 s are kept while disconnected (QoS 0:
        live display, not a record).
        """
        if not self.settings.angles or len(t) == 0:
            return
        self._angles.append((np.asarray(t, dtype=float), np.asarray(angles, dtype=float)))
        self._angles_n += len(t)
        while self._angles_n > 1200 and len(self._angles) > 1:
            old_t, _ = self._angles.popleft()
            self._angles_n -= len(old_t)
        if time.monotonic() - self._last_angles >= self.settings.angles_interval_s:
            self._wake.set()  # a batch is due: wake the sender

    def notify_status(self) -> None:
        """Ask for a status publication soon (after a fault or a recovery)."""
        self._status_due = True
        self._wake.set()

    # ------------------------------------------------------------------ lifecycle
    async def __aenter__(self) -> TrackerPublisher:
        if self._spool is not None and len(self._spool):
            log.info(
                "tracker %s: %d spooled segments from an earlier run will be delivered first",
                self.tracker,
                len(self._spool),
            )
        self._task = asyncio.create_task(self._run(), name=f"publisher-{self.tracker}")
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    async def close(self, flush_timeout_s: float | None = None) -> None:
        """Deliver what is queued, publish ``offline``, disconnect (idempotent)."""
        if self._task is None:
            return
        self._closing = True
        self._wake.set()
        timeout = self.settings.flush_timeout_s if flush_timeout_s is None else flush_timeout_s
        task, self._task = self._task, None
        try:
            await asyncio.wait_for(asyncio.shield(task), timeout)
        except TimeoutError:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        except BrokerError:
            pass
        self._keep_undelivered()

    def _keep_undelivered(self) -> None:
        left = [i.msg for i in self._inflight + self._sent_early if i.spool_offset is None]
        left += [i.msg for i in self._queue]
        self._inflight.clear()
        self._sent_early.clear()
        self._queue.clear()
        if not left:
            return
        if self._spool is not None:
            self._spool.append(left)
            log.warning(
                "tracker %s: broker %s unreachable at shutdown; %d segments (seq %d-%d) "
                "kept in %s for the next run",
                self.tracker,
                self.broker.url,
                len(left),
                left[0].seq,
                left[-1].seq,
                self._spool.path,
            )
        else:
            self.dropped += len(left)
            log.error(
                "tracker %s: broker %s unreachable at shutdown; %d segments (seq %d-%d) "
                "NOT delivered (set spool_dir to keep them)",
                self.tracker,
                self.broker.url,
                len(left),
                left[0].seq,
                left[-1].seq,
            )

    # ------------------------------------------------------------------ the connection
    def _will(self) -> aiomqtt.Will:
        import aiomqtt

        payload = json.dumps(
            {
                "schema": STATUS_SCHEMA,
                "tracker": self.tracker,
                "state": "offline",
                "reason": "connection lost",
            }
        )
        return aiomqtt.Will(str(Topic.status(self.tracker)), payload, qos=1, retain=True)

    def _drained(self) -> bool:
        return (
            not self._queue
            and not self._inflight
            and not (self._spool is not None and len(self._spool))
        )

    async def _run(self) -> None:
        import aiomqtt

        backoff = self.settings.backoff_s
        ever_connected = False
        down_since: float | None = None
        while True:
            try:
                client = self.broker.client(
                    identifier=self.client_id,
                    will=self._will(),
                    max_inflight=max(20, self.settings.window),
                )
                async with client:
                    self._client = client
                    self._connected.set()
                    backoff = self.settings.backoff_s
                    if not ever_connected:
                        log.info(
                            "tracker %s: connected to broker %s as %s",
                            self.tracker,
                            self.broker.url,
                            self.client_id,
                        )
                    else:
                        self.reconnects += 1
                        log.warning(
                            "tracker %s: reconnected to broker %s after %.1f s; "
                            "%d segments to deliver",
                            self.tracker,
                            self.broker.url,
                            time.monotonic() - (down_since or time.monotonic()),
                            self.queue_depth,
                        )
                    ever_connected = True
                    down_since = None
                    await self._serve(client)
                    await self._publish_status(client, "offline")
                    self._connected.clear()
                    self._client = None
                    return
            except aiomqtt.MqttError as exc:
                self._connected.clear()
                self._client = None
                self._return_inflight()
                if not ever_connected:
                    self.connect_failures += 1
                    self.last_connect_error = str(exc)[:200]
                if is_auth_refusal(exc) and not ever_connected:
                    self._fatal = describe_connect_error(self.broker, exc)
                    log.error("tracker %s: %s", self.tracker, self._fatal)
                    raise self._fatal from None
                if down_since is None:
                    down_since = time.monotonic()
                    log.warning(
                        "tracker %s: broker %s %s: %s; retrying with backoff, %d segments waiting",
                        self.tracker,
                        self.broker.url,
                        "lost" if ever_connected else "unreachable",
                        exc,
                        self.queue_depth,
                    )
                else:
                    log.debug("tracker %s: connect retry failed: %s", self.tracker, exc)
                if self._closing and self._drained():
                    return
                self._wake.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._sleep_backoff(), backoff)
                backoff = min(backoff * 2, self.settings.backoff_max_s)

    async def _sleep_backoff(self) -> None:
        # wake early only to give up when closing with nothing left to deliver
        while not (self._closing and self._drained()):
            self._wake.clear()
            await self._wake.wait()

    def _return_inflight(self) -> None:
        # unacknowledged items go back to the head of the queue, in order
        for it in self._sent_early:
            it.ack = None
        mem = [i for i in self._inflight + self._sent_early if i.spool_offset is None]
        self._sent_early.clear()
        self._queue.extendleft(reversed(mem))
        self._inflight.clear()

    def _take_batch(self) -> list[_Item]:
        n = self.settings.window
        if self._sent_early:
            early, self._sent_early = self._sent_early, []
            return early
        if self._spool is not None and len(self._spool):
            return [_Item(m, off) for off, m in self._spool.read(n)]
        batch: list[_Item] = []
        while self._queue and len(batch) < n:
            batch.append(self._queue.popleft())
        return batch

    async def _serve(self, client: aiomqtt.Client) -> None:
        if self.model_card is not None:
            await client.publish(
                str(Topic.model(self.tracker)),
                json.dumps(
                    {"schema": MODEL_SCHEMA, "tracker": self.tracker, **self.model_card},
                    allow_nan=False,
                ),
                qos=1,
                retain=True,
            )
        await self._publish_status(client, "online")
        # the periodic refreshes of a process's trackers spread over the interval, each at
        # its own phase (from its id): trackers started together would otherwise all publish
        # in the same instant, stalling every tracker's frames (measured at 200 trackers:
        # 20-50 ms late segments every status_interval_s)
        self._last_status -= self._status_phase
        disconnected: asyncio.Future[None] = client._disconnected
        while True:
            now = time.monotonic()
            if self._status_due or now - self._last_status >= self.settings.status_interval_s:
                await self._publish_status(client, "online")
            if self._angles and now - self._last_angles >= self.settings.angles_interval_s:
                await self._publish_angles(client)
            batch = self._take_batch()
            if batch:
                self._inflight = batch
                await self._deliver(client, batch, disconnected)
                continue
            if self._closing:
                return
            self._wake.clear()
            if self._queue or (self._spool is not None and len(self._spool)):
                continue
            waits = [self.settings.status_interval_s - (now - self._last_status)]
            if self._angles:
                waits.append(self.settings.angles_interval_s - (now - self._last_angles))
            wake: asyncio.Future[Any] = asyncio.ensure_future(self._wake.wait())
            try:
                await asyncio.wait(
                    {wake, disconnected},
                    timeout=max(0.0, min(waits)),
                    return_when=asyncio.FIRST_COMPLETED,
                )
            finally:
                wake.cancel()
            if disconnected.done():
                raise _lost(disconnected, "connection lost")

    async def _deliver(
        self, client: aiomqtt.Client, batch: list[_Item], disconnected: asyncio.Future[None]
    ) -> None:
        import aiomqtt

        topic = str(self.segment_topic)
        now = self._wall()
        pubs = [
            asyncio.ensure_future(
                asyncio.wait_for(it.ack.wait(), 2 * self.broker.connect_timeout_s)
                if it.ack is not None
                else client.publish(
                    topic, it.msg.with_publication(published_at=now).to_json(), qos=1
                )
            )
            for it in batch
        ]
        gathered: asyncio.Future[list[Any]] = asyncio.gather(*pubs, return_exceptions=True)
        waits: set[asyncio.Future[Any]] = {gathered, disconnected}
        await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
        if not gathered.done():
            gathered.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await gathered
            raise _lost(disconnected, "connection lost while delivering segments")
        errors = [r for r in gathered.result() if isinstance(r, BaseException)]
        if errors:
            raise aiomqtt.MqttError(f"delivery failed: {errors[0]}")
        self._inflight = []
        self.delivered += len(batch)
        self.last_delivered_seq = batch[-1].msg.seq
        spooled = [it for it in batch if it.spool_offset is not None]
        if spooled and self._spool is not None:
            self._spool.commit(max(it.spool_offset or 0 for it in spooled), len(spooled))

    async def _publish_status(self, client: aiomqtt.Client, state: str) -> None:
        self._status_due = False
        self._last_status = time.monotonic()
        await client.publish(
            str(Topic.status(self.tracker)),
            json.dumps(self.status_payload(state), allow_nan=False),
            qos=1,
            retain=True,
        )

    async def _publish_angles(self, client: aiomqtt.Client) -> None:
        self._last_angles = time.monotonic()
        ts = np.concatenate([t for t, _ in self._angles])
        an = np.concatenate([a for _, a in self._angles])
        self._angles.clear()
        self._angles_n = 0
        payload = {
            "schema": ANGLES_SCHEMA,
            "tracker": self.tracker,
            "t": np.round(ts, 6).tolist(),
            "angles": np.round(an, 4).tolist(),
        }
        with contextlib.suppress(Exception):  # QoS 0 display data: never worth a failure
            await client.publish(str(Topic.angles(self.tracker)), json.dumps(payload), qos=0)


def _lost(disconnected: asyncio.Future[None], what: str) -> Exception:
    """The error for a dropped connection, with the client's own reason as its cause.

    Reading the reason also marks it retrieved: aiomqtt leaves it unread when the client
    exits already disconnected, and asyncio would log "Future exception was never retrieved".
    """
    import aiomqtt

    err = aiomqtt.MqttError(what)
    err.__cause__ = disconnected.exception()
    return err
