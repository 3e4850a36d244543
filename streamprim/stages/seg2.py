"""Incremental SEG-2: the live segment detector.

It applies exactly the rules of batch :func:`streamprim.primitives.segmentation.seg2` (see
that module for the definitions) to a stream of filtered joint angles, and emits each segment
as soon as its end is certain:

* a segment ended by a rest is emitted on the first slow sample after it (``z <= threshold``):
  zero lookahead beyond that sample, since the backward-difference velocity is causal;
* a segment that reaches ``max_samples`` is cut at its slowest sample when the next moving
  sample arrives (the rest of it goes on as the open segment);
* :meth:`IncrementalSeg2.flush` emits a segment still open at the end of the stream.

Memory is bounded: only the open segment is kept, at most ``max_samples + 1`` samples
(``max_duration_s * fs + 1``; 241 samples of 4 angles at the defaults).

On the same causally filtered signal, the segments pushed out (plus those of ``flush()``)
equal batch ``seg2_closing(angles, fs, params)``, segment for segment and ``closed_at`` for
``closed_at``, whatever the chunking.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from streamprim.errors import SegmentationError
from streamprim.primitives.segmentation import (
    DEFAULT_FS,
    Seg2Params,
    Segment,
    amplitude_deg,
    velocity_from_difference,
    z_from_velocity,
)

FloatArray = npt.NDArray[np.float64]

CloseReason = Literal["rest", "max_duration", "flush"]


@dataclass(frozen=True, eq=False)
class ClosedSegment:
    """A segment emitted by :class:`IncrementalSeg2`.

    Attributes:
        start: index of its first sample in the stream (0 = first sample since reset).
        end: one past its last sample (end exclusive).
        t: ``(m,)`` the samples' times as pushed (seconds, device clock), ``m = end - start``.
        angles: ``(m, c)`` the samples' filtered angles, degrees.
        closed_at: index of the sample whose arrival made the end certain (``end`` for a
            segment ended by a rest; the sample that forced a maximum-duration cut; the
            stream length for ``flush()``).
        reason: ``"rest"``, ``"max_duration"`` or ``"flush"``.
    """

    start: int
    end: int
    t: FloatArray = field(repr=False)
    angles: FloatArray = field(repr=False)
    closed_at: int
    reason: CloseReason

    @property
    def segment(self) -> Segment:
        """The sample range as a batch :class:`Segment`."""
        return Segment(self.start, self.end)

    @property
    def t_start(self) -> float:
        """Time of the first sample, s."""
        return float(self.t[0])

    @property
    def t_end(self) -> float:
        """Time of the last sample, s."""
        return float(self.t[-1])


def _resolve(params: Seg2Params | float | None) -> Seg2Params:
    if params is None:
        return Seg2Params()
    if isinstance(params, Seg2Params):
        return params
    return Seg2Params(threshold=float(params))


class IncrementalSeg2:
    """Streaming SEG-2 detector with bounded memory.

    Args:
        params: :class:`Seg2Params` or a bare threshold in (deg/s)^2 (defaults when None).
        fs: nominal sampling rate, Hz; velocities are ``diff * fs`` as in batch (the
            pushed ``t`` is carried into the segments, not differentiated).
        channels: angles per sample (4).

    ``push(t (n,), angles (n, channels))`` returns the segments closed by these samples;
    ``flush()`` ends the stream; ``reset()`` starts a new one.
    """

    def __init__(
        self, params: Seg2Params | float | None = None, fs: float = DEFAULT_FS, channels: int = 4
    ) -> None:
        self.params = _resolve(params)
        self.min_samples, self.max_samples = self.params.samples(fs)
        self.fs = float(fs)
        if isinstance(channels, bool) or not isinstance(channels, int) or channels < 1:
            raise SegmentationError(f"channels must be an integer >= 1, got {channels!r}")
        self.channels = channels
        cap = self.max_samples + 1
        self._bt = np.empty(cap, dtype=np.float64)
        self._bx = np.empty((cap, channels), dtype=np.float64)
        self._bz = np.empty(cap, dtype=np.float64)
        self.reset()

    # -- state ---------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the stream; the next sample is sample 0 of a new one."""
        self.samples_seen = 0
        self._last_t = 0.0
        self._last_x: FloatArray | None = None
        self._last_z = 0.0
        self._open = False
        self._start = 0
        self._len = 0
        self._flushed = False

    def clone(self) -> IncrementalSeg2:
        """A fresh detector with the same parameters (state not copied)."""
        return IncrementalSeg2(self.params, self.fs, self.channels)

    @property
    def open_start(self) -> int | None:
        """Index of the first sample of the open segment, or None at rest."""
        return self._start if self._open else None

    @property
    def open_length(self) -> int:
        """Samples held for the open segment (0 at rest); never above ``max_samples + 1``."""
        return self._len if self._open else 0

    # -- streaming -----------------------------------------------------------------------

    def push(self, t: npt.ArrayLike, angles: npt.ArrayLike) -> list[ClosedSegment]:
        """Feed the next samples; return the segments whose end became certain.

        Args:
            t: ``(n,)`` sample times, seconds.
            angles: ``(n, channels)`` filtered angles, degrees (a ``(channels,)`` single
                sample with a scalar ``t`` is accepted too).

        Raises:
            SegmentationError: wrong shapes, non-finite values, or a push after ``flush()``
                (the state is left unchanged).
        """
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        xx = np.asarray(angles, dtype=np.float64)
        if xx.ndim == 1 and xx.shape[0] == self.channels:
            xx = xx[np.newaxis, :]
        if tt.ndim != 1 or xx.ndim != 2 or xx.shape != (tt.shape[0], self.channels):
            raise SegmentationError(
                f"IncrementalSeg2.push: expected t (n,) and angles (n, {self.channels}), got "
                f"t {tt.shape} and angles {xx.shape}"
            )
        if self._flushed:
            raise SegmentationError(
                "IncrementalSeg2.push after flush(): the stream has ended; call reset() first"
            )
        n = tt.shape[0]
        if n == 0:
            return []
        if n == 1:  # the live path: scalar checks cost less than two array reductions
            finite = math.isfinite(tt[0]) and all(map(math.isfinite, xx[0].tolist()))
        else:
            finite = bool(np.isfinite(xx).all() and np.isfinite(tt).all())
        if not finite:
            bad = int(np.flatnonzero(~(np.isfinite(tt) & np.all(np.isfinite(xx), axis=1)))[0])
            raise SegmentationError(
                f"IncrementalSeg2.push: sample {self.samples_seen + bad} is not finite "
                f"(t={float(tt[bad])!r}, angles={xx[bad].tolist()!r})"
            )
        if n == 1:
            return self._push_one(float(tt[0]), xx[0])
        prev = xx[0] if self._last_x is None else self._last_x
        diff = np.empty_like(xx)
        diff[0] = xx[0] - prev
        diff[1:] = xx[1:] - xx[:-1]
        z = z_from_velocity(velocity_from_difference(diff, self.fs))
        moving = z > self.params.threshold
        if self._last_x is None:
            moving[0] = False  # sample 0 of a stream is at rest by definition (v[0] = 0)

        out: list[ClosedSegment] = []
        g0 = self.samples_seen
        cuts = (np.flatnonzero(moving[1:] != moving[:-1]) + 1).tolist()
        for p, q in itertools.pairwise([0, *cuts, n]):
            if moving[p]:
                if not self._open:
                    self._open = True
                    self._start = g0 + p - 1
                    self._len = 0
                    if p == 0:
                        assert self._last_x is not None  # moving[0] is False on sample 0
                        self._append(
                            np.array([self._last_t]),
                            self._last_x[np.newaxis, :],
                            np.array([self._last_z]),
                        )
                    else:
                        self._append(tt[p - 1 : p], xx[p - 1 : p], z[p - 1 : p])
                self._extend(tt[p:q], xx[p:q], z[p:q], out)
            elif self._open:
                self._emit(self._len, g0 + p, "rest", out)
                self._open = False
                self._len = 0
        self.samples_seen = g0 + n
        self._last_t = float(tt[-1])
        self._last_x = xx[-1].copy()
        self._last_z = float(z[-1])
        return out

    def _push_one(self, t: float, row: FloatArray) -> list[ClosedSegment]:
        """One sample, with scalar arithmetic (the live path's usual chunk).

        Computes z with the same operations in the same order as the vectorised path
        (``(x - prev) * fs``, squares summed column by column), so the bits agree.
        """
        out: list[ClosedSegment] = []
        i = self.samples_seen
        moving = False
        z = 0.0
        if self._last_x is not None:
            first = True
            for a, b in zip(row.tolist(), self._last_x.tolist(), strict=True):
                v = (a - b) * self.fs
                z = v * v if first else z + v * v
                first = False
            moving = z > self.params.threshold
        if moving:
            if not self._open:
                assert self._last_x is not None
                self._open = True
                self._start = i - 1
                self._len = 0
                self._put(self._last_t, self._last_x, self._last_z)
            self._put(t, row, z)
            if self._len > self.max_samples:
                self._cut(out)
        elif self._open:
            self._emit(self._len, i, "rest", out)
            self._open = False
            self._len = 0
        self.samples_seen = i + 1
        self._last_t = t
        self._last_x = row.copy()
        self._last_z = z
        return out

    def _put(self, t: float, x: FloatArray, z: float) -> None:
        k = self._len
        self._bt[k] = t
        self._bx[k] = x
        self._bz[k] = z
        self._len = k + 1

    def flush(self) -> list[ClosedSegment]:
        """End the stream: emit the open segment if it is long enough."""
        out: list[ClosedSegment] = []
        if self._open:
            self._emit(self._len, self.samples_seen, "flush", out)
            self._open = False
            self._len = 0
        self._flushed = True
        return out

    # -- internals -----------------------------------------------------------------------

    def _append(self, t: FloatArray, x: FloatArray, z: FloatArray) -> None:
        k = t.shape[0]
        self._bt[self._len : self._len + k] = t
        self._bx[self._len : self._len + k] = x
        self._bz[self._len : self._len + k] = z
        self._len += k

    def _emit(
        self, length: int, closed_at: int, reason: CloseReason, out: list[ClosedSegment]
    ) -> None:
        if (
            length >= self.min_samples
            and amplitude_deg(self._bx[:length]) >= self.params.min_amplitude_deg
        ):
            out.append(
                ClosedSegment(
                    start=self._start,
                    end=self._start + length,
                    t=self._bt[:length].copy(),
                    angles=self._bx[:length].copy(),
                    closed_at=closed_at,
                    reason=reason,
                )
            )

    def _extend(
        self, t: FloatArray, x: FloatArray, z: FloatArray, out: list[ClosedSegment]
    ) -> None:
        """Append moving samples to the open segment, cutting it at ``max_samples``."""
        k, m = 0, t.shape[0]
        hi = self.max_samples
        while k < m:
            room = hi - self._len
            if m - k <= room:
                self._append(t[k:], x[k:], z[k:])
                return
            self._append(t[k : k + room], x[k : k + room], z[k : k + room])
            k += room
            # Sample k would make the open segment longer than max_samples: cut it at its
            # slowest sample, as batch split_long does.
            self._append(t[k : k + 1], x[k : k + 1], z[k : k + 1])
            self._cut(out)
            k += 1

    def _cut(self, out: list[ClosedSegment]) -> None:
        """The open segment holds ``max_samples + 1`` samples: cut it at its slowest sample,
        as batch ``split_long`` does, and keep the rest open."""
        lo, hi = self.min_samples, self.max_samples
        c = lo + int(np.argmin(self._bz[lo : hi + 1]))
        self._emit(c, self._start + hi, "max_duration", out)
        rem = hi + 1 - c
        self._bt[:rem] = self._bt[c : hi + 1].copy()
        self._bx[:rem] = self._bx[c : hi + 1].copy()
        self._bz[:rem] = self._bz[c : hi + 1].copy()
        self._len = rem
        self._start += c

    def __repr__(self) -> str:
        return f"IncrementalSeg2(params={self.params!r}, fs={self.fs}, channels={self.channels})"


__all__ = ["ClosedSegment", "IncrementalSeg2"]
