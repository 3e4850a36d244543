"""The simulated FASTRAK, driven sans-I/O with explicit times (no clock, no sleeping)."""

from __future__ import annotations

import numpy as np
import pytest
from fastrak.codec import Decoder
from fastrak.emulator import (
    EmulatorConfig,
    FastrakDevice,
    Motion,
    parse_faults,
)
from fastrak.errors import FaultSpecError, MotionError
from fastrak.orientation import (
    euler_to_matrix,
    euler_to_quaternion,
    matrix_to_quaternion,
    quaternion_to_euler,
    quaternion_to_matrix,
)
from fastrak.outputlist import Format, OutputList, Units
from fastrak.records import (
    Record,
    Reply,
    parse_output_list_reply,
    parse_station_states,
    parse_status,
)


def make(stations: int = 4, motion: Motion | None = None, **kw: object) -> FastrakDevice:
    return FastrakDevice(
        motion or Motion.demo(stations),
        EmulatorConfig(stations=stations, **kw),
        start=0.0,  # type: ignore[arg-type]
    )


class Host:
    """Talks to a device at explicit times and decodes what comes back."""

    def __init__(self, dev: FastrakDevice, ol: str = "2,4,1", **kw: object) -> None:
        self.dev = dev
        self.t = 0.0
        self.dec = Decoder(ol, **kw)  # type: ignore[arg-type]
        self.records: list[Record] = []
        self.replies: list[Reply] = []

    def send(self, data: bytes, wait: float = 0.02) -> None:
        self.dev.receive(data, self.t)
        self.run(wait)

    def run(self, seconds: float, step: float = 0.004) -> bytes:
        out = bytearray()
        end = self.t + seconds
        while self.t < end - 1e-12:
            self.t = min(end, self.t + step)
            chunk = self.dev.advance(self.t)
            out += chunk
            self.records.extend(self.dec.feed(chunk, self.t))
            self.replies.extend(self.dec.take_replies())
        return bytes(out)

    def reply(self, kind: str) -> Reply:
        got = [r for r in self.replies if r.kind == kind]
        assert got, f"no {kind!r} reply in {self.replies}"
        self.replies.remove(got[-1])
        return got[-1]


def test_powers_up_like_the_device_and_answers_status() -> None:
    h = Host(make())
    h.send(b"S")
    st = parse_status(h.reply("S"))
    assert (st.format, st.units, st.continuous) == (Format.ASCII, Units.INCHES, False)
    assert st.sensor_map == "F"
    assert st.firmware == "3.000"
    assert h.records == []  # polled until told otherwise


@pytest.mark.parametrize("term", [b"\r", b"\n", b"\r\n", b"\n\r"])
def test_commands_accept_every_terminator(term: bytes) -> None:
    h = Host(make())
    h.send(b"O1,2,11,1" + term + b"O1" + term + b"l2,0" + term + b"l1" + term)
    assert parse_output_list_reply(h.reply("O")) == OutputList((2, 11, 1))
    assert parse_station_states(h.reply("l")) == (True, False, True, True)
    assert not [r for r in h.replies if r.kind == "E"]


def test_single_letters_need_no_terminator_and_stray_ones_are_ignored() -> None:
    dev = make()
    h = Host(dev, "2,4,1", units=Units.CM)
    h.send(b"u\nf\r\nF\n\nS")
    st = parse_status(h.reply("S"))
    assert st.units is Units.CM
    assert st.format is Format.ASCII
    assert dev.commands == [b"u", b"f", b"F", b"S"]


def test_errors_for_unknown_commands_and_bad_stations() -> None:
    h = Host(make(2))
    h.send(b"Z9\rO5,2,1\rO1,2,99\r")
    errs = [r.body for r in h.replies if r.kind == "E"]
    assert any("EC -99" in e for e in errs[:1])
    assert "EC -3" in errs[1]
    assert "EC -3" in errs[2]
    h.send(b"l3,1\rl1\r")  # no receiver at 3: it stays off
    assert parse_station_states(h.reply("l")) == (True, True, False, False)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_continuous_output_shares_the_120_hz_cycle(n: int) -> None:
    dev = make(n)
    h = Host(dev, "2,1", stations=range(1, n + 1))
    h.send(b"O1,2,1\rO2,2,1\rO3,2,1\rO4,2,1\rC", wait=0.0)
    h.run(10.0)
    st = [r.station for r in h.records]
    counts = np.bincount(st, minlength=5)[1 : n + 1]
    # 1200 ticks in 10 s, one receiver a tick: 120/n Hz for each station
    assert abs(len(st) - 1200) <= 2
    assert counts.max() - counts.min() <= 1
    assert st[: 2 * n] == list(range(1, n + 1)) * 2
    assert dev.solutions_dropped == 0


def test_a_slow_line_drops_solutions_but_keeps_the_order() -> None:
    dev = make(4, baud=9600)
    h = Host(dev)
    h.send(b"C", wait=0.0)
    h.run(10.0)
    st = [r.station for r in h.records]
    # 47 bytes at 9600 baud take 49 ms: a record every 6th tick
    assert 190 <= len(st) <= 210
    assert st == [1, 2, 3, 4] * (len(st) // 4) + [1, 2, 3][: len(st) % 4]
    assert dev.solutions_dropped > 900


def test_poll_sends_one_record_per_active_station() -> None:
    dev = make(3)
    h = Host(dev, stations=(1, 2, 3))
    h.send(b"l2,0\rP", wait=0.05)
    assert [r.station for r in h.records] == [1, 3]


def test_records_carry_the_motion_in_the_units_asked_for() -> None:
    motion = Motion(
        np.array([0.0, 1.0]),
        np.array([[[10.0, 20.0, 30.0]], [[20.0, 20.0, 40.0]]]),
        np.array([[[90.0, 0.0, 0.0]], [[90.0, 0.0, 0.0]]]),
    )
    dev = make(1, motion=motion, loop=False)
    h = Host(dev, "2,4,1", stations=(1,))
    h.send(b"uC", wait=0.0)
    h.run(2.0)
    r = h.records[60]  # the tick at t = 60/120 + 1/120 (the first after "C" at t = 0)
    tick = 61 / 120
    assert r.position == pytest.approx((10 + 10 * tick, 20.0, 30 + 10 * tick), abs=0.006)
    assert r.euler == pytest.approx((90.0, 0.0, 0.0), abs=0.01)
    assert h.records[-1].position == (20.0, 20.0, 40.0)  # holds the last pose
    h.dec = Decoder("2,4,1", stations=(1,), units=Units.INCHES)
    h.send(b"U", wait=0.2)
    assert h.records[-1].position == pytest.approx((20 / 2.54, 20 / 2.54, 40 / 2.54), abs=0.006)


def test_binary_and_other_output_lists() -> None:
    dev = make(2)
    h = Host(dev, "2,11,1", format=Format.BINARY, stations=(1, 2))
    h.send(b"O1,2,11,1\rO2,2,11,1\rfC", wait=0.0)
    h.run(0.5)
    assert len(h.records) >= 58
    assert h.dec.stats.rejected_total == 0
    q = np.array([r.quaternion for r in h.records])
    assert np.allclose(np.linalg.norm(q, axis=1), 1, atol=1e-6)


def test_reset_takes_time_and_restores_power_up_state() -> None:
    dev = make(reset_time_s=2.0)
    h = Host(dev, "2,1", units=Units.CM)
    h.send(b"uO1,2,1\rC", wait=0.5)
    assert h.records
    h.send(b"\x19S", wait=1.0)
    n = len(h.records)
    h.send(b"S", wait=0.5)  # still resetting: deaf and mute
    assert len(h.records) == n
    assert not [r for r in h.replies if r.kind == "S"]
    h.run(1.0)
    h.send(b"S")
    st = parse_status(h.reply("S"))
    assert (st.units, st.continuous) == (Units.INCHES, False)
    h.send(b"O1\r")
    assert parse_output_list_reply(h.reply("O")) == OutputList((2, 4, 1))


def test_flow_control_suspends_output() -> None:
    h = Host(make())
    h.send(b"C\x13", wait=0.0)
    assert h.run(0.5) == b""
    h.send(b"\x11", wait=0.5)
    assert len(h.records) >= 55


# ------------------------------------------------------------------------------------
# faults


def test_faults_are_seeded_and_counted() -> None:
    spec = "garbage=0.04,truncate=0.04,runtogether=0.04,stray=0.04,lost=0.04,oob=0.02:0.2"
    runs = []
    for _ in range(2):
        dev = make(faults=parse_faults(spec), seed=5, keep_log=True)
        h = Host(dev)
        h.send(b"C", wait=0.0)
        runs.append((h.run(8.0, step=0.01), dev))
    (a, da), (b, db) = runs
    assert a == b
    assert da.faults_injected == db.faults_injected
    for kind in ("garbage", "truncate", "runtogether", "stray", "lost", "oob"):
        assert da.faults_injected[kind] > 10, kind
    damaged = [e for e in da.log if e.fault not in (None, "oob")]
    assert all(e.sent != e.clean for e in damaged)
    assert all(e.sent == e.clean for e in da.log if e.fault is None)
    # nothing else went out (the last record may still be on the line at the end)
    sent = b"".join(e.sent for e in da.log)
    assert sent.startswith(a)
    assert len(sent) - len(a) <= len(da.log[-1].sent)
    flagged = [e for e in da.log if e.clean[2:3] == b"x"]
    assert len(flagged) > da.faults_injected["oob"]  # each episode lasts 0.2 s


def test_every_damaged_record_is_rejected_and_every_clean_one_kept() -> None:
    spec = "garbage=0.04,truncate=0.04,runtogether=0.04,stray=0.04,lost=0.04"
    dev = make(faults=parse_faults(spec), seed=11, keep_log=True)
    h = Host(dev)
    h.send(b"C", wait=0.0)
    h.run(12.0, step=0.01)
    got = [r.raw for r in h.records]
    log = dev.log[: len(got) + 40]
    # garbage goes before a record and leaves it whole; the other faults damage it
    whole = [e for e in dev.log if e.fault in (None, "garbage")]
    damaged = {e.clean for e in dev.log if e.fault not in (None, "garbage")}
    assert set(got) <= {e.clean for e in log}
    assert not set(got) & (damaged - {e.clean for e in whole})
    assert got == [e.clean for e in whole][: len(got)]  # every whole record, in order


def test_silence_and_unplug_episodes() -> None:
    dev = make(faults=parse_faults("silence@1:0.5,unplug@2:0.5"))
    h = Host(dev)
    h.send(b"C", wait=1.0)
    n1 = len(h.records)
    assert h.run(0.45) == b""  # silent
    h.send(b"S", wait=0.04)  # a hung device does not listen either
    assert not [r for r in h.replies if r.kind == "S"]
    h.run(0.5)
    assert len(h.records) > n1
    h.t = 2.05
    assert not dev.connected(h.t)
    assert dev.generation == 1
    assert h.run(0.4) == b""  # the port is gone: nothing arrives
    h.run(0.2)
    assert dev.connected(h.t)
    assert h.run(0.2) != b""
    assert dev.faults_injected["silence"] == 1
    assert dev.faults_injected["unplug"] == 1


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("nonsense=0.1", "unknown kind"),
        ("lost", "expected KIND"),
        ("lost=2", "between 0 and 1"),
        ("lost=0.6,stray=0.6", "add up"),
        ("silence@x", "not a number"),
        ("unplug@-1", ">= 0"),
        ("garbage=0.1:0", "at least 1 byte"),
    ],
)
def test_fault_spec_errors(spec: str, match: str) -> None:
    with pytest.raises(FaultSpecError, match=match):
        parse_faults(spec)


def test_fault_spec_round_trips() -> None:
    plan = parse_faults(" lost=0.01, stray=0.02 ,silence@5:1.5,oob@3")
    assert str(plan) == "lost=0.01,stray=0.02,silence@5:1.5,oob@3:1"
    assert [r.kind for r in plan.scheduled] == ["oob", "silence"]


# ------------------------------------------------------------------------------------
# motion


def test_motion_uses_each_stations_own_times() -> None:
    t = np.array([[0.0, 0.5], [1.0, 1.5]])
    pos = np.array([[[0.0, 0, 0], [0.0, 0, 0]], [[10.0, 0, 0], [10.0, 0, 0]]])
    m = Motion(t, pos)
    p, q = m.sample(0.5, loop=False)
    assert p[0, 0] == pytest.approx(5.0)
    assert p[1, 0] == pytest.approx(0.0)
    assert np.allclose(q, [1, 0, 0, 0])
    p, _ = m.sample(10.0, loop=False)
    assert p[:, 0].tolist() == [10.0, 10.0]


def test_motion_loops() -> None:
    m = Motion(np.arange(4) / 4, np.arange(4, dtype=float)[:, None, None] * np.ones((1, 1, 3)))
    assert m.duration == 1.0
    assert m.sample(1.25)[0][0, 0] == pytest.approx(1.0)
    assert m.sample(0.875)[0][0, 0] == pytest.approx(1.5)  # blending back to the start


@pytest.mark.parametrize(
    ("t", "pos", "ori", "match"),
    [
        (np.zeros(2), np.zeros((2, 5, 3)), None, "s in 1..4"),
        (np.zeros(3), np.zeros((2, 1, 3)), None, r"shape \(2,\)"),
        (np.array([0.0, 0.0]), np.zeros((2, 1, 3)), None, "must increase"),
        (np.array([0.0, 1.0]), np.full((2, 1, 3), np.nan), None, "finite"),
        (np.array([0.0, 1.0]), np.zeros((2, 1, 3)), np.zeros((2, 1, 5)), "orientation"),
        (np.array([0.0, 1.0]), np.zeros((2, 1, 3)), np.zeros((2, 1, 4)), "zero"),
    ],
)
def test_motion_errors(t: np.ndarray, pos: np.ndarray, ori: np.ndarray | None, match: str) -> None:
    with pytest.raises(MotionError, match=match):
        Motion(t, pos, ori)


def test_emulator_needs_enough_stations_in_the_motion() -> None:
    with pytest.raises(MotionError, match="2 station"):
        make(4, motion=Motion.demo(2))


# ------------------------------------------------------------------------------------
# orientation conventions


def test_euler_convention_of_the_manual() -> None:
    # azimuth 90: the receiver's x axis points along the transmitter's +Y (Z down, so
    # azimuth turns clockwise seen from above)
    R = euler_to_matrix([90.0, 0.0, 0.0])
    assert np.allclose(R[:, 0], [0, 1, 0], atol=1e-12)
    # elevation 90: x axis points up (-Z)
    assert np.allclose(euler_to_matrix([0.0, 90.0, 0.0])[:, 0], [0, 0, -1], atol=1e-12)
    assert np.allclose(euler_to_quaternion([90.0, 0.0, 0.0]), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)])


def test_conversions_round_trip() -> None:
    rng = np.random.default_rng(0)
    e = np.column_stack(
        [rng.uniform(-179, 179, 500), rng.uniform(-89, 89, 500), rng.uniform(-179, 179, 500)]
    )
    R = euler_to_matrix(e)
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1)
    q = matrix_to_quaternion(R)
    assert np.allclose(quaternion_to_matrix(q), R, atol=1e-12)
    assert np.allclose(quaternion_to_euler(q), e, atol=1e-9)
