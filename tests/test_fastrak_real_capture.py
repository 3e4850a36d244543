"""The decoder on 672,411 bytes a real FASTRAK sent (../shared/data/fastrak, faults included).

Counted by splitting on CR LF (the capture's README): 11,789 well-formed 55-byte lines and
7 damaged ones — a 16-byte stub, a 25- and a 40-byte line missing their middles, two
70-byte lines and a 100- and a 103-byte line where a record was cut off and the next one
ran into it. The decoder must give back all 11,789, plus the 4 intact records inside the
run-together lines, and none of the 7 damaged records.
"""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import numpy as np
import pytest
from fastrak.capture import decode_capture
from fastrak.codec import Decoder
from fastrak.outputlist import Units
from fastrak.records import Record

LIST = "0,2,0,0,11,1"
RECORD = re.compile(rb"01 {3}(?: *-?\d+\.\d\d){3} {2}(?:[ -]\d\.\d{4}){4}\r\n")


def _lines(data: bytes) -> list[tuple[int, bytes]]:
    out, pos = [], 0
    for line in data.split(b"\r\n")[:-1]:
        out.append((pos, line))
        pos += len(line) + 2
    return out


def _decode(data: bytes, pieces: list[bytes] | None = None) -> tuple[list[Record], Decoder]:
    dec = Decoder(LIST, units=Units.CM, stations=(1,))
    recs: list[Record] = []
    for p in pieces if pieces is not None else [data]:
        recs.extend(dec.feed(p))
    recs.extend(dec.flush())
    return recs, dec


_CACHE: dict[Path, tuple[bytes, tuple[list[Record], Decoder]]] = {}


def _cached(path: Path) -> tuple[bytes, tuple[list[Record], Decoder]]:
    if path not in _CACHE:
        data = path.read_bytes()
        _CACHE[path] = (data, _decode(data))
    return _CACHE[path]


@pytest.fixture
def capture(real_capture: Path) -> bytes:
    return _cached(real_capture)[0]


@pytest.fixture
def decoded(real_capture: Path) -> tuple[list[Record], Decoder]:
    return _cached(real_capture)[1]


def test_every_intact_record_is_decoded_and_no_damaged_one(
    capture: bytes, decoded: tuple[list[Record], Decoder]
) -> None:
    recs, dec = decoded
    lines = _lines(capture)
    intact = {off for off, line in lines if len(line) == 55}
    damaged = {off: line for off, line in lines if len(line) != 55}
    assert len(capture) == 672_411
    assert len(intact) == 11_789
    assert len(damaged) == 7
    offsets = {r.offset for r in recs}
    assert intact <= offsets
    # the other decoded records are the intact ones inside the run-together lines
    extra = sorted(offsets - intact)
    assert len(extra) == 4
    for off in extra:
        start = max(o for o in damaged if o <= off)
        assert len(damaged[start]) in (70, 100, 103)
        assert capture[off : off + 57].endswith(b"\r\n")
    assert not offsets & set(damaged)  # no damaged record emitted
    assert len(recs) == 11_793
    st = dec.stats
    assert st.rejected_total == 7
    assert st.rejected["truncated"] == 4
    assert st.rejected["malformed"] == 3
    assert st.bytes_discarded == sum(len(v) + 2 for v in damaged.values()) - 4 * 57
    assert st.bytes_discarded == 210
    assert st.flagged == {}


def test_no_record_has_wrong_values(decoded: tuple[list[Record], Decoder]) -> None:
    recs, _ = decoded
    # byte-exact device formatting, and the values are what the bytes say
    assert all(RECORD.fullmatch(r.raw) for r in recs)
    assert all(r.encode() == r.raw for r in recs)
    q = np.array([r.quaternion for r in recs])
    assert np.abs(np.linalg.norm(q, axis=1) - 1).max() < 2e-4
    # the arm moves smoothly at 120 Hz: no record jumps away from the next one (a shifted
    # field would turn 231.3 into 31.3, or a quaternion component into -12.64). Across a
    # damaged stretch time was lost, so only records that follow each other directly
    # are compared; each record recovered after damage is compared with its successor.
    p = np.array([r.position for r in recs])
    off = np.array([r.offset for r in recs])
    assert (np.diff(off) >= 57).all()
    step = np.abs(np.diff(p, axis=0)).max(axis=1)
    qstep = np.abs(np.diff(q, axis=0)).max(axis=1)
    assert step[np.diff(off) == 57].max() < 1.0
    assert qstep[np.diff(off) == 57].max() < 0.05
    after_damage = np.flatnonzero(np.diff(off) > 57) + 1
    assert len(after_damage) == 7
    assert step[after_damage].max() < 1.0
    assert qstep[after_damage].max() < 0.05


@pytest.mark.parametrize("how", ["halves", "4 KiB reads", "odd reads"])
def test_same_result_however_the_capture_is_read(
    capture: bytes, decoded: tuple[list[Record], Decoder], how: str
) -> None:
    if how == "halves":
        pieces = [capture[: len(capture) // 2], capture[len(capture) // 2 :]]
    elif how == "4 KiB reads":
        pieces = [capture[i : i + 4096] for i in range(0, len(capture), 4096)]
    else:
        rng = np.random.default_rng(1)
        cuts = np.sort(rng.integers(0, len(capture), 3000))
        edges = [0, *cuts.tolist(), len(capture)]
        pieces = [capture[a:b] for a, b in itertools.pairwise(edges)]
    ref, ref_dec = decoded
    got, dec = _decode(capture, pieces)
    assert [r.raw for r in got] == [r.raw for r in ref]
    assert dec.stats == ref_dec.stats


def test_one_byte_at_a_time_through_the_damage(capture: bytes) -> None:
    # four of the seven damaged lines lie in these 20 kB (cut at line starts); byte by
    # byte gives what the whole capture gives
    part = capture[626_997:646_989]
    ref, ref_dec = _decode(part)
    got, dec = _decode(part, [part[i : i + 1] for i in range(len(part))])
    assert [r.raw for r in got] == [r.raw for r in ref]
    assert dec.stats == ref_dec.stats
    assert ref_dec.stats.rejected_total == 4


def test_decode_capture_finds_the_station_and_assigns_tick_times(real_capture: Path) -> None:
    d = decode_capture(real_capture, output_list=LIST, units=Units.CM)
    assert list(d.formats) == [1]
    assert len(d.table) == 11_793
    assert d.stats.rejected_total == 7
    assert not d.timed
    ticks = np.round(d.table.t * 120)
    assert np.allclose(d.table.t * 120, ticks)
    # one tick per record, and each damaged record keeps its tick
    assert ticks[-1] == 11_793 + 7 - 1
    assert (np.diff(ticks) == 2).sum() == 7
