"""Property tests of the FASTRAK decoder (hypothesis).

* any bytes at all, cut anywhere: no exception, the same output however they are cut, and
  every record emitted re-encodes to exactly the bytes it was decoded from;
* a valid stream with records damaged by inserted or deleted bytes (at most one change a
  record) and garbage between records: every record emitted is one of the originals, in
  order — nothing is emitted with shifted fields — and the intact records are recovered:
  all of them in ASCII; in binary, where a record found after lost bytes needs the next
  header to confirm it, every intact record that directly follows a recovered one, or is
  directly followed by an intact header, or ends the stream.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from fastrak.codec import Decoder, encode_record
from fastrak.outputlist import ITEMS, Format, OutputList, RecordFormat, Units
from fastrak.records import Record
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

SETTINGS = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)

LISTS = [
    (Format.ASCII, "2,4,1"),
    (Format.ASCII, "0,2,0,0,11,1"),
    (Format.ASCII, "2,1"),
    (Format.ASCII, "52,11,1"),
    (Format.BINARY, "2,4,1"),
    (Format.BINARY, "2,11,1"),
    (Format.BINARY, "18,20,1"),
]

# the ASCII lists of fixed-point fields (extended precision, 52, takes the general path)
SHORT_LISTS = [(f, ol) for f, ol in LISTS if f is Format.ASCII and "52" not in ol.split(",")]


def decode_in_pieces(dec: Decoder, data: bytes, cuts: list[int]) -> list[Record]:
    edges = [0, *sorted({c % (len(data) + 1) for c in cuts}), len(data)]
    out: list[Record] = []
    for a, b in itertools.pairwise(edges):
        out.extend(dec.feed(data[a:b]))
    out.extend(dec.flush())
    return out


@SETTINGS
@given(
    which=st.sampled_from(LISTS),
    data=st.binary(max_size=600),
    cuts=st.lists(st.integers(0, 10_000), max_size=12),
)
def test_random_bytes_never_crash_and_cutting_does_not_matter(
    which: tuple[Format, str], data: bytes, cuts: list[int]
) -> None:
    fmt, ol = which
    whole = Decoder(ol, format=fmt, units=Units.CM)
    ref = decode_in_pieces(whole, data, [])
    cut = Decoder(ol, format=fmt, units=Units.CM)
    got = decode_in_pieces(cut, data, cuts)
    assert [(r.raw, r.offset) for r in got] == [(r.raw, r.offset) for r in ref]
    assert whole.stats == cut.stats
    assert all(r.encode() == r.raw for r in got)
    assert whole.stats.bytes_in == len(data)


def _values(rf: RecordFormat, rng: np.random.Generator) -> list[float]:
    vals: list[float] = []
    for code in rf.output_list.items:
        it = ITEMS[code]
        if it.quantity == "quaternion":
            q = rng.normal(size=4)
            vals.extend((q / np.linalg.norm(q)).tolist())
        elif it.quantity == "euler":
            vals.extend([rng.uniform(-179, 179), rng.uniform(-89, 89), rng.uniform(-179, 179)])
        elif it.quantity is not None:
            vals.extend(rng.uniform(-100, 100, it.count).tolist())
    return vals


@dataclass
class Damaged:
    fmt: Format
    ol: str
    originals: list[bytes]
    data: bytes
    damaged: set[int]
    garbage_before: set[int]
    head_ok: set[int]


@st.composite
def damaged_streams(draw: st.DrawFn, lists: list[tuple[Format, str]] = LISTS) -> Damaged:
    fmt, ol = draw(st.sampled_from(lists))
    rf = RecordFormat(OutputList.parse(ol), fmt, Units.CM)
    n = draw(st.integers(3, 25))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    stations = draw(st.sampled_from([(1,), (1, 2), (1, 2, 3, 4)]))
    recs = [encode_record(stations[i % len(stations)], _values(rf, rng), rf) for i in range(n)]
    out = Damaged(fmt, ol, recs, b"", set(), set(), set())
    buf = bytearray()
    for i, r in enumerate(recs):
        if draw(st.booleans()) and draw(st.booleans()):
            buf += draw(st.binary(min_size=1, max_size=20))  # garbage before the record
            out.garbage_before.add(i)
        change = draw(st.sampled_from(["none", "none", "insert", "delete", "truncate"]))
        at = 3
        if change == "insert":
            at = draw(st.integers(1, len(r) - 1))
            r = r[:at] + draw(st.binary(min_size=1, max_size=1)) + r[at:]
        elif change == "delete":
            at = draw(st.integers(0, len(r) - 1))
            r = r[:at] + r[at + 1 :]
        elif change == "truncate":
            at = draw(st.integers(1, len(r) - 1))
            r = r[:at]
        if change != "none":
            out.damaged.add(i)
        if at >= 3:
            out.head_ok.add(i)
        buf += r
    out.data = bytes(buf)
    return out


@SETTINGS
@given(stream=damaged_streams(), cuts=st.lists(st.integers(0, 10_000), max_size=8))
def test_damage_never_yields_shifted_records(stream: Damaged, cuts: list[int]) -> None:
    originals = stream.originals
    dec = Decoder(stream.ol, format=stream.fmt, units=Units.CM)
    got = [r.raw for r in decode_in_pieces(dec, stream.data, cuts)]
    # every record emitted is one of the originals, in stream order
    it = iter(range(len(originals)))
    matched: list[int] = []
    for raw in got:
        for i in it:
            if originals[i] == raw:
                matched.append(i)
                break
        else:
            raise AssertionError(f"emitted a record that was never sent: {raw!r}")
    # (a damaged record may still come out when the damage happens to rebuild it exactly,
    # e.g. a record cut after its '0' followed by one that lost its '0': the check above
    # is what matters, every emitted record is one that was sent)
    rec = set(matched)
    n = len(originals)
    for i in range(n):
        if i in stream.damaged:
            continue
        if stream.fmt is Format.ASCII:
            assert i in rec, f"intact ASCII record {i} lost"
            continue
        follows = (i == 0 or i - 1 in rec) and i not in stream.garbage_before
        confirmed = i + 1 < n and i + 1 in stream.head_ok and i + 1 not in stream.garbage_before
        if follows or confirmed or i == n - 1:
            assert i in rec, f"intact binary record {i} lost"


EDITS = st.lists(
    st.tuples(st.integers(0, 300), st.sampled_from(list(b" -0123456789.\r\nE+x\x00"))),
    max_size=6,
)


def _edited_records(
    which: tuple[Format, str], seed: int, edits: list[tuple[int, int]]
) -> tuple[RecordFormat, np.ndarray]:
    """Eight valid station-1 records of ``which`` as ``(8, L)`` uint8 rows, with bytes
    overwritten at ``edits`` (position in the block, new byte)."""
    fmt, ol = which
    rf = RecordFormat(OutputList.parse(ol), fmt, Units.CM)
    rng = np.random.default_rng(seed)
    rows = np.array(
        [np.frombuffer(encode_record(1, _values(rf, rng), rf), np.uint8) for _ in range(8)]
    )
    for pos, byte in edits:
        rows[pos % 8, (pos // 8) % rf.length] = byte
    return rf, rows


@SETTINGS
@given(which=st.sampled_from(LISTS), seed=st.integers(0, 2**32 - 1), edits=EDITS)
def test_bulk_and_single_candidate_checks_agree(
    which: tuple[Format, str], seed: int, edits: list[tuple[int, int]]
) -> None:
    # runs of records are validated in bulk with lookup tables, single candidates column by
    # column (for the rejection reason): both must accept exactly the same records
    from fastrak.codec import _Layout

    rf, rows = _edited_records(which, seed, edits)
    lay = _Layout((1,), rf)
    fast, _ = lay.check(rows)
    exact = np.array([lay.check(r[None, :], precise=True)[0][0] for r in rows])
    assert ((fast == rf.length) == (exact == rf.length)).all()
    assert ((fast == -1) == (exact == -1)).all()


@SETTINGS
@given(which=st.sampled_from(SHORT_LISTS), seed=st.integers(0, 2**32 - 1), edits=EDITS)
def test_the_short_read_parser_accepts_exactly_what_the_checks_accept(
    which: tuple[Format, str], seed: int, edits: list[tuple[int, int]]
) -> None:
    # live reads are parsed record by record with one regex a layout and a plain-Python
    # value check; they must accept the same records as the vectorised checks, with the
    # same values to the last bit, and find the same records implausible
    from fastrak.codec import _Layout

    rf, rows = _edited_records(which, seed, edits)
    lay = _Layout((1,), rf)
    assert lay.scalar is not None
    fail, vals = lay.check(rows, precise=True)
    for row, f, v in zip(rows, fail, vals, strict=True):
        m = lay.scalar.fullmatch(row.tobytes())
        assert (m is not None) == (f in (rf.length, -1)), row.tobytes()
        if m is not None:
            values = tuple(map(float, m.groups()))
            assert lay.plausible(values) == (f == rf.length), row.tobytes()
            assert [repr(x) for x in values] == [repr(x) for x in v.tolist()]


def _record_fields(recs: list[Record]) -> list[tuple[object, ...]]:
    return [
        (r.station, r.error, tuple(map(repr, r.values)), r.raw, repr(r.t), r.offset) for r in recs
    ]


@SETTINGS
@given(
    stream=damaged_streams(SHORT_LISTS),
    clean=st.booleans(),
    cuts=st.lists(st.integers(0, 10_000), max_size=40),
    untimed=st.sets(st.integers(0, 40), max_size=3),
    flagged=st.sets(st.integers(0, 25), max_size=4),
    many=st.booleans(),
)
def test_short_reads_decode_as_the_general_path_does(
    stream: Damaged,
    clean: bool,
    cuts: list[int],
    untimed: set[int],
    flagged: set[int],
    many: bool,
) -> None:
    # the same records (times and offsets included), statistics and state, whatever the
    # damage and however the bytes are cut into reads, timed or not; some records carry
    # the device's error letter (a receiver out of the motion box)
    marked = [r[:2] + b"x" + r[3:] if i in flagged else r for i, r in enumerate(stream.originals)]
    data = b"".join(marked) if clean else stream.data
    edges = [0, *sorted({c % (len(data) + 1) for c in cuts}), len(data)]
    pieces = [
        (data[a:b], None if i in untimed else 10.0 + 0.004 * i)
        for i, (a, b) in enumerate(itertools.pairwise(edges))
    ]
    outs = []
    for short in (True, False):
        dec = Decoder(stream.ol, format=stream.fmt, units=Units.CM, byte_time=10 / 115200)
        dec._short &= short  # the path under test (where it applies), or the vectorised one
        got: list[Record] = []
        if many:
            for k in range(0, len(pieces), 3):
                got.extend(dec.feed_many(pieces[k : k + 3]))
        else:
            for piece, t in pieces:
                got.extend(dec.feed(piece, t))
        got.extend(dec.flush())
        outs.append((_record_fields(got), dec.stats, dec.pending, dec._last_t))
    assert outs[0] == outs[1]
