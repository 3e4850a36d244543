"""The live daemon's cost per tracker over real serial ports (pseudo-terminals).

``service_capacity`` (bench_service.py) hands each tracker's frames to the pipeline whole,
as arrays: it measures the pipeline and the publisher, not the serial path. Here the real
``streamprim run --config`` reads ``n`` emulated FASTRAKs, each on its own pseudo-terminal,
through the same transport, decoder and live source as with a device: every record is
written by an emulated device at the device's 120 Hz measurement cycle (one receiver per
tick), framed, and read by the event loop. The emulators run in one process (one loop over
all the ports, :func:`farm`) on the other cores, with the broker and a subscriber; the
daemon runs alone on core 0. Figures: the daemon's CPU per tracker in the steady state
(after every tracker has streamed for a while), what it implies per core, the frames it
counted against those the devices sent, and the segments the subscriber received.
"""

from __future__ import annotations

import os
import re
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
clock = SystemClock()
motions = {s: corpus_motion(s, 4, 0, range(1, stimuli + 1)) for s in (1, 2)}
devs, fds = [], []
sel = selectors.DefaultSelector()
for i in range(n):
    m, s = os.openpty()
    tty.setraw(s)
    os.set_blocking(m, False)
    (links / f"e{i}").symlink_to(os.ttyname(s))
    devs.append(FastrakDevice(motions[1 + i % 2], EmulatorConfig(reset_time_s=0.5),
                              start=clock.now()))
    fds.append((m, s))
    sel.register(m, selectors.EVENT_READ, i)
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
        out = devs[i].advance(now)
        if out:
            try:
                os.write(fds[i][0], out)
            except BlockingIOError:
                pass  # nobody reads yet: lost, as on a real line
        sched[i] = devs[i].next_event(now)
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
            devs[i].receive(data, t)
            sched[i] = devs[i].next_event(t)
            heapq.heappush(heap, (sched[i], i))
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
        farm = subprocess.Popen(
            [sys.executable, "-c", _FARM, str(n), str(work), str(stimuli)],
            stdout=subprocess.PIPE,
            text=True,
            preexec_fn=_on_cpus(others),
        )
        assert farm.stdout is not None
        if farm.stdout.readline().strip() != "ready":
            raise RuntimeError("the emulators did not start")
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
        # when the daemon counts the frames they sent and no watchdog fired: beyond ~50
        # devices one emulator process does not, and the row measures the emulators
        "watchdogs": watchdogs,
        "emulators_kept_up": watchdogs == 0 and sum(frames) >= 0.99 * (sum(sent) // 4),
        "errors": [ln for ln in text.splitlines() if " ERROR " in ln][:5],
        "loadavg_1min": load,
    }


def bench_service_live(quick: bool, out: Path) -> dict[str, Any]:
    from benchmarks._data import begin, pick

    begin(quick)
    rows = [
        live_capacity(n, seconds=pick(10.0, 30.0, 45.0), warmup_s=pick(6.0, 12.0, 20.0))
        for n in pick((2,), (4,), (10, 20, 40))
    ]
    kept = [r for r in rows if r["emulators_kept_up"]] or rows
    top = kept[-1]
    per_core = top["trackers_per_core_from_cpu"]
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
    }


BENCHMARKS = {"service_live": bench_service_live}


def _main() -> None:  # python -m benchmarks.bench_live N
    import json

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    print(json.dumps(live_capacity(n), indent=1))


if __name__ == "__main__":
    _main()
