"""Sans-I/O codec: bytes -> records, values -> bytes, commands -> bytes.

:class:`Decoder` takes bytes as they arrive (``feed``) and returns the data records it could
frame and validate; replies (``2``-records) are queued for :meth:`Decoder.take_replies`.
It never reads a port or a clock: the caller passes each chunk's read time.

Framing follows the best of the public drivers and goes further:

* every candidate starts with ``0``, a configured station digit and a valid error/BIT byte
  (space or letter), and has the length that station's output list gives;
* every field is checked byte by byte: ASCII numbers must be exactly what C's ``%7.2f`` /
  ``%7.4f`` print (decimal point in its column, digits right-aligned, no leading zeros), so a
  lost or extra byte anywhere moves a decimal point and the record is rejected, never
  emitted with shifted fields; literal items (space, CR LF) must be where the list puts them;
  every value, ASCII or binary, must be finite and physically plausible (positions within
  the device's range, angles and direction cosines in range, unit quaternions to the
  precision of the field: most flipped digits in a well-formed ASCII record are caught);
* on a failure exactly one byte is discarded and the scan resumes at the next possible
  header, so the good records that follow are kept (VRPN flushes its whole buffer here);
* in binary, where any byte value can occur inside a float, a record found after discarded
  bytes is only accepted once the next record's header confirms the framing.

The output is identical whether the bytes arrive whole, in halves, or one byte at a time:
every decision depends only on the bytes, and the decoder waits rather than guesses.
Runs of well-framed records are validated with numpy in bulk; the same function checks a
single candidate, so bulk and byte-wise decoding cannot disagree.
"""

from __future__ import annotations

import functools
import math
import re
import struct
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from fastrak.errors import EncodeError, OutputListError
from fastrak.outputlist import (
    DEFAULT_OUTPUT_LIST,
    ITEMS,
    STATIONS,
    FieldKind,
    Format,
    OutputList,
    RecordFormat,
    Units,
)
from fastrak.records import NO_ERROR, Record, Reply

U8 = NDArray[np.uint8]
F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

# -------------------------------------------------------------------------------------
# byte classes

_ZERO, _TWO, _SPACE, _MINUS, _PLUS, _DOT, _CR, _LF = (ord(c) for c in "02 -+.\r\n")
_LETTERS = frozenset(range(ord("A"), ord("Z") + 1)) | frozenset(range(ord("a"), ord("z") + 1))
_STATUS_OK: tuple[bool, ...] = tuple(b == _SPACE or b in _LETTERS for b in range(256))
_DIGITS = frozenset(range(ord("0"), ord("9") + 1))
_CHR = tuple(chr(b) for b in range(256))
_PRINTABLE: tuple[bool, ...] = tuple(0x20 <= b < 0x7F for b in range(256))

_DIGV = np.zeros(256, np.float64)
_DIGV[48:58] = np.arange(10)
_IS_MINUS = np.zeros(256, np.float64)
_IS_MINUS[_MINUS] = 1.0
# integer-part classes: 0 space, 1 minus, 2 digit, 3 anything else
_CLS = np.full(256, 3, np.int8)
_CLS[_SPACE] = 0
_CLS[_MINUS] = 1
_CLS[48:58] = 2
_P10 = np.array([10.0**k for k in range(23)])
# 5 classes for the fast integer-part check: space, minus, non-zero digit, zero, other
_CLS5 = np.full(256, 4, np.int64)
_CLS5[_SPACE] = 0
_CLS5[_MINUS] = 1
_CLS5[49:58] = 2
_CLS5[48] = 3


def _int_part_ok(classes: Sequence[int]) -> bool:
    """The rule of C's %7.2f / %7.4f integer part, on 5-class codes: spaces, an optional
    minus, then digits, no leading zero (one zero before the point is fine)."""
    kind = [(0, 1, 2, 2, 3)[c] for c in classes]  # space 0, minus 1, digit 2, other 3
    ni = len(kind)
    if 3 in kind or kind[-1] != 2:
        return False
    for j in range(1, ni):
        if kind[j] < kind[j - 1] or (kind[j] == 1 and kind[j - 1] == 1):
            return False
    return all(not (classes[j] == 3 and (j == 0 or kind[j - 1] != 2)) for j in range(ni - 1))


@functools.cache
def _int_part_table(ni: int) -> NDArray[np.bool_]:
    """Validity of every integer part of ``ni`` characters, indexed by sum(class * 5**j)."""
    import itertools

    out = np.zeros(5**ni, bool)
    for combo in itertools.product(range(5), repeat=ni):
        out[sum(c * 5**j for j, c in enumerate(combo))] = _int_part_ok(combo)
    return out


_BULK_BYTES = 1 << 18

# reply records: the bytes each kind's body may hold (empty: any printable byte)
_NUMERIC_BODY = frozenset(b" -+.,0123456789E")
_REPLY_BODY: dict[int, frozenset[int]] = {
    ord("S"): frozenset(),
    ord("l"): frozenset(b"01"),
    ord("O"): frozenset(b" 0123456789"),
    ord("E"): frozenset(),
    ord("X"): frozenset(),
    **{ord(c): _NUMERIC_BODY for c in "AHGrINTevxbBRyQV"},
}
_S, _X, _E_KIND = ord("S"), ord("X"), ord("E")


def _run_pattern(allowed: frozenset[int]) -> re.Pattern[bytes]:
    body = [b for b in range(256) if _PRINTABLE[b] and (not allowed or b in allowed)]
    return re.compile(b"[" + b"".join(re.escape(bytes([b])) for b in body) + b"]*")


_REPLY_RUN = {kind: _run_pattern(allowed) for kind, allowed in _REPLY_BODY.items()}
"""Per reply kind: the longest run of bytes its body may hold (printable, and allowed)."""
_ERROR_TAG = b"*ERROR*"
_HEX = frozenset(b"0123456789ABCDEFabcdef")
_STATUS_CR = 53  # the status record is 55 bytes: CR at offset 53


def _reply_complete(kind: int, data: bytes, a: int, b: int) -> bool:
    """Whole-body checks once the CR LF is there (``data[a:b]`` is the body)."""
    n = b - a
    if kind == ord("l"):
        return 1 <= n <= 12
    if kind == ord("O"):
        return n > 0 and n % 2 == 0 and all(data[k + 1] != _SPACE for k in range(a, b, 2))
    if kind == _E_KIND:
        return n >= 7
    return True


MAX_REPLY = 256
"""Longest reply record accepted (the error record echoes the offending command)."""

FAIL_IMPLAUSIBLE = -1

REASONS = (
    "truncated",
    "malformed",
    "terminator",
    "implausible",
    "unconfirmed",
    "incomplete",
    "station",
)
"""Why a candidate record was rejected (keys of :attr:`DecoderStats.rejected`):

* ``truncated``: another record's header starts inside it (bytes were lost);
* ``malformed``: a byte breaks the field layout (an extra or lost byte, garbage);
* ``terminator``: the fields are fine but the CR LF (or trailing space) is not there;
* ``implausible``: well-formed values that are not finite or out of physical range (a
  position beyond :data:`POSITION_LIMIT`, an angle beyond its range, a quaternion whose
  norm is not 1 to the field's precision);
* ``unconfirmed``: a binary candidate after discarded bytes not followed by a header;
* ``incomplete``: the stream ended (``flush``) in the middle of it;
* ``station``: (ASCII) a well-formed record naming a station that is not configured: a
  damaged station digit (the record is skipped whole, its values unused).
"""


# -------------------------------------------------------------------------------------
# compiled record layout


_SHORT_READ_RECORDS = 16
"""A feed holding at most this many records is decoded record by record in Python (when
every layout allows it): live, a read is one measurement cycle, and the vectorised checks'
fixed cost is several times what parsing four records costs."""


def _fixed_field(ints: int, decimals: int) -> str:
    # C's %7.2f / %7.4f: the integer part right-aligned in ``ints`` columns (spaces, an
    # optional minus, digits without a leading zero), a dot, ``decimals`` digits; the
    # lookahead checks the shape, the class and count fix the width
    return rf"((?=\ *-?(?:0|[1-9][0-9]*)\.)[ \-0-9]{{{ints}}}\.[0-9]{{{decimals}}})"


def _scalar_pattern(fmt: RecordFormat, stations: Sequence[int]) -> re.Pattern[bytes] | None:
    """The record as one regex (header, then each field), for ASCII layouts of
    fixed-point fields, spaces and CR LF only; None for any other layout."""
    if fmt.format is not Format.ASCII:
        return None
    parts = [f"0[{''.join(str(s) for s in stations)}][ A-Za-z]"]
    for code in fmt.output_list.items:
        it = ITEMS[code]
        kind = it.kind(fmt.format)
        if kind is FieldKind.SPACE:
            parts.append(" ")
        elif kind is FieldKind.CRLF:
            parts.append("\r\n")
        elif kind is FieldKind.FIXED2:
            parts.extend([_fixed_field(4, 2)] * it.count)
        elif kind is FieldKind.FIXED4:
            parts.extend([_fixed_field(2, 4)] * it.count)
        else:
            return None
    return re.compile("".join(parts).encode("ascii"))


POSITION_LIMIT = 1000.0
"""Largest position coordinate a record may carry, in the device's units (either sign)."""
NORM_TOLERANCE = {FieldKind.FIXED4: 1e-3, FieldKind.EXT: 1e-3}
"""How far the squared norm of a quaternion may be from 1, by field kind. Four decimals
(``%7.4f``) round each component by at most 5e-5, so the squared norm of a real record is
within 2e-4 of 1 (1.8e-4 at most in a real capture's 11,793 records); a digit flipped in
the first three decimals of a large component moves it by more than 1e-3. Binary floats
and 16-bit values keep the looser 0.02."""


def _bound(
    quantity: str | None,
    kind: FieldKind,
    idx: list[int],
    lo: F64,
    hi: F64,
    norm_groups: list[tuple[list[int], float]],
) -> None:
    """The physical range of one item's values (positions within the device's range,
    angles within their definition, direction cosines within +-1, quaternions of norm 1)."""
    if quantity in ("position", "relative"):
        lo[idx], hi[idx] = -POSITION_LIMIT, POSITION_LIMIT
    elif quantity == "euler":
        lo[idx] = [-180.01, -90.01, -180.01]
        hi[idx] = [180.01, 90.01, 180.01]
    elif quantity in ("quaternion", "x_axis", "y_axis", "z_axis"):
        lo[idx], hi[idx] = -1.0001, 1.0001
        if quantity == "quaternion":
            norm_groups.append((idx, NORM_TOLERANCE.get(kind, 0.02)))


class _Layout:
    """The record layout of the stations sharing one format, compiled into lookup tables
    for vectorised checks (the station column accepts any of ``stations``).

    Everything is gathers and small reductions on ``(k, L)`` uint8 blocks (no BLAS: a
    matrix product on these shapes is slower than indexing, and spins threads).
    """

    def __init__(self, stations: Iterable[int], fmt: RecordFormat) -> None:
        self.stations = tuple(stations)
        self.fmt = fmt
        self.length = L = fmt.length
        self.nvalues = V = fmt.value_count
        allowed = np.zeros((L, 256), bool)
        allowed[0, _ZERO] = True
        allowed[1, [0x30 + s for s in self.stations]] = True
        allowed[2, [b for b in range(256) if _STATUS_OK[b]]] = True
        # digit-coded values (ASCII fields, stylus): 6 digit columns each (padded with
        # column 0, which always holds '0' and gets weight 0), and up to 4 sign columns
        dig_vals: list[int] = []
        dig_cols: list[list[int]] = []
        dig_w: list[list[float]] = []
        sign_cols: list[list[int]] = []
        div: list[float] = []
        fixed: list[list[int]] = []  # integer-part columns of FIXED2 fields
        fixed4: list[list[int]] = []
        ext_vals: list[int] = []
        ext_exp_cols: list[list[int]] = []
        ext_esign: list[int] = []
        ext_lead: list[int] = []
        float_cols: list[int] = []
        float_vals: list[int] = []
        b16_cols: list[int] = []
        b16_vals: list[int] = []
        b16_scale: list[float] = []
        lo = np.full(V, -np.inf)
        hi = np.full(V, np.inf)
        norm_groups: list[tuple[list[int], float]] = []
        digits = sorted(_DIGITS)
        term: list[int] = []
        col = 3
        vi = 0
        first16 = True

        def digit_value(
            vidx: int, cols: list[int], weights: list[float], signs: list[int], divisor: float
        ) -> None:
            pad = 6 - len(cols)
            dig_vals.append(vidx)
            dig_cols.append(cols + [0] * pad)
            dig_w.append(weights + [0.0] * pad)
            sign_cols.append(signs + [0] * (4 - len(signs)))
            div.append(divisor)

        for code in fmt.output_list.items:
            it = ITEMS[code]
            kind = it.kind(fmt.format)
            size = it.size(fmt.format)
            term = []
            if kind is FieldKind.SPACE:
                allowed[col, _SPACE] = True
                term = [col]
            elif kind is FieldKind.CRLF:
                allowed[col, _CR] = True
                allowed[col + 1, _LF] = True
                term = [col, col + 1]
            elif kind is FieldKind.STYLUS:
                c = col
                if fmt.format is Format.BINARY:
                    allowed[col, _SPACE] = True
                    c = col + 1
                allowed[c, [ord("0"), ord("1")]] = True
                digit_value(vi, [c], [1.0], [], 1.0)
            elif kind in (FieldKind.FIXED2, FieldKind.FIXED4):
                d = 2 if kind is FieldKind.FIXED2 else 4
                ni = 7 - d - 1
                for k in range(it.count):
                    c0 = col + 7 * k
                    ints = list(range(c0, c0 + ni))
                    for c in ints:
                        allowed[c, [_SPACE, _MINUS, *digits]] = True
                    allowed[c0 + ni, _DOT] = True
                    decs = list(range(c0 + ni + 1, c0 + 7))
                    for c in decs:
                        allowed[c, digits] = True
                    digit_value(
                        vi + k,
                        ints + decs,
                        [10.0 ** (d + ni - 1 - j) for j in range(ni + d)],
                        ints,
                        10.0**d,
                    )
                    (fixed if d == 2 else fixed4).append(ints)
            elif kind is FieldKind.EXT:
                for k in range(it.count):
                    c0 = col + 13 * k
                    allowed[c0, [_SPACE, _MINUS]] = True
                    mant = [c0 + 1, *range(c0 + 3, c0 + 8)]
                    for c in mant:
                        allowed[c, digits] = True
                    allowed[c0 + 2, _DOT] = True
                    allowed[c0 + 8, ord("E")] = True
                    allowed[c0 + 9, [_PLUS, _MINUS]] = True
                    allowed[[c0 + 10, c0 + 11], :] = False
                    for c in (c0 + 10, c0 + 11):
                        allowed[c, digits] = True
                    allowed[c0 + 12, _SPACE] = True
                    digit_value(vi + k, mant, [10.0 ** (5 - j) for j in range(6)], [c0], 1.0)
                    ext_vals.append(vi + k)
                    ext_exp_cols.append([c0 + 10, c0 + 11])
                    ext_esign.append(c0 + 9)
                    ext_lead.append(c0 + 1)
            elif kind is FieldKind.FLOAT32:
                for k in range(it.count):
                    cs = list(range(col + 4 * k, col + 4 * k + 4))
                    allowed[cs, :] = True
                    float_cols.extend(cs)
                    float_vals.append(vi + k)
            elif kind is FieldKind.BITS16:
                for k in range(it.count):
                    c0 = col + 2 * k
                    # bit 7 marks the first 16-bit byte of the record; all others have it clear
                    if first16:
                        allowed[c0, 0x80:] = True
                        first16 = False
                    else:
                        allowed[c0, :0x80] = True
                    allowed[c0 + 1, :0x80] = True
                    b16_cols.extend((c0, c0 + 1))
                    b16_vals.append(vi + k)
                    b16_scale.append(it.scale16)
            _bound(it.quantity, kind, list(range(vi, vi + it.count)), lo, hi, norm_groups)
            col += size
            vi += it.count
        assert col == L
        assert vi == V
        self.term_cols = frozenset(term)
        # without a CR LF at the end, a binary record is framed only by its header and
        # length: the decoder then waits for the next header before trusting it
        self.weak = fmt.format is Format.BINARY and not fmt.output_list.terminated
        self.allowed_flat = allowed.reshape(-1)
        self.col_base = (np.arange(L, dtype=np.intp) * 256)[None, :]
        ip = np.intp
        self.dig_vals = np.array(dig_vals, ip)
        self.dig_cols = np.array(dig_cols, ip).reshape(-1, 6)
        self.dig_w = np.array(dig_w).reshape(-1, 6)
        self.sign_cols = np.array(sign_cols, ip).reshape(-1, 4)
        self.div = np.array(div)
        self.int_groups = [np.array(g, ip) for g in (fixed, fixed4) if g]
        self.int_tables = [
            (_int_part_table(g.shape[1]), 5 ** np.arange(g.shape[1])) for g in self.int_groups
        ]
        self.ext_vals = np.array(ext_vals, ip)
        self.ext_pos = np.searchsorted(self.dig_vals, self.ext_vals)
        self.ext_exp_cols = np.array(ext_exp_cols, ip).reshape(-1, 2)
        self.ext_esign = np.array(ext_esign, ip)
        self.ext_lead = np.array(ext_lead, ip)
        self.float_cols = np.array(float_cols, ip)
        self.float_vals = np.array(float_vals, ip)
        self.b16_cols = np.array(b16_cols, ip)
        self.b16_vals = np.array(b16_vals, ip)
        self.b16_scale = np.array(b16_scale)
        self.lo = lo
        self.hi = hi
        self.bounded = np.flatnonzero(np.isfinite(lo))
        self.norm_groups = [(np.array(g, ip), tol) for g, tol in norm_groups]
        self._py_bounds = [(int(i), float(lo[i]), float(hi[i])) for i in self.bounded.tolist()]
        self._py_norms = [(list(g), tol) for g, tol in norm_groups]
        self.scalar = _scalar_pattern(fmt, self.stations)
        """For :meth:`Decoder.feed`'s short-read path: a regex that matches exactly the
        well-formed records :meth:`check` accepts (:meth:`plausible` then checks the
        values), with a group per value (None: not this layout)."""

    def plausible(self, values: Sequence[float]) -> bool:
        """:meth:`check`'s value checks for one record's values, in plain Python."""
        for i, a, b in self._py_bounds:
            if not a <= values[i] <= b:
                return False
        for g, tol in self._py_norms:
            n2 = sum(values[i] * values[i] for i in g)
            if not abs(n2 - 1.0) < tol:
                return False
        return True

    def check(self, R: U8, *, precise: bool = False) -> tuple[I64, F64]:
        """Validate ``k`` candidate records at once.

        ``R``: ``(k, L)`` uint8. Returns ``fail`` ``(k,)``: ``L`` when the record is valid,
        :data:`FAIL_IMPLAUSIBLE` when the bytes are well formed but the values are not
        plausible, else a failing column — the first one when ``precise`` (which the
        rejection reason needs), otherwise possibly the start of the failing field; and
        ``values`` ``(k, V)`` float64 (garbage in rows that fail). Which rows are valid
        does not depend on ``precise``.
        """
        k, L = R.shape
        bad = ~np.take(self.allowed_flat, R + self.col_base)
        if not precise:
            for ic, (table, pw) in zip(self.int_groups, self.int_tables, strict=True):
                ok = table[(_CLS5[R[:, ic]] * pw).sum(axis=2)]  # (k, nf)
                if not ok.all():
                    rows, fields = np.nonzero(~ok)
                    bad[rows, ic[fields, 0]] = True
        for ic in self.int_groups if precise else ():
            # the integer part must read: spaces, an optional minus, digits without a
            # leading zero (C's %7.2f / %7.4f); a violation marks the later column
            chars = R[:, ic]  # (k, nf, ni)
            C = _CLS[chars]
            v = np.zeros(C.shape, bool)
            if ic.shape[1] > 1:
                prev, cur = C[..., :-1], C[..., 1:]
                v[..., 1:] |= (cur < prev) | ((cur == 1) & (prev == 1))
                lead = chars[..., :-1] == _ZERO
                lead[..., 1:] &= C[..., :-2] != 2
                v[..., :-1] |= lead
            v[..., -1] |= C[..., -1] != 2
            bad[:, ic.reshape(-1)] |= v.reshape(k, -1)
        vals = np.zeros((k, self.nvalues))
        if self.dig_vals.size:
            dv = np.einsum("kvd,vd->kv", _DIGV[R[:, self.dig_cols]], self.dig_w)
            if self.ext_vals.size:
                self._ext(R, dv, bad)
            dv /= self.div
            neg = (R[:, self.sign_cols] == _MINUS).any(axis=2)
            np.negative(dv, out=dv, where=neg)
            vals[:, self.dig_vals] = dv
        if self.float_vals.size:
            fl = np.ascontiguousarray(R[:, self.float_cols]).view("<f4")
            with np.errstate(invalid="ignore"):  # signalling NaNs in garbage
                vals[:, self.float_vals] = fl
        if self.b16_vals.size:
            B = R[:, self.b16_cols].astype(np.int64)
            u = ((B[:, 0::2] & 0x7F) << 2) | ((B[:, 1::2] & 0x7F) << 9)
            u = np.where(u >= 32768, u - 65536, u)
            vals[:, self.b16_vals] = u * self.b16_scale / 32768.0
        first = bad.argmax(axis=1)
        anybad = bad[np.arange(k), first]
        fail = np.where(anybad, first, L).astype(np.int64)
        if self.bounded.size:
            with np.errstate(invalid="ignore", over="ignore"):
                b = self.bounded
                vb = vals[:, b]
                implaus = ~((vb >= self.lo[b]) & (vb <= self.hi[b])).all(axis=1)
                for g, tol in self.norm_groups:
                    n2 = (vals[:, g] ** 2).sum(axis=1)
                    implaus |= ~(np.abs(n2 - 1.0) < tol)
            fail[~anybad & implaus] = FAIL_IMPLAUSIBLE
        return fail, vals

    def _ext(self, R: U8, dv: F64, bad: NDArray[np.bool_]) -> None:
        """Scale the extended fields' integer mantissas in ``dv`` by their exponents."""
        ep = self.ext_pos
        mant = dv[:, ep]
        ed = np.einsum("kvd,d->kv", _DIGV[R[:, self.ext_exp_cols]], np.array([10.0, 1.0]))
        eneg = R[:, self.ext_esign] == _MINUS
        e = np.where(eneg, -ed, ed).astype(np.int64) - 5
        out = np.empty_like(mant)
        pos = (e >= 0) & (e <= 22)
        negx = (e < 0) & (e >= -22)
        out[pos] = mant[pos] * _P10[e[pos]]
        out[negx] = mant[negx] / _P10[-e[negx]]
        rest = ~(pos | negx)
        if rest.any():
            # outside the exact powers of ten: let Python's correctly rounded parser do it
            for r, c in zip(*np.nonzero(rest), strict=True):
                out[r, c] = float(f"{int(mant[r, c])}e{int(e[r, c])}")
        dv[:, ep] = out
        # '%.5E' prints a non-zero leading digit, except for zero itself ("0.00000E+00")
        lead_zero = R[:, self.ext_lead] == _ZERO
        wrong = lead_zero & ((mant != 0) | (ed != 0) | eneg)
        if wrong.any():
            rows, which = np.nonzero(wrong)
            bad[rows, self.ext_lead[which]] = True
        # nor does it print an exponent of -00 ("5.00000E-00": a flipped sign)
        minus_zero = eneg & (ed == 0)
        if minus_zero.any():
            rows, which = np.nonzero(minus_zero)
            bad[rows, self.ext_esign[which]] = True


# -------------------------------------------------------------------------------------
# decoder


@dataclass
class DecoderStats:
    """Counters of a :class:`Decoder` (all since construction or :meth:`Decoder.clear_stats`).

    ``rejected`` counts candidate records (a valid 3-byte header was seen) by reason, see
    :data:`REASONS`; ``bytes_discarded`` every byte not part of an emitted record or reply;
    ``flagged`` the emitted records that carry an error/BIT letter, by letter; ``resyncs``
    how often framing was lost (bytes discarded after a good record).
    """

    bytes_in: int = 0
    bytes_discarded: int = 0
    records: int = 0
    replies: int = 0
    resyncs: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REASONS, 0))
    flagged: dict[str, int] = field(default_factory=dict)

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def copy(self) -> DecoderStats:
        return DecoderStats(
            self.bytes_in,
            self.bytes_discarded,
            self.records,
            self.replies,
            self.resyncs,
            dict(self.rejected),
            dict(self.flagged),
        )

    def summary(self) -> str:
        """One line: records, replies, rejections by reason, bytes discarded."""
        rej = ", ".join(f"{k} {v}" for k, v in self.rejected.items() if v) or "none"
        flg = ", ".join(f"'{k}' {v}" for k, v in sorted(self.flagged.items())) or "none"
        return (
            f"{self.records} records, {self.replies} replies; rejected {self.rejected_total} "
            f"({rej}); {self.bytes_discarded} of {self.bytes_in} bytes discarded; "
            f"flagged by the device: {flg}"
        )


class _Reads:
    """The reads whose bytes are still in the decoder's buffer: (start, end, read time).

    Kept as a ``(c, 3)`` float64 table (stream offsets are exact in float64 up to 2**53)
    plus the reads added one at a time since it was last needed, so that a capture's
    thousands of reads never become Python tuples.
    """

    def __init__(self) -> None:
        self._table: F64 = np.zeros((0, 3))
        self._new: list[tuple[int, int, float]] = []

    def __bool__(self) -> bool:
        return bool(self._new) or len(self._table) > 0

    def add(self, start: int, end: int, t: float) -> None:
        self._new.append((start, end, t))

    def add_table(self, rows: F64) -> None:
        self._table = np.concatenate([self.table(), rows])

    def table(self) -> F64:
        if self._new:
            new = np.array(self._new, dtype=np.float64).reshape(-1, 3)
            self._table = np.concatenate([self._table, new]) if len(self._table) else new
            self._new = []
        return self._table

    def rows(self) -> Sequence[tuple[float, float, float]]:
        """The reads as ``(start, end, t)`` tuples (without numpy while they are few)."""
        if not len(self._table):
            return self._new
        out: list[tuple[float, float, float]] = self.table().tolist()
        return out

    def drop_before(self, offset: int) -> None:
        """Forget the reads that ended before stream ``offset``."""
        if not len(self._table):  # a few reads, as live: no array made
            self._new = [r for r in self._new if r[1] > offset]
            return
        tab = self.table()
        if not len(tab) or tab[0, 1] > offset:
            return
        # live, each scan usually consumes every read it was given
        self._table = tab[:0] if tab[-1, 1] <= offset else tab[tab[:, 1] > offset]

    def clear(self) -> None:
        self._table = np.zeros((0, 3))
        self._new = []


_WINDOW_MIN = 1 << 11
_WINDOW_MAX = 1 << 16


class _Candidates:
    """The checks of the candidate records in one scan, made a window at a time.

    After damage, every header (``0``, a station digit, a status byte) is a candidate, and
    hostile input can hold one every three bytes (``01 01 01 ...``). Checking each on its
    own costs the vectorised check's fixed overhead per candidate (35 s for 900 kB);
    here the candidates of the next window of bytes are checked in one call per layout and
    looked up as the scan reaches them. :meth:`_Layout.check` of a candidate depends on its
    bytes only, so the results are exactly those of checking it alone. The window starts
    small and doubles while the scan keeps needing new ones, so a single resync in clean
    data checks little beyond it."""

    def __init__(self, layouts: Mapping[int, _Layout], n: int) -> None:
        self.layouts = layouts
        self.n = n
        self.hi = -1  # candidates starting before hi are in ``rows``
        self.rows: dict[int, tuple[int, F64]] = {}
        self.window = _WINDOW_MIN
        station_ok = np.zeros(256, bool)
        station_ok[list(layouts)] = True
        self.station_ok = station_ok
        self.status_ok = np.array(_STATUS_OK, bool)
        self.lengths = np.zeros(256, np.int64)
        for code, lay in layouts.items():
            self.lengths[code] = lay.length

    def covers(self, pos: int) -> bool:
        """Whether the candidate at ``pos`` was checked already (the scan only goes on)."""
        return pos < self.hi

    def at(self, arr: U8, pos: int) -> tuple[int, F64]:
        """``(fail, values)`` of the candidate at ``pos`` (header valid, record in ``arr``)."""
        got = self.rows.get(pos) if pos < self.hi else None
        if got is None:
            self._fill(arr, pos)
            got = self.rows.get(pos)
            if got is None:  # pragma: no cover - the window always holds pos
                lay = self.layouts[int(arr[pos + 1])]
                fail, vals = lay.check(arr[pos : pos + lay.length][None, :], precise=True)
                return int(fail[0]), vals
        return got

    def _fill(self, arr: U8, pos: int) -> None:
        n = self.n
        hi = min(n - 2, pos + self.window)
        self.window = min(self.window * 2, _WINDOW_MAX)
        seg = arr[pos : hi + 2]
        m = hi - pos
        c = np.flatnonzero(
            (seg[:m] == _ZERO) & self.station_ok[seg[1 : m + 1]] & self.status_ok[seg[2 : m + 2]]
        )
        c += pos
        lengths = self.lengths[arr[c + 1]]
        c = c[c + lengths <= n]
        self.rows = {}
        self.hi = hi
        codes = arr[c + 1]
        for code in np.unique(codes).tolist():
            lay = self.layouts[code]
            cs = c[codes == code]
            R = arr[cs[:, None] + np.arange(lay.length)]
            fail, vals = lay.check(R, precise=True)
            self.rows.update(
                zip(cs.tolist(), zip(fail.tolist(), vals[:, None, :], strict=True), strict=True)
            )


@dataclass
class _Run:
    """Consecutive accepted records of one layout found in one scan."""

    layout: _Layout
    src: bytes  # the scanned bytes the records lie in
    starts: I64  # (k,) positions of their first bytes in ``src``
    base: int  # stream offset of src[0]
    values: F64  # (k, V)
    stations: NDArray[np.int8]  # (k,)
    errors: U8  # (k,)
    times: F64 | None = None  # (k,) read times, set before the chunk table is pruned

    @property
    def offsets(self) -> I64:
        out: I64 = self.starts + self.base
        return out


@dataclass(frozen=True)
class RecordTable:
    """Decoded records as columns (for replaying long captures fast).

    Every array has one row per record, in stream order. Values are in the device's units
    (``units``); quantities a station's output list lacks are NaN. ``error`` is the ASCII
    code of the error/BIT byte (32 = no error); ``t`` the read time (NaN when unknown).
    """

    t: F64
    station: NDArray[np.int8]
    error: U8
    offset: I64
    quantities: dict[str, F64]
    units: Units

    def __len__(self) -> int:
        return int(self.station.shape[0])

    def get(self, quantity: str) -> F64 | None:
        """``(n, count)`` values of ``quantity`` (``position``, ``euler``, ...), or None."""
        return self.quantities.get(quantity)

    @staticmethod
    def concatenate(parts: Sequence[RecordTable], units: Units) -> RecordTable:
        if not parts:
            return _empty_table(units)
        keys: list[str] = []
        for p in parts:
            keys.extend(k for k in p.quantities if k not in keys)
        q: dict[str, F64] = {}
        for k in keys:
            from fastrak.outputlist import QUANTITY_COUNT

            cols = QUANTITY_COUNT[k]
            q[k] = np.concatenate(
                [p.quantities.get(k, np.full((len(p), cols), np.nan)) for p in parts]
            )
        return RecordTable(
            t=np.concatenate([p.t for p in parts]),
            station=np.concatenate([p.station for p in parts]),
            error=np.concatenate([p.error for p in parts]),
            offset=np.concatenate([p.offset for p in parts]),
            quantities=q,
            units=units,
        )


def _empty_table(units: Units) -> RecordTable:
    return RecordTable(
        t=np.zeros(0),
        station=np.zeros(0, np.int8),
        error=np.zeros(0, np.uint8),
        offset=np.zeros(0, np.int64),
        quantities={},
        units=units,
    )


def _formats_for(
    output_list: OutputList | str | Sequence[int] | Mapping[int, OutputList | str | RecordFormat],
    fmt: Format,
    units: Units,
    stations: Iterable[int] | None,
) -> dict[int, RecordFormat]:
    if isinstance(output_list, Mapping):
        out: dict[int, RecordFormat] = {}
        for s, ol in output_list.items():
            if isinstance(ol, RecordFormat):
                out[int(s)] = ol
            else:
                lst = ol if isinstance(ol, OutputList) else OutputList.parse(ol)
                out[int(s)] = RecordFormat(lst, fmt, units)
        if stations is not None:
            out = {s: out[s] for s in stations}
        return out
    ol = output_list if isinstance(output_list, OutputList) else OutputList.parse(output_list)
    rf = RecordFormat(ol, fmt, units)
    return {int(s): rf for s in (STATIONS if stations is None else stations)}


class Decoder:
    """Incremental FASTRAK stream decoder (sans-I/O).

    Parameters
    ----------
    output_list:
        The output list of every station (``"2,4,1"``, an :class:`OutputList`), or a mapping
        station -> list when they differ.
    format, units:
        Data format and position units the device was set to.
    stations:
        Stations whose records are accepted (default 1-4); headers naming others are noise.
    confirm:
        Require, after discarded bytes, that the next header follows a candidate before
        accepting it (and always, for binary lists that do not end in CR LF). Default: on
        for binary (where a float can look like a header), off for ASCII (where the
        byte-exact field check already rules out a false frame).
    byte_time:
        Seconds one byte takes on the line (10 / baud); used to back-date a record's time to
        its first byte within a chunk (never before a record already returned: the times
        are non-decreasing). 0 gives every record its chunk's read time.
    replies:
        Recognise ``2``-records (replies to commands) in the stream.
    """

    def __init__(
        self,
        output_list: OutputList
        | str
        | Sequence[int]
        | Mapping[int, OutputList | str | RecordFormat] = (DEFAULT_OUTPUT_LIST),
        *,
        format: Format = Format.ASCII,
        units: Units = Units.INCHES,
        stations: Iterable[int] | None = None,
        confirm: bool | None = None,
        byte_time: float = 0.0,
        replies: bool = True,
    ) -> None:
        self._confirm_opt = confirm
        self.byte_time = float(byte_time)
        self.replies_enabled = replies
        self.stats = DecoderStats()
        self._buf = bytearray()
        self._base = 0  # stream offset of _buf[0]
        self._chunks = _Reads()  # the reads still in _buf
        self._anchored = True
        self._replies: list[Reply] = []
        self._cur_cycle: list[int] = []
        self._cycle: tuple[int, ...] = ()
        self._last_t = -math.inf
        self.configure(_formats_for(output_list, format, units, stations))

    # --- configuration -------------------------------------------------------------

    def configure(self, formats: Mapping[int, RecordFormat]) -> None:
        """Set the stations and their record formats (e.g. after the device was reprogrammed).

        Bytes already buffered are decoded with the new formats.
        """
        if not formats:
            raise OutputListError("the decoder needs at least one station")
        for s in formats:
            if s not in STATIONS:
                raise OutputListError(f"stations are 1-4; got {s}")
        self.formats: dict[int, RecordFormat] = dict(sorted(formats.items()))
        groups: dict[RecordFormat, list[int]] = {}
        for s, rf in self.formats.items():
            groups.setdefault(rf, []).append(s)
        self._layouts: dict[int, _Layout] = {}
        for rf, sts in groups.items():
            lay = _Layout(sts, rf)
            for s in sts:
                self._layouts[0x30 + s] = lay
        # one format for every station (the usual case): any run of records is a uniform
        # (k, L) block, whatever the order of the stations in it
        self._uniform = len(groups) == 1
        self._order = tuple(self.formats)
        fmts = {rf.format for rf in self.formats.values()}
        units = {rf.units for rf in self.formats.values()}
        if len(fmts) > 1 or len(units) > 1:
            # the data format (F/f) and units (U/u) are settings of the whole device
            raise OutputListError(
                "all stations share one data format and one unit; got "
                f"{sorted(f.value for f in fmts)} and {sorted(u.value for u in units)}"
            )
        self.format = fmts.pop()
        self.units = units.pop()
        self.confirm = (
            self.format is Format.BINARY if self._confirm_opt is None else self._confirm_opt
        )
        self._bulk_rows = 4
        # every station's layout parses record by record: short feeds take that path
        self._short = all(lay.scalar is not None for lay in self._layouts.values())
        self._short_max = _SHORT_READ_RECORDS * max(lay.length for lay in self._layouts.values())
        # ASCII, one format: a record naming a station that is not configured is checked
        # against that format, to count damaged station digits (in binary any float can
        # hold such a header)
        self._phantoms: dict[int, _Layout] = {}
        others = [s for s in STATIONS if s not in self.formats]
        if self.format is Format.ASCII and self._uniform and others:
            ph = _Layout(others, next(iter(self.formats.values())))
            self._phantoms = {0x30 + s: ph for s in others}

    @property
    def pending(self) -> int:
        """Bytes buffered, waiting for the rest of a record."""
        return len(self._buf)

    @property
    def offset(self) -> int:
        """Stream offset of the next byte to be fed."""
        return self._base + len(self._buf)

    def reset(self, *, anchored: bool = True) -> None:
        """Drop buffered bytes (counted as discarded), e.g. after flushing the port.

        ``anchored``: the next byte starts a record (true after ``c`` + flush + ``C``).
        """
        self.stats.bytes_discarded += len(self._buf)
        self._base += len(self._buf)
        self._buf.clear()
        self._chunks.clear()
        self._anchored = anchored
        self._cur_cycle = []

    def clear_stats(self) -> None:
        self.stats = DecoderStats()

    def take_replies(self) -> list[Reply]:
        """The reply records decoded so far (and forget them)."""
        out, self._replies = self._replies, []
        return out

    # --- feeding ---------------------------------------------------------------------

    def feed(self, data: bytes | bytearray | memoryview, t: float | None = None) -> list[Record]:
        """Add bytes read at monotonic time ``t`` (s); return the records completed."""
        if self._short:
            self._append(data, t)
            recs = self._short_records()
            if recs is not None:
                return recs
            data = b""
        return self._records(self._push(data, t, final=False))

    def flush(self) -> list[Record]:
        """End of stream: decide on buffered bytes (no more will come); return records."""
        return self._records(self._push(b"", None, final=True))

    def feed_table(
        self, data: bytes | bytearray | memoryview, t: float | None = None
    ) -> RecordTable:
        """Like :meth:`feed` but returns columns (fast for long captures)."""
        return self._table(self._push(data, t, final=False))

    def feed_many(
        self, chunks: Iterable[tuple[bytes | bytearray | memoryview, float | None]]
    ) -> list[Record]:
        """Feed several ``(data, read time)`` chunks and decode them in one scan (the same
        records as feeding them one by one, fewer passes: for replaying captures)."""
        self._extend(chunks)
        if self._short:
            recs = self._short_records()
            if recs is not None:
                return recs
        return self._records(self._push(b"", None, final=False))

    def feed_table_many(
        self, chunks: Iterable[tuple[bytes | bytearray | memoryview, float | None]]
    ) -> RecordTable:
        """:meth:`feed_many` as columns."""
        self._extend(chunks)
        return self._table(self._push(b"", None, final=False))

    def feed_table_reads(
        self, data: bytes | bytearray, sizes: I64, t: F64 | None = None
    ) -> RecordTable:
        """:meth:`feed_table_many` for reads given as columns: ``data`` holds the reads one
        after another, ``sizes`` their lengths and ``t`` their read times (None: untimed).
        The same records, without a Python step per read (a capture holds thousands)."""
        sizes = np.asarray(sizes, dtype=np.int64)
        if int(sizes.sum()) != len(data) or (t is not None and len(t) != len(sizes)):
            raise ValueError(
                f"feed_table_reads: {len(sizes)} sizes adding up to {int(sizes.sum())} bytes "
                f"for {len(data)} bytes of data"
                + ("" if t is None else f" and {len(t)} read times")
            )
        self._add_reads(data, sizes, None if t is None else np.asarray(t, dtype=np.float64))
        return self._table(self._push(b"", None, final=False))

    def flush_table(self) -> RecordTable:
        return self._table(self._push(b"", None, final=True))

    # --- internals -----------------------------------------------------------------

    def _append(self, data: bytes | bytearray | memoryview, t: float | None) -> None:
        n = len(data)
        if not n:
            return
        start = self._base + len(self._buf)
        self._buf += data
        self.stats.bytes_in += n
        if t is not None and t == t:
            self._chunks.add(start, start + n, float(t))

    def _extend(
        self, chunks: Iterable[tuple[bytes | bytearray | memoryview, float | None]]
    ) -> None:
        """:meth:`_append` for each chunk, with one copy into the buffer for all of them."""
        if isinstance(chunks, Sequence) and len(chunks) <= _SHORT_READ_RECORDS:
            for data, t in chunks:  # a few reads (live): numpy would cost more than this
                self._append(data, t)
            return
        datas: list[bytes | bytearray | memoryview] = []
        times: list[float] = []
        for data, t in chunks:
            datas.append(data)
            times.append(math.nan if t is None else t)
        sizes = np.fromiter(map(len, datas), dtype=np.int64, count=len(datas))
        self._add_reads(b"".join(datas), sizes, np.array(times, dtype=np.float64))

    def _add_reads(self, data: bytes | bytearray, sizes: I64, t: F64 | None) -> None:
        if t is not None:
            ends = self._base + len(self._buf) + np.cumsum(sizes)
            keep = (sizes > 0) & ~np.isnan(t)
            if keep.any():
                rows = np.column_stack([ends - sizes, ends, t])  # float64, as t
                self._chunks.add_table(rows[keep])
        self._buf += data
        self.stats.bytes_in += len(data)

    def _push(
        self, data: bytes | bytearray | memoryview, t: float | None, final: bool
    ) -> list[_Run]:
        if data:
            self._append(data, t)
        if not self._buf:
            return []
        return self._scan(final)

    def _scan(self, final: bool) -> list[_Run]:
        data = bytes(self._buf)
        n = len(data)
        arr = np.frombuffer(data, np.uint8)
        runs: list[_Run] = []
        layouts = self._layouts
        status_ok = _STATUS_OK
        stats = self.stats
        pos = 0
        discarded = 0
        phantoms = self._phantoms
        checked = _Candidates({**layouts, **phantoms}, n)
        next0 = next2 = -1  # where the next '0' and '2' after the scan position are
        while pos < n:
            b = data[pos]
            if b == _ZERO:
                if pos + 3 > n:
                    if final:
                        discarded += 1
                        pos += 1
                        self._lose()
                        continue
                    break
                lay = layouts.get(data[pos + 1])
                if lay is None or not status_ok[data[pos + 2]]:
                    ph = phantoms.get(data[pos + 1]) if status_ok[data[pos + 2]] else None
                    if ph is not None:
                        # another station's digit: a whole well-formed record of it is a
                        # damaged station digit, counted and skipped (waited for as any)
                        if pos + ph.length > n and not final:
                            break
                        if pos + ph.length <= n and checked.at(arr, pos)[0] == ph.length:
                            stats.rejected["station"] += 1
                            discarded += ph.length
                            pos += ph.length
                            self._lose()
                            continue
                    discarded += 1
                    pos += 1
                    self._lose()
                    continue
                L = lay.length
                if pos + L > n:
                    if final:
                        stats.rejected["incomplete"] += 1
                        discarded += 1
                        pos += 1
                        self._lose()
                        continue
                    break
                # a run of records is validated in bulk, unless the candidates here were
                # checked already (after damage, a window at a time): then one by one, as
                # the bulk path accepts exactly what they do and would cost a call a record
                if self._anchored and n - pos >= 2 * L and not checked.covers(pos):
                    got = self._bulk(data, arr, pos, n, lay, runs)
                    if got:
                        pos = got
                        continue
                fc, vals = checked.at(arr, pos)
                if fc == L:
                    if self.confirm and (lay.weak or not self._anchored):
                        nxt = pos + L
                        if nxt + 3 > n:
                            if not final:
                                break
                        elif not self._header_at(data, nxt):
                            stats.rejected["unconfirmed"] += 1
                            discarded += 1
                            pos += 1
                            continue
                    runs.append(
                        _Run(
                            lay,
                            data,
                            np.array([pos], np.int64),
                            self._base,
                            vals,
                            np.array([data[pos + 1] - 0x30], np.int8),
                            arr[pos + 2 : pos + 3].copy(),
                        )
                    )
                    self._accept_stations((data[pos + 1] - 0x30,))
                    pos += L
                    self._anchored = True
                    continue
                stats.rejected[self._reason(data, pos, lay, fc)] += 1
                discarded += 1
                pos += 1
                self._lose()
                continue
            if b == _TWO and self.replies_enabled:
                r = self._reply_at(data, pos, n, final)
                if r is None:  # wait for more bytes
                    break
                if r > 0:
                    pos = r
                    self._anchored = True
                    continue
            # not a possible record start: skip to the next '0' (or '2'). Where each is
            # found is kept until the scan passes it, so that junk without any '0' (or
            # '2') is not searched to its end again at every byte: the skips stay linear
            if next0 <= pos:
                next0 = data.find(b"0", pos + 1)
                next0 = n if next0 < 0 else next0
            nxt = next0
            if self.replies_enabled:
                if next2 <= pos:
                    next2 = data.find(b"2", pos + 1)
                    next2 = n if next2 < 0 else next2
                nxt = min(nxt, next2)
            discarded += nxt - pos
            pos = nxt
            self._lose()
        stats.bytes_discarded += discarded
        if runs:
            ch = self._chunks.table() if self._chunks else None
            for run in runs:
                t = self._times(run.offsets, ch)
                # back-dating assumes the bytes of a read came at line rate; a burst of
                # records read late (the line idles between ticks) could be dated before
                # records already handed out: a record is never earlier than the last one
                # (a record of a read that came without a time keeps none, however the
                # records were grouped into runs)
                timed = ~np.isnan(t)
                if ch is not None and timed.any():
                    tt = np.fmax.accumulate(np.fmax(t[timed], self._last_t))
                    t[timed] = tt
                    self._last_t = float(tt[-1])
                run.times = t
        if pos:
            del self._buf[:pos]
            self._base += pos
            self._chunks.drop_before(self._base)
        if final and self._buf:
            # nothing left can become a record
            self.reset(anchored=True)
        return runs

    def _short_records(self) -> list[Record] | None:
        """The records of a short, clean buffer, parsed one by one in Python: exactly what
        :meth:`_scan` gives there (same records, times, statistics and state). None, with
        nothing changed, when the buffer is long, or holds anything but whole records of
        the stations' layouts followed by the start of one: then :meth:`_scan` decides."""
        buf = self._buf
        n = len(buf)
        if not self._anchored or n > self._short_max or not n:
            return None if n else []
        data = bytes(buf)
        layouts = self._layouts
        found: list[tuple[int, _Layout, tuple[float, ...]]] = []
        pos = 0
        while pos < n:
            if data[pos] != _ZERO:
                return None
            if pos + 3 > n:
                break
            lay = layouts.get(data[pos + 1])
            if lay is None or not _STATUS_OK[data[pos + 2]]:
                return None
            end = pos + lay.length
            if end > n:
                break
            assert lay.scalar is not None
            m = lay.scalar.fullmatch(data, pos, end)
            if m is None:
                return None
            values = tuple(map(float, m.groups()))
            if not lay.plausible(values):
                return None  # _scan rejects it and counts why
            found.append((pos, lay, values))
            pos = end
        out: list[Record] = []
        if found:
            base = self._base
            reads = self._chunks.rows() if self._chunks else None
            times: list[float | None] = []
            bt = self.byte_time
            last = self._last_t
            for p, _, _ in found:
                if reads is None:
                    times.append(None)
                    continue
                o = base + p
                for start, stop, t in reads:
                    if start <= o < stop:
                        # as _times: back-dated within the read, never before the last
                        last = max(t - (stop - 1 - o) * bt, last)
                        times.append(last)
                        break
                else:
                    times.append(None)  # its read came without a time
            stats = self.stats
            for (p, lay, values), when in zip(found, times, strict=True):
                err = data[p + 2]
                out.append(
                    Record(
                        data[p + 1] - 0x30,
                        _CHR[err],
                        values,
                        lay.fmt,
                        data[p : p + lay.length],
                        when,
                        base + p,
                    )
                )
                if err != _SPACE:
                    stats.flagged[_CHR[err]] = stats.flagged.get(_CHR[err], 0) + 1
            stats.records += len(found)
            if reads is not None:
                self._last_t = last
            self._accept_stations(r.station for r in out)
        if pos:
            del buf[:pos]
            self._base += pos
            self._chunks.drop_before(self._base)
        return out

    def _lose(self) -> None:
        if self._anchored:
            self.stats.resyncs += 1
        self._anchored = False

    def _header_at(self, data: bytes, p: int) -> bool:
        b = data[p]
        if b == _ZERO:
            return data[p + 1] in self._layouts and _STATUS_OK[data[p + 2]]
        if b == _TWO and self.replies_enabled:
            return (data[p + 1] == _SPACE or 0x31 <= data[p + 1] <= 0x34) and data[
                p + 2
            ] in _LETTERS
        return False

    def _reason(self, data: bytes, pos: int, lay: _Layout, fc: int) -> str:
        if fc == FAIL_IMPLAUSIBLE:
            return "implausible"
        L = lay.length
        end = min(fc, L - 3)
        for j in range(1, end + 1):
            if (
                data[pos + j] == _ZERO
                and data[pos + j + 1] in self._layouts
                and _STATUS_OK[data[pos + j + 2]]
            ):
                return "truncated"
        if fc in lay.term_cols:
            return "terminator"
        return "malformed"

    def _reply_at(self, data: bytes, pos: int, n: int, final: bool) -> int | None:
        """Reply starting at ``pos``: its end, 0 if it cannot be one, None to wait.

        Each kind has its shape (``S`` exactly 55 bytes with hex flags, ``l`` 0/1 flags,
        ``O`` 2-digit items, ``E`` starting ``*ERROR*``, the numeric read-backs digits and
        signs), checked byte by byte as they arrive, so data that merely contains ``2``, a
        digit and a letter (``...922E+01`` in extended ASCII) is refused at once.
        """
        if pos + 3 > n:
            return 0 if final else None
        st = data[pos + 1]
        kind = data[pos + 2]
        if not (st == _SPACE or 0x31 <= st <= 0x34):
            return 0
        allowed = _REPLY_BODY.get(kind)
        if allowed is None or (kind == _X and st != _SPACE):
            return 0
        is_status = kind == _S
        limit = pos + (_STATUS_CR if is_status else MAX_REPLY - 2)
        i = pos + 3
        # past the checked prefix (the error tag, the status flags), a run of bytes the body
        # allows is skipped in one regex step: each would only have been passed over below
        run = _REPLY_RUN[kind]
        runs_from = i + (7 if kind == _E_KIND else 3 if is_status else 0)
        while i < n:
            if runs_from <= i < limit:
                i = run.match(data, i, min(n, limit)).end()  # type: ignore[union-attr]
                if i >= n:
                    break
            b = data[i]
            j = i - pos - 3  # index in the body
            if b == _CR:
                if is_status and i != limit:
                    return 0
                if i + 1 >= n:
                    return 0 if final else None
                if data[i + 1] != _LF or not _reply_complete(kind, data, pos + 3, i):
                    return 0
                if self._record_inside(data, pos + 3, i + 2):
                    return 0  # garbage before a data record, not a reply: keep the record
                return self._take_reply(data, pos, i + 2, st, kind)
            if i >= limit or not _PRINTABLE[b]:
                return 0
            if kind == _E_KIND:
                if j < 7 and b != _ERROR_TAG[j]:
                    return 0
            elif is_status:
                if j < 3 and b not in _HEX:
                    return 0
            elif allowed and b not in allowed:
                return 0
            i += 1
        return 0 if final else None

    def _record_inside(self, data: bytes, a: int, end: int) -> bool:
        """Whether a whole valid data record lies in ``data[a:end]`` (a reply's body and
        terminator): a numeric reply body can hold every byte of an ASCII record, so
        ``2 Q`` garbage before one would otherwise swallow it as a reply."""
        p = data.find(b"0", a, end)
        while p >= 0:
            lay = self._layouts.get(data[p + 1]) if p + 2 < end else None
            if lay is not None and _STATUS_OK[data[p + 2]] and p + lay.length <= end:
                q = p + lay.length
                if lay.scalar is not None:
                    m = lay.scalar.fullmatch(data, p, q)
                    if m is not None and lay.plausible(tuple(map(float, m.groups()))):
                        return True
                else:
                    rec = np.frombuffer(data, np.uint8, lay.length, p)[None, :]
                    if int(lay.check(rec)[0][0]) == lay.length:
                        return True
            p = data.find(b"0", p + 1, end)
        return False

    def _take_reply(self, data: bytes, pos: int, end: int, st: int, kind: int) -> int:
        raw = data[pos:end]
        self._replies.append(
            Reply(
                kind=chr(kind),
                station=None if st == _SPACE else st - 0x30,
                body=raw[3:-2].decode("ascii"),
                raw=raw,
                t=self._time_of(self._base + pos),
                offset=self._base + pos,
            )
        )
        self.stats.replies += 1
        return end

    def _bulk(
        self, data: bytes, arr: U8, pos: int, n: int, first: _Layout, runs: list[_Run]
    ) -> int:
        """Validate a run of records at once; return the new position (0: nothing taken,
        the caller checks the candidate alone). Only ever accepts what the one-by-one path
        would accept, in the same order."""
        if self._uniform:
            return self._bulk_uniform(data, arr, pos, n, first, runs)
        return self._bulk_cycle(data, arr, pos, n, first, runs)

    def _grow(self, m: int, k: int) -> None:
        # grow the batch while the stream is clean, start small again after damage, so the
        # cost follows the good records taken, not the bytes looked at
        self._bulk_rows = min(self._bulk_rows * 2, 1 << 16) if m == k else 4

    def _bulk_uniform(
        self, data: bytes, arr: U8, pos: int, n: int, lay: _Layout, runs: list[_Run]
    ) -> int:
        L = lay.length
        k = min((n - pos) // L, self._bulk_rows, max(2, _BULK_BYTES // L))
        if k < 2:
            return 0
        R = arr[pos : pos + k * L].reshape(k, L)
        fail, vals = lay.check(R)
        ok = fail == L
        m = k if ok.all() else int(ok.argmin())
        self._grow(m, k)
        if self.confirm and lay.weak:
            m -= 1  # the last one waits for the next header (checked one by one)
        if m <= 0:
            return 0
        stations = (R[:m, 1] - 0x30).astype(np.int8)
        runs.append(
            _Run(
                lay,
                data,
                pos + L * np.arange(m, dtype=np.int64),
                self._base,
                vals[:m],
                stations,
                R[:m, 2].copy(),
            )
        )
        self._accept_stations(stations[-2 * len(self._order) :].tolist())
        self._anchored = True
        return pos + m * L

    def _bulk_cycle(
        self, data: bytes, arr: U8, pos: int, n: int, first: _Layout, runs: list[_Run]
    ) -> int:
        """Stations with different output lists: predict the station order from the last
        cycle seen and check each station's column of the batch."""
        st0 = data[pos + 1] - 0x30
        cycle = self._cycle if st0 in self._cycle else self._order
        i0 = cycle.index(st0)
        order = cycle[i0:] + cycle[:i0]
        slots = [self._layouts[0x30 + s] for s in order]
        period = sum(lay.length for lay in slots)
        k = min((n - pos) // period, self._bulk_rows, max(1, _BULK_BYTES // period))
        if k < 1 or (k == 1 and len(slots) == 1):
            return 0
        R = arr[pos : pos + k * period].reshape(k, period)
        ns = len(slots)
        valid = np.zeros((k, ns), bool)
        checked: list[tuple[F64, int]] = []
        off = 0
        for j, lay in enumerate(slots):
            block = R[:, off : off + lay.length]
            fail, vals = lay.check(block)
            valid[:, j] = (fail == lay.length) & (block[:, 1] == 0x30 + order[j])
            checked.append((vals, off))
            off += lay.length
        flat = valid.reshape(-1)
        m = int(flat.size if flat.all() else flat.argmin())
        self._grow(m, flat.size)
        if self.confirm and any(lay.weak for lay in slots):
            m -= 1
        if m <= 0:
            return 0
        # one run per record, in stream order (this path is rare: mixed output lists)
        p = pos
        for i in range(m):
            row, j = divmod(i, ns)
            vals, _ = checked[j]
            lay = slots[j]
            runs.append(
                _Run(
                    lay,
                    data,
                    np.array([p], np.int64),
                    self._base,
                    vals[row : row + 1],
                    np.array([order[j]], np.int8),
                    arr[p + 2 : p + 3].copy(),
                )
            )
            p += lay.length
        self._accept_stations(order[i % ns] for i in range(max(0, m - 2 * ns), m))
        self._anchored = True
        return p

    def _accept_stations(self, stations: Iterable[int]) -> None:
        cur = self._cur_cycle
        for s in stations:
            if cur and s <= cur[-1]:
                self._cycle = tuple(cur)
                cur = [s]
            else:
                cur.append(s)
        self._cur_cycle = cur

    def _time_of(self, offset: int) -> float | None:
        if not self._chunks:
            return None
        ch = self._chunks.table()
        i = int(np.searchsorted(ch[:, 0], offset, side="right")) - 1
        if i < 0 or not offset < ch[i, 1]:
            return None
        return float(ch[i, 2] - (ch[i, 1] - 1 - offset) * self.byte_time)

    def _times(self, offsets: I64, ch: F64 | None) -> F64:
        """Read times of the first bytes at ``offsets``, back-dated within their chunk;
        ``ch``: the chunk table ``(c, 3)`` (start, end, t), None when no time came."""
        if ch is None:
            return np.full(offsets.shape, np.nan)
        idx = np.searchsorted(ch[:, 0], offsets, side="right") - 1
        ok = idx >= 0
        idx = np.clip(idx, 0, None)
        t: F64 = ch[idx, 2] - (ch[idx, 1] - 1 - offsets) * self.byte_time
        inside = ok & (offsets < ch[idx, 1])
        out: F64 = np.where(inside, t, np.nan)
        return out

    def _count(self, runs: list[_Run]) -> None:
        st = self.stats
        for r in runs:
            st.records += len(r.offsets)
            if (r.errors != _SPACE).any():
                for e in r.errors[r.errors != _SPACE].tolist():
                    ch = chr(e)
                    st.flagged[ch] = st.flagged.get(ch, 0) + 1

    def _records(self, runs: list[_Run]) -> list[Record]:
        if not runs:
            return []
        self._count(runs)
        out: list[Record] = []
        chr_ = _CHR
        for r in runs:
            k = len(r.starts)
            if r.times is None or np.isnan(r.times).all():
                times: list[float | None] = [None] * k
            else:
                times = [None if t != t else t for t in r.times.tolist()]
            fmt = r.layout.fmt
            L = r.layout.length
            src = r.src
            base = r.base
            starts = r.starts.tolist()
            out.extend(
                map(
                    Record,
                    r.stations.tolist(),
                    [chr_[e] for e in r.errors.tolist()],
                    map(tuple, r.values.tolist()),
                    [fmt] * k,
                    [src[p : p + L] for p in starts],
                    times,
                    [p + base for p in starts],
                )
            )
        return out

    def _table(self, runs: list[_Run]) -> RecordTable:
        if not runs:
            return _empty_table(self.units)
        self._count(runs)
        from fastrak.outputlist import QUANTITY_COUNT

        n = sum(len(r.starts) for r in runs)
        quantities: dict[str, F64] = {}
        start = 0
        for r in runs:
            k = len(r.starts)
            for q, (a, b) in r.layout.fmt._slices.items():
                if q not in quantities:
                    quantities[q] = np.full((n, QUANTITY_COUNT[q]), np.nan)
                quantities[q][start : start + k] = r.values[:, a:b]
            start += k
        return RecordTable(
            t=np.concatenate(
                [r.times if r.times is not None else np.full(len(r.starts), np.nan) for r in runs]
            ),
            station=np.concatenate([r.stations for r in runs]),
            error=np.concatenate([r.errors for r in runs]),
            offset=np.concatenate([r.offsets for r in runs]),
            quantities=quantities,
            units=self.units,
        )


def decode_bytes(
    data: bytes,
    output_list: OutputList
    | str
    | Sequence[int]
    | Mapping[int, OutputList | str | RecordFormat] = (DEFAULT_OUTPUT_LIST),
    **kwargs: object,
) -> tuple[list[Record], DecoderStats]:
    """Decode a complete byte stream: ``(records, stats)``."""
    dec = Decoder(output_list, **kwargs)  # type: ignore[arg-type]
    recs = dec.feed(data)
    recs.extend(dec.flush())
    return recs, dec.stats


# -------------------------------------------------------------------------------------
# encoding


def _fixed(v: float, d: int) -> bytes:
    if not math.isfinite(v):
        raise EncodeError(f"value {v!r} is not finite")
    s = f"{v:7.{d}f}"
    if len(s) != 7:
        raise EncodeError(f"value {v!r} does not fit the 7-character field ('{s}')")
    return s.encode("ascii")


def _ext(v: float) -> bytes:
    if not math.isfinite(v):
        raise EncodeError(f"value {v!r} is not finite")
    s = f"{v: .5E} "
    if len(s) != 13:
        raise EncodeError(f"value {v!r} does not fit the 13-character extended field ('{s}')")
    return s.encode("ascii")


_F32 = struct.Struct("<f")


def encode_record(
    station: int, values: Sequence[float], fmt: RecordFormat, *, error: str = NO_ERROR
) -> bytes:
    """The bytes of a data record: header, then each item of ``fmt.output_list``.

    ``values`` is the flattened value vector (see :class:`fastrak.records.Record`), in the
    device's units. ASCII numbers are written exactly as the device's ``%7.2f``/``%7.4f``.
    """
    if station not in STATIONS:
        raise EncodeError(f"station must be 1-4; got {station!r}")
    if len(error) != 1 or not _STATUS_OK[ord(error[0])]:
        raise EncodeError(f"the error byte must be a space or a letter; got {error!r}")
    if len(values) != fmt.value_count:
        raise EncodeError(
            f"output list {fmt.output_list} needs {fmt.value_count} values; got {len(values)}"
        )
    out = bytearray(b"0")
    out += str(station).encode()
    out += error.encode()
    vi = 0
    first16 = True
    binary = fmt.format is Format.BINARY
    for code in fmt.output_list.items:
        it = ITEMS[code]
        kind = it.kind(fmt.format)
        vs = values[vi : vi + it.count]
        vi += it.count
        if kind is FieldKind.SPACE:
            out += b" "
        elif kind is FieldKind.CRLF:
            out += b"\r\n"
        elif kind is FieldKind.FIXED2:
            for v in vs:
                out += _fixed(float(v), 2)
        elif kind is FieldKind.FIXED4:
            for v in vs:
                out += _fixed(float(v), 4)
        elif kind is FieldKind.EXT:
            for v in vs:
                out += _ext(float(v))
        elif kind is FieldKind.FLOAT32:
            for v in vs:
                fv = float(v)
                if not math.isfinite(fv):
                    raise EncodeError(f"value {v!r} is not finite")
                try:
                    out += _F32.pack(fv)
                except OverflowError:
                    raise EncodeError(f"value {v!r} overflows a 32-bit float") from None
        elif kind is FieldKind.BITS16:
            for v in vs:
                q = round(float(v) * 8192.0 / it.scale16)
                if not -8192 <= q <= 8191:
                    raise EncodeError(
                        f"value {v!r} is outside the 16-bit range of item {code} (±{it.scale16})"
                    )
                u = (q * 4) & 0xFFFF
                b0 = (u >> 2) & 0x7F
                if first16:
                    b0 |= 0x80
                    first16 = False
                out += bytes((b0, (u >> 9) & 0x7F))
        elif kind is FieldKind.STYLUS:
            s = int(vs[0])
            if s not in (0, 1):
                raise EncodeError(f"the stylus switch is 0 or 1; got {vs[0]!r}")
            out += (b" " if binary else b"") + (b"1" if s else b"0")
    return bytes(out)


# -------------------------------------------------------------------------------------
# commands (host -> device)

CR = b"\r"


class Commands:
    """Builders for the command bytes the driver sends.

    Single-letter commands take no terminator; the others end with ``terminator`` (CR, as
    VRPN and VESS send; the device and the emulator also accept LF, CR LF and LF CR).
    """

    def __init__(self, terminator: bytes = CR) -> None:
        self.t = terminator

    continuous = b"C"
    stop = b"c"
    poll = b"P"
    status = b"S"
    reinitialise = b"\x19"  # ^Y
    suspend = b"\x13"  # ^S (XOFF)
    resume = b"\x11"  # ^Q (XON)

    @staticmethod
    def data_format(fmt: Format) -> bytes:
        return fmt.command

    @staticmethod
    def units(units: Units) -> bytes:
        return units.command

    def output_list(self, station: int, ol: OutputList) -> bytes:
        return f"O{station},{ol}".encode() + self.t

    def read_output_list(self, station: int) -> bytes:
        return f"O{station}".encode() + self.t

    def station_state(self, station: int, on: bool) -> bytes:
        return f"l{station},{int(on)}".encode() + self.t

    def read_station_state(self, station: int) -> bytes:
        return f"l{station}".encode() + self.t

    def hemisphere(self, station: int, x: float, y: float, z: float) -> bytes:
        return f"H{station},{x:g},{y:g},{z:g}".encode() + self.t


# -------------------------------------------------------------------------------------
# replies (device -> host), used by the emulator


def _station_char(station: int | None) -> bytes:
    return b" " if station is None else str(station).encode()


def encode_status(
    *,
    station: int | None,
    fmt: Format,
    units: Units,
    continuous: bool,
    compensation: bool = False,
    bit_error: int | None = None,
    sensor_map: str = "1",
    firmware: str = "3.000",
    system_id: str = "",
) -> bytes:
    """The 55-byte status record (manual pp. 73-74)."""
    flags = 0x3F0 | (fmt is Format.BINARY) | (units is Units.CM) << 1
    flags |= compensation << 2 | continuous << 3
    bit = "   " if bit_error is None else f"{bit_error:3d}"
    body = f"{flags:3X}{bit} F3{sensor_map[:1]:1}  {firmware[:6]:>6}{system_id[:32]:<32}"
    out = b"2" + _station_char(station) + b"S" + body.encode("ascii") + b"\r\n"
    assert len(out) == 55, out
    return out


def encode_station_states(station: int, states: Sequence[bool]) -> bytes:
    return (
        b"2"
        + _station_char(station)
        + b"l"
        + "".join("1" if s else "0" for s in states).encode()
        + b"\r\n"
    )


def encode_output_list_reply(station: int, ol: OutputList) -> bytes:
    return (
        b"2"
        + _station_char(station)
        + b"O"
        + "".join(f"{i:2d}" for i in ol.items).encode()
        + b"\r\n"
    )


def encode_error_reply(
    command: str, code: int, *, position: int = 1, field: int = 1, station: int = 1
) -> bytes:
    """The command-error record (manual p. 94)."""
    text = "".join(c if 0x20 <= ord(c) < 0x7F else "?" for c in command)[:60]
    return (
        f"2 E*ERROR*{text}*ERROR* EC {code}*PS{position:<2d} *FL{field:<2d}*ST{station - 1}".encode(
            "ascii"
        )
        + b"\r\n"
    )


__all__ = [
    "MAX_REPLY",
    "REASONS",
    "Commands",
    "Decoder",
    "DecoderStats",
    "RecordTable",
    "decode_bytes",
    "encode_error_reply",
    "encode_output_list_reply",
    "encode_record",
    "encode_station_states",
    "encode_status",
]
