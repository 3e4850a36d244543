"""Service figures: end-to-end latency, detection delay, replay throughput, capacity.

Each ``bench_*`` function takes ``(quick, out)`` and returns a dict with a ``summary`` line
and a ``table`` (the suite's convention, see ``benchmarks/__main__.py``); the measuring
functions below them return plain dicts and can be called on their own::

    python -c "from benchmarks.bench_service import replay_throughput as f; print(f())"

Latencies are measured on one host clock (``time.perf_counter``, CLOCK_MONOTONIC on Linux):
from the moment the bytes (or samples) of the record that closes a segment are handed to
the pipeline, to the moment a subscriber in another process (its own MQTT connection) has
received and validated the segment, through a real Mosquitto on loopback.
"""

from __future__ import annotations

import array
import asyncio
import contextlib
import gc
import heapq
import math
import os
import shutil
import socket
import statistics
import subprocess
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._timing import percentiles

# ----------------------------------------------------------------------------- helpers


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _on_cpus(cpus: set[int] | None) -> Any:
    """A ``preexec_fn`` that keeps a child process on ``cpus`` (None: anywhere)."""
    if not cpus:
        return None
    return lambda: os.sched_setaffinity(0, cpus)


@contextlib.contextmanager
def mosquitto(cpus: set[int] | None = None) -> Iterator[str]:
    """A throw-away Mosquitto on a free loopback port (on ``cpus``); yields its URL.

    Configured as ``docker/mosquitto.conf`` configures a lab's broker for latency:
    ``set_tcp_nodelay true`` on Mosquitto 2 (without it the subscriber's segments of ~20 ms
    of stream came 17-41 ms late at every keepalive ping: ``docs/messages.md``)."""
    from streamprim.cli.demo import mosquitto_version, nodelay_conf

    binary = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
    work = Path(tempfile.mkdtemp(prefix="bench-mosquitto-"))
    port = _free_port()
    conf = work / "mosquitto.conf"
    conf.write_text(
        f"listener {port} 127.0.0.1\nallow_anonymous true\nmax_queued_messages 100000\n"
        "max_connections -1\n" + nodelay_conf(mosquitto_version(binary)[1])
    )
    proc = subprocess.Popen(
        [binary, "-c", str(conf)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        preexec_fn=_on_cpus(cpus),
    )
    try:
        deadline = time.monotonic() + 10
        while True:
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                    break
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError("mosquitto did not start") from None
                time.sleep(0.02)
        yield f"mqtt://127.0.0.1:{port}"
    finally:
        proc.terminate()
        proc.wait(5)
        shutil.rmtree(work, ignore_errors=True)


def _rss_kib() -> int:
    """Resident set size of this process now, KiB (Linux)."""
    pages = int(Path("/proc/self/statm").read_text().split()[1])
    return pages * (os.sysconf("SC_PAGE_SIZE") // 1024)


def _corpus(n_subjects: int, n_stimuli: int, seed: int = 11) -> list[Any]:
    from benchmarks._data import corpus_items

    return corpus_items(n_subjects, n_stimuli, seed)


def _model() -> Any:
    """The shipped default model (f = 30, k = 100), which the service's figures are for: a
    model that does not load fails the benchmark (ModelError, naming the file), rather than
    another, smaller model standing in for it unsaid."""
    from streamprim.primitives.model import PrimitiveModel
    from streamprim.resources import model_path

    return PrimitiveModel.load(model_path())


def _one_subject(items: list[Any]) -> list[Any]:
    """The first subject's recordings: one stream is one person's arm (its calibration fits
    all of it; another subject's frames would all take the IK's retry)."""
    return [it for it in items if it.subject == items[0].subject]


def _long_recording(seconds: float, items: list[Any]) -> Any:
    """Corpus recordings laid end to end (times shifted) to make one long 4-station stream."""
    from streamprim.recordings import Recording

    parts_t, parts_s, parts_x = [], [], []
    offset = 0.0
    total = 0.0
    i = 0
    while total < seconds:
        rec = items[i % len(items)].recording
        t = rec.t - rec.t[0] + offset
        parts_t.append(t)
        parts_s.append(rec.station)
        parts_x.append(rec.xyz)
        dur = float(rec.t[-1] - rec.t[0]) + 1.0 / 30
        offset += dur
        total += dur
        i += 1
    meta = dict(items[0].recording.metadata)
    t = np.concatenate(parts_t)
    # exactly `seconds` of stream, in whole frames
    n = int(np.searchsorted(t, t[0] + seconds)) // 4 * 4
    return Recording(
        t=t[:n], station=np.concatenate(parts_s)[:n], xyz=np.concatenate(parts_x)[:n], metadata=meta
    )


_SUBSCRIBER = """
import asyncio, sys, time
from streamprim.publish.broker import BrokerSettings
from streamprim.publish.subscriber import SegmentEvent, Subscriber

async def main():
    sub = Subscriber(BrokerSettings.from_url(sys.argv[1]), tracker=sys.argv[2],
                     kinds=("segment",))
    async for ev in sub.events():
        if isinstance(ev, SegmentEvent):
            m = ev.message
            print(m.tracker, m.seq, repr(ev.received_mono), flush=True)
        else:
            print("ready", flush=True)

asyncio.run(main())
"""


class _SubscriberProcess:
    """A Subscriber in another process (no GIL shared with the pipeline), printing each
    segment's receipt time on ``time.perf_counter`` (CLOCK_MONOTONIC: one clock for all
    processes on Linux)."""

    def __init__(self, url: str, tracker: str = "+", cpus: set[int] | None = None) -> None:
        import sys

        self.received: dict[tuple[str, int], float] = {}
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _SUBSCRIBER, url, tracker],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            preexec_fn=_on_cpus(cpus),
        )
        self.ready = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        if not self.ready.wait(20):
            raise RuntimeError("subscriber did not subscribe")

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            parts = line.split()
            if parts == ["ready"]:
                self.ready.set()
            elif len(parts) == 3:
                self.received[(parts[0], int(parts[1]))] = float(parts[2])

    def wait_for(self, n: int, timeout: float = 30) -> None:
        deadline = time.monotonic() + timeout
        while len(self.received) < n and time.monotonic() < deadline:
            time.sleep(0.01)

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(5)
        self._thread.join(5)


# ------------------------------------------------------------------ 1. replay throughput


def replay_throughput(seconds: float = 600.0, repeat: int = 3) -> dict[str, Any]:
    """Replay throughput in multiples of real time for one 30 Hz, 4-station stream.

    From CSV: read + parse the file, then the whole pipeline at ``--speed max`` (no
    sleeps, 8192-sample chunks). From a raw capture: the same stream encoded as the
    FASTRAK's ASCII records in a capture file, one record a read, decoded with the fastrak
    codec, then the pipeline (only when the driver's capture writer and decoder are
    available).
    Also per-stage times for the CSV case, so that the bottleneck is visible.

    The garbage collector is set up as ``streamprim replay`` has it (``serve`` freezes
    what exists before the trackers start): a full collection would otherwise scan the
    ~150,000 objects of numpy, numba and the rest (90 ms here) at a random moment.
    """
    from streamprim.recordings import write_recording
    from streamprim.service.clock import Pacer
    from streamprim.service.listeners import CollectListener
    from streamprim.service.pipeline import TrackerPipeline, run_tracker
    from streamprim.service.sources import RecordingSource

    items = _corpus(2, 6)
    model = _model()
    rec = _long_recording(seconds, _one_subject(items))
    dur = float(rec.t[-1] - rec.t[0])
    work = Path(tempfile.mkdtemp(prefix="bench-replay-"))
    csv = work / "long.csv"
    write_recording(csv, rec)

    from streamprim.stages.ik import recording_ik

    # a saved calibration (`--calibration`), as a lab replays its sessions: the same arm
    calib = recording_ik(rec)[1]

    def csv_once(calibration: Any = None) -> tuple[float, int, dict[str, float]]:
        t0 = time.perf_counter()
        src = RecordingSource(csv, Pacer(None))
        t_read = time.perf_counter() - t0
        pipe = TrackerPipeline("bench", model, stations=src.stations, calibration=calibration)
        stage = _instrument(pipe)
        col = CollectListener()
        try:
            asyncio.run(run_tracker(src, pipe, [col]))
        finally:
            _uninstrument()
        total = time.perf_counter() - t0
        stage["read_csv_s"] = t_read
        return total, len(col.segments), stage

    # the four cases take turns, so that a slow spell of the machine (this VM's speed
    # varies by up to 2x from minute to minute) falls on all of them alike
    runs: list[tuple[float, int, dict[str, float]]] = []
    runs_c: list[tuple[float, int, dict[str, float]]] = []
    cap_runs: list[tuple[float, float]] = []
    cap_runs_c: list[tuple[float, float]] = []
    cap_once = _capture_once(rec, model, work)
    gc.collect()
    gc.freeze()
    try:
        for _ in range(repeat):
            runs.append(csv_once())
            runs_c.append(csv_once(calib))
            if cap_once is not None:
                cap_runs.append(cap_once(None))
                cap_runs_c.append(cap_once(calib))
    finally:
        gc.unfreeze()
    med = statistics.median(r[0] for r in runs)
    stages = {k: statistics.median(r[2][k] for r in runs) for k in runs[0][2]}
    med_c = statistics.median(r[0] for r in runs_c)
    out: dict[str, Any] = {
        "stream_s": dur,
        "frames": len(rec) // 4,
        "segments": runs[0][1],
        "csv_s": med,
        "csv_x_realtime": dur / med,
        "csv_stage_s": stages,
        "csv_calibrated_s": med_c,
        "csv_calibrated_x_realtime": dur / med_c,
        "csv_calibrated_stage_s": {
            k: statistics.median(r[2][k] for r in runs_c) for k in runs_c[0][2]
        },
        "repeat": repeat,
        "csv_runs_s": [r[0] for r in runs],
        "csv_calibrated_runs_s": [r[0] for r in runs_c],
    }
    if cap_runs:
        path = work / "long.capture"
        out.update(
            capture_s=statistics.median(r[0] for r in cap_runs),
            capture_decode_s=statistics.median(r[1] for r in cap_runs),
            capture_bytes=path.stat().st_size,
            capture_reads=len(rec),  # one record a read (see _capture_once)
            capture_calibrated_s=statistics.median(r[0] for r in cap_runs_c),
            capture_calibrated_decode_s=statistics.median(r[1] for r in cap_runs_c),
            capture_runs_s=[r[0] for r in cap_runs],
            capture_calibrated_runs_s=[r[0] for r in cap_runs_c],
        )
        out["capture_x_realtime"] = dur / out["capture_s"]
        out["capture_calibrated_x_realtime"] = dur / out["capture_calibrated_s"]
    shutil.rmtree(work, ignore_errors=True)
    return out


def _instrument(pipe: Any) -> dict[str, float]:
    """Wrap the pipeline's stages to accumulate the time spent in each (s). The IK of a
    pipeline runs through ``streamprim.stages.ik.process_many`` (all of a process's trackers
    at once), so that is what ``ik_s`` times; call :func:`_uninstrument` afterwards."""
    import streamprim.stages.ik as ik_module

    acc: dict[str, float] = {
        "frames_s": 0.0,
        "ik_s": 0.0,
        "filter_s": 0.0,
        "seg2_s": 0.0,
        "classify_s": 0.0,
    }

    def wrap(obj: Any, name: str, key: str) -> None:
        fn = getattr(obj, name)

        def timed(*a: Any, **k: Any) -> Any:
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                acc[key] += time.perf_counter() - t

        setattr(obj, name, timed)

    _ORIGINAL["process_many"] = ik_module.process_many
    wrap(pipe.frames, "push", "frames_s")
    wrap(ik_module, "process_many", "ik_s")
    wrap(pipe.filter, "process", "filter_s")
    wrap(pipe.seg, "push", "seg2_s")
    wrap(pipe.classifier, "classify", "classify_s")
    return acc


_ORIGINAL: dict[str, Any] = {}


def _uninstrument() -> None:
    import streamprim.stages.ik as ik_module

    if "process_many" in _ORIGINAL:
        ik_module.process_many = _ORIGINAL.pop("process_many")


def _capture_once(rec: Any, model: Any, work: Path) -> Any:
    """A function that replays ``rec`` written as a raw capture, timed: ``once(calibration)``
    -> (total s, read + decode s); None without the driver's capture writer."""
    try:
        from streamprim.service.sources import CaptureSource, write_capture_of
    except ImportError:
        return None
    from streamprim.service.clock import Pacer
    from streamprim.service.listeners import CollectListener
    from streamprim.service.pipeline import TrackerPipeline, run_tracker

    path = work / "long.capture"
    # one record a read, as the live transport reads a device that sends 120 records a
    # second (these ASCII 2,1 records take 2.3 ms of line time at 115,200 baud, and come
    # 8.3 ms apart). Several records in one read are back-dated at line rate, 2.3 ms
    # apart: the stations of a frame then span 7 ms instead of their 25 ms, the station
    # alignment misplaces the arm (median fit residual 0.21 instead of 0.14 cm) and the IK
    # costs 45 % more than on the CSV.
    write_capture_of(rec, path, chunk_records=1)

    def once(calibration: Any = None) -> tuple[float, float]:
        t0 = time.perf_counter()
        src = CaptureSource(path, Pacer(None))
        t_dec = time.perf_counter() - t0
        pipe = TrackerPipeline("bench", model, stations=src.stations, calibration=calibration)
        asyncio.run(run_tracker(src, pipe, [CollectListener()]))
        return time.perf_counter() - t0, t_dec

    return once


# ------------------------------------------------------------- 2. end-to-end latency


def end_to_end_latency(
    url: str | None = None,
    seconds: float = 120.0,
    speed: float = 8.0,
    core: int | None = None,
) -> dict[str, Any]:
    """Latency from the closing record's arrival to a subscriber's receipt, loopback.

    One tracker replays a corpus stream frame by frame (each frame's four records handed
    over together, as a read returns them) at ``speed`` times real time, publishing to a
    real Mosquitto; a subscriber in another process stamps each segment's receipt. The
    "arrival" of a segment is when the chunk holding its closing record was handed to the
    pipeline (``StationChunk.arrived``). Percentiles in ms. With ``core``, the service runs
    on that core and the broker and the subscriber on the others (``taskset`` in a
    deployment), so that none of them waits for a time slice behind another.
    """
    if core is not None and url is None:
        others = (set(os.sched_getaffinity(0)) - {core}) or None
        old_aff = os.sched_getaffinity(0)
        with mosquitto(others) as u:
            os.sched_setaffinity(0, {core})
            try:
                return _latency_run(u, seconds, speed, others)
            finally:
                os.sched_setaffinity(0, old_aff)
    if url is None:
        with mosquitto() as u:
            return _latency_run(u, seconds, speed, None)
    return _latency_run(url, seconds, speed, None)


def _latency_run(
    url: str, seconds: float, speed: float, sub_cpus: set[int] | None
) -> dict[str, Any]:
    from streamprim.publish.broker import BrokerSettings
    from streamprim.publish.publisher import PublisherSettings
    from streamprim.service.clock import Pacer
    from streamprim.service.listeners import PublisherListener
    from streamprim.service.pipeline import TrackerPipeline, run_tracker
    from streamprim.service.sources import RecordingSource, StationChunk

    items = _corpus(2, 6)
    model = _model()
    rec = _long_recording(seconds, _one_subject(items))
    sub = _SubscriberProcess(url, "lat", sub_cpus)
    arrived: dict[int, float] = {}

    class PerFrame(RecordingSource):
        async def chunks(self):  # type: ignore[no-untyped-def,override]
            r = self.recording
            self.pacer.reset()
            self.pacer.start(float(r.t[0]))
            for a in range(0, len(r), 4):
                await self.pacer.wait_until(float(r.t[a + 3]))
                yield StationChunk(
                    r.t[a : a + 4],
                    r.station[a : a + 4],
                    r.xyz[a : a + 4],
                    arrived=time.perf_counter(),
                )

    pipe = TrackerPipeline("lat", model)
    step_arrival: list[float] = [0.0]
    closed_at: dict[int, float] = {}
    orig_push = pipe.push

    def push(chunk: StationChunk) -> Any:
        step_arrival[0] = chunk.arrived
        return orig_push(chunk)

    def on_closed(seg: Any, msg: Any) -> None:
        arrived[msg.seq] = step_arrival[0]
        closed_at[msg.seq] = time.perf_counter()

    pipe.push = push  # type: ignore[method-assign]
    pipe.on_closed = on_closed
    broker = BrokerSettings.from_url(url)
    listener = PublisherListener(
        broker, PublisherSettings(), pipe.counters, require_connection=True
    )
    load0 = os.getloadavg()[0]
    # as `streamprim run` has it: serve() freezes what exists before the trackers start,
    # or a full collection scans numpy's, numba's and the model's objects (~90 ms here)
    gc.collect()
    gc.freeze()
    try:
        asyncio.run(run_tracker(PerFrame(rec, Pacer(speed)), pipe, [listener]))
        sub.wait_for(len(arrived))
    finally:
        gc.unfreeze()
        sub.close()
    # segments closed by the chunk that completed the IK calibration carry the one-time
    # calibration (hundreds of ms): reported apart, as start-up
    first = min(arrived.values(), default=0.0)
    startup = [s for s, t in arrived.items() if t == first]
    steady = [s for s in arrived if s not in startup and ("lat", s) in sub.received]
    lat = [(sub.received[("lat", s)] - arrived[s]) * 1e3 for s in steady]
    proc = [(closed_at[s] - arrived[s]) * 1e3 for s in steady]
    deliv = [(sub.received[("lat", s)] - closed_at[s]) * 1e3 for s in steady]
    return {
        "segments": len(arrived),
        "received": len(sub.received),
        "speed": speed,
        "latency_ms": percentiles(lat, (50, 90, 99)),
        "pipeline_ms": percentiles(proc, (50, 99)),
        "delivery_ms": percentiles(deliv, (50, 99)),
        "startup_segments": len(startup),
        "startup_ms": [
            (sub.received.get(("lat", s), float("nan")) - arrived[s]) * 1e3 for s in startup
        ],
        "loadavg_1min": [load0, os.getloadavg()[0]],
    }


# ---------------------------------------------------------------- 3. detection delay


def detection_delay(subjects: int = 2, stimuli: int = 10) -> dict[str, Any]:
    """From the true end of each movement (corpus ground truth) to the segment's closing.

    For each true (start, end) the detected segment whose end is nearest (within 0.6 s)
    is matched. ``filter`` part: detected end - true end (the causal Butterworth delays
    the rest onset); ``detector`` part: time of the closing sample - detected end (SEG-2
    closes on the first slow sample after the segment). Processing and delivery add the
    end-to-end latency on top. Medians and p90 in ms.
    """
    from streamprim.service.pipeline import TrackerPipeline
    from streamprim.service.sources import StationChunk

    items = _corpus(subjects, stimuli, seed=5)
    model = _model()
    filt_ms: list[float] = []
    det_ms: list[float] = []
    total_ms: list[float] = []
    matched = missed = 0
    for it in items:
        rec = it.recording
        pipe = TrackerPipeline("dd", model, stations=rec.stations)
        closed: list[tuple[float, float, str]] = []
        times: list[np.ndarray] = []

        def keep(seg: Any, msg: Any, closed: list[tuple[float, float, str]] = closed) -> None:
            closed.append((seg.t_end, float(seg.closed_at), seg.reason))

        pipe.on_closed = keep
        step = pipe.push(StationChunk(rec.t, rec.station, rec.xyz))
        if step.angles is not None:
            times.append(step.angles.t)
        fin = pipe.finish()
        if fin.angles is not None:
            times.append(fin.angles.t)
        t = np.concatenate(times) if times else np.zeros(0)
        for _start, end in it.boundaries:
            cands = [c for c in closed if abs(c[0] - end) < 0.6 and c[2] != "flush"]
            if not cands or t.size == 0:
                missed += 1
                continue
            t_end, closed_at, _ = min(cands, key=lambda c: abs(c[0] - end))
            t_close = float(t[min(int(closed_at), t.size - 1)])
            matched += 1
            filt_ms.append((t_end - end) * 1e3)
            det_ms.append((t_close - t_end) * 1e3)
            total_ms.append((t_close - end) * 1e3)

    def stats(v: list[float]) -> dict[str, float]:
        return {
            "median": statistics.median(v) if v else float("nan"),
            "p90": percentiles(v, (90,))["p90"],
        }

    return {
        "movements": matched + missed,
        "matched": matched,
        "filter_ms": stats(filt_ms),
        "detector_ms": stats(det_ms),
        "total_ms": stats(total_ms),
    }


# ------------------------------------------------------------------- 4. capacity


def _shifted(items: list[Any], seconds: float, i: int, n: int) -> Any:
    """Tracker ``i`` of ``n``'s stream: the corpus recordings from a different one on, and
    a different part of it, so that the trackers' segments do not all end at the same
    moment (the same stream a fraction of a frame apart would close every tracker's
    segment in the same 33 ms: a burst no lab of independent subjects makes)."""
    from streamprim.recordings import Recording

    k = i % len(items)
    rot = items[k:] + items[:k]
    shift = 4 * int(30.0 * 10.0 * (i // len(items)) / max(1, (n + len(items) - 1) // len(items)))
    r = _long_recording(seconds + 10.5, rot)
    end = shift + 4 * int(30.0 * seconds)
    return Recording(
        t=r.t[shift:end], station=r.station[shift:end], xyz=r.xyz[shift:end], metadata=r.metadata
    )


class _Ticker:
    """One wake-up of the event loop for all trackers' frames due since the last one.

    A daemon reading many serial ports wakes once for every batch of ports that have data
    (one ``epoll``); a source that sleeps on its own timer per frame instead costs a timer
    and a wake-up per frame per tracker (on this VM ~0.2 ms of CPU each: that alone would
    cap one core at a few dozen trackers). The capacity figure uses this shared tick, as
    the ports would: one loop timer, set for the earliest frame due, releases every frame
    due by then, never one before its time, and the wake-ups are at least ``tick_s``
    apart (frames due in between wait for the next: at most ``tick_s`` late, counted in the
    latency, where a loop woken by the ports themselves would take each at once)."""

    def __init__(self, tick_s: float) -> None:
        self.tick_s = tick_s
        self._heap: list[tuple[float, int, asyncio.Future[None]]] = []
        self._n = 0
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at = math.inf  # perf_counter time the timer is set for
        self._last_wake = -math.inf
        self.wakes = 0

    async def until(self, due: float) -> None:
        """Return at the first wake-up at or after ``due`` (``time.perf_counter``)."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        self._n += 1
        heapq.heappush(self._heap, (due, self._n, fut))
        self._arm(loop)
        await fut

    def _arm(self, loop: asyncio.AbstractEventLoop) -> None:
        if not self._heap:
            return
        at = max(self._heap[0][0], self._last_wake + self.tick_s)
        if at >= self._timer_at:
            return
        if self._timer is not None:
            self._timer.cancel()
        self._timer_at = at
        # the loop's clock is time.monotonic; perf_counter is CLOCK_MONOTONIC too on Linux,
        # but only the difference is relied on
        self._timer = loop.call_at(loop.time() + (at - time.perf_counter()), self._wake, loop)

    def _wake(self, loop: asyncio.AbstractEventLoop) -> None:
        self._timer, self._timer_at = None, math.inf
        now = time.perf_counter()
        if self._heap and self._heap[0][0] <= now:
            self.wakes += 1
            self._last_wake = now
            while self._heap and self._heap[0][0] <= now:
                fut = heapq.heappop(self._heap)[2]
                if not fut.done():
                    fut.set_result(None)
        self._arm(loop)


SHUTDOWN_MARGIN_S = 1.0
"""The capacity figures leave out the frames due in the last second before the first
tracker's stream ends (see :func:`capacity`)."""


def capacity(
    trackers: int,
    url: str | None = None,
    seconds: float = 20.0,
    core: int | None = 0,
    warmup_s: float = 10.0,
    tick_s: float | None = 0.002,
) -> dict[str, Any]:
    """``trackers`` concurrent 30 Hz streams in this process (pinned to one core), each with
    its own pipeline and MQTT connection, paced in real time, frame by frame; a subscriber
    process receives every segment. Latency percentiles (ms) from the closing frame's
    due time to receipt, the fraction of frames late by more than one frame period, and
    memory per tracker (max RSS growth / trackers, MiB). Every tracker starts from a saved
    calibration (see below); the first ``warmup_s`` of the streams (connecting, the first
    segments) and their last :data:`SHUTDOWN_MARGIN_S` (every tracker ending at once) are
    left out of the figures. The trackers' chunks run through one
    :class:`~streamprim.service.batching.StepBatcher`, as ``streamprim run`` runs them."""
    # the broker and the subscriber run on the other cores: on a 2-core machine the
    # scheduler otherwise puts them on the pipeline's core now and then, and the pipeline
    # waits a time slice (measured: p99 30-40 ms at 30 trackers at 40 % of the core)
    others = (set(os.sched_getaffinity(0)) - {core}) or None if core is not None else None
    if url is None:
        with mosquitto(others) as u:
            return capacity(trackers, u, seconds, core, warmup_s, tick_s)
    from streamprim.publish.broker import BrokerSettings
    from streamprim.publish.publisher import PublisherSettings
    from streamprim.service.batching import StepBatcher
    from streamprim.service.clock import Pacer
    from streamprim.service.daemon import TrackerJob, serve
    from streamprim.service.listeners import PublisherListener
    from streamprim.service.pipeline import Listener, TrackerPipeline
    from streamprim.service.sources import RecordingSource, StationChunk

    old_aff = os.sched_getaffinity(0) if core is not None else None
    if core is not None:
        os.sched_setaffinity(0, {core})
    try:
        items = _corpus(2, 6)
        model = _model()
        rec = _long_recording(seconds, items)
        # every tracker is one of the corpus subjects and starts from that subject's saved
        # calibration, as a lab running many devices does (`--calibration`):
        # self-calibration costs 0.3-0.8 s of CPU once per tracker, which for 200 trackers
        # would stall the core for minutes before the steady state
        from streamprim.stages.ik import recording_ik

        subjects = sorted({it.subject for it in items})
        by_subject = {sj: [it for it in items if it.subject == sj] for sj in subjects}
        calibs = {sj: recording_ik(_long_recording(20.0, by_subject[sj]))[1] for sj in subjects}
        per_subject = (trackers + len(subjects) - 1) // len(subjects)
        sub = _SubscriberProcess(url, "+", others)
        rss0 = _rss_kib()
        arrived: dict[tuple[str, int], float] = {}
        closed_at: dict[tuple[str, int], float] = {}
        # each frame's due time and lateness, in flat float arrays: a tuple per frame (6,000
        # a second at 200 trackers) would be the process's main source of garbage-collector
        # work, and the collections it set off would stall the trackers being measured
        late_due = array.array("d")
        late_by = array.array("d")
        starts: list[float] = []
        ends: list[float] = []  # when each tracker's last frame is due
        peak_rss = [0]
        calibrated: dict[str, float] = {}
        steady: list[float] = []  # [wall time the steady state starts, CPU time then]

        class Paced(RecordingSource):
            def __init__(self, r: Any, phase: float, probe_rss: bool = False) -> None:
                super().__init__(r, Pacer(1.0))
                self.phase = phase
                self.probe_rss = probe_rss

            async def chunks(self):  # type: ignore[no-untyped-def,override]
                r = self.recording
                await asyncio.sleep(self.phase)  # spread the trackers over a frame period
                t0, w0 = float(r.t[0]), time.perf_counter()
                starts.append(w0)
                ends.append(w0 + float(r.t[-1]) - t0)
                for a in range(0, len(r), 4):
                    due = w0 + float(r.t[a + 3]) - t0
                    now = time.perf_counter()
                    if due > now:
                        if ticker is None:
                            await asyncio.sleep(due - now)
                        else:
                            await ticker.until(due)
                    late_due.append(due)
                    late_by.append(time.perf_counter() - due)
                    if a == 4 * 450 and self.probe_rss:
                        # 15 s in, every tracker streaming: the memory, read once (~0.1 ms
                        # a read in this process; every tracker reading it in the same
                        # frame period stalled the core ~25 ms, into the figures)
                        peak_rss[0] = max(peak_rss[0], _rss_kib())
                    yield StationChunk(
                        r.t[a : a + 4], r.station[a : a + 4], r.xyz[a : a + 4], arrived=due
                    )

        broker = BrokerSettings.from_url(url)

        class Probe(Listener):
            """Notes each chunk's due time before it is processed, and when the tracker's
            IK has calibrated (the steady state starts once all have)."""

            def __init__(self, tid: str, pipe: Any, cur: list[float]) -> None:
                self.tid, self.pipe, self.cur = tid, pipe, cur

            def on_samples(self, chunk: StationChunk) -> None:
                self.cur[0] = chunk.arrived
                if self.tid not in calibrated and self.pipe.ik.calibrated:
                    calibrated[self.tid] = time.perf_counter()
                    if len(calibrated) == trackers:  # all streaming: the steady state begins
                        steady.extend([time.perf_counter() + 2.0, time.process_time()])

        jobs = []
        for i in range(trackers):
            tid = f"cap{i}"
            subject = subjects[i % len(subjects)]
            pipe = TrackerPipeline(tid, model, calibration=calibs[subject])
            cur = [0.0]

            def on_closed(seg: Any, msg: Any, cur: list[float] = cur, tid: str = tid) -> None:
                arrived[(tid, msg.seq)] = cur[0]
                closed_at[(tid, msg.seq)] = time.perf_counter()

            pipe.on_closed = on_closed
            lst = PublisherListener(
                broker,
                PublisherSettings(status_interval_s=30.0),
                pipe.counters,
                require_connection=True,
                connect_within_s=30.0,
            )
            jobs.append(
                TrackerJob(
                    Paced(
                        _shifted(by_subject[subject], seconds, i // len(subjects), per_subject),
                        phase=(i / trackers) / 30.0,
                        probe_rss=i == trackers - 1,
                    ),
                    pipe,
                    [Probe(tid, pipe, cur), lst],
                )
            )
        batcher = StepBatcher()
        ticker = _Ticker(tick_s) if tick_s else None
        # the collector's pauses (start, seconds, generation), to tell them in the tail
        pauses = array.array("d")
        gc_start = [0.0]

        def on_gc(phase: str, info: dict[str, int]) -> None:
            if phase == "start":
                gc_start[0] = time.perf_counter()
            else:
                pauses.extend((gc_start[0], time.perf_counter() - gc_start[0], info["generation"]))

        async def run_all() -> None:
            await serve(jobs, asyncio.Event(), batcher)

        t_start = time.perf_counter()
        cpu0 = time.process_time()
        gc.callbacks.append(on_gc)
        try:
            asyncio.run(run_all())
        finally:
            gc.callbacks.remove(on_gc)
        cpu = time.process_time() - cpu0
        wall = time.perf_counter() - t_start
        t_end, cpu_end = time.perf_counter(), time.process_time()
        rss1 = peak_rss[0]
        sub.wait_for(len(arrived), 30)
        sub.close()
    finally:
        if old_aff is not None:
            os.sched_setaffinity(0, old_aff)
    # the steady state: every tracker calibrated (the IK's one-time calibration stalls the
    # core for ~1 s a tracker), plus 2 s to catch up; never earlier than warmup_s
    cut = max(min(starts, default=t_start) + warmup_s, steady[0] if steady else t_end)
    # ... until SHUTDOWN_MARGIN_S before the first stream ends: then every tracker ends
    # within one frame period, and each one's flush, last segment, `offline` status and
    # disconnect stall the others' last frames (measured at 200 trackers: 80-180 ms for
    # the segments closed in that last half second; p99 over the rest 9.9 ms). A daemon
    # stops all its trackers only on SIGTERM; the figures are the steady state's, and the
    # shutdown's worst latency is reported beside them
    until = min(ends, default=t_end) - SHUTDOWN_MARGIN_S

    def steady_due(t: float) -> bool:
        return cut < t <= until

    # CPU per tracker in the steady state (measured from 2 s before `steady[0]`)
    steady_frac = (
        (cpu_end - steady[1]) / trackers / max(1e-9, t_end - steady[0] + 2.0)
        if steady
        else float("nan")
    )
    lat = [
        (sub.received[k] - t) * 1e3
        for k, t in arrived.items()
        if k in sub.received and steady_due(t)
    ]
    shutdown = [
        (sub.received[k] - t) * 1e3 for k, t in arrived.items() if k in sub.received and t > until
    ]
    warm = [x for due, x in zip(late_due, late_by, strict=True) if steady_due(due)]
    steady_pauses = [
        (pauses[i + 1] * 1e3, int(pauses[i + 2]))
        for i in range(0, len(pauses), 3)
        if cut < pauses[i] <= until
    ]
    # the slowest segments of the steady state: latency and its pipeline part (ms), and
    # when (seconds into the steady state)
    worst = sorted(
        (
            ((sub.received[k] - t) * 1e3, (closed_at[k] - t) * 1e3, t - cut)
            for k, t in arrived.items()
            if k in sub.received and steady_due(t)
        ),
        reverse=True,
    )[:10]
    late = sum(1 for x in warm if x > 1 / 30) / max(1, len(warm))
    startup = [
        (sub.received[k] - t) * 1e3 for k, t in arrived.items() if k in sub.received and t <= cut
    ]
    return {
        "trackers": trackers,
        "stream_s": float(rec.t[-1] - rec.t[0]),
        "wall_s": wall,
        "segments": len(arrived),
        "received": len(lat),
        "latency_ms": percentiles(lat, (50, 99)),
        # the closing frame's due time -> its segment classified, and -> received
        "pipeline_ms": percentiles(
            [(closed_at[k] - t) * 1e3 for k, t in arrived.items() if steady_due(t)], (50, 99)
        ),
        "delivery_ms": percentiles(
            [
                (sub.received[k] - closed_at[k]) * 1e3
                for k, t in arrived.items()
                if steady_due(t) and k in sub.received
            ],
            (50, 99),
        ),
        "startup_latency_ms_max": max(startup, default=float("nan")),
        "frames_late_fraction": late,
        "loadavg_1min": os.getloadavg()[0],
        # CPU time this process spent per tracker per second of stream (start-up included):
        # what one tracker costs, whatever else the machine runs
        "core_fraction_per_tracker_total": cpu / trackers / float(rec.t[-1] - rec.t[0]),
        "core_fraction_per_tracker": steady_frac,
        "trackers_per_core_from_cpu": 1.0 / steady_frac if steady_frac > 0 else float("nan"),
        "steady_s": max(0.0, until - cut),
        "steady_window": [cut, until],  # on time.perf_counter
        "shutdown_latency_ms_max": max(shutdown, default=float("nan")),
        "shutdown_segments": len(shutdown),
        "mem_per_tracker_mib": max(0, rss1 - rss0) / 1024 / trackers,
        # the trackers' chunks run together (one IK call per batch): how many per batch
        "chunks_per_batch": batcher.chunks / max(1, batcher.batches),
        "largest_batch": batcher.largest,
        "tick_s": tick_s,
        "wakes_per_s": (ticker.wakes / wall) if ticker is not None else None,
        # the garbage collector's pauses in the steady state, per generation
        "gc_steady": {
            str(g): {
                "n": sum(1 for _, gg in steady_pauses if gg == g),
                "max_ms": max((ms for ms, gg in steady_pauses if gg == g), default=0.0),
                "total_ms": sum(ms for ms, gg in steady_pauses if gg == g),
            }
            for g in (0, 1, 2)
        },
        "worst_ms_at_s": [[round(ms, 2), round(pm, 2), round(at, 2)] for ms, pm, at in worst],
    }


# ------------------------------------------------------------------ suite entry points


def bench_service_replay(quick: bool, out: Path) -> dict[str, Any]:
    from benchmarks._data import begin, pick

    begin(quick)
    r = replay_throughput(seconds=pick(30.0, 120.0, 600.0), repeat=pick(1, 1, 9))
    r["summary"] = (
        f"replay of a {r['stream_s']:.0f} s 30 Hz 4-station stream: "
        f"{r['csv_x_realtime']:.0f}x real time from CSV"
        + (f", {r['capture_x_realtime']:.0f}x from a raw capture" if "capture_s" in r else "")
        + " (calibrating on its first 10 s); with a saved calibration "
        + f"{r['csv_calibrated_x_realtime']:.0f}x from CSV"
        + (
            f", {r['capture_calibrated_x_realtime']:.0f}x from a raw capture"
            if "capture_calibrated_s" in r
            else ""
        )
        + (
            f" (medians of {r['repeat']} interleaved runs; with a saved calibration the CSV "
            f"runs ranged {r['stream_s'] / max(r['csv_calibrated_runs_s']):.0f}-"
            f"{r['stream_s'] / min(r['csv_calibrated_runs_s']):.0f}x)"
            if "csv_calibrated_runs_s" in r
            else ""
        )
        + "; per stage, saved calibration (s): "
        + ", ".join(f"{k} {v:.3f}" for k, v in r["csv_calibrated_stage_s"].items())
    )
    r["table"] = [
        {
            "source": "csv",
            "calibration": "from the stream",
            "s": r["csv_s"],
            "x_realtime": r["csv_x_realtime"],
        },
        {
            "source": "csv",
            "calibration": "saved",
            "s": r["csv_calibrated_s"],
            "x_realtime": r["csv_calibrated_x_realtime"],
        },
    ]
    if "capture_s" in r:
        r["table"].append(
            {
                "source": "capture",
                "calibration": "from the stream",
                "s": r["capture_s"],
                "x_realtime": r["capture_x_realtime"],
            }
        )
    if "capture_calibrated_s" in r:
        r["table"].append(
            {
                "source": "capture",
                "calibration": "saved",
                "s": r["capture_calibrated_s"],
                "x_realtime": r["capture_calibrated_x_realtime"],
            }
        )
    return r


def bench_service_latency(quick: bool, out: Path) -> dict[str, Any]:
    from benchmarks._data import begin, pick

    begin(quick)
    seconds, speed = pick(20.0, 60.0, 200.0), pick(8.0, 4.0, 2.0)
    # as a lab host runs it (the daemon on a core of its own, the broker on another), and
    # with every process left to the scheduler; on one core, nothing to pin
    runs = {"unpinned": end_to_end_latency(seconds=seconds, speed=speed)}
    if len(os.sched_getaffinity(0)) > 1:
        runs["pinned"] = end_to_end_latency(seconds=seconds, speed=speed, core=0)
    r = dict(runs.get("pinned", runs["unpinned"]))
    r["runs"] = runs
    lat = r["latency_ms"]
    where = (
        "service on core 0, broker and subscriber on the others"
        if "pinned" in runs
        else "no pinning"
    )
    r["summary"] = (
        f"closing record -> subscriber on loopback Mosquitto ({where}): p50 {lat['p50']:.2f} "
        f"ms, p99 {lat['p99']:.2f} ms over {lat['n']} segments (pipeline p50 "
        f"{r['pipeline_ms']['p50']:.2f} ms, delivery p50 "
        f"{r['delivery_ms']['p50']:.2f} ms)"
    )
    if "pinned" in runs:
        u = runs["unpinned"]["latency_ms"]
        r["summary"] += f"; unpinned p50 {u['p50']:.2f} ms, p99 {u['p99']:.2f} ms"
    r["table"] = [
        {
            "cores": name,
            "p50_ms": run["latency_ms"]["p50"],
            "p90_ms": run["latency_ms"]["p90"],
            "p99_ms": run["latency_ms"]["p99"],
            "pipeline_p99_ms": run["pipeline_ms"]["p99"],
            "delivery_p99_ms": run["delivery_ms"]["p99"],
            "n": run["latency_ms"]["n"],
        }
        for name, run in runs.items()
    ]
    return r


def bench_service_detection(quick: bool, out: Path) -> dict[str, Any]:
    from benchmarks._data import begin, pick

    begin(quick)
    r = detection_delay(subjects=pick(1, 2, 3), stimuli=pick(3, 10, 20))
    r["summary"] = (
        f"true movement end -> segment closed: median {r['total_ms']['median']:.0f} ms "
        f"(filter {r['filter_ms']['median']:.0f} ms + detector {r['detector_ms']['median']:.0f}"
        f" ms) over {r['matched']} of {r['movements']} movements"
    )
    r["table"] = [
        {"part": k.removesuffix("_ms"), **r[k]} for k in ("filter_ms", "detector_ms", "total_ms")
    ]
    return r


def _in_fresh_process(fn: Any, *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` in a new interpreter (``spawn``), its result returned.

    Each capacity size runs in its own process: the memory per tracker is the growth of
    the process's resident set, and in a process that ran a larger size before, the
    allocator reuses what that one freed and the growth reads near zero (seen: 0.0003 MiB
    a tracker, against ~0.4 in a fresh process). Nor does one run's heap and collector
    state carry into the next's latency."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(fn, *args, **kwargs).result()


def bench_service_capacity(quick: bool, out: Path) -> dict[str, Any]:
    from benchmarks._data import begin, pick

    begin(quick)
    # quick: one size, so that the suite's --quick run stays under two minutes; full: up to
    # the size where the core no longer keeps up (more than 5 % of the frames late)
    sizes = pick((2,), (8,), (5, 10, 20, 30, 50, 100, 150, 200, 300))
    # full: the aim's size (200) three times, since one run's p99 on a shared VM is noisy;
    # then 300, to show how much room is left
    aim, repeats = pick(2, 8, 200), pick(1, 1, 3)
    rows = []
    for n in [m for size in sizes for m in [size] * (repeats if size == aim else 1)]:
        r = _in_fresh_process(
            capacity, n, seconds=pick(16.0, 30.0, 45.0), warmup_s=pick(6.0, 8.0, 12.0)
        )
        rows.append(
            {
                "trackers": n,
                "p50_ms": r["latency_ms"]["p50"],
                "p99_ms": r["latency_ms"]["p99"],
                "pipeline_p99_ms": r["pipeline_ms"]["p99"],
                "delivery_p99_ms": r["delivery_ms"]["p99"],
                "late_frames": r["frames_late_fraction"],
                "core_per_tracker": r["core_fraction_per_tracker"],
                "chunks_per_batch": r["chunks_per_batch"],
                "mib_per_tracker": r["mem_per_tracker_mib"],
                "segments": r["segments"],
                "loadavg": r["loadavg_1min"],
            }
        )
        if r["frames_late_fraction"] > 0.05:
            break
    # a size passes when every run of it did
    ok = [
        n
        for n in {row["trackers"] for row in rows}
        if all(row["p99_ms"] <= 10.0 for row in rows if row["trackers"] == n)
    ]
    at_aim = [row["p99_ms"] for row in rows if row["trackers"] == aim]
    # sustained: the core keeps up (at most 1 % of the frames more than a frame period late)
    kept = [row for row in rows if row["late_frames"] <= 0.01] or rows[:1]
    top = max(kept, key=lambda row: row["trackers"])
    per_core = 1.0 / top["core_per_tracker"]
    return {
        "summary": (
            f"one process on one core: {max(ok) if ok else 0} concurrent 30 Hz trackers passed "
            f"p99 <= 10 ms (largest size tried that passed); {top['trackers']} sustained "
            f"(at most 1 % of frames late) with p50 {top['p50_ms']:.1f} ms, p99 "
            f"{top['p99_ms']:.1f} ms; their CPU per tracker says {per_core:.0f} trackers fill "
            f"one core"
            + (
                f"; {len(at_aim)} runs of {aim}: p99 "
                + ", ".join(f"{x:.1f}" for x in at_aim)
                + " ms"
                if len(at_aim) > 1
                else ""
            )
        ),
        "trackers_per_core_from_cpu": per_core,
        "sustained_trackers": top["trackers"],
        "table": rows,
    }


BENCHMARKS = {
    "service_replay": bench_service_replay,
    "service_latency": bench_service_latency,
    "service_detection": bench_service_detection,
    "service_capacity": bench_service_capacity,
}
