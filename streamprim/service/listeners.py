"""The listeners a tracker's stream fans out to: MQTT publisher, printer, recorder, LSL."""

from __future__ import annotations

import asyncio
import json
import logging
import sys
from pathlib import Path
from typing import IO, Any

import numpy as np

from streamprim.errors import BrokerError, RecordingError
from streamprim.messages import SegmentMessage
from streamprim.publish.broker import BrokerSettings
from streamprim.publish.publisher import PublisherSettings, TrackerPublisher
from streamprim.recordings import Frames
from streamprim.service.pipeline import AnglesChunk, Counters, Listener, TrackerInfo

log = logging.getLogger(__name__)


class PublisherListener(Listener):
    """Publishes segments (QoS 1), status, model card and optional angles for one tracker.

    ``counters`` is the pipeline's :class:`Counters` (read whenever a status goes out).
    At start it waits for the first connection: refused credentials are a
    :class:`~streamprim.errors.BrokerError` at once; a broker that cannot be reached is one
    too with ``require_connection`` (replay), else (the live daemon) a warning, and segments
    queue until it comes. "Cannot be reached": ``1 + broker.connect_retries`` attempts
    (each up to ``broker.connect_timeout_s``, with backoff in between) have failed and at
    least ``broker.connect_timeout_s`` has passed; or ``connect_within_s``, when given.
    """

    def __init__(
        self,
        broker: BrokerSettings,
        settings: PublisherSettings,
        counters: Counters,
        *,
        require_connection: bool = False,
        connect_within_s: float | None = None,
    ) -> None:
        self.broker = broker
        self.settings = settings
        self.counters = counters
        self.require_connection = require_connection
        self.connect_within_s = connect_within_s
        self.publisher: TrackerPublisher | None = None
        self._waited_s = 0.0

    async def start(self, info: TrackerInfo) -> None:
        self.publisher = TrackerPublisher(
            self.broker,
            info.tracker,
            self.settings,
            model_card=info.model_card,
            counters=self.counters.as_dict,
            source=info.source,
        )
        await self.publisher.__aenter__()
        try:
            # refused credentials are fatal at once; an absent broker only for replay
            connected = await self._wait_first_connection()
        except BaseException:
            await self.publisher.close(flush_timeout_s=0.1)
            raise
        if not connected:
            if self.require_connection:
                await self.publisher.close(flush_timeout_s=0.1)
                tries = self.publisher.connect_failures
                last = self.publisher.last_connect_error
                raise BrokerError(
                    f"cannot connect to broker {self.broker.url}: {tries} attempts failed "
                    f"within {self._waited_s:.1f} s"
                    + (f" (last: {last})" if last else "")
                    + "; more with --connect-retries / --connect-timeout"
                )
            log.warning(
                "tracker %s: broker %s not reachable yet; segments are queued until it is",
                info.tracker,
                self.broker.url,
            )

    async def _wait_first_connection(self) -> bool:
        pub = self.publisher
        assert pub is not None
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        try:
            if self.connect_within_s is not None:
                return await pub.wait_connected(self.connect_within_s)
            attempts = self.broker.connect_retries + 1
            at_least = self.broker.connect_timeout_s
            # a backstop: every attempt took its full timeout plus the longest backoff
            at_most = attempts * (self.broker.connect_timeout_s + self.settings.backoff_max_s)
            while True:
                if await pub.wait_connected(0.05):
                    return True
                waited = loop.time() - t0
                if (pub.connect_failures >= attempts and waited >= at_least) or waited > at_most:
                    return False
        finally:
            self._waited_s = loop.time() - t0

    def wants(self, event: str) -> bool:
        if event == "angles":
            return self.settings.angles  # the angles topic is off by default
        return super().wants(event)

    def on_angles(self, angles: AnglesChunk) -> None:
        if self.publisher is not None:
            self.publisher.submit_angles(angles.t, angles.filtered)

    def on_segment(self, msg: SegmentMessage) -> None:
        if self.publisher is not None:
            self.publisher.submit(msg)

    def on_fault(self, what: str) -> None:
        if self.publisher is not None:
            self.publisher.notify_status()

    async def stop(self) -> None:
        if self.publisher is not None:
            await self.publisher.close()


def format_row(msg: SegmentMessage) -> str:
    """One line of the human-readable segment table."""
    known = "known" if msg.known else "UNKNOWN"
    return (
        f"{msg.tracker:<10} {msg.seq:>6} {msg.t_start:>10.3f} {msg.duration_s:>6.2f} "
        f"{msg.cluster:>7} {msg.distance:>9.2f} {known:<7} {msg.reconstruction_rms_deg:>7.2f}"
    )


TABLE_HEADER = (
    f"{'tracker':<10} {'seq':>6} {'t_start_s':>10} {'dur_s':>6} {'cluster':>7} "
    f"{'distance':>9} {'known':<7} {'rms_deg':>7}"
)


class PrinterListener(Listener):
    """Prints segments: JSON lines (``json=True``) or a readable table."""

    def __init__(self, out: IO[str] | None = None, *, json_lines: bool = False) -> None:
        self.out = out if out is not None else sys.stdout
        self.json_lines = json_lines
        self._header = False

    def on_segment(self, msg: SegmentMessage) -> None:
        if self.json_lines:
            self.out.write(msg.to_json() + "\n")
        else:
            if not self._header:
                self.out.write(TABLE_HEADER + "\n")
                self._header = True
            self.out.write(format_row(msg) + "\n")
        self.out.flush()


class RecorderListener(Listener):
    """Writes the complete frames the pipeline received as a CSV recording, as they come.

    The file follows the recording contract of :mod:`streamprim.recordings` (the samples'
    own read times, cm), so ``streamprim classify FILE`` on it runs the same stages on the
    same frames and gives the segments the live pipeline gave.
    """

    def __init__(self, path: Path, *, stations: int = 4, metadata: dict[str, str] | None = None):
        self.path = path
        self.stations = stations
        self.metadata = dict(metadata or {})
        self._fh: IO[str] | None = None
        self._wrote_header = False
        self.rows = 0

    async def start(self, info: TrackerInfo) -> None:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = self.path.open("w", encoding="utf-8")
        except OSError as exc:
            raise RecordingError(f"cannot write: {exc.strerror or exc}", path=self.path) from exc
        self.metadata.setdefault("tracker", info.tracker)
        self.metadata.setdefault("source", info.source)
        self.metadata["stations"] = str(self.stations)

    def on_frames(self, frames: Frames) -> None:
        from streamprim.recordings import format_recording

        if self._fh is None or len(frames) == 0:
            return
        rec = frames.to_recording(self.metadata)
        text = format_recording(rec)
        if self._wrote_header:
            # the same writer, without its header lines: rows only
            lines = text.split("\n")
            first = next(i for i, ln in enumerate(lines) if not ln.startswith("#")) + 1
            text = "\n".join(lines[first:])
        self._wrote_header = True
        self._fh.write(text)
        self._fh.flush()
        self.rows += len(rec)

    async def stop(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
            log.info("recorded %d station samples to %s", self.rows, self.path)


class LslListener(Listener):
    """Lab Streaming Layer outlets: IK joint angles (regular) and segments (markers)."""

    def __init__(self, offset: float | None = None) -> None:
        self.offset = offset
        self.outlets: Any = None

    async def start(self, info: TrackerInfo) -> None:
        from streamprim.publish.lsl import LslOutlets

        self.outlets = LslOutlets(
            info.tracker, offset=self.offset, nominal_hz=float(info.model.settings.fs_hz)
        )

    def on_angles(self, angles: AnglesChunk) -> None:
        if self.outlets is not None:
            self.outlets.push_angles(angles.t, angles.raw)

    def on_segment(self, msg: SegmentMessage) -> None:
        if self.outlets is not None:
            self.outlets.push_segment(msg)

    async def stop(self) -> None:
        if self.outlets is not None:
            self.outlets.close()
            self.outlets = None


class CollectListener(Listener):
    """Keeps every segment in memory (replay comparisons, benchmarks, tests)."""

    def __init__(self) -> None:
        self.segments: list[SegmentMessage] = []
        self.angles_t: list[np.ndarray] = []

    def on_segment(self, msg: SegmentMessage) -> None:
        self.segments.append(msg)

    def to_json_lines(self) -> str:
        return "".join(json.dumps(m.to_dict()) + "\n" for m in self.segments)
