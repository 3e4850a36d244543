"""A recording CSV's data lines, parsed in one compiled pass (the fast path of the reader).

:func:`scan_rows` reads the bytes after the header line: ``ncols`` decimal numbers a line,
separated by ``,``, lines ending in ``\\n`` or ``\\r\\n``. A number is an optional ``-``,
digits with an optional ``.`` among or after them (``1``, ``1.5``, ``.5``, ``1.``) and an
optional ``e[+-]digits`` exponent, as :func:`repr` and ``%f`` write them. Anything
else (a blank line, a comment, spaces, ``+``, ``nan``, a wrong field count) makes it give
up and return None: :mod:`streamprim.recordings` then takes its general path, which finds
and names the bad line.

Every value is the correctly rounded double of its text, the same bits as Python's
:func:`float` and ``np.loadtxt``. With ``m`` its digits as an integer and ``10**-k`` its
scale: for ``m <= 2**53`` and ``|k| <= 22`` it is one exact integer divided (or multiplied)
by one exact power of ten, a single IEEE rounding (Clinger's fast path); for a longer ``m``
(17 to 19 digits, as :func:`repr` writes many times) and ``0 <= k <= 22``, an exact long
division in 64-bit integers, rounded half to even (:func:`_exact_quotient`); the rare rest
(more digits, large exponents) is handed back and converted with :func:`float`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from streamprim.jit import jit

_POW10 = np.array([10.0**i for i in range(23)])  # each exact in float64
_POW5 = np.array([5**i for i in range(23)], dtype=np.int64)  # 5**22 < 2**52
_EXACT = 2**53
_ACC_MAX = (2**63 - 1 - 9) // 10  # accumulate digits while another one cannot overflow


@jit
def _bits(x: int) -> int:
    n = 0
    while x > 0:
        x >>= 1
        n += 1
    return n


@jit
def _exact_quotient(m: int, k: int, pow5: NDArray[np.int64]) -> float:
    """The correctly rounded double of ``m / 10**k``, for 0 < m < 2**63 and 0 <= k <= 22.

    ``m / 10**k = (m * 2**s / 5**k) * 2**(-s-k)``. Long division of ``m * 2**s`` by ``5**k``
    (< 2**52), eleven bits of ``2**s`` a step, keeps every intermediate in 64 bits and gives
    a quotient of 54 to 64 bits and a remainder; the quotient is then rounded to 53 bits,
    half to even, with the remainder as the sticky bit.
    """
    d = pow5[k]
    s = max(0, 55 + _bits(d) - _bits(m))
    q = m // d
    r = m % d
    left = s
    while left > 0:
        b = min(11, left)
        r <<= b
        q = (q << b) | (r // d)
        r = r % d
        left -= b
    extra = _bits(q) - 53
    mant = q >> extra
    rem = q & ((1 << extra) - 1)
    half = 1 << (extra - 1)
    if rem > half or (rem == half and (r != 0 or (mant & 1) == 1)):
        mant += 1
        if mant == (1 << 53):
            mant >>= 1
            extra += 1
    return math.ldexp(float(mant), extra - s - k)


@jit
def _scan(
    buf: NDArray[np.uint8],
    ncols: int,
    out: NDArray[np.float64],
    slow: NDArray[np.int64],
    pow10: NDArray[np.float64],
    pow5: NDArray[np.int64],
) -> tuple[int, int, int]:
    """Parse ``buf`` into ``out`` (rows, ncols); returns (rows, slow tokens, stop).

    ``stop`` is -1 when the whole buffer parsed, else the offset where it gave up. Tokens
    that need a correctly rounded conversion of more digits go to ``slow`` as (flat index,
    start, end) and are left as 0 in ``out``; ``stop`` is -2 when there are more of them
    than ``slow`` has rows.
    """
    n = buf.shape[0]
    i = 0
    row = 0
    ns = 0
    maxrow = out.shape[0]
    while i < n:
        if row == maxrow:
            return row, ns, i
        for c in range(ncols):
            start = i
            neg = False
            if i < n and buf[i] == 45:  # '-'
                neg = True
                i += 1
            m = 0
            digits = 0
            big = False
            k = 0  # digits after the point
            while i < n and 48 <= buf[i] <= 57:
                if m <= _ACC_MAX:
                    m = m * 10 + (buf[i] - 48)
                else:
                    big = True
                digits += 1
                i += 1
            if i < n and buf[i] == 46:  # '.'
                i += 1
                while i < n and 48 <= buf[i] <= 57:
                    if m <= _ACC_MAX:
                        m = m * 10 + (buf[i] - 48)
                        k += 1
                    else:
                        big = True
                    digits += 1
                    i += 1
            if digits == 0:
                return row, ns, start
            ex = 0
            if i < n and (buf[i] == 101 or buf[i] == 69):  # 'e' / 'E'
                i += 1
                eneg = False
                if i < n and (buf[i] == 45 or buf[i] == 43):
                    eneg = buf[i] == 45
                    i += 1
                edigits = 0
                while i < n and 48 <= buf[i] <= 57:
                    if ex < 100_000:
                        ex = ex * 10 + (buf[i] - 48)
                    edigits += 1
                    i += 1
                if edigits == 0:
                    return row, ns, start
                if eneg:
                    ex = -ex
            e10 = ex - k
            if m > _EXACT and not big and -22 <= e10 <= 0:
                v = _exact_quotient(m, -e10, pow5)
            elif big or m > _EXACT or e10 < -22 or e10 > 22:
                if ns == slow.shape[0]:
                    return row, ns, -2  # no room left: the caller gives more
                slow[ns, 0] = row * ncols + c
                slow[ns, 1] = start
                slow[ns, 2] = i
                ns += 1
                v = 0.0
            elif e10 < 0:
                v = float(m) / pow10[-e10]
            else:
                v = float(m) * pow10[e10]
            out[row, c] = -v if neg else v
            if c < ncols - 1:
                if i < n and buf[i] == 44:  # ','
                    i += 1
                else:
                    return row, ns, i
        # end of line
        if i < n:
            if buf[i] == 10:
                i += 1
            elif buf[i] == 13 and i + 1 < n and buf[i + 1] == 10:
                i += 2
            else:
                return row, ns, i
        row += 1
    return row, ns, -1


def scan_rows(data: bytes, ncols: int) -> NDArray[np.float64] | None:
    """The (rows, ncols) values of ``data`` (see the module docstring), or None."""
    if not data:
        return None
    buf = np.frombuffer(data, dtype=np.uint8)
    cap = data.count(b"\n") + 1
    out = np.empty((cap, ncols), dtype=np.float64)
    # room for one such token a line, else (rare: a file of tiny or huge exponents) for all
    slow = np.empty((cap, 3), dtype=np.int64)
    rows, ns, stop = _scan(buf, ncols, out, slow, _POW10, _POW5)
    if stop == -2:
        slow = np.empty((cap * ncols, 3), dtype=np.int64)
        rows, ns, stop = _scan(buf, ncols, out, slow, _POW10, _POW5)
    if stop != -1:
        return None
    flat = out.reshape(-1)
    for idx, s, e in slow[:ns].tolist():
        flat[idx] = float(data[s:e])
    return out[:rows]


__all__ = ["scan_rows"]
