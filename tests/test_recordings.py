"""The CSV recording contract: reading, refusing bad input, writing, round trips; raw
captures as recordings."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from streamprim.errors import RecordingError, StreamprimError
from streamprim.recordings import (
    Recording,
    format_recording,
    parse_recording,
    read_recording,
    write_recording,
)

GOOD = """\
# units=cm
# subject=s01
t,station,x,y,z
0.0,1,1.0,2.0,3.0
0.0083,2,4.0,5.0,6.0
0.0333,1,1.5,2.5,3.5
0.0417,2,4.5,5.5,6.5
"""


def write(tmp_path: Path, text: str, name: str = "rec.csv") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def make_recording(
    n_frames: int = 5, stations: int = 4, kind: str | None = None, seed: int = 0
) -> Recording:
    rng = np.random.default_rng(seed)
    m = n_frames * stations
    t = np.repeat(np.arange(n_frames) / 30.0, stations) + np.tile(
        np.arange(stations) / 120.0, n_frames
    )
    ori = None
    if kind == "euler":
        ori = rng.uniform(-180, 180, (m, 3))
    elif kind == "quaternion":
        q = rng.normal(size=(m, 4))
        ori = q / np.linalg.norm(q, axis=1, keepdims=True)
    return Recording(
        t=t,
        station=np.tile(np.arange(1, stations + 1), n_frames).astype(np.int8),
        xyz=rng.normal(0, 30, (m, 3)),
        orientation=ori,
        orientation_kind=kind,  # type: ignore[arg-type]
        metadata={"subject": "s03", "note": "a b c"},
    )


def assert_same(a: Recording, b: Recording) -> None:
    assert np.array_equal(a.t, b.t)
    assert np.array_equal(a.station, b.station)
    assert a.station.dtype == b.station.dtype == np.int8
    assert np.array_equal(a.xyz, b.xyz)
    assert a.orientation_kind == b.orientation_kind
    if a.orientation is None:
        assert b.orientation is None
    else:
        assert b.orientation is not None
        assert np.array_equal(a.orientation, b.orientation)


# ---------------------------------------------------------------------------- good input


def test_reads_a_good_file_and_groups_frames(tmp_path: Path) -> None:
    rec = read_recording(write(tmp_path, GOOD))
    assert len(rec) == 4
    assert rec.stations == 2
    assert rec.metadata == {"units": "cm", "subject": "s01"}
    assert rec.skipped == 0
    assert rec.orientation is None
    fr = rec.frames()
    assert len(fr) == 2
    assert fr.positions.shape == (2, 2, 3)
    np.testing.assert_array_equal(fr.t, [0.0, 0.0333])
    np.testing.assert_array_equal(fr.station_t, [[0.0, 0.0083], [0.0333, 0.0417]])
    np.testing.assert_array_equal(fr.positions[1, 1], [4.5, 5.5, 6.5])


def test_inches_are_converted_to_cm(tmp_path: Path) -> None:
    rec = read_recording(write(tmp_path, GOOD.replace("units=cm", "units=in")))
    np.testing.assert_allclose(rec.xyz[0], [2.54, 5.08, 7.62])
    assert rec.metadata["units"] == "cm"
    assert rec.metadata["converted_from"] == "in"
    # written back it is a cm file that reads the same
    out = tmp_path / "back.csv"
    write_recording(out, rec)
    assert "# units=cm" in out.read_text()
    assert_same(read_recording(out), rec)


def test_units_default_to_cm_and_other_units_work(tmp_path: Path) -> None:
    rec = read_recording(write(tmp_path, GOOD.replace("# units=cm\n", "")))
    assert rec.xyz[0, 0] == 1.0
    rec = read_recording(write(tmp_path, GOOD.replace("units=cm", "units=mm")))
    np.testing.assert_allclose(rec.xyz[0], [0.1, 0.2, 0.3])


def test_comments_blank_lines_crlf_and_bom(tmp_path: Path) -> None:
    text = "\ufeff" + GOOD.replace("\n", "\r\n")
    lines = text.split("\r\n")
    lines.insert(5, "# a comment in the middle")
    lines.insert(6, "")
    lines.insert(3, "   ")
    rec = read_recording(write(tmp_path, "\r\n".join(lines)))
    assert len(rec) == 4
    assert rec.metadata["subject"] == "s01"


def test_header_is_case_and_space_tolerant(tmp_path: Path) -> None:
    rec = read_recording(write(tmp_path, GOOD.replace("t,station,x,y,z", "T, Station ,X,Y,Z")))
    assert len(rec) == 4


def test_orientation_columns(tmp_path: Path) -> None:
    text = "t,station,x,y,z,azimuth,elevation,roll\n0,1,1,2,3,10,20,30\n"
    rec = read_recording(write(tmp_path, text))
    assert rec.orientation_kind == "euler"
    assert rec.orientation is not None
    np.testing.assert_array_equal(rec.orientation, [[10, 20, 30]])
    text = "t,station,x,y,z,q0,q1,q2,q3\n0,1,1,2,3,1,0,0,0\n"
    rec = read_recording(write(tmp_path, text))
    assert rec.orientation_kind == "quaternion"
    assert rec.frames().orientation is not None


def test_header_only_is_an_empty_recording(tmp_path: Path) -> None:
    rec = read_recording(write(tmp_path, "t,station,x,y,z\n"))
    assert len(rec) == 0
    assert len(rec.frames()) == 0


# ---------------------------------------------------------------------------- bad input


BAD_CASES = [
    # (name, text, line, field, words in the message)
    ("empty", "", None, None, ["no header"]),
    ("comments only", "# units=cm\n", None, None, ["no header"]),
    ("data first", "0,1,1,2,3\n", 1, None, ["no header", "0,1,1,2,3"]),
    ("wrong header", "time,station,x,y,z\n0,1,1,2,3\n", 1, None, ["wrong header", "time"]),
    ("missing column", "t,station,x,y\n0,1,1,2\n", 1, None, ["wrong columns", "4 columns"]),
    ("wrong column", "t,station,x,y,w\n", 1, "w", ["wrong columns"]),
    ("half orientation", "t,station,x,y,z,azimuth\n", 1, None, ["wrong columns"]),
    ("extra column", "t,station,x,y,z,speed\n", 1, "speed", ["wrong columns"]),
    (
        "short row",
        "t,station,x,y,z\n0,1,1,2,3\n0.1,2,1,2\n",
        3,
        None,
        ["expected 5 fields", "got 4"],
    ),
    ("long row", "t,station,x,y,z\n0,1,1,2,3,4\n", 2, None, ["expected 5 fields", "got 6"]),
    ("not a number", "t,station,x,y,z\n0,1,1,abc,3\n", 2, "y", ["not a number", "'abc'"]),
    ("empty field", "t,station,x,y,z\n0,1,,2,3\n", 2, "x", ["not a number"]),
    ("underscore", "t,station,x,y,z\n0,1,1_0,2,3\n", 2, "x", ["not a number", "1_0"]),
    ("nan", "t,station,x,y,z\n0,1,1,2,nan\n", 2, "z", ["NaN or infinity", "nan"]),
    ("inf time", "t,station,x,y,z\n0,1,1,2,3\ninf,1,1,2,3\n", 3, "t", ["NaN or infinity", "inf"]),
    ("station 0", "t,station,x,y,z\n0,0,1,2,3\n", 2, "station", ["1..4", "got 0"]),
    ("station 5", "t,station,x,y,z\n0,5,1,2,3\n", 2, "station", ["1..4", "got 5"]),
    ("station 1.5", "t,station,x,y,z\n0,1.5,1,2,3\n", 2, "station", ["integer", "1.5"]),
    (
        "backwards",
        "t,station,x,y,z\n0,1,1,2,3\n0.1,1,1,2,3\n0.05,1,1,2,3\n",
        4,
        "t",
        ["backwards", "0.05", "0.1"],
    ),
    (
        "station missing",
        "t,station,x,y,z\n0,1,0,0,0\n0,2,0,0,0\n0,3,0,0,0\n1,1,0,0,0\n1,3,0,0,0\n2,1,0,0,0\n"
        "2,2,0,0,0\n2,3,0,0,0\n",
        5,
        "station",
        ["[1, 3]", "station 2 missing"],
    ),
    (
        "first station missing",
        "t,station,x,y,z\n0,2,0,0,0\n0,3,0,0,0\n1,1,0,0,0\n1,2,0,0,0\n1,3,0,0,0\n",
        2,
        "station",
        ["station 1 missing"],
    ),
    (
        "cut short",
        "t,station,x,y,z\n0,1,0,0,0\n0,2,0,0,0\n1,1,0,0,0\n",
        4,
        "station",
        ["station 2 missing", "cut short"],
    ),
    (
        "declared stations",
        "# stations=3\nt,station,x,y,z\n0,1,0,0,0\n0,2,0,0,0\n",
        3,
        "station",
        ["station 3 missing"],
    ),
    ("bad units", "# units=furlong\nt,station,x,y,z\n", 1, "units", ["unknown units", "furlong"]),
    ("bad stations", "# stations=9\nt,station,x,y,z\n", None, "stations", ["stations='9'"]),
]


@pytest.mark.parametrize(
    ("text", "line", "field", "words"),
    [c[1:] for c in BAD_CASES],
    ids=[c[0] for c in BAD_CASES],
)
def test_bad_input_is_refused_with_file_line_field_and_value(
    tmp_path: Path, text: str, line: int | None, field: str | None, words: list[str]
) -> None:
    p = write(tmp_path, text)
    with pytest.raises(RecordingError) as info:
        read_recording(p)
    err = info.value
    assert isinstance(err, StreamprimError)
    assert err.path == str(p)
    assert str(p) in str(err)
    assert err.line == line
    if line is not None:
        assert f"line {line}" in str(err)
    assert err.field == field
    for w in words:
        assert w in str(err), (w, str(err))


def test_a_bad_line_deep_in_a_large_file_is_located(tmp_path: Path) -> None:
    rec = make_recording(n_frames=3000)
    text = format_recording(rec).splitlines()
    # line numbers are 1-based: "# units", 2 metadata lines, header, then rows
    row = 7777
    parts = text[3 + row].split(",")
    parts[3] = "12.5cm"
    text[3 + row] = ",".join(parts)
    p = write(tmp_path, "\n".join(text))
    with pytest.raises(RecordingError, match=r"line 7781, field 'y': not a number: '12.5cm'"):
        read_recording(p)


def test_missing_file_and_binary_garbage(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="cannot read"):
        read_recording(tmp_path / "nope.csv")
    p = tmp_path / "bin.csv"
    p.write_bytes(b"t,station,x,y,z\n0,1,\xff\xfe,2,3\n")
    with pytest.raises(RecordingError, match=r"line 2.*not UTF-8"):
        read_recording(p)


# ---------------------------------------------------------------------------- skip_bad


def test_skip_bad_drops_and_counts_each_bad_line(tmp_path: Path) -> None:
    text = (
        "t,station,x,y,z\n"
        "0.0,1,0,0,0\n0.0,2,0,0,0\n"  # good frame
        "0.1,1,0,nan,0\n0.1,2,0,0,0\n"  # NaN: line dropped, its frame is then incomplete
        "0.2,1,0,0,0\n0.2,2,0,0,0\n"  # good
        "0.3,1,x,0,0\n"  # not a number
        "0.4,1,0,0,0\n0.4,7,0,0,0\n0.4,2,0,0,0\n"  # station 7 dropped; frame survives
        "0.35,1,0,0,0\n"  # backwards
        "0.5,1,0,0,0\n0.5,2,0,0,0\n"  # good
        "0.6,1,0,0,0\n"  # cut short
    )
    p = write(tmp_path, text)
    with pytest.raises(RecordingError):
        read_recording(p)
    rec = read_recording(p, skip_bad=True)
    fr = rec.frames()
    np.testing.assert_array_equal(fr.t, [0.0, 0.2, 0.4, 0.5])
    # nan, its orphaned station 2, 'x', station 7, backwards, cut short
    assert rec.skipped == 6
    assert len(rec) == 8


def test_skip_bad_on_a_good_file_skips_nothing(tmp_path: Path) -> None:
    rec = read_recording(write(tmp_path, GOOD), skip_bad=True)
    assert rec.skipped == 0
    assert len(rec) == 4


def test_skip_bad_wrong_field_count_and_logs(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    text = "t,station,x,y,z\n0,1,0,0,0\n0.1,1,0,0\n0.2,1,0,0,0\n"
    rec = read_recording(write(tmp_path, text), skip_bad=True)
    assert rec.skipped == 1
    np.testing.assert_array_equal(rec.t, [0.0, 0.2])
    assert "skipped 1 bad line" in caplog.text
    assert "line 3" in caplog.text


def test_skip_bad_does_not_excuse_a_bad_header(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="wrong header"):
        read_recording(write(tmp_path, "a,b,c,d,e\n0,1,0,0,0\n"), skip_bad=True)


# ---------------------------------------------------------------------------- writing


@pytest.mark.parametrize("kind", [None, "euler", "quaternion"])
def test_write_read_round_trip_is_exact(tmp_path: Path, kind: str | None) -> None:
    rec = make_recording(n_frames=50, kind=kind)
    p = tmp_path / "r.csv"
    write_recording(p, rec)
    back = read_recording(p)
    assert_same(rec, back)
    assert back.metadata == {"units": "cm", **rec.metadata}
    np.testing.assert_array_equal(back.frames().positions, rec.frames().positions)


def test_writer_refuses_what_the_reader_would_refuse(tmp_path: Path) -> None:
    rec = make_recording(n_frames=3)
    xyz = rec.xyz.copy()
    xyz[5, 1] = np.nan
    bad = Recording(t=rec.t, station=rec.station, xyz=xyz)
    with pytest.raises(RecordingError, match="NaN"):
        write_recording(tmp_path / "x.csv", bad)
    assert not (tmp_path / "x.csv").exists()
    short = Recording(t=rec.t[:-1], station=rec.station[:-1], xyz=rec.xyz[:-1])
    with pytest.raises(RecordingError, match="station 4 missing"):
        write_recording(tmp_path / "x.csv", short)
    with pytest.raises(RecordingError, match="metadata"):
        write_recording(
            tmp_path / "x.csv",
            Recording(t=rec.t, station=rec.station, xyz=rec.xyz, metadata={"a=b": "c"}),
        )
    with pytest.raises(RecordingError, match="shape"):
        Recording(t=rec.t, station=rec.station, xyz=rec.xyz[:, :2])


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@st.composite
def recordings(draw: st.DrawFn) -> Recording:
    s = draw(st.integers(1, 4))
    n = draw(st.integers(0, 12))
    kind = draw(st.sampled_from([None, "euler", "quaternion"]))
    m = n * s
    dt = draw(st.lists(st.floats(0, 1e3, allow_nan=False), min_size=m, max_size=m))
    t0 = draw(st.floats(-1e6, 1e6, allow_nan=False))
    t = t0 + np.cumsum(np.array(dt, dtype=np.float64)) if m else np.zeros(0)
    xyz = np.array(draw(st.lists(finite, min_size=3 * m, max_size=3 * m))).reshape(m, 3)
    k = {None: 0, "euler": 3, "quaternion": 4}[kind]
    ori = np.array(draw(st.lists(finite, min_size=k * m, max_size=k * m))).reshape(m, k)
    meta = draw(
        st.dictionaries(
            st.text("abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=8).filter(
                lambda x: x != "units"
            ),
            st.text(
                st.characters(blacklist_categories=("Cc", "Cs", "Zs", "Zl", "Zp")), max_size=10
            ),
            max_size=3,
        )
    )
    return Recording(
        t=t,
        station=np.tile(np.arange(1, s + 1), n).astype(np.int8),
        xyz=xyz,
        orientation=ori if kind else None,
        orientation_kind=kind,  # type: ignore[arg-type]
        metadata=meta,
    )


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(recordings())
def test_round_trip_property(rec: Recording) -> None:
    text = format_recording(rec)
    back = parse_recording(text, position_limit_cm=math.inf)  # any double round-trips
    assert_same(rec, back)
    assert {k: v for k, v in back.metadata.items() if k != "units"} == rec.metadata
    if len(rec):
        assert len(back.frames()) == len(rec) // rec.stations


def test_frames_of_a_hand_made_recording_report_missing_station() -> None:
    rec = make_recording(n_frames=4)
    keep = np.ones(len(rec), dtype=bool)
    keep[6] = False  # station 3 of frame 2
    cut = Recording(t=rec.t[keep], station=rec.station[keep], xyz=rec.xyz[keep])
    with pytest.raises(RecordingError, match=r"row 4 .*station 3 missing"):
        cut.frames()


@pytest.mark.parametrize(
    ("early", "line", "field"),
    [
        ("0.02,1,nan,0,0", 4, "x"),  # NaN before an unparsable line
        ("0.0,1,0,0,0", 4, "t"),  # time backwards before it
        ("0.02,2,0,0,0", 4, "station"),  # station 2 twice: a frame with station 1 missing
    ],
)
def test_the_first_bad_line_is_reported_whatever_its_kind(
    tmp_path: Path, early: str, line: int, field: str
) -> None:
    text = (
        "t,station,x,y,z\n0.0,1,0,0,0\n0.01,2,0,0,0\n" + early + "\n0.03,1,0,0,0\n0.04,2,oops,0,0\n"
    )
    with pytest.raises(RecordingError) as info:
        read_recording(write(tmp_path, text))
    assert (info.value.line, info.value.field) == (line, field)


def test_a_capture_keeps_the_rows_of_its_complete_frames_only(tmp_path: Path) -> None:
    # a 4-station capture with records missing here and there: the recording made of it
    # holds exactly the rows of the complete frames, in order, and counts the others
    from streamprim.captures import read_capture
    from streamprim.recordings import Recording, group_stations
    from streamprim.service.sources import write_capture_of

    rng = np.random.default_rng(7)
    n = 4 * 60
    keep = np.ones(n, bool)
    keep[[0, 5, 6, 17, 130, 131, 132, 133, 239]] = False
    rec = Recording(
        t=(np.arange(n) / 120.0)[keep],
        station=np.tile(np.arange(1, 5), 60)[keep],
        # an arm's motion (a random walk): a jump beyond what an arm does is left out
        xyz=np.round(np.cumsum(rng.normal(0.0, 0.3, (n, 3)), axis=0), 2)[keep],
    )
    path = tmp_path / "gaps.capture"
    write_capture_of(rec, path, chunk_records=3)
    got, left, _ = read_capture(path)
    g = group_stations(rec.station, 4)
    rows = [i for a, b, ok in zip(g.starts, g.ends, g.complete, strict=True) if ok
            for i in range(a, b)]  # fmt: skip
    assert len(got) == len(rows) == 4 * 55
    assert np.array_equal(got.station, rec.station[rows])
    assert np.allclose(got.xyz, rec.xyz[rows], atol=0.006)  # the ASCII record's 2 decimals
    assert left == {"flagged": 0, "jumps": 0, "incomplete_frames": len(rec) - len(rows)}
