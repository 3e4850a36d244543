"""The whole pipeline on this machine, with no hardware and no broker: watch it work.

Starts, on this machine (the simulated tracker and the humanoid as child processes, as a
device and a consumer elsewhere would be, so that neither disturbs the daemon's timing):

  1. a simulated FASTRAK on a pseudo-terminal (`streamprim emulate`), streaming movements
     of the synthetic imitation corpus (four receivers on a right arm, 120 Hz cycle);
  2. an MQTT broker on a free local port: Mosquitto when `mosquitto` is on PATH, else an
     embedded one (amqtt, in the `demo` extra);
  3. the live daemon (`streamprim run`) reading the pseudo-terminal with the shipped model:
     joint angles, filter, SEG-2, projection on the primitives, nearest cluster;
  4. a subscriber (`streamprim listen`) that prints each classified segment as it arrives;
  5. the MuJoCo humanoid (`streamprim mirror`) replaying each received segment on its arm
     from the message alone, rendered to a video.

After --seconds (or Ctrl-C) it stops the tracker, lets the daemon finish the last segment
and deliver everything, and prints a summary: segments (known / unknown), end-to-end
latency (last byte of the record that closed a segment -> subscriber), reconstruction
error, the simulated arm's tracking error, and where the video is. The daemon calibrates
the arm from the first 10 s of the stream, so the first segments come out together then
(their latency, which includes the calibration, is reported apart). Everything it wrote
is in --out: the video, segments.jsonl (what the subscriber received) and summary.json.
Ctrl-C once stops early and still summarises; twice skips the waiting for the arm.

  streamprim demo
  streamprim demo --seconds 60 --out /tmp/demo
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

if TYPE_CHECKING:
    from streamprim.messages import SegmentMessage
    from streamprim.publish.broker import BrokerSettings

HELP = "run everything on this machine (simulated tracker, broker, daemon, listener, arm)"
ORDER = 0
DEMO_TRACKER = "demo"
DEFAULT_SECONDS = 30.0

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--seconds",
        type=float,
        default=DEFAULT_SECONDS,
        metavar="N",
        help=f"how long the simulated tracker streams, seconds (default {DEFAULT_SECONDS:g})",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("streamprim-demo"),
        metavar="DIR",
        help="where the video, segments.jsonl and summary.json go (default ./streamprim-demo)",
    )
    p.add_argument(
        "--video",
        choices=("mp4", "gif", "none"),
        default=None,
        help="video format (default mp4 when an encoder is installed, else gif)",
    )
    p.add_argument(
        "--broker",
        choices=("auto", "mosquitto", "embedded"),
        default="auto",
        help="auto: Mosquitto if on PATH, else the embedded amqtt broker (default auto)",
    )
    p.add_argument(
        "--model",
        default="default",
        metavar="MODEL",
        help="primitive model: a .npz file from `streamprim train`, or default (the shipped one)",
    )
    p.add_argument("--seed", type=int, default=0, metavar="N", help="corpus seed (default 0)")


# ---------------------------------------------------------------------------- the broker


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class DemoBroker:
    """Where the demo's broker listens and what it is."""

    settings: BrokerSettings
    kind: str  # "mosquitto 2.0.11" / "embedded amqtt 0.12"


@contextlib.asynccontextmanager
async def demo_broker(workdir: Path, choice: str = "auto") -> AsyncIterator[DemoBroker]:
    """A broker on a free loopback port for the demo's lifetime."""
    from streamprim.errors import BrokerError
    from streamprim.publish.broker import BrokerSettings

    port = _free_port()
    binary = _mosquitto_binary()
    if choice == "mosquitto" and binary is None:
        raise BrokerError("--broker mosquitto: no mosquitto binary on PATH")
    if binary is not None and choice != "embedded":
        proc, version = _start_mosquitto(binary, port, workdir)
        try:
            await _wait_listening(port, lambda: proc.poll() is not None, "mosquitto")
            yield DemoBroker(
                BrokerSettings.from_url(f"mqtt://127.0.0.1:{port}"),
                version,
            )
        finally:
            proc.terminate()
            try:
                await asyncio.to_thread(proc.wait, 5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        return
    try:
        import amqtt
        from amqtt.broker import Broker
    except ImportError as exc:
        raise BrokerError(
            "no MQTT broker: install Mosquitto (e.g. apt-get install mosquitto) or the "
            f"embedded one with pip install 'streamprim[demo]' ({exc})"
        ) from exc
    # amqtt logs every connection at INFO; the demo's own output says what matters
    for name in ("amqtt", "transitions"):
        logging.getLogger(name).setLevel(logging.WARNING)
    broker = Broker(
        {
            "listeners": {"default": {"type": "tcp", "bind": f"127.0.0.1:{port}"}},
            "plugins": {
                "amqtt.plugins.authentication.AnonymousAuthPlugin": {"allow_anonymous": True}
            },
        }
    )
    await broker.start()
    try:
        # amqtt speaks MQTT 3.1.1 only
        yield DemoBroker(
            BrokerSettings.from_url(f"mqtt://127.0.0.1:{port}", protocol="3.1.1"),
            f"embedded amqtt {getattr(amqtt, '__version__', '')}".strip(),
        )
    finally:
        await broker.shutdown()


def _mosquitto_binary() -> str | None:
    found = shutil.which("mosquitto")
    if found is None and Path("/usr/sbin/mosquitto").exists():  # not on a user's PATH
        found = "/usr/sbin/mosquitto"
    return found


def mosquitto_version(binary: str) -> tuple[str, tuple[int, ...]]:
    """What ``mosquitto -h`` says it is (``"mosquitto 2.0.11"``) and its version numbers
    (empty when it does not say)."""
    head = subprocess.run([binary, "-h"], capture_output=True, text=True, check=False).stdout
    line = head.split("\n", 1)[0].replace(" version ", " ").strip() or "mosquitto"
    m = re.search(r"(\d+)\.(\d+)", line)
    return line, (int(m.group(1)), int(m.group(2))) if m else ()


def nodelay_conf(version: tuple[int, ...]) -> str:
    """The configuration line that makes Mosquitto send each packet at once
    (``docs/messages.md``), where this version knows it (2.0 and later: an older one
    refuses to start on an unknown line)."""
    return "set_tcp_nodelay true\n" if version >= (2, 0) else ""


def _start_mosquitto(binary: str, port: int, workdir: Path) -> tuple[subprocess.Popen[bytes], str]:
    version, numbers = mosquitto_version(binary)
    conf = workdir / "mosquitto.conf"
    conf.write_text(
        f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n"
        + nodelay_conf(numbers)
        + f"log_dest file {workdir / 'mosquitto.log'}\n"
    )
    proc = subprocess.Popen(
        [binary, "-c", str(conf)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # Ctrl-C is the demo's to handle, not the broker's
    )
    return proc, version


async def _wait_listening(port: int, died: Callable[[], bool], what: str) -> None:
    from streamprim.errors import BrokerError

    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        if died():
            raise BrokerError(f"{what} exited at start")
        try:
            _, writer = await asyncio.open_connection("127.0.0.1", port)
            writer.close()
            await writer.wait_closed()
            return
        except OSError:
            await asyncio.sleep(0.02)
    raise BrokerError(f"{what} did not listen on port {port} within 10 s")


# ---------------------------------------------------------------------------- measuring


def percentile(values: list[float], q: float) -> float:
    """The q-th percentile (0..100) by linear interpolation; nan when empty."""
    import numpy as np

    return float(np.percentile(values, q)) if values else math.nan


def make_latency_probe() -> Any:
    """A pipeline listener that notes when the record closing each segment arrived.

    The pipeline calls ``on_samples(chunk)`` before it runs the chunk through the stages,
    so when ``on_segment`` follows, the last chunk's ``arrived`` (``time.perf_counter()``
    when its last record's last byte was read) is the arrival of the record that closed
    the segment. The subscriber's ``received_mono`` is on the same clock. ``calibrated``
    (set once the pipeline exists) tells whether the IK had its calibration before the
    chunk: a segment closed by the chunk that completed it waited for the calibration.
    """
    from streamprim.service.pipeline import Listener

    class LatencyProbe(Listener):
        def __init__(self) -> None:
            self._arrived = math.nan
            self.t0 = math.nan  # the first sample's time (device clock, s)
            self.calibrated: Callable[[], bool] = lambda: True
            self._was_calibrated = True
            self.closed_at: dict[int, float] = {}
            self.classified_at: dict[int, float] = {}
            self.with_calibration: set[int] = set()

        def on_samples(self, chunk: Any) -> None:
            if math.isnan(self.t0) and len(chunk):
                self.t0 = float(chunk.t[0])
            self._arrived = float(chunk.arrived)
            self._was_calibrated = self.calibrated()

        def on_segment(self, msg: SegmentMessage) -> None:
            self.closed_at[msg.seq] = self._arrived
            self.classified_at[msg.seq] = time.perf_counter()
            if not self._was_calibrated:
                self.with_calibration.add(msg.seq)

    return LatencyProbe()


@dataclass
class Received:
    message: SegmentMessage
    latency_ms: float | None
    with_calibration: bool = False


@dataclass
class DemoResult:
    seconds: float
    broker: str
    port: str
    model: str
    received: list[Received] = field(default_factory=list)
    published: int = 0
    frames: int = 0
    serial_faults: int = 0
    tracking: dict[str, Any] | None = None
    video: Path | None = None
    video_note: str = ""
    interrupted: bool = False

    def summary(self) -> dict[str, Any]:
        msgs = [r.message for r in self.received]
        lat = [
            r.latency_ms
            for r in self.received
            if r.latency_ms is not None and not r.with_calibration
        ]
        calib = [r.latency_ms for r in self.received if r.with_calibration and r.latency_ms]
        rms = sorted(m.reconstruction_rms_deg for m in msgs)
        return {
            "schema": "streamprim.demo/1",
            "seconds": self.seconds,
            "interrupted": self.interrupted,
            "broker": self.broker,
            "tracker_port": self.port,
            "model": self.model,
            "frames": self.frames,
            "serial_faults": self.serial_faults,
            "segments": len(msgs),
            "segments_published": self.published,
            "known": sum(1 for m in msgs if m.known),
            "unknown": sum(1 for m in msgs if not m.known),
            "clusters": len({m.cluster for m in msgs}),
            "latency_ms": {
                "p50": percentile(lat, 50),
                "p99": percentile(lat, 99),
                "max": max(lat) if lat else math.nan,
                "samples": len(lat),
                "with_ik_calibration": calib,
            },
            "reconstruction_rms_deg": {
                "median": percentile(rms, 50),
                "mean": sum(rms) / len(rms) if rms else math.nan,
            },
            "tracking": self.tracking,
            "video": None if self.video is None else str(self.video),
            "video_note": self.video_note,
        }


# ---------------------------------------------------------------------------- the parts

VIDEO_FPS = 8.0
VIDEO_SIZE = (304, 400)  # (height, width) pixels, multiples of 8 for the MP4 encoder


def _video_path(out: Path, choice: str | None) -> tuple[Path | None, str]:
    """The video file to write, or None and why not (missing renderer or encoder)."""
    if choice == "none":
        return None, "no video (--video none)"
    from streamprim.sim.render import ensure_headless_gl

    ensure_headless_gl()  # in the environment the mirror process inherits
    from importlib.util import find_spec

    if find_spec("mujoco") is None:  # pragma: no cover - mujoco is a dependency
        return None, "no video: MuJoCo is not installed"
    has_mp4 = find_spec("imageio") is not None and find_spec("imageio_ffmpeg") is not None
    kind = choice or ("mp4" if has_mp4 else "gif")
    if kind == "mp4" and not has_mp4:
        return None, (
            "no video: MP4 needs imageio and imageio-ffmpeg (pip install 'streamprim[demo]'); "
            "--video gif needs only Pillow"
        )
    if kind == "gif" and find_spec("PIL") is None:
        return None, "no video: GIF needs Pillow (pip install 'streamprim[demo]')"
    return out / f"demo.{kind}", ""


class Console:
    """What the demo prints: a line per event, a table row per segment (flushed at once)."""

    def __init__(self, stream: IO[str] | None = None) -> None:
        self.out = stream if stream is not None else sys.stdout
        self._header = False

    def say(self, text: str = "") -> None:
        self.out.write(text + "\n")
        self.out.flush()

    HEADER = (
        f"{'seq':>4} {'at_s':>7} {'dur_s':>6} {'cluster':>7} {'distance':>9} {'known':<7} "
        f"{'rms_deg':>7} {'latency_ms':>10}"
    )

    def segment(self, msg: SegmentMessage, t0: float, latency_ms: float | None) -> None:
        """One row: ``at_s`` is the segment's start in seconds since the stream began."""
        if not self._header:
            self.say(self.HEADER)
            self._header = True
        lat = f"{latency_ms:>10.1f}" if latency_ms is not None else f"{'-':>10}"
        known = "known" if msg.known else "UNKNOWN"
        self.say(
            f"{msg.seq:>4} {msg.t_start - t0:>7.2f} {msg.duration_s:>6.2f} {msg.cluster:>7} "
            f"{msg.distance:>9.2f} {known:<7} {msg.reconstruction_rms_deg:>7.2f} {lat}"
        )


async def _run_demo(args: argparse.Namespace, console: Console) -> DemoResult:
    from streamprim.publish.publisher import PublisherSettings
    from streamprim.publish.subscriber import SegmentEvent, StatusEvent, Subscriber
    from streamprim.service.daemon import TrackerJob, serve
    from streamprim.service.listeners import PublisherListener
    from streamprim.service.pipeline import Listener, TrackerPipeline, load_model, warm_up_async

    out: Path = args.out
    seconds = float(args.seconds)
    started = time.perf_counter()
    video, video_note = _video_path(out, args.video)
    stop = asyncio.Event()
    with contextlib.ExitStack() as stack:
        work = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="streamprim-demo-")))
        signals = stack.enter_context(_DemoSignals(stop))
        async with contextlib.AsyncExitStack() as astack:
            broker = await astack.enter_async_context(demo_broker(work, args.broker))
            model_file = _model_file(args.model)
            model = load_model(str(model_file))
            tracker = await astack.enter_async_context(
                simulated_tracker(work, seconds=seconds, seed=args.seed)
            )
            result = DemoResult(seconds, broker.kind, tracker.port, model.model_id)
            console.say("streamprim demo: the whole pipeline on this machine, no hardware.")
            console.say(f"  tracker   {tracker.description}")
            console.say(f"  broker    {broker.kind} at {broker.settings.url}")
            shipped = "the shipped default, " if args.model == "default" else ""
            console.say(
                f"  model     {model.model_id} ({shipped}f = {model.n_components_} "
                f"eigenmovements, k = {model.n_clusters_} primitives)"
            )
            console.say(f"  video     {video if video is not None else video_note}")
            # -- the subscriber: prints every segment as it arrives
            probe = make_latency_probe()
            seen: dict[int, Received] = {}
            sub = Subscriber(broker.settings, tracker=DEMO_TRACKER, kinds=("segment", "status"))
            segments_file = (out / "segments.jsonl").open("w", encoding="utf-8")
            stack.callback(segments_file.close)

            async def listen() -> None:
                async for ev in sub.events():
                    if isinstance(ev, SegmentEvent):
                        msg = ev.message
                        closed = probe.closed_at.get(msg.seq)
                        lat = (
                            (ev.received_mono - closed) * 1e3
                            if closed is not None and math.isfinite(closed)
                            else None
                        )
                        seen[msg.seq] = Received(msg, lat, msg.seq in probe.with_calibration)
                        if lat is not None:
                            log.debug(
                                "seq %d: classified %.1f ms after the closing record, "
                                "received %.1f ms after that",
                                msg.seq,
                                (probe.classified_at[msg.seq] - closed) * 1e3,
                                (ev.received_mono - probe.classified_at[msg.seq]) * 1e3,
                            )
                        segments_file.write(msg.to_json() + "\n")
                        segments_file.flush()
                        console.segment(msg, probe.t0, lat)
                    elif isinstance(ev, StatusEvent) and not ev.retained:
                        log.debug("status: %s", ev.status)

            listener_task = asyncio.create_task(listen(), name="demo-listener")
            await _wait_for(sub.subscribed.wait(), 10, "the demo subscriber to subscribe")

            # -- the mirror: the humanoid plays each received segment
            mirror = await astack.enter_async_context(
                demo_mirror(broker.settings, model_file, video, work)
            )

            # -- the daemon on the simulated tracker's port
            source = tracker.open_source()
            pipeline = TrackerPipeline(
                DEMO_TRACKER,
                model,
                stations=source.stations,
                orientation_kind=source.orientation_kind,
                source=source.description,
            )
            await warm_up_async(
                lambda: console.say(
                    "Compiling streamprim's per-frame kernels (the first run after an install "
                    "does this once: about a minute) ..."
                )
            )
            _warm_up(pipeline, model)
            probe.calibrated = lambda: pipeline.ik.calibration_ is not None
            publisher = PublisherListener(
                broker.settings,
                PublisherSettings(flush_timeout_s=5.0, status_interval_s=2.0),
                pipeline.counters,
                require_connection=True,
            )
            listeners: list[Listener] = [publisher, probe]

            log.info("demo: parts started in %.1f s", time.perf_counter() - started)
            console.say(
                f"Streaming {seconds:g} s of corpus movements; each segment appears when the "
                "subscriber receives it (Ctrl-C ends early).\n"
            )

            async def timer() -> None:
                await asyncio.sleep(seconds)
                stop.set()

            timer_task = asyncio.create_task(timer())
            try:
                await serve([TrackerJob(source, pipeline, listeners)], stop)
            finally:
                timer_task.cancel()
            result.interrupted = signals.interrupted
            result.frames = pipeline.counters.frames
            result.serial_faults = pipeline.counters.serial_faults
            result.published = pipeline.counters.segments

            # -- everything published is delivered: wait for the subscriber and the arm
            def all_received() -> bool:
                return len(seen) >= result.published

            await _wait_until(all_received, 10.0, signals.hurry)
            listener_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await listener_task
            result.received = [seen[k] for k in sorted(seen)]
            if result.received:
                console.say("")
            console.say("Finishing: the arm plays the last segments, the video is written ...")
            finishing = time.perf_counter()
            await mirror.finish(len(result.received), hurry=signals.hurry)
            log.info("demo: finishing took %.1f s", time.perf_counter() - finishing)
            result.tracking = mirror.tracking()
            result.video = mirror.video
            result.video_note = video_note or mirror.note
    return result


class _DemoSignals:
    """Ctrl-C (or SIGTERM) once: stop streaming, finish and summarise; twice: skip the
    finishing (the arm's last segments, delivery waits) and summarise; three times: now."""

    def __init__(self, stop: asyncio.Event) -> None:
        self.stop = stop
        self.hurry = asyncio.Event()
        self.interrupted = False
        self._installed: list[int] = []

    def _handle(self) -> None:
        if not self.stop.is_set():
            self.interrupted = True
            self.stop.set()
        elif not self.hurry.is_set():
            self.interrupted = True
            self.hurry.set()
        else:
            raise KeyboardInterrupt

    def __enter__(self) -> _DemoSignals:
        import signal

        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self._handle)
                self._installed.append(sig)
            except (NotImplementedError, RuntimeError):  # not the main thread
                pass
        return self

    def __exit__(self, *exc: object) -> None:
        loop = asyncio.get_running_loop()
        for sig in self._installed:
            loop.remove_signal_handler(sig)


def _model_file(spec: str) -> Path:
    from streamprim.resources import model_path

    return model_path() if spec in ("default", "") else Path(spec)


def _warm_up(pipeline: Any, model: Any) -> None:
    """Classify and rebuild one synthetic segment before the stream starts.

    The first use of the classifier and of the reconstruction imports and sets up what
    they need (splines, arrays) in this process, which would otherwise be counted in the
    first real segment's latency.
    """
    import numpy as np

    from streamprim.sim.execute import piece_from_message

    t = np.arange(60) / 30.0
    wave = np.sin(np.pi * t / t[-1])[:, None]
    angles = np.array([20.0, 10.0, 5.0, 40.0]) + wave * np.array([30.0, 10.0, 10.0, 40.0])
    msg = pipeline.classifier.classify(t, angles, tracker=DEMO_TRACKER, seq=0)
    piece_from_message(msg, model)


async def _wait_for(aw: Any, within_s: float, what: str) -> None:
    from streamprim.errors import StreamprimError

    try:
        await asyncio.wait_for(aw, within_s)
    except TimeoutError:
        raise StreamprimError(f"demo: timed out after {within_s:g} s waiting for {what}") from None


async def _wait_until(
    cond: Callable[[], bool], within_s: float, hurry: asyncio.Event | None = None
) -> bool:
    """Poll ``cond`` until it holds (True), ``within_s`` passes or ``hurry`` is set (False)."""
    deadline = time.monotonic() + within_s
    while not cond():
        if time.monotonic() > deadline or (hurry is not None and hurry.is_set()):
            return False
        await asyncio.sleep(0.02)
    return True


# ---------------------------------------------------------------------------- the mirror


class DemoMirror:
    """`streamprim mirror` as a child process of the demo.

    In a process of its own the humanoid's physics and the software rendering of its video
    use the second core and leave the daemon's and the subscriber's timing alone, as a
    consumer on another machine would. Its ``--json`` output says when each segment has
    been played; its ``--angles`` log (every simulation step: seq, desired and executed
    angles) gives the tracking error. It runs in its own session, so Ctrl-C reaches the
    demo only, which stops it (SIGINT: it finishes the video) once the arm has played what
    was published.
    """

    def __init__(
        self, broker: BrokerSettings, model_file: Path, video: Path | None, work: Path
    ) -> None:
        self.broker = broker
        self.model_file = model_file
        self.video = video
        self.work = work
        self.note = ""
        self.angles = work / "mirror-angles.csv"
        self.played = 0
        self.proc: asyncio.subprocess.Process | None = None
        self._stderr: list[str] = []
        self._ready = asyncio.Event()
        self._readers: list[asyncio.Task[None]] = []

    def _command(self, video: Path | None) -> list[str]:
        cmd = [
            sys.executable,
            # -P: not the current directory first on sys.path, which in a clone of the
            # repository would shadow the installed package with the source tree
            "-P",
            "-m",
            "streamprim",
            "-q",
            "mirror",
            "--broker",
            self.broker.url,
            "--mqtt-protocol",
            self.broker.protocol,
            "--tracker",
            DEMO_TRACKER,
            "--model",
            str(self.model_file),
            "--angles",
            str(self.angles),
            "--json",
        ]
        if video is not None:
            h, w = VIDEO_SIZE
            cmd += ["--render", str(video), "--fps", f"{VIDEO_FPS:g}", "--size", f"{w}x{h}"]
        return cmd

    async def _spawn(self, video: Path | None) -> bool:
        """Start it; True once it is subscribed, False if it exited first."""
        self._ready.clear()
        self._stderr.clear()
        self.proc = await asyncio.create_subprocess_exec(
            *self._command(video),
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
            start_new_session=True,  # Ctrl-C is the demo's to handle
        )
        assert self.proc.stdout is not None
        assert self.proc.stderr is not None
        self._readers = [
            asyncio.create_task(self._read_stdout(self.proc.stdout)),
            asyncio.create_task(self._read_stderr(self.proc.stderr)),
        ]
        exited = asyncio.ensure_future(self.proc.wait())
        ready = asyncio.ensure_future(self._ready.wait())
        await asyncio.wait({exited, ready}, timeout=60, return_when="FIRST_COMPLETED")
        for f in (exited, ready):
            f.cancel()
        return self._ready.is_set()

    async def _read_stdout(self, stream: asyncio.StreamReader) -> None:
        async for raw in stream:
            with contextlib.suppress(ValueError):
                if "played" in json.loads(raw):
                    self.played += 1

    async def _read_stderr(self, stream: asyncio.StreamReader) -> None:
        async for raw in stream:
            line = raw.decode(errors="replace").rstrip()
            self._stderr.append(line)
            if line.startswith("mirroring tracker"):
                self._ready.set()
            elif line and not line.startswith("stopping"):
                log.info("mirror: %s", line)

    def _why(self) -> str:
        errors = [ln for ln in self._stderr if "error" in ln.lower()]
        return (errors or self._stderr or ["it exited"])[-1]

    async def start(self) -> None:
        from streamprim.errors import SimulationError

        if await self._spawn(self.video):
            return
        if self.video is not None:
            # most often the OpenGL back end: go on without the video, and say why
            self.note = f"no video: {self._why()}"
            self.video = None
            if await self._spawn(None):
                return
        raise SimulationError(f"the mirror did not start: {self._why()}")

    async def finish(
        self, segments: int, within_s: float = 30.0, hurry: asyncio.Event | None = None
    ) -> None:
        """Let the arm play ``segments`` segments to their end, then stop and close the video."""
        await _wait_until(lambda: self.played >= segments, within_s, hurry)
        await self.stop()

    async def stop(self) -> None:
        """End the mirror; the video is complete when this returns."""
        import signal

        proc = self.proc
        if proc is None:
            return
        if proc.returncode is None:
            proc.send_signal(signal.SIGINT)
            try:
                await asyncio.wait_for(proc.wait(), 120)  # rendering may be catching up
            except TimeoutError:
                proc.kill()
                await proc.wait()
        for t in self._readers:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        if proc.returncode not in (0, None) and not self.note:
            self.note = f"the mirror exited with status {proc.returncode}: {self._why()}"
        self.proc = None

    def tracking(self) -> dict[str, Any] | None:
        """RMS of executed minus desired angles while segments played (deg), from the log."""
        import numpy as np

        from streamprim import JOINTS

        try:
            data = np.loadtxt(self.angles, delimiter=",", skiprows=1, ndmin=2)
        except (OSError, ValueError):
            return None
        inside = data[data[:, 1] >= 0] if data.size else data
        if inside.shape[0] == 0:
            return None
        err = inside[:, 6:10] - inside[:, 2:6]
        rms = np.sqrt(np.mean(err**2, axis=0))
        return {
            "rms_deg": {j: float(v) for j, v in zip(JOINTS, rms, strict=True)},
            "rms_overall_deg": float(np.sqrt(np.mean(err**2))),
            "max_abs_deg": {
                j: float(v) for j, v in zip(JOINTS, np.abs(err).max(axis=0), strict=True)
            },
            "samples": int(inside.shape[0]),
        }


@contextlib.asynccontextmanager
async def demo_mirror(
    broker: BrokerSettings, model_file: Path, video: Path | None, work: Path
) -> AsyncIterator[DemoMirror]:
    m = DemoMirror(broker, model_file, video, work)
    await m.start()
    try:
        yield m
    finally:
        await m.stop()


# ---------------------------------------------------------------------------- the tracker


@dataclass
class SimulatedTracker:
    port: str
    description: str
    open_source: Callable[[], Any]


def demo_stimuli(seconds: float) -> int:
    """How many corpus stimuli (about 12 s each) cover ``seconds`` with a margin (1..20)."""
    return max(1, min(20, math.ceil((seconds + 5.0) / 12.0)))


@contextlib.asynccontextmanager
async def simulated_tracker(
    work: Path, *, seconds: float, seed: int
) -> AsyncIterator[SimulatedTracker]:
    """`streamprim emulate` on a pseudo-terminal, as a child process, for the demo's lifetime.

    A device of its own: its 120 Hz cycle is paced by its own interpreter, not by the
    daemon's, as a real FASTRAK's is. It plays corpus subject 1 imitating the first few
    stimuli (looped), prints its pseudo-terminal's path and keeps ``work/fastrak`` pointing
    at it; SIGTERM ends it.
    """
    import signal

    from streamprim.errors import DeviceError
    from streamprim.service.config import TrackerConfig
    from streamprim.service.sources import open_live_source

    n = demo_stimuli(seconds)
    link = work / "fastrak"
    errlog = work / "emulate.log"
    errfile = errlog.open("wb")
    proc = await asyncio.create_subprocess_exec(
        *(sys.executable, "-P", "-m", "streamprim", "-q", "emulate", "--loop"),
        *("--subject", "1", "--stimuli", f"1-{n}", "--seed", str(seed), "--link", str(link)),
        stdout=asyncio.subprocess.PIPE,
        stderr=errfile,
        start_new_session=True,  # Ctrl-C is the demo's to handle
    )
    errfile.close()
    try:
        assert proc.stdout is not None
        try:
            first = await asyncio.wait_for(proc.stdout.readline(), 60)
        except TimeoutError:
            first = b""
        path = first.decode().strip()
        if not path:
            err = errlog.read_text(errors="replace").strip().splitlines()
            why = err[-1] if err else "no output"
            raise DeviceError(f"the simulated FASTRAK did not start: {why}")
        stimuli = "stimulus 1" if n == 1 else f"stimuli 1-{n}"
        yield SimulatedTracker(
            path,
            f"simulated FASTRAK on {path} (4 receivers, 115200 baud, 120 Hz cycle), playing "
            f"corpus subject 1 imitating {stimuli}, looped",
            lambda: open_live_source(TrackerConfig(id=DEMO_TRACKER, port=str(link))),
        )
    finally:
        if proc.returncode is None:
            proc.send_signal(signal.SIGTERM)
            try:
                await asyncio.wait_for(proc.wait(), 10)
            except TimeoutError:
                proc.kill()
                await proc.wait()


# ---------------------------------------------------------------------------- the command


def _fmt(v: float, unit: str, digits: int = 1) -> str:
    return f"{v:.{digits}f} {unit}" if v is not None and math.isfinite(v) else "n/a"


def _no_nan(x: Any) -> Any:
    """JSON has no NaN: what could not be measured is null."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _no_nan(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_no_nan(v) for v in x]
    return x


def print_summary(console: Console, s: dict[str, Any]) -> None:
    lat = s["latency_ms"]
    console.say("")
    console.say("Summary" + (" (interrupted)" if s["interrupted"] else ""))
    console.say(
        f"  segments        {s['segments']} received of {s['segments_published']} published "
        f"({s['known']} known, {s['unknown']} unknown; {s['clusters']} distinct primitives)"
    )
    console.say(
        f"  latency         p50 {_fmt(lat['p50'], 'ms')}, p99 {_fmt(lat['p99'], 'ms')} "
        f"(last byte of the record that closed a segment -> subscriber; "
        f"{lat['samples']} segments)"
    )
    calib = lat["with_ik_calibration"]
    if calib:
        which = "the first segment" if len(calib) == 1 else f"the first {len(calib)} segments"
        console.say(
            f"                  and {', '.join(_fmt(v, 'ms') for v in calib)} for {which}, "
            "which waited for the arm's calibration (the first seconds of the stream)"
        )
    rec = s["reconstruction_rms_deg"]
    console.say(
        f"  reconstruction  median {_fmt(rec['median'], 'deg')} RMS "
        "(each segment vs its nearest primitive, stretched to its duration)"
    )
    tr = s["tracking"]
    console.say(
        "  tracking        "
        + (
            f"{_fmt(tr['rms_overall_deg'], 'deg', 2)} RMS "
            "(simulated arm vs the primitives it was asked to play, PD servos)"
            if tr
            else "n/a (no segment was played)"
        )
    )
    console.say(f"  stream          {s['frames']} frames, {s['serial_faults']} serial faults")
    console.say(f"  video           {s['video'] or s['video_note']}")
    console.say(f"  files           {s['out']}/segments.jsonl, {s['out']}/summary.json")


def run(args: argparse.Namespace) -> int:
    from streamprim.errors import ConfigError

    if not (math.isfinite(args.seconds) and args.seconds > 0):
        raise ConfigError(f"--seconds: expected a positive number, got {args.seconds}")
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.verbose:
        # the parts log what they connect to at INFO; the demo prints its own account
        logging.getLogger().setLevel(logging.WARNING)
    console = Console()
    result = asyncio.run(_run_demo(args, console))
    summary = result.summary()
    summary["out"] = str(args.out)
    (args.out / "summary.json").write_text(json.dumps(_no_nan(summary), indent=2) + "\n")
    print_summary(console, summary)
    return 0
