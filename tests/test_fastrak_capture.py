"""The raw-capture file format: written chunk by chunk, read back exactly, damage reported."""

from __future__ import annotations

import json
import math
from pathlib import Path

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
