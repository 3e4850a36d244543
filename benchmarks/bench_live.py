"""The live daemon's cost per tracker over real serial ports (pseudo-terminals).

``service_capacity`` (bench_service.py) hands each tracker's frames to the pipeline whole,
as arrays: it measures the pipeline and the publisher, not the serial path. Here the real
``streamprim run --config`` reads ``n`` emulated FASTRAKs, each on its own pseudo-terminal,
through the same transport, decoder and live source as with a device: every record is
written by an emulated device at the device's 120 Hz measurement cycle (one receiver per
tick), framed, and read by the event loop. The emulators run in one process (one loop over
all the ports, :data:`_FARM`) on the other cores, with the broker and a subscriber; the
daemon runs alone on core 0. A device that only streams takes a short path there
(pre-rendered records written on its tick, the device model kept for commands), so that
one process drives 100 ports on about a quarter of a core. Figures: the daemon's CPU per
tracker in the steady state (after every tracker has streamed for a while), what it
implies per core, the frames it counted against those the devices sent, and the segments
the subscriber received; and (:func:`live_latency`) the latency from the emulator's write
of the last byte of the record that closed a segment to a subscriber's receipt, through
the same path, with a few trackers and (full mode) with 50 to 100.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks.bench_service import _on_cpus, _SubscriberProcess, mosquitto

_FARM = r"""
import heapq, os, selectors, signal, sys, tty
from pathlib import Path
from fastrak.clock import SystemClock
from fastrak.emulator import EmulatorConfig, FastrakDevice
from streamprim.cli.emulate import corpus_motion
n, links, stimuli = int(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
wlog = [] if len(sys.argv) > 4 else None  # (port, time after the write, bytes) of each write
clock = SystemClock()
motions = {s: corpus_motion(s, 4, 0, range(1, stimuli + 1)) for s in (1, 2)}
devs, fds = [], []
sel = selectors.DefaultSelector()
for i in range(n):
    m, s = os.openpty()
    tty.setraw(s)
    os.set_blocking(m, False)
    (links / f"e{i}").symlink_to(os.ttyname(s))
    # each device powered up a different 1.37 s earlier: the same subject's devices are
    # at different points of the motion (and of the 1/120 s tick), as separate arms are
    devs.append(FastrakDevice(motions[1 + i % 2], EmulatorConfig(reset_time_s=0.5),
                              start=clock.now() - 1.37 * i))
    fds.append((m, s))
    sel.register(m, selectors.EVENT_READ, i)
# A device streaming with nothing else going on (continuous mode, its line idle, no
# command for a quarter of a second) takes a short path: each cycle's record is written
# whole when its last byte is due on the line, as the device model would write it, and
# its bytes come from a cache shared by the devices of one subject. A record depends only
# on the station, the format and the point of the looped motion, which the short path
# takes at whole ticks (cycle number modulo the motion's length in ticks: at each loop
# the motion jumps by less than a tick, as the device model's own loop does by its
# fraction). The device model takes over again at the first byte the host writes.
fast = [None] * n  # per device on the short path: (stations, format ids, byte time)
quiet_since = [clock.now()] * n
cache = {}
formats = {}  # RecordFormat -> a small int, for the cache's keys
loop_ticks = {s: max(1, round(m.duration * 120.0)) for s, m in motions.items()}
def record(i, k, st):
    stations, fid, _ = fast[i]
    subject = 1 + i % 2
    kk = k % loop_ticks[subject]
    key = (subject, kk, st, fid[st])
    rec = cache.get(key)
    if rec is None:
        d = devs[i]
        rec = cache[key] = d._record(st, d.start + kk * d.period)
    return rec
def fast_due(i):
    d = devs[i]
    stations, _, bt = fast[i]
    k = d._next_cycle
    rec = record(i, k, stations[d._pointer % len(stations)])
    return d.start + k * d.period + len(rec) * bt
def go_fast(i, now):
    d = devs[i]
    if not (d.continuous and not d.suspended and not d._tx and d.active and d.connected(now)
            and not d._mute(now) and not d._random and not d._scheduled
            and not d._pending_record_faults and now - quiet_since[i] > 0.25):
        return None
    act = d.active
    fid = {s: formats.setdefault(d.record_format(s), len(formats)) for s in act}
    return act, fid, d.byte_time
stop = []
signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
now = clock.now()
sched = [devs[i].next_event(now) for i in range(n)]
heap = [(t, i) for i, t in enumerate(sched)]
heapq.heapify(heap)
print("ready", flush=True)
while not stop:
    now = clock.now()
    while heap and heap[0][0] <= now:
        t, i = heapq.heappop(heap)
        if t != sched[i]:
            continue  # superseded
        d = devs[i]
        if fast[i] is not None:
            stations = fast[i][0]
            k = d._next_cycle
            out = record(i, k, stations[d._pointer % len(stations)])
            d._next_cycle += 1
            d._pointer = (d._pointer + 1) % len(stations)
            d.records_sent += 1
            d._tx_free = t
        else:
            out = d.advance(now)
        if out:
            try:
                w = os.write(fds[i][0], out)
                if wlog is not None:
                    wlog.append((i, clock.now(), out[:w]))
            except BlockingIOError:
                pass  # nobody reads yet: lost, as on a real line
        if fast[i] is None:
            fast[i] = go_fast(i, now)
        sched[i] = fast_due(i) if fast[i] is not None else d.next_event(now)
        heapq.heappush(heap, (sched[i], i))
    wait = max(0.0, min(heap[0][0] - clock.now(), 0.05)) if heap else 0.05
    for key, _ in sel.select(wait):
        i = key.data
        try:
            data = os.read(fds[i][0], 4096)
        except (BlockingIOError, OSError):
            continue
        if data:
            t = clock.now()
            fast[i] = None
            quiet_since[i] = t
            devs[i].receive(data, t)
            sched[i] = devs[i].next_event(t)
            heapq.heappush(heap, (sched[i], i))
if wlog is not None:
    Path(sys.argv[4]).write_text("".join(f"{i} {t!r} {b.hex()}\n" for i, t, b in wlog))
print("sent", " ".join(str(d.records_sent) for d in devs), flush=True)
"""


def _calibrations(work: Path, stimuli: int) -> dict[int, Path]:
    """Each emulated subject's calibration file (as a lab saves one per person): without
    it every tracker calibrates itself from its first seconds, 0.3-0.8 s of CPU each."""
    import numpy as np

    from streamprim.cli.emulate import corpus_motion
    from streamprim.recordings import Recording
    from streamprim.stages.ik import recording_ik

    out = {}
    for subject in (1, 2):
        m = corpus_motion(subject, 4, 0, range(1, stimuli + 1))
        t = np.asarray(m.t, np.float64)
        t = t if t.ndim == 2 else np.repeat(t[:, None], 4, axis=1)
        k = t.shape[0]
        rec = Recording(
            t=t.reshape(-1),
            station=np.tile(np.arange(1, 5, dtype=np.int8), k),
            xyz=np.asarray(m.positions, np.float64).reshape(-1, 3),
        )
        path = work / f"subject{subject}.json"
        recording_ik(rec)[1].save(path)
        out[subject] = path
    return out


def _start_farm(
    n: int, work: Path, stimuli: int, cpus: set[int] | None, wlog: Path | None = None
) -> subprocess.Popen[str]:
    """The emulator process (:data:`_FARM`) with ``n`` ports ``work/e<i>``, once they are up;
    with ``wlog``, it writes every write's time and bytes there when it stops."""
    farm = subprocess.Popen(
        [sys.executable, "-c", _FARM, str(n), str(work), str(stimuli)]
        + ([] if wlog is None else [str(wlog)]),
        stdout=subprocess.PIPE,
        text=True,
        preexec_fn=_on_cpus(cpus),
    )
    assert farm.stdout is not None
    if farm.stdout.readline().strip() != "ready":
        raise RuntimeError("the emulators did not start")
    return farm


def _cpu_s(pid: int) -> tuple[float, float]:
    """User and system CPU seconds of process ``pid`` so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    tck = os.sysconf("SC_CLK_TCK")
    return int(fields[11]) / tck, int(fields[12]) / tck


def live_capacity(n: int, seconds: float = 40.0, warmup_s: float = 15.0) -> dict[str, Any]:
    """``n`` emulated FASTRAKs on pseudo-terminals read by one ``streamprim run`` pinned to
    core 0 for ``seconds``; its CPU is measured from ``warmup_s`` on."""
    cpus = set(os.sched_getaffinity(0))
    others = (cpus - {0}) or None
    work = Path(tempfile.mkdtemp(prefix="bench-live-"))
    stimuli = 6
    calib = _calibrations(work, stimuli)
    with mosquitto(others) as url:
        farm = _start_farm(n, work, stimuli, others)
        cfg = work / "live.toml"
        lines = [f'[broker]\nurl = "{url}"\n[publish]\nstatus_interval_s = 30.0\n']
        for i in range(n):
            lines.append(
                f'[[tracker]]\nid = "live{i}"\nport = "{work / f"e{i}"}"\n'
                f'calibration = "{calib[1 + i % 2]}"\n'
            )
        cfg.write_text("".join(lines))
        sub = _SubscriberProcess(url, "+", others)
        log = work / "run.log"
        with log.open("w") as fh:
            daemon = subprocess.Popen(
                [sys.executable, "-m", "streamprim", "run", "--config", str(cfg)],
                stdout=fh,
                stderr=subprocess.STDOUT,
                preexec_fn=_on_cpus({0}),
            )
        try:
            time.sleep(warmup_s)
            c0, w0 = _cpu_s(daemon.pid), time.perf_counter()
            seg0 = len(sub.received)
            time.sleep(seconds - warmup_s)
            c1, w1 = _cpu_s(daemon.pid), time.perf_counter()
            seg1 = len(sub.received)
            load = os.getloadavg()[0]
        finally:
            daemon.terminate()
            daemon.wait(60)
            farm.terminate()
            sent_line = farm.communicate(timeout=30)[0].split()
            sub.close()
    text = log.read_text()
    shutil.rmtree(work, ignore_errors=True)
    frames = [int(x) for x in re.findall(r"done: (\d+) frames", text)]
    sent = [int(x) for x in sent_line[1:]] if sent_line[:1] == ["sent"] else []
    user, system = (c1[0] - c0[0]) / (w1 - w0), (c1[1] - c0[1]) / (w1 - w0)
    frac = user + system
    watchdogs = len(re.findall(r"fastrak \S+: watchdog", text))
    return {
        "trackers": n,
        "steady_s": w1 - w0,
        "core_fraction": frac,
        "core_fraction_per_tracker": frac / n,
        "system_share": system / frac if frac > 0 else None,  # in the kernel
        "trackers_per_core_from_cpu": n / frac if frac > 0 else None,
        "segments_per_s": (seg1 - seg0) / (w1 - w0),
        "frames_counted": sum(frames),
        "frames_sent": sum(sent) // 4,
        "trackers_done": len(frames),
        # the emulators keep up (on the other core, with the broker and the subscriber)
        # when the daemon counts the frames they sent and no watchdog fired (with the
        # short path, one emulator process drives 100 ports on a quarter of a core; where
        # it does not keep up, the row measures the emulators, not the daemon)
        "watchdogs": watchdogs,
        "emulators_kept_up": watchdogs == 0 and sum(frames) >= 0.99 * (sum(sent) // 4),
        "errors": [ln for ln in text.splitlines() if " ERROR " in ln][:5],
        "loadavg_1min": load,
    }


_Key = tuple[int, int, float, float, float]  # port, station, x, y, z (cm)


def _record_ends(log: Path) -> dict[_Key, list[float]]:
    """From the emulators' write log: each ASCII ``2,1`` record (its port, station and cm
    values, as the decoder reads them) -> the times of the writes that carried its last
    byte."""
    ends: dict[_Key, list[float]] = {}
    pending: dict[int, bytes] = {}
    for line in log.read_text().splitlines():
        i_s, t_s, hexed = line.split()
        i = int(i_s)
        buf = pending.get(i, b"") + bytes.fromhex(hexed)
        *done, pending[i] = buf.split(b"\r\n")
        for rec in done:
            if len(rec) == 24 and rec[:1] == b"0":
                v = (float(rec[3:10]), float(rec[10:17]), float(rec[17:24]))
                ends.setdefault((i, rec[1] - 0x30, *v), []).append(float(t_s))
    return ends


def live_latency(trackers: int = 4, seconds: float = 60.0, skip_s: float = 5.0) -> dict[str, Any]:
    """``trackers`` emulated FASTRAKs on pseudo-terminals, read by the daemon's own path
    (``serve`` with a :class:`~streamprim.service.sources.LiveSource` each, as ``streamprim
    run`` does) on core 0; the emulators, the broker and a subscriber on the others.
    Latency from the emulator's write of the last byte of the record that closed a segment
    (the last record of the chunk whose step closed it) to the subscriber's receipt, ms;
    the segments of the first ``skip_s`` are left out (connecting, the first frames), and
    so are those finished at the stop (counted)."""
    import asyncio

    from benchmarks._timing import percentiles
    from streamprim.kinematics.calibration import Calibration
    from streamprim.publish.broker import BrokerSettings
    from streamprim.publish.publisher import PublisherSettings
    from streamprim.service.daemon import TrackerJob, serve
    from streamprim.service.listeners import PublisherListener
    from streamprim.service.pipeline import Listener, TrackerPipeline, load_model
    from streamprim.service.sources import LiveSource, StationChunk

    cpus = set(os.sched_getaffinity(0))
    others = (cpus - {0}) or None
    work = Path(tempfile.mkdtemp(prefix="bench-live-lat-"))
    stimuli = 6
    calib = {s: Calibration.load(p) for s, p in _calibrations(work, stimuli).items()}
    model = load_model("default")
    wlog = work / "writes.txt"
    closing: dict[tuple[str, int], tuple[_Key, float]] = {}
    arrived: dict[tuple[str, int], float] = {}  # when the source handed the chunk over

    class Probe(Listener):
        """Keeps the chunk being processed (its last record closes what the step closes)."""

        def __init__(self) -> None:
            self.chunk: StationChunk | None = None

        def on_samples(self, chunk: StationChunk) -> None:
            self.chunk = chunk

    with mosquitto(others) as url:
        farm = _start_farm(trackers, work, stimuli, others, wlog)
        sub = _SubscriberProcess(url, "+", others)
        jobs = []
        for i in range(trackers):
            tid = f"lat{i}"
            pipe = TrackerPipeline(tid, model, calibration=calib[1 + i % 2])
            probe = Probe()

            def on_closed(seg: Any, msg: Any, i: int = i, tid: str = tid, probe: Probe = probe):
                c = probe.chunk
                assert c is not None
                x, y, z = (float(v) for v in c.xyz[-1])
                closing[(tid, msg.seq)] = ((i, int(c.station[-1]), x, y, z), time.perf_counter())
                arrived[(tid, msg.seq)] = c.arrived

            pipe.on_closed = on_closed
            pub = PublisherListener(
                BrokerSettings.from_url(url),
                PublisherSettings(),
                pipe.counters,
                require_connection=True,
            )
            src = LiveSource(str(work / f"e{i}"), tracker=tid)
            jobs.append(TrackerJob(src, pipe, [probe, pub]))

        stopped: list[float] = []

        def stop_now(stop: asyncio.Event) -> None:
            stopped.append(time.perf_counter())
            stop.set()

        async def main() -> None:
            stop = asyncio.Event()
            asyncio.get_running_loop().call_later(seconds, stop_now, stop)
            await serve(jobs, stop)

        old = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {0})
        t0 = time.perf_counter()
        try:
            asyncio.run(main())
        finally:
            os.sched_setaffinity(0, old)
        sub.wait_for(len(closing), 20)
        farm.terminate()
        farm.communicate(timeout=30)
        sub.close()
    ends = _record_ends(wlog)
    lat, proc, read, at_stop, unmatched = [], [], [], [], 0
    for k, (key, closed) in closing.items():
        got = sub.received.get(k)
        written = [t for t in ends.get(key, []) if t <= closed]
        if got is None or not written:
            unmatched += 1
            continue
        if closed - t0 < skip_s:
            continue
        if stopped and closed >= stopped[0]:
            # the segment in progress, finished at the stop: its closing record is the
            # last one read, maybe long before (the capacity figures leave these out too)
            at_stop.append((got - written[-1]) * 1e3)
            continue
        lat.append((got - written[-1]) * 1e3)
        proc.append((closed - written[-1]) * 1e3)
        read.append((arrived[k] - written[-1]) * 1e3)
    shutil.rmtree(work, ignore_errors=True)
    return {
        "trackers": trackers,
        "segments": len(closing),
        "measured": len(lat),
        "unmatched": unmatched,
        "latency_ms": percentiles(lat, (50, 90, 99)),
        "to_classified_ms": percentiles(proc, (50, 99)),
        "to_read_ms": percentiles(read, (50, 99)),
        "slowest_ms": sorted(lat)[-5:],
        "slowest_read_ms": sorted(read)[-5:],
        "finished_at_stop": len(at_stop),
        "loadavg_1min": os.getloadavg()[0],
    }


def bench_service_live(quick: bool, out: Path) -> dict[str, Any]:
    from benchmarks._data import begin, pick

    begin(quick)
    rows = [
        live_capacity(n, seconds=pick(10.0, 30.0, 45.0), warmup_s=pick(6.0, 12.0, 20.0))
        for n in pick((2,), (4,), (10, 20, 40, 100))
    ]
    kept = [r for r in rows if r["emulators_kept_up"]] or rows
    top = kept[-1]
    per_core = top["trackers_per_core_from_cpu"]
    lat = live_latency(pick(2, 2, 4), seconds=pick(12.0, 30.0, 90.0), skip_s=pick(3.0, 5.0, 5.0))
    q = lat["latency_ms"]
    # full: the latency on this path with many trackers too, up to where the core no
    # longer keeps up
    many = [live_latency(n, seconds=60.0, skip_s=15.0) for n in pick((), (), (50, 75, 100))]
    passed = [r["trackers"] for r in many if r["measured"] and r["latency_ms"]["p99"] <= 10.0]
    return {
        "summary": (
            "the live daemon (`streamprim run`) reading emulated FASTRAKs on pseudo-terminals, "
            "one core: "
            + ", ".join(
                f"{r['trackers']} trackers {100 * r['core_fraction_per_tracker']:.2f} % of the "
                f"core each" + ("" if r["emulators_kept_up"] else " (the emulators fell behind)")
                for r in rows
            )
            + (
                f"; at {top['trackers']} their CPU says {per_core:.0f} fill one core"
                if per_core
                else ""
            )
            + (
                f". Latency with {lat['trackers']} trackers, from the emulator's write of the "
                f"last byte of a segment's closing record to the subscriber: p50 "
                f"{q['p50']:.1f} ms, p90 {q['p90']:.1f} ms, p99 {q['p99']:.1f} ms "
                f"({lat['measured']} segments)"
                if lat["measured"]
                else ""
            )
            + (
                "; with more trackers, p99 "
                + ", ".join(
                    f"{r['latency_ms']['p99']:.1f} ms at {r['trackers']}"
                    for r in many
                    if r["measured"]
                )
                + f" (largest that passed p99 <= 10 ms: {max(passed) if passed else 'none'})"
                if many
                else ""
            )
        ),
        "table": [
            {
                "trackers": r["trackers"],
                "core_per_tracker": r["core_fraction_per_tracker"],
                "in_kernel": r["system_share"],
                "frames_counted": r["frames_counted"],
                "frames_sent": r["frames_sent"],
                "segments_per_s": r["segments_per_s"],
                "watchdogs": r["watchdogs"],
                "loadavg": r["loadavg_1min"],
            }
            for r in rows
        ],
        "rows": rows,
        "latency": lat,
        "latency_many": many,
    }


BENCHMARKS = {"service_live": bench_service_live}


def _main() -> None:  # python -m benchmarks.bench_live N
    import json

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    print(json.dumps(live_capacity(n), indent=1))


if __name__ == "__main__":
    _main()
