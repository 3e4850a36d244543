"""The MQTT side against a real Mosquitto: delivery, retained status, outages, sessions."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import selectors
import socket
import subprocess
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from conftest import Mosquitto, free_port

from streamprim.errors import BrokerError, ConfigError, MessageError
from streamprim.messages import SegmentMessage
from streamprim.publish.broker import BrokerSettings, socket_has_nodelay
from streamprim.publish.publisher import PublisherSettings, TrackerPublisher
from streamprim.publish.spool import SeqCounter, Spool
from streamprim.publish.subscriber import (
    SegmentEvent,
    StatusEvent,
    Subscriber,
)
from streamprim.publish.topics import Topic, TopicFilter

SCHEMA = json.loads(
    (Path(__file__).parents[1] / "docs" / "schema" / "segment.schema.json").read_text()
)


def seg(seq: int, tracker: str = "arm1") -> SegmentMessage:
    return SegmentMessage(
        tracker=tracker,
        seq=seq,
        t_start=1.0 + seq,
        t_end=1.8 + seq,
        cluster=seq % 5,
        distance=3.0,
        known=True,
        coefficients=(0.5, -1.5, 2.0),
        reconstruction_rms_deg=1.25,
        model="m-test",
        segmenter="seg2",
        n_samples=25,
        fs_hz=30.0,
    )


class Collector:
    """Runs a Subscriber in a task and lets a test await what it has received."""

    def __init__(self, sub: Subscriber) -> None:
        self.sub = sub
        self.segments: list[SegmentMessage] = []
        self.raw: list[dict[str, Any]] = []
        self.status: list[dict[str, Any]] = []
        self._changed = asyncio.Event()
        self.task: asyncio.Task[None] | None = None

    async def _run(self) -> None:
        async for ev in self.sub.events():
            if isinstance(ev, SegmentEvent):
                self.segments.append(ev.message)
                self.raw.append(ev.message.to_dict())
            elif isinstance(ev, StatusEvent):
                self.status.append(ev.status)
            self._changed.set()

    async def __aenter__(self) -> Collector:
        self.task = asyncio.create_task(self._run())
        await wait_for(lambda: self.sub.subscribed.is_set(), self._changed, self.task)
        return self

    async def __aexit__(self, *exc: object) -> None:
        assert self.task is not None
        self.task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await self.task

    async def until(self, cond: Callable[[], bool], within: float = 10.0) -> None:
        assert self.task is not None
        await wait_for(cond, self._changed, self.task, within)


async def wait_for(
    cond: Callable[[], bool],
    changed: asyncio.Event,
    task: asyncio.Task[None] | None = None,
    within: float = 10.0,
) -> None:
    async def loop() -> None:
        while not cond():
            if task is not None and task.done():
                task.result()
                raise AssertionError("subscriber stopped")
            changed.clear()
            # wake on any event, or re-check periodically for state set elsewhere
            with_timeout: Awaitable[Any] = asyncio.wait_for(changed.wait(), 0.05)
            with contextlib.suppress(TimeoutError):
                await with_timeout

    await asyncio.wait_for(loop(), within)


def fast(**kw: Any) -> PublisherSettings:
    base: dict[str, Any] = {"backoff_s": 0.02, "backoff_max_s": 0.2, "flush_timeout_s": 5.0}
    base.update(kw)
    return PublisherSettings(**base)


# ---------------------------------------------------------------- no broker needed


def test_topics_are_validated() -> None:
    assert str(Topic.segment("arm1")) == "streamprim/arm1/segment"
    assert Topic.parse("streamprim/lab-2/status") == Topic("lab-2", "status")
    assert str(TopicFilter.any("segment")) == "streamprim/+/segment"
    assert TopicFilter.any("segment").matches(Topic.segment("x"))
    assert not TopicFilter("a", "segment").matches(Topic.segment("b"))
    for bad in ("", "a/b", "+", "a#"):
        with pytest.raises(MessageError, match="tracker"):
            Topic.segment(bad)
    with pytest.raises(MessageError, match="kind"):
        Topic("arm1", "video")  # type: ignore[arg-type]
    with pytest.raises(MessageError, match="expected"):
        Topic.parse("other/arm1/segment")


def test_broker_urls_and_secrets() -> None:
    b = BrokerSettings.from_url("mqtts://ops:s3cret@broker.lab:9999")
    assert (b.host, b.port, b.tls, b.username, b.password) == (
        "broker.lab",
        9999,
        True,
        "ops",
        "s3cret",
    )
    assert "s3cret" not in repr(b)
    assert "s3cret" not in b.url
    assert BrokerSettings.from_url("mqtt://h").port == 1883
    assert BrokerSettings.from_url("mqtts://h").port == 8883
    with pytest.raises(ConfigError, match=r"mqtt:// or mqtts://") as ei:
        BrokerSettings.from_url("http://u:pw@h")
    assert "pw" not in str(ei.value)
    with pytest.raises(ConfigError, match="bad port"):
        BrokerSettings.from_url("mqtt://h:notaport")


def test_seq_counter_persists_and_spool_round_trips(tmp_path: Path) -> None:
    c = SeqCounter(path=tmp_path / "a.seq")
    assert [c.take() for _ in range(3)] == [0, 1, 2]
    assert SeqCounter(path=tmp_path / "a.seq").take() == 3  # a restart continues
    (tmp_path / "b.seq").write_text("x\n")
    with pytest.raises(ConfigError, match=r"b\.seq"):
        SeqCounter(path=tmp_path / "b.seq")
    sp = Spool(tmp_path, "arm1")
    sp.append([seg(i) for i in range(5)])
    with sp.path.open("a") as fh:
        fh.write('{"torn": \n')  # a torn write from a crash
    sp.append([seg(5)])
    sp2 = Spool(tmp_path, "arm1")
    got = sp2.read(10)
    assert [m.seq for _, m in got] == [0, 1, 2, 3, 4, 5]
    sp2.commit(got[2][0], 3)
    assert [m.seq for _, m in Spool(tmp_path, "arm1").read(10)] == [3, 4, 5]


def test_queue_full_policy_without_and_with_spool(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """No broker at all: the bounded queue drops the oldest (logged) or spools it."""
    nobody = BrokerSettings(port=free_port(), connect_timeout_s=0.5)

    async def fill(settings: PublisherSettings) -> TrackerPublisher:
        pub = TrackerPublisher(nobody, "arm1", settings)
        async with pub:
            for i in range(8):
                pub.submit(seg(i))
            await pub.close(flush_timeout_s=0.2)
        return pub

    with caplog.at_level(logging.WARNING):
        pub = asyncio.run(fill(fast(queue_size=5)))
    assert pub.dropped == 8  # 3 on overflow, 5 undeliverable at shutdown, all reported
    assert caplog.text.count("queue full") == 1  # one line per outage, not per segment
    assert "from seq 0" in caplog.text
    assert "seq 3-7) NOT delivered" in caplog.text

    spool_dir = tmp_path / "spool"
    pub = asyncio.run(fill(fast(queue_size=5, spool_dir=spool_dir)))
    assert pub.dropped == 0
    assert [m.seq for _, m in Spool(spool_dir, "arm1").read(100)] == list(range(8))


def test_messages_received_before_a_disconnect_are_all_handed_out() -> None:
    import aiomqtt

    from streamprim.publish.subscriber import _Inbox, _incoming

    async def main() -> tuple[list[int], BaseException | None]:
        client = BrokerSettings.from_url("mqtt://127.0.0.1:1").client(queue_type=_Inbox)
        got: list[int] = []

        async def consume() -> None:
            async for m in _incoming(client):
                got.append(m)

        task = asyncio.create_task(consume())
        await asyncio.sleep(0)  # the consumer now waits on an empty inbox
        loop = asyncio.get_running_loop()
        loop.call_soon(client._queue.put_nowait, 1)  # as paho's read callback does
        await wait_for(lambda: got == [1], asyncio.Event(), within=2.0)
        for i in (2, 3):
            client._queue.put_nowait(i)
        client._disconnected.set_exception(aiomqtt.MqttError("gone"))
        err: BaseException | None = None
        try:
            await task
        except aiomqtt.MqttError as exc:
            err = exc
        return got, err

    got, err = asyncio.run(main())
    assert got == [1, 2, 3]
    assert isinstance(err, Exception)
    assert "Disconnected" in str(err)
    assert "gone" in str(err.__cause__)


# ---------------------------------------------------------------- real broker


@pytest.mark.broker
def test_segments_status_and_model_reach_a_subscriber(mosquitto: Mosquitto) -> None:
    broker = BrokerSettings.from_url(mosquitto.url)
    card = {"id": "m-test", "f": 3, "k": 5, "segmenter": {"name": "seg2"}}
    counters = {"frames": 0, "segments": 0, "serial_faults": 0}

    async def main() -> None:
        sub = Subscriber(broker, tracker="arm1", kinds=("segment", "status", "model"))
        async with Collector(sub) as col:
            pub = TrackerPublisher(
                broker, "arm1", fast(), model_card=card, counters=lambda: dict(counters)
            )
            async with pub:
                assert await pub.wait_connected(5)
                assert pub._client is not None
                assert socket_has_nodelay(pub._client)
                for i in range(20):
                    counters["segments"] += 1
                    pub.submit(seg(i))
                await col.until(lambda: len(col.segments) == 20)
                # segments written straight from submit() leave no writer registered on the
                # loop (a stale one would spin on an always-writable socket)
                sock = pub._client._client.socket()
                key = asyncio.get_running_loop()._selector.get_key(sock.fileno())  # type: ignore[attr-defined]
                assert not key.events & selectors.EVENT_WRITE
            await col.until(lambda: any(s["state"] == "offline" for s in col.status))
        for d in col.raw:
            jsonschema.validate(d, SCHEMA)
            assert d["published_at"] is not None
        assert [m.seq for m in col.segments] == list(range(20))
        assert col.status[0]["state"] == "online"
        assert col.status[0]["model"] == "m-test"
        final = col.status[-1]
        assert final["state"] == "offline"
        assert final["segments"] == 20
        assert final["queue_depth"] == 0
        assert final["delivered"] == 20

        # retained: a late subscriber still sees the model card and the last status
        late = Subscriber(broker, tracker="arm1", kinds=("status", "model"))
        got: list[Any] = []
        async for ev in late.events():
            got.append(ev)
            if len(got) == 3:
                break
        kinds = {type(e).__name__: e for e in got}
        assert kinds["ModelEvent"].card["k"] == 5
        assert kinds["ModelEvent"].retained
        assert kinds["StatusEvent"].state == "offline"
        assert kinds["StatusEvent"].retained

    asyncio.run(main())


@pytest.mark.broker
def test_broker_killed_and_restarted_mid_stream_loses_no_seq(mosquitto: Mosquitto) -> None:
    broker = BrokerSettings.from_url(mosquitto.url)

    async def main() -> None:
        sub = Subscriber(
            broker,
            tracker="arm1",
            kinds=("segment",),
            client_id="t-kill",
            # back after the publisher: what it publishes first waits in the durable session
            backoff_s=0.5,
            backoff_max_s=0.5,
        )
        async with Collector(sub) as col, TrackerPublisher(broker, "arm1", fast()) as pub:
            for i in range(20):
                pub.submit(seg(i))
            await col.until(lambda: len(col.segments) == 20)
            # it crashes after an autosave that holds the subscriber's durable session
            await asyncio.to_thread(mosquitto.save)
            await asyncio.to_thread(mosquitto.kill)
            await wait_for(lambda: not pub.connected, asyncio.Event())
            for i in range(20, 40):  # produced while the broker is down
                pub.submit(seg(i))
            assert pub.queue_depth >= 20  # plus any not acknowledged before the kill
            await asyncio.to_thread(mosquitto.start)
            for i in range(40, 60):
                pub.submit(seg(i))
            await col.until(lambda: {m.seq for m in col.segments} >= set(range(60)))
            assert pub.reconnects >= 1
        assert sorted({m.seq for m in col.segments}) == list(range(60))
        # at-least-once, and (copies dropped) never out of order
        seqs = [m.seq for m in col.segments]
        assert seqs == sorted(seqs)
        for d in col.raw:
            jsonschema.validate(d, SCHEMA)

    asyncio.run(main())


@pytest.mark.broker
@pytest.mark.parametrize("protocol", ["5", "3.1.1"])
def test_durable_session_receives_what_was_published_while_away(
    mosquitto: Mosquitto, protocol: str
) -> None:
    broker = BrokerSettings.from_url(mosquitto.url, protocol=protocol)

    async def main() -> None:
        # both subscribe once, then go away
        for cid in ("durable-1", None):
            async with Collector(Subscriber(broker, tracker="arm1", client_id=cid)):
                pass
        async with TrackerPublisher(broker, "arm1", fast()) as pub:
            for i in range(10):
                pub.submit(seg(i))
        durable = Collector(Subscriber(broker, tracker="arm1", client_id="durable-1"))
        async with durable:
            await durable.until(lambda: len(durable.segments) == 10)
        assert [m.seq for m in durable.segments] == list(range(10))
        # a throw-away session only sees what is published while it is there
        fresh = Collector(Subscriber(broker, tracker="arm1", kinds=("segment",)))
        async with fresh:
            async with TrackerPublisher(broker, "arm1", fast()) as pub:
                pub.submit(seg(10))
            await fresh.until(lambda: len(fresh.segments) == 1)
        assert [m.seq for m in fresh.segments] == [10]

    asyncio.run(main())


@pytest.mark.broker
def test_malformed_messages_are_skipped(mosquitto: Mosquitto) -> None:
    broker = BrokerSettings.from_url(mosquitto.url)

    def raw_pub(topic: str, payload: str) -> None:
        subprocess.run(
            ["mosquitto_pub", "-p", str(mosquitto.port), "-q", "1", "-t", topic, "-m", payload],
            check=True,
            timeout=10,
        )

    async def main() -> None:
        sub = Subscriber(broker, tracker="+")
        async with Collector(sub) as col:
            bad = dict(seg(0).to_dict(), seq=-4)
            for payload in (
                "not json",
                json.dumps(bad),
                "[1,2]",
                json.dumps(seg(1, tracker="other").to_dict()),
            ):
                await asyncio.to_thread(raw_pub, "streamprim/arm1/segment", payload)
            await asyncio.to_thread(raw_pub, "streamprim/arm1/status", '{"state": "confused"}')
            await asyncio.to_thread(raw_pub, "streamprim/arm1/segment", seg(7).to_json())
            await col.until(lambda: len(col.segments) == 1)
            assert col.segments[0].seq == 7
            assert sub.malformed == 5

    asyncio.run(main())


@pytest.mark.broker
def test_refused_credentials_are_a_clear_error(tmp_path: Path) -> None:
    passwd = tmp_path / "passwd"
    subprocess.run(["mosquitto_passwd", "-c", "-b", str(passwd), "ops", "right"], check=True)
    broker = Mosquitto(
        workdir=tmp_path, allow_anonymous=False, extra_conf=f"password_file {passwd}\n"
    )
    broker.start()
    try:

        async def main(password: str) -> TrackerPublisher:
            settings = BrokerSettings.from_url(f"mqtt://ops:{password}@127.0.0.1:{broker.port}")
            pub = TrackerPublisher(settings, "arm1", fast())
            async with pub:
                assert await pub.wait_connected(5)
                pub.submit(seg(0))
            return pub

        with pytest.raises(BrokerError, match="refused the credentials of user 'ops'") as ei:
            asyncio.run(main("wrong"))
        assert "wrong" not in str(ei.value)
        assert asyncio.run(main("right")).delivered == 1
    finally:
        broker.stop()


@pytest.mark.broker
def test_spooled_segments_are_delivered_by_the_next_run(
    mosquitto: Mosquitto, tmp_path: Path
) -> None:
    """Broker down at shutdown: the segments wait on disk, and the next run sends them first."""
    broker = BrokerSettings.from_url(mosquitto.url)
    spool = tmp_path / "state"
    mosquitto.stop()

    async def main() -> list[int]:
        pub = TrackerPublisher(broker, "arm1", fast(spool_dir=spool))
        async with pub:
            for i in range(5):
                pub.submit(seg(i))
            await pub.close(flush_timeout_s=0.3)
        await asyncio.to_thread(mosquitto.start)
        async with Collector(Subscriber(broker, tracker="arm1", kinds=("segment",))) as col:
            async with TrackerPublisher(broker, "arm1", fast(spool_dir=spool)) as pub2:
                assert pub2.queue_depth == 5
                pub2.submit(seg(5))
            await col.until(lambda: len(col.segments) == 6)
        return [m.seq for m in col.segments]

    assert asyncio.run(main()) == list(range(6))
    assert len(Spool(spool, "arm1")) == 0


def test_nodelay_option_is_tcp_nodelay() -> None:
    from streamprim.publish.broker import NODELAY_OPTION

    assert NODELAY_OPTION == (socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


@pytest.mark.broker
def test_angles_are_batched_at_qos_0(mosquitto: Mosquitto) -> None:
    import numpy as np

    from streamprim.publish.subscriber import AnglesEvent

    broker = BrokerSettings.from_url(mosquitto.url)

    async def main() -> list[dict[str, Any]]:
        sub = Subscriber(broker, tracker="arm1", kinds=("angles",))
        got: list[dict[str, Any]] = []
        seen = asyncio.Event()

        async def consume() -> None:
            async for ev in sub.events():
                if isinstance(ev, AnglesEvent):
                    got.append(ev.payload)
                    seen.set()

        task = asyncio.create_task(consume())
        await asyncio.wait_for(sub.subscribed.wait(), 10)
        settings = fast(angles=True, angles_interval_s=0.05)
        async with TrackerPublisher(broker, "arm1", settings) as pub:
            assert await pub.wait_connected(5)
            t = np.arange(6) / 30.0
            pub.submit_angles(t[:3], np.ones((3, 4)))
            pub.submit_angles(t[3:], 2 * np.ones((3, 4)))
            await asyncio.wait_for(seen.wait(), 10)
        task.cancel()
        return got

    got = asyncio.run(main())
    assert got[0]["schema"] == "streamprim.angles/1"
    assert len(got[0]["t"]) == len(got[0]["angles"]) == 6
    assert got[0]["angles"][5] == [2.0, 2.0, 2.0, 2.0]


def test_the_status_refreshes_of_many_trackers_spread_over_the_interval() -> None:
    # trackers of one process connect together; their periodic status refreshes must not
    # all fall in the same instant (200 at once stall every tracker's frames), so each
    # refreshes at its own phase, the same for the same tracker id on every start
    from streamprim.publish.broker import BrokerSettings
    from streamprim.publish.publisher import PublisherSettings, TrackerPublisher

    broker = BrokerSettings.from_url("mqtt://127.0.0.1:1")
    settings = PublisherSettings(status_interval_s=30.0)
    phases = [TrackerPublisher(broker, f"lab{i}", settings)._status_phase for i in range(200)]
    assert all(0.0 <= p < 30.0 for p in phases)
    counts = np.histogram(phases, bins=10, range=(0.0, 30.0))[0]
    assert counts.max() <= 40  # 20 a bin on average: none holds twice its share
    assert TrackerPublisher(broker, "lab7", settings)._status_phase == phases[7]


def _boom() -> None:
    raise ValueError("a callback's own bug")


def test_a_socket_closed_before_the_loop_watches_it_is_not_an_error(
    caplog: pytest.LogCaptureFixture,
) -> None:
    # aiomqtt's race at a disconnect: paho asks for the socket to be watched on a later
    # loop turn, and it closes first. The operator's log must not show a traceback for it;
    # any other exception in a callback must still reach the log.

    async def main() -> None:
        loop = asyncio.get_running_loop()
        BrokerSettings.from_url("mqtt://127.0.0.1:1").client()  # installs the handler
        BrokerSettings.from_url("mqtt://127.0.0.1:1").client()  # once per loop
        a, b = socket.socketpair()
        loop.call_soon(loop.add_writer, a.fileno(), lambda: None)
        a.close()
        b.close()
        loop.call_soon(_boom)
        # the loop runs its callbacks in the order they were scheduled: once this one has
        # run, both above have
        done = loop.create_future()
        loop.call_soon(done.set_result, None)
        await done

    with caplog.at_level(logging.DEBUG):
        asyncio.run(main())
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1
    assert "_boom" in errors[0].getMessage()
    assert any("closed before the loop could watch it" in r.getMessage() for r in caplog.records)
