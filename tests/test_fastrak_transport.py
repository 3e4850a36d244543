"""The transport against the simulated tracker, in-process (``fastrak-sim://``).

A :class:`VirtualClock` drives both the device and the driver, so seconds of device time
(silences, resets, a port gone for a while) take milliseconds and nothing sleeps.
"""

from __future__ import annotations

import asyncio
import itertools
from collections.abc import Iterator
from pathlib import Path

import fastrak
import numpy as np
import pytest
import serial
from fastrak.capture import CaptureWriter, decode_capture, read_capture
from fastrak.clock import SystemClock, VirtualClock
from fastrak.emulator import (
    EmulatorConfig,
    FastrakDevice,
    Motion,
    Simulator,
    parse_faults,
    register_simulator,
    unregister_simulator,
)
from fastrak.errors import InitError, PortError, TrackerClosedError
from fastrak.outputlist import Format, OutputList, Units
from fastrak.records import Record
from fastrak.transport import (
    AsyncFastrak,
    Fastrak,
    FastrakConfig,
    Pause,
    Send,
    baud_budget,
    init_plan,
)

_names = itertools.count()


class Rig:
    """A registered simulator on a virtual clock, and a driver config pointing at it."""

    def __init__(
        self, stations: int = 4, *, clock: VirtualClock | SystemClock | None = None, **cfg: object
    ) -> None:
        self.clock = clock or VirtualClock()
        self.name = f"rig{next(_names)}"
        self.dev = FastrakDevice(
            Motion.demo(stations),
            EmulatorConfig(stations=stations, keep_log=True, **cfg),  # type: ignore[arg-type]
            start=self.clock.now(),
        )
        self.sim = Simulator(self.dev, self.clock)
        register_simulator(self.name, self.sim)
        self.url = f"fastrak-sim://{self.name}"

    def config(self, **kw: object) -> FastrakConfig:
        kw.setdefault("stations", tuple(range(1, self.dev.config.stations + 1)))
        kw.setdefault("reset_wait_s", 3.0)
        return FastrakConfig(self.url, **kw)  # type: ignore[arg-type]

    def elapsed(self) -> float:
        return self.clock.now() - self.dev.start

    def stream(self, trk: Fastrak, until: float) -> list[Record]:
        out: list[Record] = []
        while self.elapsed() < until:
            out.extend(trk.read())
        return out

    def clean(self) -> list[bytes]:
        return [e.clean for e in self.dev.log]


@pytest.fixture
def rigs() -> Iterator[list[Rig]]:
    made: list[Rig] = []
    yield made
    for r in made:
        unregister_simulator(r.name)


def rig(rigs: list[Rig], *args: object, **kw: object) -> Rig:
    r = Rig(*args, **kw)  # type: ignore[arg-type]
    rigs.append(r)
    return r


def in_order(sub: list[bytes], full: list[bytes]) -> bool:
    it = iter(full)
    return all(any(x == y for y in it) for x in sub)


def test_url_handler_is_registered_with_pyserial(rigs: list[Rig]) -> None:
    r = rig(rigs, 2)
    port = serial.serial_for_url(r.url, timeout=0.1)
    port.write(b"S")
    assert port.read(55).startswith(b"21S3F0")
    port.close()
    # an unregistered name builds a device from the query
    p2 = serial.serial_for_url("fastrak-sim://x?stations=1&clock=virtual&continuous=1", timeout=0.1)
    assert p2.read(47).startswith(b"01 ")
    assert "fastrak-sim" in fastrak.__doc__.replace("``", "")


def test_initialises_the_device_step_by_step(rigs: list[Rig]) -> None:
    r = rig(rigs, 4)
    cfg = r.config(output_list=OutputList((2, 4, 1)), format=Format.BINARY, units=Units.CM)
    trk = Fastrak(cfg, clock=r.clock)
    status = trk.open()
    assert status.firmware == "3.000"
    dev = r.dev
    assert dev.continuous
    assert dev.format is Format.BINARY
    assert dev.units is Units.CM
    assert all(dev.output_lists[s] == OutputList((2, 4, 1)) for s in (1, 2, 3, 4))
    assert dev.commands == [
        b"c", b"S", b"u", b"l1,1", b"l2,1", b"l3,1", b"l4,1", b"l1",
        b"O1,2,4,1", b"O1", b"O2,2,4,1", b"O2", b"O3,2,4,1", b"O3", b"O4,2,4,1", b"O4",
        b"f", b"S", b"C",
    ]  # fmt: skip
    assert [e.kind for e in trk.events] == ["opened", "initialised"]
    trk.close()


def test_streams_each_station_at_120_over_n_hz(rigs: list[Rig]) -> None:
    r = rig(rigs, 4)
    trk = Fastrak(r.config(), clock=r.clock)
    trk.open()
    start = r.elapsed()
    recs = r.stream(trk, start + 5.0)
    counts = np.bincount([x.station for x in recs], minlength=5)[1:]
    assert np.all(np.abs(counts - 150) <= 2), counts
    t = np.array([x.t for x in recs])
    assert np.all(np.diff(t) > 0)
    assert t[-1] <= r.clock.now()
    per_station = np.diff(t[[x.station == 1 for x in recs]])
    assert np.allclose(per_station, 4 / 120, atol=1e-3)
    assert trk.stats.records == len(recs)
    assert [x.raw for x in recs] == r.clean()[-len(recs) :]
    trk.close()


def test_survives_every_record_fault_without_a_wrong_record(rigs: list[Rig]) -> None:
    spec = "garbage=0.02,truncate=0.02,runtogether=0.02,stray=0.02,lost=0.02,oob=0.005:0.3"
    r = rig(rigs, 4, faults=parse_faults(spec), seed=3)
    trk = Fastrak(r.config(), clock=r.clock)
    trk.open()
    recs = r.stream(trk, 15.0)
    dev, st = r.dev, trk.decoder.stats
    for kind in ("garbage", "truncate", "runtogether", "stray", "lost", "oob"):
        assert dev.faults_injected[kind] > 0, kind
    assert in_order([x.raw for x in recs], r.clean())
    assert st.rejected["truncated"] > 0
    assert st.rejected["malformed"] > 0
    assert st.rejected["terminator"] > 0
    damaged = sum(dev.faults_injected[k] for k in ("truncate", "runtogether", "stray", "lost"))
    assert len(recs) >= dev.records_sent - 2 * damaged - 10
    flagged = [x for x in recs if x.out_of_motion_box]
    assert flagged
    assert st.flagged["x"] == len(flagged)
    assert trk.stats.watchdog_trips == 0
    assert trk.stats.port_losses == 0
    trk.close()


def test_binary_stream_survives_the_same_faults(rigs: list[Rig]) -> None:
    spec = "garbage=0.02,truncate=0.02,runtogether=0.02,stray=0.02,lost=0.02"
    r = rig(rigs, 2, faults=parse_faults(spec), seed=8)
    trk = Fastrak(r.config(format=Format.BINARY, output_list=OutputList((2, 11, 1))), clock=r.clock)
    trk.open()
    recs = r.stream(trk, 10.0)
    assert len(recs) > 900
    assert in_order([x.raw for x in recs], r.clean())
    assert trk.decoder.stats.rejected_total > 0
    trk.close()


def test_watchdog_reinitialises_after_a_silence(rigs: list[Rig]) -> None:
    r = rig(rigs, 2, faults=parse_faults("silence@2:1.2"))
    trk = Fastrak(r.config(watchdog_s=0.5), clock=r.clock)
    trk.open()
    before = r.stream(trk, 2.0)
    after = r.stream(trk, 6.0)
    assert trk.stats.watchdog_trips == 1
    kinds = [e.kind for e in trk.events]
    assert kinds[:3] == ["opened", "initialised", "watchdog"]
    assert kinds[-1] == "initialised"
    assert before
    assert len([x for x in after if x.t and x.t > r.dev.start + 4.0]) > 200
    assert in_order([x.raw for x in before + after], r.clean())
    trk.close()


def test_reopens_with_backoff_when_the_port_vanishes(rigs: list[Rig]) -> None:
    r = rig(rigs, 2, faults=parse_faults("unplug@2:1.5"))
    trk = Fastrak(r.config(reopen_backoff_s=(0.1, 1.0)), clock=r.clock)
    trk.open()
    recs = r.stream(trk, 6.0)
    st = trk.stats
    assert (st.port_losses, st.reopens, st.opens) == (1, 1, 2)
    fails = [e for e in trk.events if e.kind == "reopen-failed"]
    assert len(fails) >= 2
    assert "next try in 0.20 s" in fails[0].detail
    assert "0.40 s" in fails[1].detail
    back = next(e for e in trk.events if e.kind == "reopened")
    assert back.t >= r.dev.start + 3.5
    assert len([x for x in recs if x.t and x.t > back.t]) > 200
    assert in_order([x.raw for x in recs], r.clean())
    trk.close()


def test_escalates_to_a_reset_when_the_device_stops_answering(rigs: list[Rig]) -> None:
    r = rig(rigs, 1, reset_time_s=2.5)
    trk = Fastrak(r.config(reset_wait_s=3.0), clock=r.clock)
    trk.open()
    r.stream(trk, 1.0)
    trk.command(b"\x19")  # someone resets the tracker: deaf for 2.5 s, then polled
    recs = r.stream(trk, 12.0)
    kinds = [e.kind for e in trk.events]
    assert kinds.count("init-failed") == 2
    assert kinds[-1] == "initialised"
    assert r.dev.commands.count(b"\x19") == 2  # ours was the last resort
    assert recs[-1].t is not None
    assert recs[-1].t > r.dev.start + 10
    trk.close()


def test_init_error_names_the_step_and_what_came_back(rigs: list[Rig]) -> None:
    r = rig(rigs, 2)
    trk = Fastrak(r.config(stations=(1, 2, 3, 4), allow_reset=False), clock=r.clock)
    with pytest.raises(InitError, match=r"no receiver at \[3, 4\]") as info:
        trk.open()
    assert info.value.step == "read station states"
    assert info.value.received == b"21l1100\r\n"
    assert not trk.connected


def test_a_port_with_no_tracker_fails_at_the_status_step() -> None:
    cfg = FastrakConfig("loop://", reply_timeout_s=0.05, settle_s=0.01, allow_reset=False)
    trk = Fastrak(cfg)
    with pytest.raises(InitError, match="no status record") as info:
        trk.open()
    assert info.value.step == "status"
    assert "2 attempts" in str(info.value)


def test_a_missing_port_is_a_port_error(tmp_path: Path) -> None:
    with pytest.raises(PortError, match="no-such-tty"):
        Fastrak(FastrakConfig(str(tmp_path / "no-such-tty"))).open()


def test_gives_up_after_give_up_s(rigs: list[Rig]) -> None:
    r = rig(rigs, 1, faults=parse_faults("unplug@1:1000"))
    trk = Fastrak(r.config(give_up_s=5.0, reopen_backoff_s=(0.5, 2.0)), clock=r.clock)
    trk.open()
    with pytest.raises(PortError, match=r"gave up after 5\.0 s"):
        r.stream(trk, 100.0)
    assert r.elapsed() < 10


def test_close_stops_the_device_and_is_idempotent(rigs: list[Rig]) -> None:
    r = rig(rigs, 2)
    with Fastrak(r.config(), clock=r.clock) as trk:
        assert r.stream(trk, 1.0)
    assert not r.dev.continuous
    trk.close()
    with pytest.raises(TrackerClosedError):
        trk.read()
    assert list(trk.records()) == []
    assert [e.kind for e in trk.events][-1] == "closed"


def test_polled_mode(rigs: list[Rig]) -> None:
    r = rig(rigs, 3)
    trk = Fastrak(r.config(continuous=False), clock=r.clock)
    trk.open()
    got = trk.poll()
    assert [x.station for x in got] == [1, 2, 3]
    assert trk.read(timeout=1.0) == []  # nothing streams; no watchdog either
    assert trk.stats.watchdog_trips == 0
    trk.close()


def test_capture_holds_exactly_what_was_read(rigs: list[Rig], tmp_path: Path) -> None:
    r = rig(rigs, 2, faults=parse_faults("lost=0.02,stray=0.02"), seed=4)
    cfg = r.config()
    path = tmp_path / "cap.raw"
    with CaptureWriter(
        path,
        {
            "format": "ascii",
            "units": "cm",
            "stations": [1, 2],
            "output_lists": {"1": "2,1", "2": "2,1"},
        },
    ) as cap:
        trk = Fastrak(cfg, clock=r.clock, capture=cap)
        trk.open()
        recs = r.stream(trk, 4.0)
        trk.close()
    c = read_capture(path)
    assert c.rx_bytes == trk.decoder.stats.bytes_in
    assert any(ch.direction == 1 and ch.data == b"C" for ch in c.chunks)
    d = decode_capture(c)
    assert d.timed
    # the live records are among the decoded ones, at the same (relative) times
    by_off = dict(zip(d.table.offset.tolist(), d.table.t.tolist(), strict=True))
    stream_off = trk.decoder.offset - c.rx_bytes
    for x in recs:
        assert by_off[x.offset - stream_off] == pytest.approx(x.t - d.t0 if x.t else 0, abs=1e-9)


def test_baud_budget() -> None:
    from fastrak.outputlist import RecordFormat

    f47 = {1: RecordFormat(OutputList((2, 4, 1)))}
    assert baud_budget(f47, 115200) == pytest.approx(47 * 10 * 120 / 115200)
    assert baud_budget(f47, 9600) > 1


def test_init_plan_escalation_levels() -> None:
    cfg = FastrakConfig("x", reset_wait_s=15.0)
    plan = init_plan(cfg, 2)
    assert next(plan) == Send("reset (^Y)", b"\x19")
    assert next(plan) == Pause(15.0)
    assert next(plan) == Send("wake (CR)", b"\r")
    assert next(init_plan(cfg, 0)) == Send("stop continuous output", b"c")


def test_asyncio_transport_on_the_url_handler(rigs: list[Rig]) -> None:
    r = rig(rigs, 2, clock=SystemClock())

    async def main() -> tuple[int, list[str]]:
        trk = AsyncFastrak(r.config(settle_s=0.02))
        async with trk:
            got: list[Record] = []
            async for rec in trk:
                got.append(rec)
                if len(got) >= 30:
                    break
        await trk.close()
        return len(got), [e.kind for e in trk.events]

    n, kinds = asyncio.run(main())
    assert n == 30
    assert kinds == ["opened", "initialised", "closed"]
    assert not r.dev.continuous


def test_close_from_another_thread_ends_records_cleanly(rigs: list[Rig]) -> None:
    import threading

    r = rig(rigs, 1, clock=SystemClock())
    trk = Fastrak(r.config(settle_s=0.02))
    trk.open()
    got: list[Record] = []
    done = threading.Event()

    def reader() -> None:
        for rec in trk.records():
            got.append(rec)
        done.set()

    th = threading.Thread(target=reader)
    th.start()
    from conftest import wait_until

    wait_until(lambda: len(got) >= 10, 10, "records")
    trk.close()
    assert done.wait(5)
    th.join(5)
    assert "port-lost" not in [e.kind for e in trk.events]
