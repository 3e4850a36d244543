"""The sans-I/O FASTRAK codec: framing, validation, resynchronisation, counters, encoding."""

from __future__ import annotations

import itertools
import math
import struct
from collections.abc import Callable

import numpy as np
import pytest
from fastrak.codec import (
    Commands,
    Decoder,
    RecordTable,
    decode_bytes,
    encode_error_reply,
    encode_output_list_reply,
    encode_record,
    encode_station_states,
    encode_status,
)
from fastrak.errors import EncodeError, OutputListError, ReplyError
from fastrak.outputlist import ITEMS, Format, OutputList, RecordFormat, Units
from fastrak.records import (
    Record,
    Reply,
    parse_output_list_reply,
    parse_station_states,
    parse_status,
)

# the example records of the protocol reference (§3.7)
REAL = b"01   -24.74  14.23  16.78   0.5225-0.7601-0.2656 0.2805\r\n"
DEFAULT = b"01   10.00   0.00  -5.00  90.00   0.00 -45.00\r\n"
VRPN_BIN = (
    b"01 \x00\x00\x48\x41\x00\x00\x50\xc0\x00\x00\x00\x41\xf3\x04\x35\x3f"
    b"\x00\x00\x00\x00\x00\x00\x00\x00\xf3\x04\x35\x3f\x20"
)
BIN_DEFAULT = (
    b"02 \x00\x00\x80\x3f\x00\x00\x00\x40\x00\x00\x40\x40\x00\x00\xb4\x42"
    b"\x00\x00\x00\x00\x00\x00\x34\xc2\r\n"
)
TWO_STATIONS = DEFAULT + b"02   -3.50  12.25   7.00-179.99  89.50   0.01\r\n"
STATUS = b"21S3F0    F31   3.000OutputCompensat CPG2030-003-10  \r\n"


def whole(data: bytes) -> list[bytes]:
    return [data]


def halves(data: bytes) -> list[bytes]:
    return [data[: len(data) // 2], data[len(data) // 2 :]]


def bytewise(data: bytes) -> list[bytes]:
    return [data[i : i + 1] for i in range(len(data))]


def odd_chunks(data: bytes) -> list[bytes]:
    rng = np.random.default_rng(7)
    cuts = sorted(set(rng.integers(0, len(data), size=max(1, len(data) // 9)).tolist()))
    edges = [0, *cuts, len(data)]
    return [data[a:b] for a, b in itertools.pairwise(edges) if b > a]


ARRIVALS: dict[str, Callable[[bytes], list[bytes]]] = {
    "whole": whole,
    "halves": halves,
    "bytewise": bytewise,
    "odd chunks": odd_chunks,
}


def run(dec: Decoder, pieces: list[bytes]) -> list[Record]:
    out: list[Record] = []
    for p in pieces:
        out.extend(dec.feed(p))
    out.extend(dec.flush())
    return out


# ------------------------------------------------------------------------------------
# the reference's example records


def test_real_capture_record_decodes_to_its_values() -> None:
    (r,) = decode_bytes(REAL, "0,2,0,0,11,1", units=Units.CM)[0]
    assert r.station == 1
    assert r.ok
    assert r.raw == REAL
    assert r.position == (-24.74, 14.23, 16.78)
    assert r.quaternion == (0.5225, -0.7601, -0.2656, 0.2805)
    assert r.position_cm == r.position
    assert r.euler is None


def test_default_record_in_inches() -> None:
    (r,) = decode_bytes(DEFAULT)[0]
    assert r.position == (10.0, 0.0, -5.0)
    assert r.euler == (90.0, 0.0, -45.0)
    assert r.format.units is Units.INCHES
    assert r.position_cm == pytest.approx((25.4, 0.0, -12.7))


def test_vrpn_binary_record_waits_for_the_next_header() -> None:
    # 2,11,0 ends in a space, not CR LF: a binary record is only trusted once the next
    # header confirms where it ended
    dec = Decoder("2,11,0", format=Format.BINARY)
    assert dec.feed(VRPN_BIN) == []
    (r,) = dec.feed(VRPN_BIN[:3])
    assert r.position == (12.5, -3.25, 8.0)
    assert r.quaternion == pytest.approx((0.70711, 0, 0, 0.70711), abs=1e-5)
    (r2,) = dec.feed(VRPN_BIN[3:]) + dec.flush()  # the end of the stream confirms the last
    assert r2.raw == VRPN_BIN


def test_binary_default_record() -> None:
    (r,) = decode_bytes(BIN_DEFAULT, format=Format.BINARY)[0]
    assert r.station == 2
    assert r.position == (1.0, 2.0, 3.0)
    assert r.euler == (90.0, 0.0, -45.0)


@pytest.mark.parametrize("arrival", ARRIVALS)
def test_two_stations_with_fields_run_together(arrival: str) -> None:
    recs = run(Decoder("2,4,1"), ARRIVALS[arrival](TWO_STATIONS))
    assert [r.station for r in recs] == [1, 2]
    assert recs[1].position == (-3.5, 12.25, 7.0)
    assert recs[1].euler == (-179.99, 89.5, 0.01)


def test_status_record_parses() -> None:
    dec = Decoder()
    assert dec.feed(STATUS) == []
    (rep,) = dec.take_replies()
    st = parse_status(rep)
    assert (st.flags, st.binary, st.metric, st.continuous) == (0x3F0, False, False, False)
    assert st.bit_error is None
    assert st.id_tag == "F3"
    assert st.firmware == "3.000"
    assert st.system_id.startswith("OutputCompensat")
    assert rep.station == 1


# ------------------------------------------------------------------------------------
# chunk invariance and resynchronisation


def _stream(fmt: Format, ol: str, n: int, stations: tuple[int, ...] = (1, 2, 3, 4)) -> bytes:
    rf = RecordFormat(OutputList.parse(ol), fmt, Units.CM)
    rng = np.random.default_rng(3)
    out = bytearray()
    for i in range(n):
        s = stations[i % len(stations)]
        vals: list[float] = []
        for code in rf.output_list.items:
            it = ITEMS[code]
            if it.quantity == "quaternion":
                q = rng.normal(size=4)
                vals.extend((q / np.linalg.norm(q)).tolist())
            elif it.quantity == "euler":
                vals.extend([rng.uniform(-180, 180), rng.uniform(-90, 90), rng.uniform(-180, 180)])
            elif it.quantity in ("x_axis", "y_axis", "z_axis"):
                v = rng.normal(size=3)
                vals.extend((v / np.linalg.norm(v) * 0.99).tolist())
            elif it.quantity == "stylus":
                vals.append(float(i % 2))
            elif it.quantity is not None:
                vals.extend(rng.uniform(-110, 110, it.count).tolist())
        out += encode_record(s, vals, rf)
    return bytes(out)


STREAMS = {
    "ascii 2,4,1": (Format.ASCII, "2,4,1"),
    "ascii 0,2,0,0,11,1": (Format.ASCII, "0,2,0,0,11,1"),
    "binary 2,4,1": (Format.BINARY, "2,4,1"),
    "binary 2,11,0": (Format.BINARY, "2,11,0"),
    "binary 16-bit 18,19,1": (Format.BINARY, "18,19,1"),
    "ascii extended 52,61,1": (Format.ASCII, "52,61,1"),
}


def _damage(data: bytes, L: int) -> bytes:
    """Garbage, a truncated record, two records run together, a stray and a lost byte."""
    recs = [data[i : i + L] for i in range(0, len(data), L)]
    out = bytearray(b"\x7f\x00garbage!")
    out += recs[0]
    out += recs[1][: L // 2]  # truncated
    out += recs[2][:-2] if recs[2].endswith(b"\r\n") else recs[2][:-1]  # runs into the next
    out += recs[3]
    out += recs[4][:5] + b"#" + recs[4][5:]  # stray byte
    out += recs[5][:9] + recs[5][10:]  # lost byte
    for r in recs[6:]:
        out += r
    return bytes(out)


@pytest.mark.parametrize("stream", STREAMS)
@pytest.mark.parametrize("arrival", ARRIVALS)
def test_same_records_however_the_bytes_arrive(stream: str, arrival: str) -> None:
    fmt, ol = STREAMS[stream]
    data = _stream(fmt, ol, 40)
    L = RecordFormat(OutputList.parse(ol), fmt, Units.CM).length
    bad = _damage(data, L)
    ref_dec = Decoder(ol, format=fmt, units=Units.CM)
    ref = run(ref_dec, [bad])
    dec = Decoder(ol, format=fmt, units=Units.CM)
    got = run(dec, ARRIVALS[arrival](bad))
    assert [r.raw for r in got] == [r.raw for r in ref]
    assert [r.values for r in got] == [r.values for r in ref]
    assert dec.stats == ref_dec.stats
    # what survived: every intact record; the damaged ones never appear
    originals = [data[i : i + L] for i in range(0, len(data), L)]
    kept = [r.raw for r in got]
    assert all(raw in originals for raw in kept)
    assert kept[0] == originals[0]
    for damaged in (1, 4, 5):
        assert originals[damaged] not in kept
    assert kept[-34:] == originals[6:]
    assert all(r.encode() == r.raw for r in got)
    assert dec.stats.rejected_total >= 3


def test_a_naive_column_parser_trap_is_rejected() -> None:
    # from the real capture: a 40-byte line missing its middle. Sliced by column it would
    # read as a record; every field check fails instead.
    line = b"01   -22.65   9.07  27.013 0.1974 0.6829\r\n"
    good = b"01   -22.65   9.07  27.01   0.1941 0.6819 0.1974 0.6829\r\n"[:-2]
    assert len(good) == 55
    recs, stats = decode_bytes(line + REAL, "0,2,0,0,11,1", units=Units.CM, stations=(1,))
    assert [r.raw for r in recs] == [REAL]
    assert stats.rejected_total == 1


def test_truncated_record_followed_by_a_good_one_is_recovered() -> None:
    line = b"01   -22.54   9" + REAL  # as the capture's 70-byte lines
    recs, stats = decode_bytes(line, "0,2,0,0,11,1", units=Units.CM, stations=(1,))
    assert [r.raw for r in recs] == [REAL]
    assert stats.rejected["truncated"] == 1
    assert stats.bytes_discarded == 15


def test_stray_byte_before_a_header_costs_one_byte() -> None:
    recs, stats = decode_bytes(REAL + b"3" + REAL, "0,2,0,0,11,1", units=Units.CM)
    assert [r.raw for r in recs] == [REAL, REAL]
    assert stats.bytes_discarded == 1
    assert stats.rejected_total == 0
    assert stats.resyncs == 1


def test_a_header_for_an_unconfigured_station_is_noise() -> None:
    other = DEFAULT.replace(b"01", b"03", 1)
    recs, stats = decode_bytes(DEFAULT + other + DEFAULT, stations=(1, 2))
    assert [r.station for r in recs] == [1, 1]
    assert stats.bytes_discarded == len(other)


def test_bit_letters_are_kept_and_counted() -> None:
    rf = RecordFormat()
    oob = encode_record(1, [1, 2, 3, 4, 5, 6], rf, error="x")
    weak = encode_record(2, [1, 2, 3, 4, 5, 6], rf, error="F")
    recs, stats = decode_bytes(DEFAULT + oob + weak)
    assert [r.error for r in recs] == [" ", "x", "F"]
    assert recs[1].out_of_motion_box
    assert not recs[1].ok
    assert stats.flagged == {"x": 1, "F": 1}


def test_replies_interleaved_with_data() -> None:
    ol_reply = encode_output_list_reply(1, OutputList((2, 4, 1)))
    dec = Decoder()
    recs = run(dec, bytewise(DEFAULT + STATUS + DEFAULT + ol_reply + DEFAULT))
    assert len(recs) == 3
    kinds = [r.kind for r in dec.take_replies()]
    assert kinds == ["S", "O"]
    assert dec.stats.bytes_discarded == 0


def test_a_reply_lookalike_in_binary_data_does_not_stall() -> None:
    # '21S' followed by non-printable bytes cannot be a reply: decided at once
    dec = Decoder("2,1", format=Format.BINARY)
    data = b"21S\x00\x01" + _stream(Format.BINARY, "2,1", 4, (1,))
    recs = run(dec, bytewise(data))
    assert len(recs) == 4


def test_read_time_is_back_dated_to_the_first_byte() -> None:
    dec = Decoder("2,4,1", byte_time=0.001)
    # one record split over two reads: its time is the first read's, minus the bytes after
    # its first byte in that read
    a, b = DEFAULT[:20], DEFAULT[20:] + DEFAULT
    assert dec.feed(a, t=10.0) == []
    r1, r2 = dec.feed(b, t=11.0)
    assert r1.t == pytest.approx(10.0 - 19 * 0.001)
    # r2 starts at stream offset 47; the second read holds offsets 20..93
    assert r2.t == pytest.approx(11.0 - (93 - 47) * 0.001)
    assert dec.feed(DEFAULT)[0].t is None


def test_table_equals_records() -> None:
    data = _damage(_stream(Format.ASCII, "2,4,1", 60), 47)
    d1, d2 = Decoder(units=Units.CM), Decoder(units=Units.CM)
    recs = run(d1, [data])
    table = d2.feed_table(data, t=5.0)
    assert len(table) == len(recs)
    assert table.station.tolist() == [r.station for r in recs]
    assert np.array_equal(table.get("position"), np.array([r.position for r in recs]))
    assert np.array_equal(table.get("euler"), np.array([r.euler for r in recs]))
    assert table.offset.tolist() == [r.offset for r in recs]
    assert (table.t <= 5.0).all()
    assert d1.stats == d2.stats


def test_reset_discards_and_anchors() -> None:
    dec = Decoder()
    dec.feed(DEFAULT[:30])
    assert dec.pending == 30
    dec.reset()
    assert dec.pending == 0
    assert dec.stats.bytes_discarded == 30
    assert dec.feed(DEFAULT)[0].raw == DEFAULT


def test_flush_rejects_an_incomplete_record() -> None:
    dec = Decoder()
    assert dec.feed(DEFAULT + DEFAULT[:20]) != []
    assert dec.flush() == []
    assert dec.stats.rejected["incomplete"] == 1


def test_implausible_binary_values_are_rejected() -> None:
    rf = RecordFormat(OutputList((2, 11, 1)), Format.BINARY)
    good = encode_record(1, [1, 2, 3, 1, 0, 0, 0], rf)
    # a quaternion that is not unit length
    bad = good[:15] + struct.pack("<f", 0.5) + good[19:]
    nan = good[:3] + struct.pack("<f", math.nan) + good[7:]
    recs, stats = decode_bytes(good + bad + nan + good, "2,11,1", format=Format.BINARY)
    assert [r.raw for r in recs] == [good, good]
    assert stats.rejected["implausible"] == 2


def test_configuration_errors_name_the_problem() -> None:
    with pytest.raises(OutputListError, match="unknown output-list item 9"):
        OutputList.parse("2,9,1")
    with pytest.raises(OutputListError, match="comma-separated"):
        OutputList.parse("2,x")
    with pytest.raises(OutputListError, match="only in binary"):
        RecordFormat(OutputList((18, 1)), Format.ASCII)
    with pytest.raises(OutputListError, match="stations are 1-4"):
        Decoder(stations=(5,))
    with pytest.raises(OutputListError, match="254"):
        RecordFormat(OutputList((61,) * 5), Format.ASCII)


# ------------------------------------------------------------------------------------
# encoding


ALL_LISTS = [
    ("2,3,4,5,6,7,11,16,1", Format.ASCII),
    ("2,3,4,5,6,7,11,16,1", Format.BINARY),
    ("52,53,54,55,61,1", Format.ASCII),
    ("56,57,1", Format.ASCII),
    ("52,54,61,50", Format.BINARY),
    ("18,19,20,1", Format.BINARY),
    ("0,2,0,0,11,1", Format.ASCII),
]


@pytest.mark.parametrize(("ol", "fmt"), ALL_LISTS)
def test_every_item_round_trips(ol: str, fmt: Format) -> None:
    data = _stream(fmt, ol, 12)
    recs, stats = decode_bytes(data, ol, format=fmt, units=Units.CM)
    assert len(recs) == 12
    assert stats.bytes_discarded == 0
    assert b"".join(r.raw for r in recs) == data
    assert all(r.encode() == r.raw for r in recs)


def test_ascii_fields_print_like_c_printf() -> None:
    rf = RecordFormat(OutputList((2, 11, 1)))
    # (a unit quaternion: the decoder rejects any other)
    b = encode_record(3, [-0.004, 999.99, -999.99, -1.0, 0.0, -0.00001, 0.0], rf)
    assert b == b"03   -0.00 999.99-999.99-1.0000 0.0000-0.0000 0.0000\r\n"
    (r,) = decode_bytes(b, "2,11,1", stations=(3,))[0]
    assert math.copysign(1, r.values[0]) == -1  # "-0.00" keeps its sign, so it re-encodes
    assert r.encode() == b


def test_extended_and_16_bit_fields() -> None:
    ext = RecordFormat(OutputList((52, 1)))
    assert encode_record(1, [12.345, -0.0, 1e-30], ext) == (
        b"01  1.23450E+01 -0.00000E+00  1.00000E-30 \r\n"
    )
    b16 = RecordFormat(OutputList((18, 1)), Format.BINARY, Units.INCHES)
    rec = encode_record(1, [10.0, -10.0, 0.0], b16)
    assert rec[3] & 0x80
    assert not rec[5] & 0x80
    (r,) = decode_bytes(rec, "18,1", format=Format.BINARY)[0]
    assert r.position == pytest.approx((10.0, -10.0, 0.0), abs=118.11 / 8192)


@pytest.mark.parametrize(
    ("values", "match"),
    [
        ([-1000.0, 0, 0, 0, 0, 0], "does not fit"),
        ([math.nan, 0, 0, 0, 0, 0], "not finite"),
        ([0, 0, 0], "needs 6 values"),
    ],
)
def test_encode_errors(values: list[float], match: str) -> None:
    with pytest.raises(EncodeError, match=match):
        encode_record(1, values, RecordFormat(OutputList((2, 4, 1)), units=Units.CM))
    with pytest.raises(EncodeError, match="station"):
        encode_record(5, [0] * 6, RecordFormat())


def test_commands() -> None:
    c = Commands()
    assert c.output_list(2, OutputList((2, 4, 1))) == b"O2,2,4,1\r"
    assert c.read_output_list(3) == b"O3\r"
    assert c.station_state(1, False) == b"l1,0\r"
    assert Commands(b"\r\n").read_station_state(1) == b"l1\r\n"
    assert c.hemisphere(1, 0, 0, 1) == b"H1,0,0,1\r"
    assert (Commands.stop, Commands.continuous, Commands.reinitialise) == (b"c", b"C", b"\x19")
    assert Commands.data_format(Format.BINARY) == b"f"
    assert Commands.units(Units.CM) == b"u"


def test_reply_encoders_and_parsers_agree() -> None:
    def reply(raw: bytes) -> Reply:
        dec = Decoder()
        dec.feed(raw)
        (r,) = dec.take_replies()
        return r

    st = reply(
        encode_status(
            station=2, fmt=Format.BINARY, units=Units.CM, continuous=True, system_id="lab tracker"
        )
    )
    s = parse_status(st)
    assert s.binary
    assert s.metric
    assert s.continuous
    assert s.system_id == "lab tracker"
    assert parse_station_states(reply(encode_station_states(1, [True, False, True, True]))) == (
        True,
        False,
        True,
        True,
    )
    assert parse_output_list_reply(reply(b"21O 2 4 1\r\n")) == OutputList((2, 4, 1))
    assert parse_output_list_reply(
        reply(encode_output_list_reply(1, OutputList((52, 61, 50))))
    ) == (OutputList((52, 61, 50)))
    err = reply(encode_error_reply("O:,40,2,4,1", -1))
    assert err.kind == "E"
    assert "EC -1" in err.body
    with pytest.raises(ReplyError, match="station-state"):
        parse_station_states(err)
    with pytest.raises(ReplyError, match="55 bytes"):
        parse_status(Reply("S", 1, "3F0", b"21S3F0\r\n"))


def test_feeding_many_chunks_at_once_is_the_same_as_one_by_one() -> None:
    data = _damage(_stream(Format.ASCII, "2,4,1", 80), 47)
    chunks = [(p, 100.0 + i) for i, p in enumerate(odd_chunks(data))]
    one, many = Decoder(byte_time=1e-4), Decoder(byte_time=1e-4)
    a = [r for p, t in chunks for r in one.feed(p, t)] + one.flush()
    b = many.feed_many(chunks[:7]) + many.feed_many(chunks[7:]) + many.flush()
    assert [(r.raw, r.t, r.offset) for r in a] == [(r.raw, r.t, r.offset) for r in b]
    assert one.stats == many.stats
    table = Decoder(byte_time=1e-4).feed_table_many(chunks)
    assert table.t.tolist() == [r.t for r in a if r.offset < table.offset[-1] + 1]
    # the same reads as columns (how a capture is replayed), timed, or partly untimed
    data = [p for p, _ in chunks]
    sizes = np.array([len(p) for p in data], dtype=np.int64)
    for times in (
        [t for _, t in chunks],
        [math.nan if i % 3 else t for i, (_, t) in enumerate(chunks)],
    ):
        ref, cols = Decoder(byte_time=1e-4), Decoder(byte_time=1e-4)
        want = RecordTable.concatenate(
            [ref.feed_table_many(list(zip(data, times, strict=True))), ref.flush_table()], ref.units
        )
        got = RecordTable.concatenate(
            [
                cols.feed_table_reads(b"".join(data[:9]), sizes[:9], np.array(times[:9])),
                cols.feed_table_reads(b"".join(data[9:]), sizes[9:], np.array(times[9:])),
                cols.flush_table(),
            ],
            cols.units,
        )
        for f in ("t", "station", "error", "offset"):
            assert np.array_equal(getattr(got, f), getattr(want, f), equal_nan=True), f
        assert got.quantities.keys() == want.quantities.keys()
        for k, v in want.quantities.items():
            assert np.array_equal(got.quantities[k], v), k
        assert ref.stats == cols.stats
    with pytest.raises(ValueError, match="sizes adding up to 3 bytes for 4 bytes"):
        Decoder().feed_table_reads(b"abcd", np.array([1, 2]))


def test_read_times_never_go_backwards() -> None:
    # a burst of records read late is back-dated, but never before what came already
    dec = Decoder(byte_time=0.001)
    (r1,) = dec.feed(DEFAULT, t=10.0)
    burst = dec.feed(DEFAULT * 5, t=10.01)
    times = [r1.t] + [r.t for r in burst]
    assert times == sorted(times)
    assert burst[0].t == r1.t == pytest.approx(10.0 - 46 * 0.001)
    assert burst[-1].t == pytest.approx(10.01 - 46 * 0.001)
