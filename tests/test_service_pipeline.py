"""The service pipeline: the same segments as batch classify, whatever the chunking; replay
through a real broker; pacing on an injected clock; shutdown finishes and flushes."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import threading
from pathlib import Path

import jsonschema
import pytest
from conftest import Mosquitto
from service_support import SCHEMA, comparable, corpus_paths, model_path, positions_only

from streamprim.messages import SegmentMessage
from streamprim.primitives.classify import classify_recording
from streamprim.primitives.model import PrimitiveModel
from streamprim.publish.broker import BrokerSettings
from streamprim.recordings import read_recording
from streamprim.service.clock import ManualClock, Pacer
from streamprim.service.config import resolve
from streamprim.service.listeners import CollectListener, PublisherListener
from streamprim.service.pipeline import TrackerPipeline, run_tracker
from streamprim.service.replay import replay
from streamprim.service.sources import RecordingSource, StationChunk


def _strip_rate(d: dict[str, object]) -> dict[str, object]:
    # fs_hz: batch measures the rate over the whole recording, the stream over the frames
    # seen so far; they agree to ~1e-12 Hz, not bit for bit
    out = dict(d)
    out.pop("fs_hz", None)
    return out


@pytest.mark.parametrize("chunk", [1, 13, 10**9])
def test_pipeline_equals_batch_classify_for_any_chunking(chunk: int) -> None:
    model = PrimitiveModel.load(model_path())
    rec = read_recording(corpus_paths()[0])
    batch = classify_recording(rec, model, tracker="arm1")
    assert len(batch) >= 2
    assert rec.orientation is not None  # the corpus carries the receivers' attitudes
    p = TrackerPipeline("arm1", model, stations=rec.stations, orientation_kind=rec.orientation_kind)
    got: list[SegmentMessage] = []
    for a in range(0, len(rec), chunk):
        b = a + chunk
        ori = rec.orientation[a:b]
        got += p.push(StationChunk(rec.t[a:b], rec.station[a:b], rec.xyz[a:b], ori)).segments
    got += p.finish().segments
    assert [_strip_rate(comparable(m)) for m in got] == [_strip_rate(comparable(m)) for m in batch]
    assert [m.fs_hz for m in got] == pytest.approx([m.fs_hz for m in batch], rel=1e-9)
    assert [m.seq for m in got] == list(range(len(batch)))
    assert all(m.detected_at is not None for m in got)
    assert p.counters.frames == len(rec) // rec.stations


def test_speed_n_paces_on_the_injected_clock_and_max_never_sleeps() -> None:
    model = PrimitiveModel.load(model_path())
    rec = read_recording(corpus_paths()[0])
    duration = float(rec.t[-1] - rec.t[0])

    async def go(speed: float | None) -> tuple[ManualClock, int]:
        clock = ManualClock()
        src = RecordingSource(rec, Pacer(speed, clock))
        col = CollectListener()
        await run_tracker(src, TrackerPipeline("arm1", model), [col])
        return clock, len(col.segments)

    clock, n10 = asyncio.run(go(10.0))
    assert sum(clock.sleeps) == pytest.approx(duration / 10, rel=1e-6)
    assert max(clock.sleeps) < 0.02  # handed over in ~10 ms steps, not in one lump
    clock, nmax = asyncio.run(go(None))
    assert clock.sleeps == []
    assert n10 == nmax >= 2


def _replay_cli(
    url: str, *extra: str, model: Path | None = None
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "streamprim",
            "replay",
            *extra,
            "--model",
            str(model or model_path()),
            "--broker",
            url,
            "--tracker",
            "rp",
            "--speed",
            "max",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.mark.broker
def test_replay_twice_through_mosquitto_gives_identical_messages(mosquitto: Mosquitto) -> None:
    broker = BrokerSettings.from_url(mosquitto.url)
    paths = [str(p) for p in corpus_paths()]

    async def one_run() -> tuple[list[dict[str, object]], list[dict[str, object]]]:
        from streamprim.publish.subscriber import SegmentEvent, Subscriber

        sub = Subscriber(broker, tracker="rp", kinds=("segment",))
        got: list[dict[str, object]] = []
        arrived = asyncio.Event()

        async def consume() -> None:
            async for ev in sub.events():
                if isinstance(ev, SegmentEvent):
                    got.append(ev.message.to_dict())
                    arrived.set()

        task = asyncio.create_task(consume())
        await asyncio.wait_for(sub.subscribed.wait(), 10)
        res = await asyncio.to_thread(_replay_cli, mosquitto.url, *paths, "--json")
        assert res.returncode == 0, res.stderr
        printed = [json.loads(ln) for ln in res.stdout.splitlines()]
        # the replay has exited, so the broker acknowledged every segment it printed
        while len(got) < len(printed):
            arrived.clear()
            await asyncio.wait_for(arrived.wait(), 10)
        task.cancel()
        return got, printed

    first, printed = asyncio.run(one_run())
    second, _ = asyncio.run(one_run())
    assert len(first) >= 3
    for d in first + second:
        jsonschema.validate(d, SCHEMA)
        assert d["published_at"] is not None
    assert [comparable(d) for d in first] == [comparable(d) for d in second]
    assert [comparable(d) for d in first] == [comparable(d) for d in printed]
    assert [d["seq"] for d in first] == list(range(len(first)))  # seq continues across files


def test_replay_bad_input_is_a_clear_error_and_publishes_nothing(tmp_path: Path) -> None:
    good = corpus_paths()[0]
    lines = good.read_text().splitlines()
    header = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    lines[header + 40] = lines[header + 40].replace(",", ",x", 1)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "streamprim",
            "replay",
            str(good),
            str(bad),
            "--model",
            str(model_path()),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 1
    assert f"{bad}, line {header + 41}" in res.stderr
    assert res.stdout == ""  # read and checked before anything is sent
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "streamprim",
            "replay",
            str(bad),
            "--skip-bad",
            "--model",
            str(model_path()),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    assert [json.loads(ln)["seq"] for ln in res.stdout.splitlines()][:1] == [0]
    assert f"{bad}: skipped" in res.stderr

    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a model")
    res = subprocess.run(
        [sys.executable, "-m", "streamprim", "replay", str(good), "--model", str(junk)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 1
    assert str(junk) in res.stderr
    assert "Traceback" not in res.stderr


@pytest.mark.broker
def test_stop_finishes_the_segment_in_progress_and_goes_offline(mosquitto: Mosquitto) -> None:
    """The daemon's shutdown: stop reading, flush the open segment, deliver, offline."""
    model = PrimitiveModel.load(model_path())
    rec = read_recording(corpus_paths()[1])
    cfg = resolve({"--broker": mosquitto.url}, {})

    async def main() -> tuple[list[SegmentMessage], dict[str, object]]:
        from streamprim.publish.subscriber import SegmentEvent, StatusEvent, Subscriber

        stop = asyncio.Event()
        pipeline = TrackerPipeline("arm1", model)

        class StopAfterFirst(CollectListener):
            def on_segment(self, msg: SegmentMessage) -> None:
                super().on_segment(msg)
                stop.set()  # like SIGTERM arriving right after the first segment

        col = StopAfterFirst()
        publ = PublisherListener(cfg.broker, cfg.publish, pipeline.counters)
        sub = Subscriber(cfg.broker, tracker="arm1", kinds=("segment", "status"))
        received: list[SegmentMessage] = []
        status: dict[str, object] = {}
        done = asyncio.Event()

        async def consume() -> None:
            async for ev in sub.events():
                if isinstance(ev, SegmentEvent):
                    received.append(ev.message)
                elif isinstance(ev, StatusEvent) and ev.state == "offline":
                    status.update(ev.status)
                    done.set()

        task = asyncio.create_task(consume())
        await sub.subscribed.wait()
        src = RecordingSource(rec, Pacer(1.0, ManualClock()))
        await run_tracker(src, pipeline, [publ, col], stop)
        await asyncio.wait_for(done.wait(), 10)
        task.cancel()
        return col.segments, status

    sent, status = asyncio.run(main())
    batch = classify_recording(rec, model, tracker="arm1")
    assert 1 <= len(sent) < len(batch)  # stopped early
    assert status["segments"] == len(sent)
    assert status["queue_depth"] == 0


def test_a_raw_capture_replays_as_its_decoded_recording(tmp_path: Path) -> None:
    """Bytes as the FASTRAK sends them (ASCII, 0.01 cm) through the driver's decoder give
    the segments that `streamprim decode` + `classify` give on the same capture."""
    from streamprim.service.sources import CaptureSource, write_capture_of

    model = PrimitiveModel.load(model_path())
    cap = tmp_path / "session.raw"
    write_capture_of(read_recording(corpus_paths()[0]), cap)
    csv = tmp_path / "session.csv"
    res = subprocess.run(
        [sys.executable, "-m", "streamprim", "decode", str(cap), "-o", str(csv)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    batch = classify_recording(read_recording(csv), model, tracker="arm1")

    async def go() -> list[SegmentMessage]:
        col = CollectListener()
        await run_tracker(CaptureSource(cap, Pacer(None)), TrackerPipeline("arm1", model), [col])
        return col.segments

    got = asyncio.run(go())
    assert len(got) >= 2
    assert [_strip_rate(comparable(m)) for m in got] == [_strip_rate(comparable(m)) for m in batch]


@pytest.mark.broker
def test_several_trackers_in_one_process_each_with_its_own_seq(mosquitto: Mosquitto) -> None:
    from streamprim.publish.subscriber import SegmentEvent, StatusEvent, Subscriber

    cfg = resolve(
        {"--broker": mosquitto.url, "--model": str(model_path()), "--tracker": "lab"},
        {},
        tracker_default="replay",
    )
    paths = list(corpus_paths())

    async def main() -> tuple[dict[str, list[int]], dict[str, str]]:
        sub = Subscriber(cfg.broker, tracker="+", kinds=("segment", "status"))
        seqs: dict[str, list[int]] = {}
        states: dict[str, str] = {}
        changed = asyncio.Event()

        async def consume() -> None:
            async for ev in sub.events():
                if isinstance(ev, SegmentEvent):
                    seqs.setdefault(ev.message.tracker, []).append(ev.message.seq)
                elif isinstance(ev, StatusEvent):
                    states[ev.topic.tracker] = ev.state
                changed.set()

        task = asyncio.create_task(consume())
        await asyncio.wait_for(sub.subscribed.wait(), 10)
        rc = await replay(cfg, paths, speed=None, publish=True, print_segments=False, parallel=True)
        assert rc == 0
        while set(states) != {"lab-1", "lab-2"} or set(states.values()) != {"offline"}:
            changed.clear()
            await asyncio.wait_for(changed.wait(), 10)
        task.cancel()
        return seqs, states

    seqs, _ = asyncio.run(main())
    model = PrimitiveModel.load(model_path())
    for tid, path in zip(("lab-1", "lab-2"), paths, strict=True):
        n = len(classify_recording(read_recording(path), model))
        assert seqs[tid] == list(range(n))


def test_trackers_of_one_process_run_together_and_each_gets_its_own_segments() -> None:
    """Several trackers fed frame by frame in one process: their chunks run through one
    batcher (the inverse kinematics of all of them in one call per loop turn), and every
    tracker publishes exactly the segments that classifying its recording alone gives."""
    from streamprim.service.batching import StepBatcher
    from streamprim.service.daemon import TrackerJob, serve

    model = PrimitiveModel.load(model_path())
    # positions only, as the serial source hands them: the fused live step's case
    recs = [positions_only(read_recording(p)) for p in corpus_paths()]
    recs.append(recs[0])  # the same motion twice: two trackers, two states

    class FrameByFrame:
        description = "frames"
        orientation_kind = None

        def __init__(self, rec: object, step: int) -> None:
            self.rec = rec
            self.stations = 4
            self.step = step

        async def chunks(self):  # type: ignore[no-untyped-def]
            r = self.rec
            for a in range(0, len(r), 4 * self.step):  # type: ignore[arg-type]
                b = a + 4 * self.step
                yield StationChunk(r.t[a:b], r.station[a:b], r.xyz[a:b])  # type: ignore[attr-defined]
                await asyncio.sleep(0)

    cols = [CollectListener() for _ in recs]
    jobs = [
        TrackerJob(FrameByFrame(r, step), TrackerPipeline(f"t{i}", model), [c])
        for i, (r, step, c) in enumerate(zip(recs, (1, 1, 3), cols, strict=True))
    ]
    batcher = StepBatcher()
    asyncio.run(serve(jobs, asyncio.Event(), batcher))
    assert batcher.largest == len(jobs)  # they did run together
    assert batcher.batches < batcher.chunks
    for i, (rec, col) in enumerate(zip(recs, cols, strict=True)):
        want = classify_recording(rec, model, tracker=f"t{i}")
        assert len(want) >= 2
        assert [_strip_rate(comparable(m)) for m in col.segments] == [
            _strip_rate(comparable(m)) for m in want
        ]


def test_kernel_warm_up_says_when_it_is_compiling(monkeypatch: pytest.MonkeyPatch) -> None:
    # a warm-up that outlasts COMPILE_NOTICE_S (a first run, compiling) is announced once,
    # while the event loop goes on; a quick one (the kernels already loaded) is not
    import streamprim.service.pipeline as pl

    notices: list[str] = []
    asyncio.run(pl.warm_up_async(lambda: notices.append("compiling")))  # loads the kernels
    notices.clear()
    asyncio.run(pl.warm_up_async(lambda: notices.append("compiling")))
    assert notices == []

    # a warm-up that only ends when the event loop lets it: it must run in its own thread,
    # and the notice must come while it is still running
    release = threading.Event()

    def slow_warm_up() -> None:
        if not release.wait(10):
            raise TimeoutError("the event loop never released the warm-up")

    monkeypatch.setattr(pl, "warm_up", slow_warm_up)
    monkeypatch.setattr(pl, "COMPILE_NOTICE_S", 0.0)

    async def slow() -> float:
        loop = asyncio.get_running_loop()

        def notice() -> None:
            notices.append("compiling")
            loop.call_soon(release.set)  # runs only if the loop is free meanwhile

        return await pl.warm_up_async(notice)

    asyncio.run(slow())
    assert notices == ["compiling"]
    assert release.is_set()


def test_a_bad_chunk_ends_its_own_tracker_and_the_batch_goes_on() -> None:
    """A tracker whose source hands over a malformed chunk (a station number out of range)
    in the middle of its stream ends with that error, named; the trackers batched with it
    publish every segment their recordings give, and serve() reports the error."""
    from streamprim.errors import RecordingError
    from streamprim.service.batching import StepBatcher
    from streamprim.service.daemon import TrackerJob, serve

    model = PrimitiveModel.load(model_path())
    recs = [positions_only(read_recording(p)) for p in corpus_paths()]
    recs = [recs[0], recs[-1], recs[0]]

    class FrameByFrame:
        description = "frames"
        orientation_kind = None
        stations = 4

        def __init__(self, rec: object, bad_at: int | None) -> None:
            self.rec, self.bad_at = rec, bad_at

        async def chunks(self):  # type: ignore[no-untyped-def]
            r = self.rec
            for f, a in enumerate(range(0, len(r), 4)):  # type: ignore[arg-type]
                st_ = r.station[a : a + 4].copy()  # type: ignore[attr-defined]
                if f == self.bad_at:
                    st_[2] = 9
                yield StationChunk(r.t[a : a + 4], st_, r.xyz[a : a + 4])  # type: ignore[attr-defined]
                await asyncio.sleep(0)

    cols = [CollectListener() for _ in recs]
    jobs = [
        TrackerJob(FrameByFrame(r, 150 if i == 1 else None), TrackerPipeline(f"t{i}", model), [c])
        for i, (r, c) in enumerate(zip(recs, cols, strict=True))
    ]
    batcher = StepBatcher()
    with pytest.raises(RecordingError, match="station"):
        asyncio.run(serve(jobs, asyncio.Event(), batcher))
    assert batcher.largest == len(jobs)
    for i in (0, 2):
        want = classify_recording(recs[i], model, tracker=f"t{i}")
        assert [_strip_rate(comparable(m)) for m in cols[i].segments] == [
            _strip_rate(comparable(m)) for m in want
        ]
    # frames 0..149 went through; the 150th ended the stream
    assert jobs[1].pipeline.counters.frames == 150 < jobs[0].pipeline.counters.frames


def test_the_fused_live_step_gives_what_the_stages_own_calls_give_bit_for_bit(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The live step's one compiled call (alignment, IK, filter, SEG-2 for a whole batch)
    against the same batch through each stage's own call (``_push_each``): the same angles,
    segments, counters and state in every bank, frame after frame, also where a row of the
    batch is not the plain case (a station out of order, a position that is not finite),
    which hands the batch back to those calls."""
    import numpy as np

    from streamprim.service.batching import StepBatcher
    from streamprim.service.pipeline import _push_each, push_many
    from streamprim.stages import live
    from streamprim.stages.ik import recording_ik

    model = PrimitiveModel.load(model_path())
    base = [read_recording(p) for p in corpus_paths()]
    base_calibs = [recording_ik(r)[1] for r in base]

    def looped(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # tracker k: a corpus recording three times over, from its own frame on
        r = base[k % len(base)]
        span = float(r.t[-1] - r.t[0]) + 1.0 / 30.0
        t = np.concatenate([r.t + i * span for i in range(3)])
        st = np.tile(r.station, 3)
        xyz = np.concatenate([r.xyz] * 3)
        a = 4 * 37 * k
        return t[a:], st[a:], xyz[a:]

    recs = [looped(k) for k in range(4)]
    calibs = [base_calibs[k % len(base)] for k in range(4)]

    def batch() -> tuple[list[TrackerPipeline], StepBatcher]:
        pipes = [TrackerPipeline(f"t{i}", model, calibration=c) for i, c in enumerate(calibs)]
        bat = StepBatcher()
        for p in pipes:
            p._wall = lambda: 0.0
            bat._bank(p)
        return pipes, bat

    (fused, fb), (each, eb) = batch(), batch()
    n = min(len(r[0]) for r in recs) // 4
    segments = 0
    fused_calls: list[int] = []
    step_rows = live.step_rows

    def counted(*args: object) -> object:
        res = step_rows(*args)
        fused_calls.append(res[0])
        return res

    monkeypatch.setattr(live, "step_rows", counted)
    for a in range(n):
        chunks = []
        for k, (rt, rst, rxyz) in enumerate(recs):
            st, xyz = rst[4 * a : 4 * a + 4].copy(), rxyz[4 * a : 4 * a + 4].copy()
            if k == 1 and a == 200:
                st = st[[1, 0, 2, 3]]  # a station out of order: that frame goes on its own
                xyz = xyz[[1, 0, 2, 3]]
            if k == 2 and a == 300:
                xyz[2, 1] = np.nan
            chunks.append(StationChunk(rt[4 * a : 4 * a + 4], st, xyz, arrived=0.0))
        got, want = push_many(fused, chunks), _push_each(each, chunks)
        for k, (g, w) in enumerate(zip(got, want, strict=True)):
            if isinstance(w, Exception):
                assert type(g) is type(w), (a, k)
                assert str(g) == str(w), (a, k)
                continue
            assert not isinstance(g, Exception), (a, k, g)
            assert (g.angles is None) == (w.angles is None), (a, k)
            if w.angles is not None and g.angles is not None:
                for field in ("t", "raw", "filtered"):
                    ga, wa = getattr(g.angles, field), getattr(w.angles, field)
                    assert ga.tobytes() == wa.tobytes(), (a, k, field)
            assert [m.to_dict() for m in g.segments] == [m.to_dict() for m in w.segments]
            segments += len(w.segments)
    assert segments > 10
    # the fused call ran the whole batch nearly every frame, and handed some back
    assert fused_calls.count(live.DONE) > 0.9 * n
    assert live.NOT_PLAIN in fused_calls
    assert live.NOT_FINITE in fused_calls
    for x, y in zip(fused, each, strict=True):
        assert x.counters == y.counters
    for name in ("state", "sfe", "prev_pos", "prev_st", "has_prev"):
        assert getattr(fb._ik, name).tobytes() == getattr(eb._ik, name).tobytes(), name
    for key, bank in fb._filters.items():
        assert bank.state.tobytes() == eb._filters[key].state.tobytes()
    for key, sbank in fb._segs.items():
        for name in ("si", "sf", "lx"):
            assert getattr(sbank, name).tobytes() == getattr(eb._segs[key], name).tobytes()


def test_the_fused_live_step_hands_a_singular_pose_to_the_ik_and_goes_on() -> None:
    """Two trackers, one passing straight out to the side (saa = 90, where the IK holds
    sfe): the fused step stops after the IK, the held sfe is set as the IK's own call sets
    it, and the filter and SEG-2 go on; every frame's angles equal those of the stages' own
    calls, bit for bit."""
    import numpy as np

    from streamprim.kinematics import Anthropometry, Calibration
    from streamprim.kinematics.model import forward
    from streamprim.service.batching import StepBatcher
    from streamprim.service.pipeline import _push_each, push_many

    model = PrimitiveModel.load(model_path())
    anth = Anthropometry.from_lengths(30.0, 26.0, 18.0)
    n = 120
    ang = np.zeros((2, n, 4))
    ang[:, :, 0] = np.linspace(10.0, 40.0, n)
    ang[0, :, 1] = np.concatenate(
        [np.linspace(60.0, 90.0, 50), np.full(20, 90.0), np.linspace(90.0, 70.0, 50)]
    )
    ang[1, :, 1] = np.linspace(20.0, 50.0, n)
    ang[:, :, 2] = np.linspace(-20.0, 20.0, n)
    ang[:, :, 3] = 45.0
    calib = Calibration((0.0, 0.0, 0.0), anth)
    sensors = [forward(a, anth).sensors for a in ang]

    def batch() -> list[TrackerPipeline]:
        pipes = [TrackerPipeline(f"s{i}", model, calibration=calib) for i in range(2)]
        bat = StepBatcher()
        for p in pipes:
            p._wall = lambda: 0.0
            bat._bank(p)
        return pipes

    fused, each = batch(), batch()
    st = np.arange(1, 5, dtype=np.int8)
    held = 0
    for i in range(n):
        chunks = [
            # all four stations at the frame's time: the alignment keeps the pose exact
            StationChunk(np.full(4, i / 30.0), st, s[i].copy(), arrived=0.0)
            for s in sensors
        ]
        got, want = push_many(fused, chunks), _push_each(each, chunks)
        for g, w in zip(got, want, strict=True):
            assert not isinstance(g, Exception)
            assert not isinstance(w, Exception)
            assert (g.angles is None) == (w.angles is None)
            if g.angles is not None and w.angles is not None:
                assert g.angles.raw.tobytes() == w.angles.raw.tobytes(), i
                assert g.angles.filtered.tobytes() == w.angles.filtered.tobytes(), i
                held += int(abs(g.angles.raw[0, 1]) == 90.0)
    assert held >= 10
    for x, y in zip(fused, each, strict=True):
        assert x.ik._solver is not None
        assert y.ik._solver is not None
        assert x.ik._solver.last_sfe_ == y.ik._solver.last_sfe_
        assert x.ik._solver.state_.tobytes() == y.ik._solver.state_.tobytes()


def test_the_fused_live_step_names_the_kernels_it_calls_with_their_digest() -> None:
    """numba's cache does not see a change in a kernel of another file: the live step's
    module carries the digest of the files it calls into, so that any change there changes
    it (and recompiles it). If this fails, update SOURCES_SHA256 in
    streamprim/stages/live.py to the digest printed."""
    import hashlib

    import streamprim
    from streamprim.stages import live

    root = Path(streamprim.__file__).resolve().parent.parent
    h = hashlib.sha256()
    for rel in live.SOURCES:
        h.update((root / rel).read_bytes())
    assert h.hexdigest() == live.SOURCES_SHA256, h.hexdigest()


def test_push_many_gives_each_tracker_what_its_own_push_gives_bit_for_bit() -> None:
    """The trackers of a batch, fed as live trackers are (one frame per chunk, a saved
    calibration) and as they are not (frames split across chunks, calibrating from the
    stream, a frame that is not finite): every step's angles, frames and segments are
    exactly those of the same tracker pushed alone."""
    import numpy as np

    from streamprim.service.batching import StepBatcher
    from streamprim.service.pipeline import push_many
    from streamprim.stages.ik import recording_ik

    model = PrimitiveModel.load(model_path())
    recs = [read_recording(p) for p in corpus_paths()]
    calib = recording_ik(recs[0])[1]
    kinds = ["live", "live", "split", "self-calibrating", "live-with-nan"]
    srcs = [recs[i % len(recs)] for i in range(len(kinds))]

    def make(k: str) -> TrackerPipeline:
        pipe = TrackerPipeline(
            f"t-{k}", model, calibration=None if k == "self-calibrating" else calib
        )
        pipe._wall = lambda: 0.0  # detected_at: the same in both runs
        return pipe

    alone = [make(k) for k in kinds]
    batched = [make(k) for k in kinds]
    bank = StepBatcher()
    for p in batched:
        bank._bank(p)  # as a batcher does on a tracker's first chunk

    def chunks(k: str, rec: object) -> list[StationChunk]:
        r = rec
        step = 2 if k == "split" else 4
        out = []
        for a in range(0, len(r), step):  # type: ignore[arg-type]
            xyz = r.xyz[a : a + step].copy()  # type: ignore[attr-defined]
            if k == "live-with-nan" and a == 4 * 120:
                xyz[1, 0] = np.nan
            out.append(StationChunk(r.t[a : a + step], r.station[a : a + step], xyz, arrived=0.0))  # type: ignore[attr-defined]
        return out

    feeds = [chunks(k, r) for k, r in zip(kinds, srcs, strict=True)]
    n = min(len(f) for f in feeds)
    segments = 0
    for s in range(n):
        got = push_many(batched, [f[s] for f in feeds])
        for j, pipe in enumerate(alone):
            try:
                want: object = pipe.push(feeds[j][s])
            except Exception as exc:
                want = exc
            g = got[j]
            if isinstance(want, Exception):
                assert type(g) is type(want), (kinds[j], s)
                assert str(g) == str(want)
                continue
            assert not isinstance(g, Exception), (kinds[j], s, g)
            for field in ("t", "raw", "filtered"):
                wa = None if want.angles is None else getattr(want.angles, field).tobytes()
                ga = None if g.angles is None else getattr(g.angles, field).tobytes()
                assert ga == wa, (kinds[j], s, field)
            wf, gf = want.frames, g.frames
            assert (wf is None or len(wf) == 0) == (gf is None or len(gf) == 0)
            if wf is not None and len(wf):
                for field in ("t", "positions", "station_t"):
                    assert getattr(gf, field).tobytes() == getattr(wf, field).tobytes()
            assert [m.to_dict() for m in g.segments] == [m.to_dict() for m in want.segments]
            segments += len(want.segments)
    assert segments > 5
    for k, a, b in zip(kinds, alone, batched, strict=True):
        assert a.counters == b.counters, k
