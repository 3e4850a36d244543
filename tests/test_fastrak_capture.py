"""The raw-capture file format: written chunk by chunk, read back exactly, damage reported."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from fastrak.capture import (
    CHUNK,
    MAGIC,
    RX,
    TX,
    CaptureWriter,
    decode_capture,
    parse_capture,
    read_capture,
)
from fastrak.errors import CaptureError
from hypothesis import given, settings
from hypothesis import strategies as st

REC = b"01   10.00   0.00  -5.00  90.00   0.00 -45.00\r\n"


def test_chunks_and_times_round_trip(tmp_path: Path) -> None:
    p = tmp_path / "c.raw"
    with CaptureWriter(p, {"port": "/dev/x", "baud": 9600}) as w:
        w.write(b"S", 1.0, TX)
        w.write(REC[:10], 1.5)
        w.write(b"", 1.6)  # nothing to write: no chunk
        w.write(REC[10:], 2.25)
    assert (w.bytes_rx, w.bytes_tx) == (len(REC), 1)
    c = read_capture(p)
    assert c.metadata["port"] == "/dev/x"
    assert c.metadata["clock"] == "monotonic"
    assert "started_utc" in c.metadata
    assert [(ch.t, ch.data, ch.direction) for ch in c.chunks] == [
        (1.0, b"S", TX), (1.5, REC[:10], RX), (2.25, REC[10:], RX),
    ]  # fmt: skip
    assert c.rx_bytes == len(REC)
    assert not c.plain
    assert c.truncated_bytes == 0
    with pytest.raises(CaptureError, match="closed"):
        w.write(b"x", 3.0)


def test_a_cut_capture_reads_up_to_its_last_whole_chunk(tmp_path: Path) -> None:
    p = tmp_path / "c.raw"
    with CaptureWriter(p) as w:
        for i in range(3):
            w.write(REC, float(i))
    raw = p.read_bytes()
    c = parse_capture(raw[:-10])
    assert len(c.chunks) == 2
    assert c.truncated_bytes == CHUNK.size + len(REC) - 10


def test_a_plain_dump_is_one_chunk_without_a_time() -> None:
    c = parse_capture(REC * 3)
    assert c.plain
    assert len(c.chunks) == 1
    assert math.isnan(c.chunks[0].t)


@pytest.mark.parametrize(
    ("raw", "match"),
    [
        (MAGIC + b"{not json\n", "not JSON"),
        (MAGIC + b"[1, 2]\n", "JSON object"),
        (MAGIC + b'{"a": 1}', "not terminated"),
        (MAGIC + b"{}\n" + CHUNK.pack(1.0, 1, 7) + b"x", "direction"),
    ],
)
def test_malformed_captures(raw: bytes, match: str) -> None:
    with pytest.raises(CaptureError, match=match):
        parse_capture(raw, path="bad.raw")


def test_unusable_settings_in_the_header(tmp_path: Path) -> None:
    p = tmp_path / "c.raw"
    p.write_bytes(MAGIC + json.dumps({"output_lists": {"1": "2,99"}}).encode() + b"\n")
    with pytest.raises(CaptureError, match="unusable setting"):
        decode_capture(p)
    with pytest.raises(CaptureError, match="cannot read"):
        read_capture(tmp_path / "none.raw")


def test_decoding_uses_the_header_and_the_overrides(tmp_path: Path) -> None:
    p = tmp_path / "c.raw"
    meta = {
        "format": "ascii",
        "units": "in",
        "stations": [1],
        "output_lists": {"1": "2,4,1"},
        "baud": 115200,
    }
    with CaptureWriter(p, meta) as w:
        w.write(REC + REC[:20], 10.0)
        w.write(REC[20:], 10.1)
    d = decode_capture(p)
    assert len(d.table) == 2
    assert d.timed
    assert d.t0 == pytest.approx(10.0 - 66 * 10 / 115200)
    assert d.table.t[0] == 0.0
    assert d.table.t[1] > 0
    assert d.table.get("position")[0].tolist() == [10.0, 0.0, -5.0]
    plain = tmp_path / "dump.raw"
    plain.write_bytes(REC * 2)
    d2 = decode_capture(plain, output_list="2,4,1")
    assert not d2.timed
    assert d2.table.t.tolist() == [0.0, 1 / 120]


def _walk(raw: bytes) -> tuple[list[tuple[float, bytes, int]], int]:
    """The format read the plain way, one header at a time (what parse_capture must agree
    with): the chunks and the truncated tail; ValueError at a bad direction byte."""
    pos = raw.index(b"\n", len(MAGIC)) + 1
    out = []
    while pos + CHUNK.size <= len(raw):
        t, n, d = CHUNK.unpack_from(raw, pos)
        if d not in (RX, TX):
            raise ValueError(pos + 12)
        if pos + CHUNK.size + n > len(raw):
            break
        out.append((t, raw[pos + CHUNK.size : pos + CHUNK.size + n], d))
        pos += CHUNK.size + n
    return out, len(raw) - pos


@settings(max_examples=150, deadline=None)
@given(
    chunks=st.lists(
        st.tuples(
            st.floats(allow_nan=True, allow_infinity=True),
            st.binary(max_size=40),
            st.sampled_from([RX, RX, RX, TX]),
        ),
        max_size=30,
    ),
    cut=st.integers(min_value=0, max_value=60),
    bad=st.none() | st.integers(min_value=0, max_value=29),
)
def test_the_chunks_are_found_as_a_plain_walk_finds_them(
    chunks: list[tuple[float, bytes, int]], cut: int, bad: int | None
) -> None:
    head = MAGIC + b'{"clock": "monotonic"}\n'
    raw = bytearray(head)
    for i, (t, data, d) in enumerate(chunks):
        raw += CHUNK.pack(t, len(data), 2 + i % 5 if i == bad else d) + data
    raw = bytes(raw[: max(len(raw) - cut, len(head))])  # cut short among the chunks
    try:
        want, tail = _walk(raw)
    except ValueError as exc:
        at = exc.args[0]
    else:
        at = None
    if at is not None:
        with pytest.raises(CaptureError, match="direction") as err:
            parse_capture(raw)
        assert err.value.offset == at
        return
    c = parse_capture(raw)
    got = [(ch.t, ch.data, ch.direction) for ch in c.chunks]
    assert len(got) == len(want)
    for (t1, d1, r1), (t2, d2, r2) in zip(got, want, strict=True):
        assert t1 == t2 or (math.isnan(t1) and math.isnan(t2))
        assert (d1, r1) == (d2, r2)
    assert c.truncated_bytes == tail
    data, sizes, times = c.received_columns()
    rx = [w for w in want if w[2] == RX]
    assert data == b"".join(w[1] for w in rx)
    assert sizes.tolist() == [len(w[1]) for w in rx]
    assert np.array_equal(times, np.array([w[0] for w in rx], np.float64), equal_nan=True)
    assert c.rx_bytes == len(data)


def test_the_compiled_walk_uses_the_formats_header_size() -> None:
    from fastrak.capturescan import HEAD

    assert CHUNK.size == HEAD
