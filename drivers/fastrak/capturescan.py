"""A capture file's chunks found in one compiled pass (numba), not one Python step each.

A capture is a chain of chunks, each a 13-byte header ``<dIB`` and its bytes (see
:mod:`fastrak.capture`); where a chunk starts depends on the sizes of all before it, so the
walk is sequential. An hour of reads at 30 Hz is 100,000 chunks or more: walked in Python,
with a tuple and a bytes object each, that costs more than decoding their records. Here the
walk only follows the sizes, and numpy reads the headers' fields as columns afterwards.

Imported by :func:`fastrak.capture.parse_capture` on first use (numba takes a moment to
import, and the transport, which writes captures, never needs it).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

HEAD = 13  # struct.calcsize("<dIB")


@njit(cache=True, nogil=True)
def _heads(raw: NDArray[np.uint8], pos: int) -> tuple[NDArray[np.int64], int, int]:
    n = raw.size
    out = np.empty(max(0, (n - pos) // HEAD), np.int64)
    m = 0
    bad = -1
    while pos + HEAD <= n:
        if raw[pos + 12] > 1:
            bad = pos
            break
        size = (
            np.int64(raw[pos + 8])
            | (np.int64(raw[pos + 9]) << 8)
            | (np.int64(raw[pos + 10]) << 16)
            | (np.int64(raw[pos + 11]) << 24)
        )
        if pos + HEAD + size > n:
            break
        out[m] = pos
        m += 1
        pos = pos + HEAD + int(size)
    return out[:m], pos, bad


def chunk_heads(raw: bytes | bytearray, pos: int) -> tuple[NDArray[np.int64], int, int]:
    """The offsets of the whole chunks' headers in ``raw`` from ``pos`` on, where the walk
    stopped (the end of the last whole chunk), and the offset of a header whose direction
    byte is neither 0 nor 1 (-1: none; the walk stops there)."""
    arr = np.frombuffer(raw, np.uint8)
    heads, end, bad = _heads(arr, int(pos))
    return heads, int(end), int(bad)


@njit(cache=True, nogil=True)
def _gather(
    raw: NDArray[np.uint8], starts: NDArray[np.int64], sizes: NDArray[np.int64]
) -> NDArray[np.uint8]:
    out = np.empty(sizes.sum(), np.uint8)
    j = 0
    for i in range(starts.size):
        s = starts[i]
        k = sizes[i]
        out[j : j + k] = raw[s : s + k]
        j += k
    return out


def gather(raw: bytes | bytearray, starts: NDArray[np.int64], sizes: NDArray[np.int64]) -> bytes:
    """The byte ranges ``raw[starts[i] : starts[i] + sizes[i]]`` one after another."""
    arr = np.frombuffer(raw, np.uint8)
    return _gather(arr, np.asarray(starts, np.int64), np.asarray(sizes, np.int64)).tobytes()


__all__ = ["HEAD", "chunk_heads", "gather"]
