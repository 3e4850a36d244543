"""Hostile bytes and files at the reader edge: each case a stranger (or a damaged cable) can
feed the capture reader, the FASTRAK decoder and the CSV reader, with the behaviour a user
relies on: one clear error naming what and where, damage counted, never a wrong value.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from fastrak import codec
from fastrak.capture import MAGIC, decode_capture, parse_capture
from fastrak.codec import Decoder, decode_bytes, encode_record
from fastrak.errors import CaptureError
from fastrak.outputlist import Format, OutputList, RecordFormat, Units
from fastrak.records import Record

from streamprim.captures import decoded_to_recording, read_capture
from streamprim.errors import RecordingError
from streamprim.recordings import parse_recording

REAL_LIST = "0,2,0,0,11,1"

# -------------------------------------------------------------------------------------
# the capture header


def _capture(header: bytes) -> bytes:
    return MAGIC + header + b"\n"


@pytest.mark.parametrize("baud", [0, -9600, 1.5, True, "fast", 10**30])
def test_capture_header_with_an_impossible_baud_rate_is_a_clear_error(baud: object) -> None:
    cap = parse_capture(_capture(json.dumps({"clock": "monotonic", "baud": baud}).encode()))
    with pytest.raises(CaptureError, match="baud"):
        decode_capture(cap)


def test_capture_header_nested_deeply_is_a_clear_error() -> None:
    with pytest.raises(CaptureError, match="nested 20000 deep"):
        parse_capture(_capture(b"[" * 20_000 + b"]" * 20_000))
    with pytest.raises(CaptureError, match="nested 5000 deep"):
        parse_capture(_capture(b'{"a": ' * 5_000 + b"1" + b"}" * 5_000))
    with pytest.raises(CaptureError, match="longer than"):
        parse_capture(_capture(b"[" * 100_000 + b"]" * 100_000))
    # brackets inside strings are text, not nesting
    cap = parse_capture(_capture(json.dumps({"note": "[[[[" * 100}).encode()))
    assert cap.metadata["note"].startswith("[[[[")


def test_capture_header_too_long_is_a_clear_error() -> None:
    big = json.dumps({"clock": "monotonic", "note": "x" * (1 << 20)}).encode()
    with pytest.raises(CaptureError, match="header line"):
        parse_capture(_capture(big))


def test_capture_header_errors_become_recording_errors_naming_the_file(tmp_path: Path) -> None:
    p = tmp_path / "bad.raw"
    p.write_bytes(_capture(json.dumps({"baud": 0}).encode()))
    with pytest.raises(RecordingError, match=r"bad\.raw.*baud") as exc:
        read_capture(p)
    assert str(exc.value).count("bad.raw") == 1  # named once


# -------------------------------------------------------------------------------------
# the resync stays linear and cheap on pathological input


class _CheckCounter:
    """Counts the decoder's vectorised validations (each costs a fixed ~50 µs)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.calls = 0
        orig = codec._Layout.check

        def counted(lay: codec._Layout, R: codec.U8, *, precise: bool = False) -> object:
            self.calls += 1
            return orig(lay, R, precise=precise)

        monkeypatch.setattr(codec._Layout, "check", counted)


@pytest.mark.parametrize("junk", [b"01 ", b"01 0", b"011 ", b"01A-0.00"])
def test_resync_on_headers_without_records_checks_them_in_bulk(
    monkeypatch: pytest.MonkeyPatch, junk: bytes
) -> None:
    counter = _CheckCounter(monkeypatch)
    data = junk * (60_000 // len(junk))
    recs, stats = decode_bytes(data, REAL_LIST, units=Units.CM)
    assert recs == []
    assert stats.bytes_discarded == len(data)
    # one validation per candidate header made 20,000 calls (0.75 s for 60 kB)
    assert counter.calls < 40


def test_records_each_followed_by_a_false_header_are_not_checked_one_call_each(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    counter = _CheckCounter(monkeypatch)
    fmt = RecordFormat(OutputList.parse(REAL_LIST), Format.ASCII, Units.CM)
    good = encode_record(1, (1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0), fmt)
    recs, stats = decode_bytes((good + b"01 ") * 1000, REAL_LIST, units=Units.CM)
    assert len(recs) == 1000
    assert stats.rejected["truncated"] == 999
    assert counter.calls < 40  # a bulk check after every record made 2,000


def test_garbage_that_makes_a_reply_header_never_swallows_the_record_after_it() -> None:
    # '2 Q' + an ASCII record + CR LF has the shape of a numeric read-back reply: the
    # record must come out, the reply must not
    rec2 = encode_record(1, (71.48, -93.28, 45.93, -116.12, 64.65, 14.84), ASCII_E)
    rec1 = encode_record(1, (27.39, -46.04, -91.81, -173.08, 55.76, 147.77), ASCII_E)
    for junk in (b"2 Q", b"2 V", b"2 X", b"21A"):
        dec = Decoder("2,4,1", units=Units.CM, stations=(1,))
        recs = dec.feed(rec1 + junk + rec2) + dec.flush()
        assert [r.raw for r in recs] == [rec1, rec2], junk
        assert dec.take_replies() == []
    # a real reply is still one
    dec = Decoder("2,4,1", units=Units.CM, stations=(1,))
    recs = dec.feed(rec1 + b"2 V 1.50, 2.00\r\n" + rec2) + dec.flush()
    assert len(recs) == 2
    assert [r.body for r in dec.take_replies()] == [" 1.50, 2.00"]


def test_resync_work_does_not_depend_on_how_the_junk_is_fed(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    fmt = RecordFormat(OutputList.parse(REAL_LIST), Format.ASCII, Units.CM)
    good = encode_record(1, (1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0), fmt)
    data = (b"01 " * 5000 + good * 3) * 4
    whole, st_whole = decode_bytes(data, REAL_LIST, units=Units.CM)
    dec = Decoder(REAL_LIST, units=Units.CM)
    pieces: list[Record] = []
    for i in range(0, len(data), 4096):
        pieces.extend(dec.feed(data[i : i + 4096]))
    pieces.extend(dec.flush())
    assert [r.raw for r in pieces] == [r.raw for r in whole] == [good] * 12
    assert dec.stats == st_whole


# -------------------------------------------------------------------------------------
# the ASCII decoder checks what the record says, not only its shape

ASCII_Q = RecordFormat(OutputList.parse(REAL_LIST), Format.ASCII, Units.CM)
ASCII_E = RecordFormat(OutputList.parse("2,4,1"), Format.ASCII, Units.CM)
GOOD_Q = b"01   -38.79   7.13  16.82   0.6716-0.3726-0.3203 0.5546\r\n"


def test_ascii_record_with_a_quaternion_far_from_unit_norm_is_rejected() -> None:
    bad = GOOD_Q.replace(b"0.6716", b"9.6716")  # one flipped digit: norm 9.7
    recs, stats = decode_bytes(GOOD_Q + bad + GOOD_Q, REAL_LIST, units=Units.CM)
    assert [r.raw for r in recs] == [GOOD_Q, GOOD_Q]
    assert stats.rejected["implausible"] == 1


def test_ascii_quaternion_check_holds_live_one_record_at_a_time() -> None:
    dec = Decoder(REAL_LIST, units=Units.CM)
    out = []
    for rec in (GOOD_Q, GOOD_Q.replace(b"0.5546", b"0.9546"), GOOD_Q):
        out.extend(dec.feed(rec, t=0.0))
    out.extend(dec.flush())
    assert [r.raw for r in out] == [GOOD_Q, GOOD_Q]
    assert dec.stats.rejected["implausible"] == 1


@pytest.mark.parametrize(
    "values",
    [
        (10.0, 20.0, 30.0, 0.0, 95.0, 0.0),  # elevation beyond +-90
        (10.0, 20.0, 30.0, 181.5, 0.0, 0.0),  # azimuth beyond +-180
        (10.0, 20.0, 3000.0, 0.0, 0.0, 0.0),  # 30 m from the source
    ],
)
def test_ascii_record_with_angles_or_position_out_of_range_is_rejected(
    values: tuple[float, ...],
) -> None:
    good = encode_record(1, (10.0, 20.0, 30.0, 10.0, 20.0, 30.0), ASCII_E)
    bad = encode_record(1, values, ASCII_E)
    recs, stats = decode_bytes(good + bad + good, "2,4,1", units=Units.CM)
    assert [r.raw for r in recs] == [good, good]
    assert stats.rejected["implausible"] == 1


def test_an_extended_field_with_exponent_minus_zero_is_malformed() -> None:
    # printf writes 5.0 as 5.00000E+00; a flipped sign gives E-00, which it never prints
    # (found by the fuzz job: the record did not re-encode to its bytes)
    fmt = RecordFormat(OutputList.parse("52,1"), Format.ASCII, Units.CM)
    good = encode_record(1, (5.0, -2.5, 0.0), fmt)  # (no '01 ' inside: one rejection)
    assert b" 5.00000E+00 " in good
    bad = good.replace(b"5.00000E+00", b"5.00000E-00")
    recs, stats = decode_bytes(good + bad + good, "52,1", units=Units.CM)
    assert [r.raw for r in recs] == [good, good]
    assert stats.rejected["malformed"] == 1


# -------------------------------------------------------------------------------------
# damaged station digits never make a capture decode to nothing


def _flip_station_digits(data: bytes, n: int, seed: int) -> bytes:
    rng = np.random.default_rng(seed)
    # record starts only (after a CR LF): "01 " also occurs inside fields ("0.3201 0.55")
    heads = [i + 3 for i in range(len(data) - 4) if data[i : i + 5] == b"\r\n01 "]
    out = bytearray(data)
    for i in rng.choice(heads, size=n, replace=False).tolist():
        out[i] = ord(rng.choice([b"2", b"3", b"4"]))
    return bytes(out)


def test_a_few_damaged_station_digits_do_not_drop_the_real_station(real_capture: Path) -> None:
    clean = decode_capture(real_capture, output_list=REAL_LIST, units=Units.CM)
    clean_rec, _ = decoded_to_recording(clean)
    damaged = parse_capture(_flip_station_digits(real_capture.read_bytes(), 300, seed=3))
    dec = decode_capture(damaged, output_list=REAL_LIST, units=Units.CM)
    rec, left = decoded_to_recording(dec)
    assert tuple(dec.formats) == (1,)
    # a flipped digit in one of the capture's own damaged records makes no phantom
    assert 295 <= dec.phantom_records <= 300
    assert len(rec) == len(clean_rec) - dec.phantom_records
    # the decoder, given the real station, counts each as a damaged station digit
    assert dec.stats.rejected["station"] == dec.phantom_records
    assert left["incomplete_frames"] == 0
    # every row written is one the clean capture has, unchanged
    clean_rows = {tuple(r) for r in clean_rec.xyz.tolist()}
    assert all(tuple(r) in clean_rows for r in rec.xyz.tolist())


def test_a_record_of_an_unconfigured_station_is_counted_as_a_damaged_digit() -> None:
    # live, the decoder knows the stations: a phantom is skipped whole and counted (the
    # live source counts the decoder's rejections as faults)
    phantom = GOOD_Q[:1] + b"3" + GOOD_Q[2:]
    data = GOOD_Q + phantom + GOOD_Q
    recs, stats = decode_bytes(data, REAL_LIST, units=Units.CM, stations=(1,))
    assert [r.raw for r in recs] == [GOOD_Q, GOOD_Q]
    assert stats.rejected["station"] == 1
    assert stats.rejected_total == 1
    dec = Decoder(REAL_LIST, units=Units.CM, stations=(1,))
    one_by_one = [r for b in data for r in dec.feed(bytes([b]))] + dec.flush()
    assert [r.raw for r in one_by_one] == [GOOD_Q, GOOD_Q]
    assert dec.stats == stats


def test_phantom_headers_everywhere_are_checked_in_bulk(monkeypatch: pytest.MonkeyPatch) -> None:
    counter = _CheckCounter(monkeypatch)
    recs, stats = decode_bytes(b"02 " * 20_000, REAL_LIST, units=Units.CM, stations=(1,))
    assert recs == []
    assert stats.rejected["station"] == 0  # headers, not records
    assert counter.calls < 40


def test_a_second_real_station_is_kept_however_few_its_phantoms() -> None:
    fmt = RecordFormat(OutputList.parse("2,1"), Format.ASCII, Units.CM)
    frame = encode_record(1, (1.0, 2.0, 3.0), fmt) + encode_record(2, (4.0, 5.0, 6.0), fmt)
    data = bytearray(frame * 2000)
    for k in range(0, 40):  # 40 records of station 1 and 2 turned into station 3
        data[(k * 97 % 4000) * len(frame) // 2 + 1] = ord("3")
    dec = decode_capture(parse_capture(bytes(data)), output_list="2,1", units=Units.CM)
    assert tuple(dec.formats) == (1, 2)
    rec, left = decoded_to_recording(dec)
    assert dec.phantom_records == 40
    assert len(rec) == 2 * 2000 - 80  # each phantom costs its frame, nothing more
    assert left["incomplete_frames"] == 40


# -------------------------------------------------------------------------------------
# the CSV reader

HEAD = "t,station,x,y,z\n"


@pytest.mark.parametrize("value", ["1e5", "-3.5e4", "1e300"])
def test_csv_position_beyond_the_tracker_range_names_the_line(value: str) -> None:
    text = HEAD + "0.0,1,10,20,30\n" + f"0.01,1,10,{value},30\n" + "0.02,1,10,20,30\n"
    with pytest.raises(RecordingError, match=r"line 3.*'y'.*range") as exc:
        parse_recording(text, source="rec.csv")
    assert "rec.csv" in str(exc.value)
    rec = parse_recording(text, source="rec.csv", skip_bad=True)
    assert len(rec) == 2
    assert rec.skipped == 1
    assert np.abs(rec.xyz).max() == 30


def test_csv_position_range_is_configurable_and_in_cm() -> None:
    text = "# units=in\n" + HEAD + "0.0,1,10,20,200\n"  # 508 cm
    with pytest.raises(RecordingError, match="line 3"):
        parse_recording(text, position_limit_cm=300.0)
    assert parse_recording(text, position_limit_cm=600.0).xyz[0, 2] == pytest.approx(508.0)


def test_csv_default_range_accepts_a_large_room() -> None:
    text = HEAD + "0.0,1,-950,20,999.5\n"
    assert parse_recording(text).xyz[0, 0] == -950


@pytest.mark.parametrize("key", ["units=in", "stations=2"])
def test_csv_metadata_that_changes_the_data_after_data_lines_is_refused(key: str) -> None:
    text = "# units=cm\n" + HEAD + "0.0,1,10,20,30\n" + f"# {key}\n" + "0.1,1,10,20,30\n"
    with pytest.raises(RecordingError, match=r"line 4.*before the first data line"):
        parse_recording(text, source="rec.csv")
    with pytest.raises(RecordingError, match="line 4"):
        parse_recording(text, source="rec.csv", skip_bad=True)


def test_csv_other_comments_after_data_are_still_fine() -> None:
    text = HEAD + "0.0,1,10,20,30\n# note=pause here\n0.1,1,10,20,30\n"
    assert len(parse_recording(text)) == 2
    before = "# units=in\n" + HEAD + "0.0,1,10,20,30\n"
    assert parse_recording(before).xyz[0, 0] == pytest.approx(25.4)


# -------------------------------------------------------------------------------------
# a position that jumps further than an arm moves in one cycle


def _walk(n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(0.0, 0.3, (n, 3)), axis=0)


def test_a_lone_spike_is_left_out_and_the_sample_after_it_kept() -> None:
    from streamprim.stages.frames import JumpFilter

    t = np.arange(200) / 120.0
    xyz = _walk(200)
    xyz[50, 0] += 40.0  # a tens digit flipped
    xyz[120, 2] -= 12.0
    f = JumpFilter()
    ok = f.keep(t, np.ones(200, np.int8), xyz)
    assert np.flatnonzero(~ok).tolist() == [50, 120]
    assert f.rejected == 2


def test_after_a_real_jump_only_its_first_sample_is_lost() -> None:
    from streamprim.stages.frames import JumpFilter

    t = np.arange(100) / 120.0
    xyz = _walk(100)
    xyz[40:] += 80.0  # the receiver came back into range elsewhere
    ok = JumpFilter().keep(t, np.ones(100, np.int8), xyz)
    assert np.flatnonzero(~ok).tolist() == [40]


def test_the_jump_rule_is_per_station_and_the_same_sample_by_sample() -> None:
    from streamprim.stages.frames import JumpFilter

    n = 4 * 120
    st = np.tile(np.arange(1, 5, dtype=np.int8), 120)
    t = np.arange(n) / 120.0
    xyz = _walk(n) + 30.0 * st[:, None]  # stations 30 cm apart: no jump between them
    xyz[[101, 202, 303]] += [0.0, 55.0, 0.0]
    whole = JumpFilter().keep(t, st, xyz)
    f = JumpFilter()
    one_by_one = np.concatenate(
        [f.keep(t[i : i + 1], st[i : i + 1], xyz[i : i + 1]) for i in range(n)]
    )
    assert np.array_equal(whole, one_by_one)
    assert np.flatnonzero(~whole).tolist() == [101, 202, 303]


def test_decode_leaves_out_a_record_whose_tens_digit_was_flipped(real_capture: Path) -> None:
    data = bytearray(real_capture.read_bytes())
    clean = decode_capture(parse_capture(bytes(data)), output_list=REAL_LIST, units=Units.CM)
    clean_rec, clean_left = decoded_to_recording(clean)
    assert clean_left["jumps"] == 0  # the real capture moves like an arm
    # record 1000's x "-38.79"-like field: its tens digit changed by 3
    at = int(clean.table.offset[1000]) + 3 + 1 + 2  # header, space, two spaces of %7.2f
    assert chr(data[at]).isdigit()
    data[at] = ord(str((int(chr(data[at])) + 3) % 10))
    dec = decode_capture(parse_capture(bytes(data)), output_list=REAL_LIST, units=Units.CM)
    assert dec.stats.rejected_total == clean.stats.rejected_total  # well formed, in range
    rec, left = decoded_to_recording(dec)
    assert left["jumps"] == 1
    assert len(rec) == len(clean_rec) - 1
    assert rec.metadata["jumps_rejected"] == "1"


def _live_samples(url: str, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    import asyncio

    from streamprim.service.sources import LiveSource

    async def run() -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        agen = LiveSource(url, stations=2).chunks()
        chunks = []
        async for ch in agen:
            chunks.append(ch)
            if sum(len(c.t) for c in chunks) >= n:
                break
        await agen.aclose()
        return (
            np.concatenate([c.t for c in chunks]),
            np.concatenate([c.station for c in chunks]),
            np.concatenate([c.xyz for c in chunks]),
            sum(c.faults for c in chunks),
        )

    return asyncio.run(run())


def test_live_source_leaves_out_flipped_digits_that_jump_and_counts_them() -> None:
    # the emulator replaces one digit in 20 records; at 120 Hz an arm moves < 8.8 cm a
    # record, so a changed tens digit (10-90 cm) must not reach the stages
    from streamprim.stages.frames import JUMP_SLACK_CM, MAX_SPEED_CM_S, MIN_STEP_S

    url = "fastrak-sim://hostile-live?stations=2&faults=flip=0.05&seed=4&clock=virtual"
    t, st, xyz, faults = _live_samples(url, 1200)
    for s in (1, 2):
        m = st == s
        step = np.linalg.norm(np.diff(xyz[m], axis=0), axis=1)
        allowed = MAX_SPEED_CM_S * np.maximum(np.diff(t[m]), MIN_STEP_S) + JUMP_SLACK_CM
        assert (step <= allowed).all()
    assert faults >= 8  # about 60 flips, a quarter in a tens or hundreds digit


def _two_station_csv(frames: int, phantoms: dict[int, int]) -> tuple[str, list[int]]:
    """``frames`` frames of stations 1, 2; row i replaced by station phantoms[i]."""
    lines = [HEAD.strip()]
    xyz = _walk(2 * frames) + 20.0
    for i in range(2 * frames):
        s = phantoms.get(i, i % 2 + 1)
        x, y, z = xyz[i]
        lines.append(f"{i / 120.0!r},{s},{x:.2f},{y:.2f},{z:.2f}")
    return "\n".join(lines) + "\n", sorted(i + 2 for i in phantoms)  # 1-based, after header


def test_csv_a_few_rows_of_a_phantom_station_do_not_drop_every_frame() -> None:
    # 12 rows of station 2 damaged into 3 or 4 among 4000: without '# stations=' the
    # highest station used to be 4, and every real frame was incomplete
    phantoms = {i: 3 + (i % 3 == 0) for i in range(101, 3000, 250)}
    text, lines = _two_station_csv(2000, phantoms)
    with pytest.raises(RecordingError, match=r"station [34] is in only \d+ of 4000 rows") as exc:
        parse_recording(text, source="rec.csv")
    assert exc.value.line in lines
    assert exc.value.field == "station"
    rec = parse_recording(text, source="rec.csv", skip_bad=True)
    assert rec.stations == 2
    assert len(rec) == 4000 - 2 * len(phantoms)  # each phantom costs its frame only
    assert rec.skipped == 2 * len(phantoms)


def test_csv_a_declared_or_frequent_station_is_never_a_phantom() -> None:
    text, _ = _two_station_csv(2000, {})
    assert len(parse_recording("# stations=2\n" + text)) == 4000
    # a short recording: no station is rare enough to be damage
    short, _ = _two_station_csv(10, {3: 3})
    with pytest.raises(RecordingError, match=r"frame has stations \[1, 2, 3\]|missing") as exc:
        parse_recording(short)
    assert "damaged station number" not in str(exc.value)
