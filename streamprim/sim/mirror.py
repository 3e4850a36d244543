"""The live mirror: received segment messages played on the arm, in ``seq`` order, in real time.

:class:`MirrorPlayer` is the part without I/O: it is handed messages with the time they
arrived and asked to advance to a time, both on its own clock (seconds; the caller maps
wall-clock time to it, faster than real time with ``speed > 1``). It rebuilds each segment
from its message (:func:`streamprim.sim.execute.piece_from_message`) and schedules it on
the arm's desired timeline:

* in ``seq`` order: a segment that arrives early waits for the ones before it; a missing
  ``seq`` is given up after ``reorder_wait_s`` (counted in ``skipped``); a copy of a segment
  already played (at-least-once delivery) is dropped (counted in ``duplicates``); the
  first segment played is seq 0 or, when the stream is joined midway, the lowest seq
  heard within ``reorder_wait_s`` of the first arrival;
* a segment starts when the previous one has finished, after the same pause as between
  the two segments in the tracker's time (at most ``max_gap_s``), or at once if it arrives
  later than that; in between, the arm holds the last pose;
* a message the player cannot play faithfully is logged (rate-limited), counted in
  ``rejected`` and skipped, never fatal: one classified with another model than the
  player's (its coefficients would make a wrong movement), one with the wrong number of
  coefficients or an unknown cluster, one longer than ``max_segment_s``. The messages
  themselves were validated against the schema's bounds by the subscriber.

:func:`run_mirror` connects it to MQTT (``streamprim.publish.subscriber.Subscriber``),
paces it by the wall clock, and feeds a renderer, MuJoCo's passive viewer, or a CSV log.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import logging
import time
from collections.abc import AsyncGenerator, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO, cast

import numpy as np

from streamprim import JOINTS
from streamprim.errors import BrokerError, ModelError, SimulationError
from streamprim.messages import MAX_MODEL_ID, SegmentMessage
from streamprim.publish.ratelimit import RateLimitedLog
from streamprim.sim.humanoid import ARM_REST_DEG
from streamprim.sim.servo import ServoConfig
from streamprim.sim.simulator import ArmSimulator, Execution
from streamprim.sim.trajectory import DesiredTimeline

if TYPE_CHECKING:
    from streamprim.primitives.model import PrimitiveModel
    from streamprim.publish.broker import BrokerSettings

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlayedSegment:
    """A segment scheduled on the arm: its message's times and its times on the player."""

    seq: int
    cluster: int
    known: bool
    t_start: float  # tracker time, s
    t_end: float
    play_start: float  # player clock, s
    play_end: float
    received_at: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "seq": self.seq,
            "cluster": self.cluster,
            "known": self.known,
            "t_start": self.t_start,
            "t_end": self.t_end,
            "play_start": self.play_start,
            "play_end": self.play_end,
            "received_at": self.received_at,
        }


@dataclass
class MirrorCounters:
    received: int = 0
    played: int = 0
    duplicates: int = 0
    skipped: int = 0
    other_trackers: int = 0
    rejected: int = 0  # received but not playable here (another model, wrong shape, too long)
    malformed: int = 0  # messages the subscriber refused (not JSON, outside the schema)


class MirrorPlayer:
    """Plays segment messages on the simulated arm (see the module docstring).

    ``model``: the model the segments were classified with. ``tracker``: accept only this
    tracker's segments (None: the first tracker heard from). ``source``: rebuild from the
    ``"coefficients"`` or the ``"centroid"``. ``blend_s``: see
    :class:`~streamprim.sim.trajectory.DesiredTimeline`. ``max_segment_s``: longer
    segments are rejected (a movement primitive lasts seconds; a hostile message must not
    hold the arm for hours). ``max_seq_jump``: once playing, a ``seq`` further ahead of
    the next expected one than this is rejected (a day of segments; more were never lost).
    """

    def __init__(
        self,
        model: PrimitiveModel,
        *,
        simulator: ArmSimulator | None = None,
        servo: ServoConfig | None = None,
        tracker: str | None = None,
        source: str = "coefficients",
        blend_s: float = 0.0,
        reorder_wait_s: float = 0.5,
        max_gap_s: float = 2.0,
        start_time: float = 0.0,
        max_segment_s: float = 60.0,
        max_seq_jump: int = 100_000,
    ) -> None:
        self.model = model
        self.max_segment_s = float(max_segment_s)
        self.max_seq_jump = int(max_seq_jump)
        self._reject_log = RateLimitedLog(log)
        self.model_id = model.model_id
        self.sim = simulator if simulator is not None else ArmSimulator(servo=servo)
        self.tracker = tracker
        self.source = source
        self.reorder_wait_s = float(reorder_wait_s)
        self.max_gap_s = float(max_gap_s)
        self.sim.reset(ARM_REST_DEG, t=start_time)
        self.timeline = DesiredTimeline(ARM_REST_DEG, blend_s=blend_s)
        self.counters = MirrorCounters()
        self.played: list[PlayedSegment] = []
        self._pending: dict[int, tuple[SegmentMessage, float]] = {}
        self._next_seq: int | None = None
        self._last_msg: SegmentMessage | None = None
        self._last_play_end = start_time

    @property
    def now(self) -> float:
        """The arm's clock (s): how far the simulation has run."""
        return self.sim.time

    @property
    def busy_until(self) -> float:
        """When the last scheduled segment ends (player clock, s)."""
        return self._last_play_end

    @property
    def pending(self) -> int:
        """Segments received but not yet scheduled (waiting for an earlier ``seq``)."""
        return len(self._pending)

    def receive(self, msg: SegmentMessage, at: float) -> None:
        """Hand over one received message (``at``: arrival on the player clock, s)."""
        if self.tracker is None:
            self.tracker = msg.tracker
        if msg.tracker != self.tracker:
            self.counters.other_trackers += 1
            log.warning("ignoring a segment of tracker %r: mirroring %r", msg.tracker, self.tracker)
            return
        self.counters.received += 1
        why = self.unplayable(msg)
        if why is not None:
            self.counters.rejected += 1
            self._reject_log("skipped segment seq %d of tracker %r: %s", msg.seq, msg.tracker, why)
            return
        if self._next_seq is not None and msg.seq > self._next_seq + self.max_seq_jump:
            # one message with seq 2**53 would otherwise make every real segment after it
            # look like a copy of one already played
            self.counters.rejected += 1
            self._reject_log(
                "skipped segment seq %d of tracker %r: more than %d ahead of the next "
                "expected (%d), not a plausible gap",
                msg.seq,
                msg.tracker,
                self.max_seq_jump,
                self._next_seq,
            )
            return
        done = self._next_seq is not None and msg.seq < self._next_seq
        if done or msg.seq in self._pending:
            self.counters.duplicates += 1
            return
        self._pending[msg.seq] = (msg, at)
        self._schedule(at)

    def unplayable(self, msg: SegmentMessage) -> str | None:
        """Why ``msg`` cannot be played with this player's model, or None if it can."""
        if msg.model != self.model_id:
            return (
                f"classified with model {msg.model!r}, but the mirror has model "
                f"{self.model_id!r}: its coefficients would make a different movement. Give "
                "the tracker's model with --model (its id is on streamprim/<tracker>/model)"
            )
        if msg.duration_s > self.max_segment_s:
            return (
                f"lasts {msg.duration_s:g} s, longer than the mirror plays "
                f"({self.max_segment_s:g} s)"
            )
        from streamprim.primitives.reconstruction import message_vector

        try:
            message_vector(msg, self.model, source=self.source)  # type: ignore[arg-type]
        except ModelError as exc:
            return str(exc)
        return None

    def _schedule(self, now: float) -> None:
        while self._pending:
            if self._next_seq is None:
                # the first segment heard need not be the first one sent (the stream may
                # be joined midway, or arrive out of order): seq 0, or the lowest seq
                # after waiting reorder_wait_s
                first_at = min(at for _, at in self._pending.values())
                if 0 not in self._pending and now - first_at < self.reorder_wait_s:
                    return
                self._next_seq = min(self._pending)
            if self._next_seq in self._pending:
                msg, at = self._pending.pop(self._next_seq)
                self._play(msg, at)
                self._next_seq += 1
                continue
            first = min(self._pending)
            waited = now - min(at for _, at in self._pending.values())
            if waited < self.reorder_wait_s:
                return
            log.warning(
                "segments seq %d..%d never arrived; going on with seq %d",
                self._next_seq,
                first - 1,
                first,
            )
            self.counters.skipped += first - self._next_seq
            self._next_seq = first

    def _play(self, msg: SegmentMessage, at: float) -> None:
        gap = 0.0
        if self._last_msg is not None:
            gap = min(self.max_gap_s, max(0.0, msg.t_start - self._last_msg.t_end))
        start = max(self.sim.time, self._last_play_end + gap)
        from streamprim.sim.execute import piece_from_message

        try:
            piece = piece_from_message(
                msg, self.model, source=self.source, offset_s=start - msg.t_start
            )
            self.timeline.add(piece)
        except (ModelError, SimulationError) as exc:
            self.counters.rejected += 1
            self._reject_log("skipped segment seq %d of tracker %r: %s", msg.seq, msg.tracker, exc)
            return
        self._last_msg = msg
        self._last_play_end = piece.t_end
        self.counters.played += 1
        self.played.append(
            PlayedSegment(
                seq=msg.seq,
                cluster=msg.cluster,
                known=msg.known,
                t_start=msg.t_start,
                t_end=msg.t_end,
                play_start=piece.t_start,
                play_end=piece.t_end,
                received_at=at,
            )
        )
        log.info(
            "seq %d: cluster %d (%s), %.2f s, plays at %.2f s",
            msg.seq,
            msg.cluster,
            "known" if msg.known else "unknown",
            msg.duration_s,
            piece.t_start,
        )

    def advance(self, to: float) -> Execution:
        """Run the arm up to ``to`` (player clock, s); returns the steps taken."""
        self._schedule(to)
        ex = self.sim.run(self.timeline, to)
        self.timeline.drop_before(self.sim.time - 1.0)
        return ex


# ------------------------------------------------------------------------------ outputs
class AnglesLog:
    """CSV of every simulation step: time, seq (-1 in holds), desired and actual angles."""

    HEADER = ("t", "seq", *(f"desired_{j}" for j in JOINTS), *(f"actual_{j}" for j in JOINTS))

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._fh: TextIO = self.path.open("w", newline="")
        except OSError as exc:
            raise SimulationError(f"cannot write the angles log {self.path}: {exc}") from exc
        self._w = csv.writer(self._fh)
        self._w.writerow(self.HEADER)

    def write(self, ex: Execution) -> None:
        rows = np.column_stack([ex.t, ex.label, ex.desired, ex.actual])
        for r in rows:
            self._w.writerow([f"{r[0]:.4f}", int(r[1]), *(f"{v:.5f}" for v in r[2:])])

    def close(self) -> None:
        self._fh.close()


class FrameWorker:
    """Renders poses to a video file in a thread of its own, so the mirror keeps real time.

    Software OpenGL renders a 640 x 480 frame in tens of milliseconds; done in the event
    loop it would hold up the messages and the physics. The renderer (its GL context
    belongs to the thread that made it) and the writer live in the worker thread; poses
    queue up and every one is written, so the file has every frame even when rendering is
    slower than real time (it then finishes after the mirror stops).
    """

    def __init__(
        self,
        humanoid: Any,
        path: Path,
        *,
        fps: float,
        size: tuple[int, int],
        camera: str,
    ) -> None:
        import queue
        import threading

        self.path = path
        self.frames = 0
        self._q: queue.Queue[np.ndarray | None] = queue.Queue()
        self._error: BaseException | None = None
        self._ready = threading.Event()

        def work() -> None:
            from streamprim.sim.render import FrameWriter, HumanoidRenderer

            try:
                with (
                    HumanoidRenderer(humanoid, camera=camera, size=size) as r,
                    FrameWriter(path, fps) as w,
                ):
                    self._ready.set()
                    while (q := self._q.get()) is not None:
                        w.write(r.render(q))
                        self.frames = w.frames
            except BaseException as exc:  # reported by check() / close() in the caller
                self._error = exc
                self._ready.set()

        self._thread = threading.Thread(target=work, name="streamprim-render", daemon=True)
        self._thread.start()
        self._ready.wait()
        self.check()

    def check(self) -> None:
        if self._error is not None:
            err = self._error
            if isinstance(err, SimulationError):
                raise err
            raise SimulationError(f"rendering to {self.path} failed: {err}") from err

    def put(self, qpos: np.ndarray) -> None:
        self.check()
        self._q.put(np.array(qpos, dtype=np.float64))

    def close(self) -> None:
        self._q.put(None)
        self._thread.join()
        self.check()


@dataclass
class MirrorOutputs:
    """Where the mirror's movement goes besides the simulation itself."""

    frames: FrameWorker | None = None
    viewer: Any = None
    angles: AnglesLog | None = None
    fps: float = 30.0
    _next_frame: float | None = field(default=None, repr=False)

    def feed(self, ex: Execution) -> None:
        if self.angles is not None and len(ex):
            self.angles.write(ex)
        if self.frames is not None and len(ex):
            # frames on the simulation's clock, so the video runs at real speed whatever
            # the playback speed was; from half a second before the first segment on (the
            # wait for the first message is not worth a video)
            if self._next_frame is None:
                moving = np.flatnonzero(ex.label >= 0)
                if not moving.size:
                    self._sync()
                    return
                self._next_frame = max(float(ex.t[0]), float(ex.t[moving[0]]) - 0.5)
            while self._next_frame <= ex.t[-1] + 1e-9:
                i = int(np.searchsorted(ex.t, self._next_frame + 1e-9, side="right") - 1)
                self.frames.put(ex.qpos[max(i, 0)])
                self._next_frame += 1.0 / self.fps
        self._sync()

    def _sync(self) -> None:
        if self.viewer is not None:
            self.viewer.sync()

    def close(self) -> None:
        for thing in (self.frames, self.viewer, self.angles):
            if thing is not None:
                thing.close()


# ------------------------------------------------------------------------------- MQTT loop
@dataclass(frozen=True)
class MirrorSettings:
    """How :func:`run_mirror` runs (resolved once by the command line).

    ``seconds``: stop after this much wall-clock time (None: run until stopped);
    ``count``: stop once this many segments have been played to their end;
    ``speed``: player seconds per wall-clock second; ``tick_s``: wall-clock period of the
    loop; ``model_wait_s``: without a model file, how long to wait for the tracker's model
    card (None: until it comes).
    """

    tracker: str
    seconds: float | None = None
    count: int | None = None
    speed: float = 1.0
    tick_s: float = 1.0 / 30.0
    model_wait_s: float | None = None
    source: str = "coefficients"
    blend_s: float = 0.0
    servo: ServoConfig = field(default_factory=ServoConfig)


def resolve_model_from_card(card: dict[str, Any], candidates: list[Path]) -> PrimitiveModel:
    """The model whose id the tracker's model card names, among ``candidates`` files."""
    from streamprim.primitives.model import PrimitiveModel
    from streamprim.primitives.modelfile import read_metadata

    want = card.get("id")
    if not isinstance(want, str) or not want or len(want) > MAX_MODEL_ID:
        raise ModelError(f"the tracker's model card has no model id: {str(card)[:200]}")
    seen = []
    for path in candidates:
        try:
            got = read_metadata(path).get("model_id")
        except (ModelError, OSError):
            continue
        seen.append(f"{path} ({got})")
        if got == want:
            return PrimitiveModel.load(path)
    raise ModelError(
        f"the tracker publishes segments of model {want!r} (f={card.get('f')}, "
        f"k={card.get('k')}), which is not available here"
        + (f"; found {', '.join(seen)}" if seen else "")
        + ". Give that model file with --model"
    )


async def run_mirror(
    broker: BrokerSettings,
    settings: MirrorSettings,
    *,
    model: PrimitiveModel | None,
    model_candidates: list[Path],
    make_outputs: Callable[[ArmSimulator], MirrorOutputs],
    on_ready: Callable[[MirrorPlayer], None] | None = None,
    on_played: Callable[[PlayedSegment], None] | None = None,
    stop: asyncio.Event | None = None,
) -> MirrorPlayer | None:
    """Subscribe to the tracker's segments and play them until ``seconds``/``count``/``stop``.

    ``model``: the model to use (from ``--model``), or None to take the one that the
    tracker's retained model card names, from ``model_candidates``. A card that names
    another model than ``model`` is an error. ``on_ready`` is called once subscribed and
    playing; ``on_played`` as each segment finishes playing. ``stop``: set it to end the
    run (Ctrl-C in the command line). Returns the player (its ``played`` list and
    ``counters``), or None when stopped before the model was known.
    """
    from streamprim.publish.subscriber import ModelEvent, SegmentEvent, Subscriber

    sub = Subscriber(broker, tracker=settings.tracker, kinds=("model", "segment"))
    events = cast("AsyncGenerator[Any, None]", sub.events())
    queue: asyncio.Queue[Any] = asyncio.Queue()

    async def pump() -> None:
        async for ev in events:
            await queue.put(ev)

    pump_task = asyncio.create_task(pump())

    async def next_event(wait_s: float) -> Any:
        """The next event, or None after ``wait_s`` s; raises what stopped the subscriber."""
        getter = asyncio.ensure_future(queue.get())
        done, _ = await asyncio.wait(
            {getter, pump_task}, timeout=wait_s, return_when=asyncio.FIRST_COMPLETED
        )
        if getter in done:
            return getter.result()
        getter.cancel()
        if pump_task in done:
            pump_task.result()
            raise SimulationError("the MQTT subscription ended")
        return None

    cards_warned: set[str] = set()

    def check_card(card: dict[str, Any], have: str) -> None:
        # A card naming another model is worth a warning (its segments will be skipped),
        # not the end of the mirror: whoever can publish a retained card must not be able
        # to stop every mirror for good.
        got = str(card.get("id"))[:MAX_MODEL_ID]
        if got != have and got not in cards_warned and len(cards_warned) < 16:
            cards_warned.add(got)
            log.warning(
                "tracker %r's model card names model %r, but the mirror has model %r: its "
                "segments of that model are skipped; give the tracker's model with --model",
                settings.tracker,
                got,
                have,
            )

    def stopped() -> bool:
        return stop is not None and stop.is_set()

    player: MirrorPlayer | None = None
    outputs: MirrorOutputs | None = None
    try:
        early: list[SegmentMessage] = []
        if model is None:
            # The card is retained: it comes right after the subscription when the tracker
            # has published one, or when the tracker starts. Wait (bounded by model_wait_s
            # and seconds); segments heard meanwhile are kept.
            limits = [x for x in (settings.model_wait_s, settings.seconds) if x is not None]
            deadline = time.monotonic() + min(limits) if limits else None
            card: dict[str, Any] | None = None
            told = False
            while card is None and (deadline is None or time.monotonic() < deadline):
                if stopped():
                    return None
                ev = await next_event(0.1)
                if isinstance(ev, ModelEvent):
                    card = ev.card
                elif isinstance(ev, SegmentEvent):
                    early.append(ev.message)
                elif sub.subscribed.is_set() and not told:
                    log.info(
                        "waiting for the model card on streamprim/%s/model (or give --model)",
                        settings.tracker,
                    )
                    told = True
            if card is None:
                raise ModelError(
                    f"no retained model card on streamprim/{settings.tracker}/model from "
                    f"{broker.url} within {min(limits):g} s: give the model file with --model"
                )
            model = resolve_model_from_card(card, model_candidates)
        else:
            give_up = None if settings.seconds is None else time.monotonic() + settings.seconds
            while not sub.subscribed.is_set():
                if stopped():
                    return None
                if give_up is not None and time.monotonic() > give_up:
                    raise BrokerError(
                        f"could not subscribe on {broker.url} within {settings.seconds:g} s "
                        "(is the broker running?)"
                    )
                ev = await next_event(0.05)
                if isinstance(ev, ModelEvent):
                    check_card(ev.card, model.model_id)
                elif isinstance(ev, SegmentEvent):
                    early.append(ev.message)
        sim = ArmSimulator(servo=settings.servo)
        player = MirrorPlayer(
            model,
            simulator=sim,
            tracker=None if settings.tracker == "+" else settings.tracker,
            source=settings.source,
            blend_s=settings.blend_s,
        )
        outputs = make_outputs(sim)
        wall0 = time.monotonic()

        def clock() -> float:
            return (time.monotonic() - wall0) * settings.speed

        for msg in early:
            player.receive(msg, clock())
        if on_ready is not None:
            on_ready(player)
        reported = 0
        stop_at = None if settings.seconds is None else wall0 + settings.seconds
        while (stop_at is None or time.monotonic() < stop_at) and not stopped():
            ev = await next_event(settings.tick_s)
            while ev is not None:
                if isinstance(ev, SegmentEvent):
                    player.receive(ev.message, clock())
                elif isinstance(ev, ModelEvent):
                    check_card(ev.card, player.model_id)
                ev = queue.get_nowait() if not queue.empty() else None
            player.counters.malformed = sub.malformed
            outputs.feed(player.advance(clock()))
            if outputs.viewer is not None and not outputs.viewer.is_running():
                break
            while reported < len(player.played) and player.played[reported].play_end <= player.now:
                if on_played is not None:
                    on_played(player.played[reported])
                reported += 1
            if settings.count is not None and reported >= settings.count:
                break
    finally:
        pump_task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await pump_task  # how the subscription ended is not the mirror's result
        with contextlib.suppress(Exception):
            await events.aclose()
        if outputs is not None:
            outputs.close()
    return player
