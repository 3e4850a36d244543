"""The emulator on a real pseudo-terminal, through the driver, in real time (a few seconds).

Counts are compared with the emulator's own counters (what it sent), never with the wall
clock, so a slow machine makes these tests slower, not flaky. What ends an asyncio read (a
whole cycle, or the hold timer) is read off the read's own timer (:func:`hold_timers`),
not off how long the read took.
"""

from __future__ import annotations

import asyncio
import os
import time
import tty
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import fastrak.transport as transport
import numpy as np
import pytest
from fastrak.emulator import EmulatorConfig, FastrakDevice, Motion, PtyEmulator, parse_faults
from fastrak.outputlist import Format, OutputList
from fastrak.records import Record
from fastrak.transport import AsyncFastrak, Fastrak, FastrakConfig

pytestmark = pytest.mark.pty


class PtyRig:
    def __init__(self, tmp: Path, stations: int, faults: str = "") -> None:
        self.dev = FastrakDevice(
            Motion.demo(stations),
            EmulatorConfig(
                stations=stations,
                faults=parse_faults(faults),
                seed=2,
                keep_log=True,
                reset_time_s=1.0,
            ),
            start=time.monotonic(),
        )
        self.link = tmp / "fastrak"
        self.emu = PtyEmulator(self.dev, link=self.link).start()

    def elapsed(self) -> float:
        return time.monotonic() - self.dev.start

    def config(self, **kw: object) -> FastrakConfig:
        kw.setdefault("stations", tuple(range(1, self.dev.config.stations + 1)))
        kw.setdefault("reset_wait_s", 1.5)
        kw.setdefault("watchdog_s", 0.4)
        kw.setdefault("reopen_backoff_s", (0.05, 0.4))
        return FastrakConfig(str(self.link), **kw)  # type: ignore[arg-type]

    def clean(self) -> list[bytes]:
        return [e.clean for e in self.dev.log]


@pytest.fixture
def pty_rig(tmp_path: Path) -> Iterator[list[PtyRig]]:
    made: list[PtyRig] = []
    yield made
    for r in made:
        r.emu.stop()
        assert not r.link.exists()


def make(rigs: list[PtyRig], tmp: Path, stations: int, faults: str = "") -> PtyRig:
    r = PtyRig(tmp, stations, faults)
    rigs.append(r)
    return r


def sent_from(rig: PtyRig, got: list[bytes], since: int) -> int:
    """Where in what the device sent (its log) the records ``got`` begin, at or after
    ``since`` less one cycle: the device may send a record between the moment it is asked
    how many it has sent and the reader's first read, and whichever comes first is a race."""
    log = rig.clean()
    for i in range(max(0, since - rig.dev.config.stations), len(log) - len(got) + 1):
        if log[i : i + len(got)] == got:
            return i
    pytest.fail(f"the {len(got)} records read are not a run of what the device sent")


def in_order(sub: list[bytes], full: list[bytes]) -> bool:
    it = iter(full)
    return all(any(x == y for y in it) for x in sub)


def read_until(trk: Fastrak, done: object, limit_s: float = 30.0) -> list[Record]:
    """Read until ``done(records)`` holds (fail after ``limit_s`` of wall time)."""
    out: list[Record] = []
    end = time.monotonic() + limit_s
    while not done(out):  # type: ignore[operator]
        if time.monotonic() > end:
            pytest.fail(f"condition not reached after {limit_s} s ({len(out)} records)")
        out.extend(trk.read(timeout=0.1))
    return out


def hold_timers(loop: asyncio.AbstractEventLoop) -> list[list[Any]]:
    """Record the timer of each asyncio port read on ``loop``: ``[delay_s, fired]`` per read,
    ``fired`` turning True when that timer (the hold, or the read's wait) ended the read."""
    timers: list[list[Any]] = []
    real = loop.call_later

    def call_later(delay: float, callback: Any, *args: Any, **kw: Any) -> asyncio.TimerHandle:
        if callback is not transport._resolve:
            return real(delay, callback, *args, **kw)
        entry = [delay, False]
        timers.append(entry)

        def fire(*a: Any) -> None:
            entry[1] = True
            callback(*a)

        return real(delay, fire, *args, **kw)

    loop.call_later = call_later  # type: ignore[method-assign]
    return timers


def test_streams_on_a_real_pty_at_the_per_station_rate(
    pty_rig: list[PtyRig], tmp_path: Path
) -> None:
    r = make(pty_rig, tmp_path, 4)
    assert os.path.realpath(r.link) == r.emu.path
    trk = Fastrak(r.config(format=Format.BINARY, output_list=OutputList((2, 4, 1))))
    trk.open()
    first = r.dev.records_sent
    recs = read_until(trk, lambda got: len(got) >= 240)
    trk.close()
    # every record the device produced since C arrived, in order, one station per tick
    first = sent_from(r, [x.raw for x in recs], first)
    counts = np.bincount([x.station for x in recs], minlength=5)[1:]
    assert counts.max() - counts.min() <= 1
    ticks = np.round(
        (np.array([e.t for e in r.dev.log[first : first + len(recs)]]) - r.dev.start) * 120
    )
    assert np.all(np.diff(ticks) == 1)  # no solution dropped: each station at 30 Hz
    assert r.dev.solutions_dropped == 0
    assert trk.decoder.stats.rejected_total == 0


def test_every_fault_is_seen_and_survived_and_the_port_comes_back(
    pty_rig: list[PtyRig], tmp_path: Path
) -> None:
    spec = (
        "garbage@0.3,truncate@0.45,runtogether@0.6,stray@0.75,lost@0.9,oob@1.05:0.3,"
        "silence@1.6:0.7,unplug@3:0.5"
    )
    r = make(pty_rig, tmp_path, 2, spec)
    first_pty = r.emu.path
    trk = Fastrak(r.config())
    trk.open()
    recs = read_until(trk, lambda got: r.elapsed() > 4.6 and len(got) > 0)
    trk.close()
    st, dec = trk.stats, trk.decoder.stats
    for kind in ("garbage", "truncate", "runtogether", "stray", "lost", "oob", "silence", "unplug"):
        assert r.dev.faults_injected[kind] == 1, kind
    assert dec.rejected["truncated"] + dec.rejected["malformed"] + dec.rejected["terminator"] >= 4
    assert dec.bytes_discarded > 0
    assert dec.flagged.get("x", 0) > 0
    assert any(x.out_of_motion_box for x in recs)
    assert st.watchdog_trips >= 1
    assert (st.port_losses, st.reopens) == (1, 1)
    assert in_order([x.raw for x in recs], r.clean())
    back = next(e.t for e in trk.events if e.kind == "reopened")
    assert len([x for x in recs if x.t is not None and x.t > back]) > 20
    # a new pty (the kernel may hand out the same number again), the link follows it
    assert r.emu.ports_created == 2
    assert first_pty is not None
    assert os.path.realpath(r.link) == r.emu.path


def test_asyncio_transport_on_a_real_pty_reconnects(pty_rig: list[PtyRig], tmp_path: Path) -> None:
    r = make(pty_rig, tmp_path, 2, "unplug@1.2:0.4")
    cfg = r.config()

    async def main() -> tuple[list[Record], AsyncFastrak]:
        trk = AsyncFastrak(cfg)
        got: list[Record] = []
        end = time.monotonic() + 30
        async with trk:
            while r.elapsed() < 2.6 and time.monotonic() < end:
                got.extend(await trk.read(timeout=0.1))
        return got, trk

    recs, trk = asyncio.run(main())
    assert (trk.stats.port_losses, trk.stats.reopens) == (1, 1)
    back = next(e.t for e in trk.events if e.kind == "reopened")
    assert len([x for x in recs if x.t is not None and x.t > back]) > 10
    assert in_order([x.raw for x in recs], r.clean())
    # close() stopped the stream: it wrote the stop command, which the emulator's own thread
    # reads off the pty a moment later
    assert r.emu.wait_until(lambda dev: not dev.continuous, timeout=5.0)


def test_asyncio_reads_come_a_whole_measurement_cycle_at_a_time(
    pty_rig: list[PtyRig], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the device sends one record per 1/120 s tick; a reader woken per record would wake
    # four times per frame with four receivers: a read is handed over when the last
    # station's record is in. With the hold (and the read's wait) far longer than the test,
    # only that can end a read: no timer fires, and every read ends at a cycle's end (or,
    # where the pty joined the next cycle's first records to it, just after)
    monkeypatch.setattr(transport, "CYCLE_HOLD", 3600.0)  # 120 s for four receivers
    r = make(pty_rig, tmp_path, 4)

    async def main() -> tuple[list[list[Record]], AsyncFastrak, int, list[list[Any]]]:
        trk = AsyncFastrak(r.config(watchdog_s=2.0, read_timeout_s=120.0))
        reads: list[list[Record]] = []
        async with trk:  # opened: the device streams
            first = r.dev.records_sent
            timers = hold_timers(asyncio.get_running_loop())
            while sum(map(len, reads)) < 240:
                got = await trk.read(timeout=120.0)
                assert got, "a read ended with nothing"
                assert not any(fired for _, fired in timers), "a read waited for its timer"
                reads.append(got)
        return reads, trk, first, timers

    reads, trk, first, timers = asyncio.run(main())
    recs = [x for read in reads for x in read]
    sent_from(r, [x.raw for x in recs], first)  # none lost: a run of what was sent
    assert [entry for entry in timers if entry[1]] == []  # no read ended by a timer
    for read in reads:
        stations = [x.station for x in read]
        assert 4 in stations, stations
        after = stations[max(i for i, st in enumerate(stations) if st == 4) + 1 :]
        assert after == [1, 2, 3][: len(after)], stations
    assert trk.decoder.stats.rejected_total == 0


def test_an_incomplete_cycle_is_handed_over_after_the_hold(tmp_path: Path) -> None:
    from fastrak.clock import SystemClock
    from fastrak.codec import encode_record
    from fastrak.outputlist import RecordFormat, Units
    from fastrak.transport import _AsyncPort, _CycleEnd, open_port

    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    cfg = FastrakConfig(path)
    cyc = _CycleEnd.of(cfg)
    assert cyc is not None
    assert cyc.head == b"04"
    assert 0.04 < cyc.hold_s < 0.06
    fmt = RecordFormat(OutputList((2, 1)), Format.ASCII, Units.CM)
    rec = {s: encode_record(s, (1.0 * s, 2.0, 3.0), fmt) for s in (1, 2, 3, 4)}

    async def main() -> list[tuple[bytes, list[list[Any]]]]:
        loop = asyncio.get_running_loop()
        port = _AsyncPort(open_port(path, timeout=0.05), SystemClock(), loop)
        await port.start()
        got: list[tuple[bytes, list[list[Any]]]] = []
        timers = hold_timers(loop)

        async def read(writes: list[bytes], wait_s: float) -> None:
            for k, data in enumerate(writes):
                loop.call_later(0.005 * (k + 1), os.write, master, data)
            del timers[:]
            chunks = await port.read(wait_s)
            got.append((b"".join(d for _, d in chunks), [list(t) for t in timers]))

        try:
            # station 1 alone (the rest of the cycle lost): handed over at the hold, not at
            # the end of the read's wait
            port.cycle = cyc
            await read([rec[1]], 2.0)
            # with a hold far longer than the test, what ends a cycle must wake the read:
            # the last record in two pieces; the last record with the next cycle's start
            # behind it in the same read (as a USB adapter hands them over)
            port.cycle = replace(cyc, hold_s=30.0)
            await read([rec[2], rec[3], rec[4][:10], rec[4][10:]], 60.0)
            await read([rec[1] + rec[2] + rec[3], rec[4] + rec[1][:5]], 60.0)
            await read([rec[1][5:] + rec[2], rec[3] + rec[4]], 60.0)
            return got
        finally:
            port.close()

    try:
        (alone, alone_timers), *cycles = asyncio.run(main())
    finally:
        os.close(master)
        os.close(slave)
    assert alone == rec[1]
    # one timer, the hold (shorter than the read's 2 s wait), and it is what ended the read
    assert alone_timers == [[cyc.hold_s, True]]
    assert [data for data, _ in cycles] == [
        rec[2] + rec[3] + rec[4],
        rec[1] + rec[2] + rec[3] + rec[4] + rec[1][:5],
        rec[1][5:] + rec[2] + rec[3] + rec[4],
    ]
    # woken by the cycle: each read's 30 s hold was set and never fired
    assert [timers for _, timers in cycles] == [[[30.0, False]]] * 3
