"""Scale-out on one machine: many publishers, one broker, consumers sharing the work.

Two replay processes (standing for two tracker hosts) publish 8 trackers' segments, 4 each,
to one real Mosquitto; two consumers in one MQTT 5 shared-subscription group
``$share/writers/streamprim/+/segment`` together receive every segment exactly once, and
both get a share (docs/scaling.md).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from conftest import Mosquitto, wait_until
from service_support import Proc

from streamprim.messages import SegmentMessage

pytestmark = pytest.mark.broker

GROUP_FILTER = "$share/writers/streamprim/+/segment"


class SharedConsumer:
    """One member of the shared-subscription group (paho, MQTT 5, QoS 1)."""

    def __init__(self, port: int, name: str) -> None:
        import paho.mqtt.client as paho

        self.name = name
        self.received: list[SegmentMessage] = []
        self.errors: list[str] = []
        self.subscribed = threading.Event()
        self._lock = threading.Lock()
        self.client = paho.Client(
            paho.CallbackAPIVersion.VERSION2, client_id=name, protocol=paho.MQTTv5
        )
        self.client.on_connect = self._on_connect
        self.client.on_subscribe = lambda *a: self.subscribed.set()
        self.client.on_message = self._on_message
        self.client.connect("127.0.0.1", port)
        self.client.loop_start()

    def _on_connect(self, client: Any, userdata: Any, flags: Any, rc: Any, props: Any) -> None:
        client.subscribe(GROUP_FILTER, qos=1)

    def _on_message(self, client: Any, userdata: Any, m: Any) -> None:
        try:
            msg = SegmentMessage.from_json(m.payload)
        except Exception as exc:
            self.errors.append(f"{m.topic}: {exc}")
            return
        if m.topic != f"streamprim/{msg.tracker}/segment":
            self.errors.append(f"{m.topic}: message of tracker {msg.tracker}")
        with self._lock:
            self.received.append(msg)

    def segment_keys(self) -> list[tuple[str, int]]:
        with self._lock:
            return [(m.tracker, m.seq) for m in self.received]

    def close(self) -> None:
        self.client.loop_stop()
        self.client.disconnect()


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    from streamprim.corpus import generate

    out = tmp_path_factory.mktemp("scaling-corpus")
    items = generate(out, subjects=2, stimuli=4, seed=7)
    paths = sorted(p for it in items if (p := it.recording_path) is not None)
    assert len(paths) == 8
    return paths


def test_shared_subscription_consumers_get_every_segment_exactly_once(
    mosquitto: Mosquitto, recordings: list[Path]
) -> None:
    consumers = [SharedConsumer(mosquitto.port, f"writer-{i}") for i in (1, 2)]
    try:
        for c in consumers:
            assert c.subscribed.wait(10), f"{c.name} was not subscribed"
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        env.pop("STREAMPRIM_CONFIG", None)
        hosts = {
            host: subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "streamprim",
                    "-q",
                    "replay",
                    *[str(p) for p in recordings[i * 4 : (i + 1) * 4]],
                    "--parallel",
                    "--tracker",
                    host,
                    "--broker",
                    mosquitto.url,
                    "--speed",
                    "max",
                    "--json",
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                env=env,
            )
            for i, host in enumerate(("hostA", "hostB"))
        }
        published: list[tuple[str, int]] = []
        for host, proc in hosts.items():
            out, err = proc.communicate(timeout=120)
            assert proc.returncode == 0, f"replay on {host} failed:\n{err}"
            published += [(d["tracker"], d["seq"]) for d in map(json.loads, out.splitlines()) if d]
        trackers = {t for t, _ in published}
        assert len(trackers) == 8, trackers
        assert len(published) == len(set(published))
        assert len(published) >= 16, "too few segments to show the work being shared"

        def all_in() -> bool:
            return sum(len(c.segment_keys()) for c in consumers) >= len(published)

        wait_until(all_in, 30, f"{len(published)} segments at the consumers")
        for c in consumers:
            assert not c.errors, c.errors
        got = Counter(k for c in consumers for k in c.segment_keys())
        assert set(got) == set(published)  # every segment ...
        assert max(got.values()) == 1  # ... exactly once across the group
        shares = [len(c.segment_keys()) for c in consumers]
        assert all(s > 0 for s in shares), f"one consumer got everything: {shares}"
        # within one consumer, each tracker's segments arrive in seq order
        for c in consumers:
            by_tracker: dict[str, list[int]] = {}
            for t, s in c.segment_keys():
                by_tracker.setdefault(t, []).append(s)
            for seqs in by_tracker.values():
                assert seqs == sorted(seqs)
    finally:
        for c in consumers:
            c.close()


def test_listen_share_splits_the_segments_between_listeners(
    mosquitto: Mosquitto, recordings: list[Path]
) -> None:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("STREAMPRIM_CONFIG", None)
    listeners = [
        Proc("listen", "--broker", mosquitto.url, "--share", "viewers", "--json", "--no-status")
        for _ in range(2)
    ]
    try:
        for li in listeners:
            wait_until(lambda li=li: "subscribed to" in li.stderr, 20, "listen to subscribe")
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "streamprim",
                "-q",
                "replay",
                *map(str, recordings[:4]),
                "--tracker",
                "lab-arm",
                "--broker",
                mosquitto.url,
                "--speed",
                "max",
                "--json",
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr
        published = [d["seq"] for d in map(json.loads, r.stdout.splitlines()) if d]
        assert len(published) >= 6

        def all_in() -> bool:
            return sum(len(li.lines) for li in listeners) >= len(published)

        wait_until(all_in, 30, f"{len(published)} segments at the listeners")
    finally:
        codes = [li.stop() for li in listeners]
    assert codes == [0, 0]
    got = [[json.loads(x)["seq"] for x in li.lines] for li in listeners]
    assert sorted(got[0] + got[1]) == sorted(published)  # every segment exactly once
    assert all(g for g in got), f"one listener got everything: {[len(g) for g in got]}"
