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

A detector keeps its state in one slot of a :class:`Seg2Bank` (its own, or one shared by the
trackers of a process): the one-sample step of every detector of a bank is one compiled
call (:func:`push_rows`), which the live service runs for all its trackers' frames of a
loop turn at once; a detector alone runs the same kernel on its own slot.

On the same causally filtered signal, the segments pushed out (plus those of ``flush()``)
equal batch ``seg2_closing(angles, fs, params)``, segment for segment and ``closed_at`` for
``closed_at``, whatever the chunking.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from streamprim.errors import SegmentationError
from streamprim.jit import jit
from streamprim.primitives.segmentation import (
    DEFAULT_FS,
    Seg2Params,
    Segment,
    amplitude_deg,
    velocity_from_difference,
    z_from_velocity,
)
from streamprim.stages.bank import SlotBank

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


# a slot's integer state: samples seen, whether a previous sample exists, whether a segment
# is open, its first sample's index, the samples it holds; its float state: the previous
# sample's time and z; its settings: fs and threshold (float), max_samples (integer)
_SEEN, _HAS_LAST, _OPEN, _START, _LEN, _MAX = range(6)
_LAST_T, _LAST_Z, _FS, _THRESHOLD = range(4)


class Seg2Bank(SlotBank):
    """The state of several :class:`IncrementalSeg2` detectors with the same channels and
    ``max_samples``, one slot each, in arrays the compiled step indexes by slot.

    ``si`` ``(slots, 6)`` and ``sf`` ``(slots, 4)`` the scalar state and settings (see the
    ``_SEEN`` ... names), ``lx`` ``(slots, c)`` the previous sample, ``bt``, ``bx``, ``bz``
    the open segment's times, angles and z (``max_samples + 1`` rows per slot).
    """

    si: npt.NDArray[np.int64]
    sf: FloatArray
    lx: FloatArray
    bt: FloatArray
    bx: FloatArray
    bz: FloatArray

    def __init__(self, channels: int, max_samples: int, size: int = 1) -> None:
        cap = max_samples + 1
        super().__init__(
            {
                "si": ((6,), np.int64, "zeros"),
                "sf": ((4,), np.float64, "zeros"),
                "lx": ((channels,), np.float64, "zeros"),
                "bt": ((cap,), np.float64, "empty"),
                "bx": ((cap, channels), np.float64, "empty"),
                "bz": ((cap,), np.float64, "empty"),
            },
            {"channels": channels, "max_samples": max_samples},
            size,
        )


@jit
def _step_rows(
    slots: npt.NDArray[np.int64],
    t: FloatArray,
    x: FloatArray,
    si: npt.NDArray[np.int64],
    sf: FloatArray,
    lx: FloatArray,
    bt: FloatArray,
    bx: FloatArray,
    bz: FloatArray,
    code: npt.NDArray[np.int64],
    length: npt.NDArray[np.int64],
) -> None:
    """One sample ``t[j]``, ``x[j]`` for the detector in slot ``slots[j]``, for each j
    (finite values; each slot at most once).

    ``code[j]``: 0 nothing closed; 1 the open segment ended at rest (``length[j]`` samples,
    still in the slot's buffer); 2 the open segment holds ``max_samples + 1`` samples and
    must be cut. z is ``(x - prev) * fs`` squared and summed column by column, the
    operations and order of the vectorised path, so the bits agree.
    """
    for j in range(slots.shape[0]):
        k = slots[j]
        i = si[k, _SEEN]
        z = 0.0
        moving = False
        code[j] = 0
        if si[k, _HAS_LAST]:
            fs = sf[k, _FS]
            for c in range(x.shape[1]):
                v = (x[j, c] - lx[k, c]) * fs
                z = v * v if c == 0 else z + v * v
            moving = z > sf[k, _THRESHOLD]
        if moving:
            if not si[k, _OPEN]:
                si[k, _OPEN] = 1
                si[k, _START] = i - 1
                bt[k, 0] = sf[k, _LAST_T]
                bx[k, 0, :] = lx[k, :]
                bz[k, 0] = sf[k, _LAST_Z]
                si[k, _LEN] = 1
            n = si[k, _LEN]
            bt[k, n] = t[j]
            bx[k, n, :] = x[j, :]
            bz[k, n] = z
            si[k, _LEN] = n + 1
            if n + 1 > si[k, _MAX]:
                code[j] = 2
        elif si[k, _OPEN]:
            code[j] = 1
            length[j] = si[k, _LEN]
            si[k, _OPEN] = 0
            si[k, _LEN] = 0
        si[k, _SEEN] = i + 1
        sf[k, _LAST_T] = t[j]
        lx[k, :] = x[j, :]
        sf[k, _LAST_Z] = z
        si[k, _HAS_LAST] = 1


class IncrementalSeg2:
    """Streaming SEG-2 detector with bounded memory.

    Args:
        params: :class:`Seg2Params` or a bare threshold in (deg/s)^2 (defaults when None).
        fs: nominal sampling rate, Hz; velocities are ``diff * fs`` as in batch (the
            pushed ``t`` is carried into the segments, not differentiated).
        channels: angles per sample (4).

    ``push(t (n,), angles (n, channels))`` returns the segments closed by these samples;
    ``flush()`` ends the stream; ``reset()`` starts a new one. The state lives in a slot of
    a :class:`Seg2Bank` (its own until a bank adopts it).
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
        self._bank = Seg2Bank(channels, self.max_samples)
        self._slot = self._bank.take()
        self.reset()

    # -- state ---------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the stream; the next sample is sample 0 of a new one."""
        b, k = self._bank, self._slot
        b.si[k] = 0
        b.si[k, _MAX] = self.max_samples
        b.sf[k] = 0.0
        b.sf[k, _FS] = self.fs
        b.sf[k, _THRESHOLD] = self.params.threshold
        b.lx[k] = 0.0
        self._flushed = False

    def clone(self) -> IncrementalSeg2:
        """A fresh detector with the same parameters (state not copied)."""
        return IncrementalSeg2(self.params, self.fs, self.channels)

    @property
    def flushed(self) -> bool:
        """Whether the stream has ended (``flush()``; ``reset()`` starts a new one)."""
        return self._flushed

    @property
    def samples_seen(self) -> int:
        """Samples pushed since the last reset."""
        return int(self._bank.si[self._slot, _SEEN])

    @property
    def open_start(self) -> int | None:
        """Index of the first sample of the open segment, or None at rest."""
        si = self._bank.si[self._slot]
        return int(si[_START]) if si[_OPEN] else None

    @property
    def open_length(self) -> int:
        """Samples held for the open segment (0 at rest); never above ``max_samples + 1``."""
        si = self._bank.si[self._slot]
        return int(si[_LEN]) if si[_OPEN] else 0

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
        if not (np.isfinite(xx).all() and np.isfinite(tt).all()):
            bad = int(np.flatnonzero(~(np.isfinite(tt) & np.all(np.isfinite(xx), axis=1)))[0])
            raise SegmentationError(
                f"IncrementalSeg2.push: sample {self.samples_seen + bad} is not finite "
                f"(t={float(tt[bad])!r}, angles={xx[bad].tolist()!r})"
            )
        if n == 1:  # the live path: the compiled one-sample step on this slot
            return push_rows([self], tt, np.ascontiguousarray(xx))[0]
        b, k = self._bank, self._slot
        si, sf, lx = b.si[k], b.sf[k], b.lx[k]
        has_last = bool(si[_HAS_LAST])
        prev = lx if has_last else xx[0]
        diff = np.empty_like(xx)
        diff[0] = xx[0] - prev
        diff[1:] = xx[1:] - xx[:-1]
        z = z_from_velocity(velocity_from_difference(diff, self.fs))
        moving = z > self.params.threshold
        if not has_last:
            moving[0] = False  # sample 0 of a stream is at rest by definition (v[0] = 0)

        out: list[ClosedSegment] = []
        g0 = int(si[_SEEN])
        cuts = (np.flatnonzero(moving[1:] != moving[:-1]) + 1).tolist()
        for p, q in itertools.pairwise([0, *cuts, n]):
            if moving[p]:
                if not si[_OPEN]:
                    si[_OPEN] = 1
                    si[_START] = g0 + p - 1
                    si[_LEN] = 0
                    if p == 0:
                        self._append(
                            np.array([sf[_LAST_T]]), lx[np.newaxis, :], np.array([sf[_LAST_Z]])
                        )
                    else:
                        self._append(tt[p - 1 : p], xx[p - 1 : p], z[p - 1 : p])
                self._extend(tt[p:q], xx[p:q], z[p:q], out)
            elif si[_OPEN]:
                self._emit(int(si[_LEN]), g0 + p, "rest", out)
                si[_OPEN] = 0
                si[_LEN] = 0
        si[_SEEN] = g0 + n
        sf[_LAST_T] = tt[-1]
        lx[:] = xx[-1]
        sf[_LAST_Z] = z[-1]
        si[_HAS_LAST] = 1
        return out

    def flush(self) -> list[ClosedSegment]:
        """End the stream: emit the open segment if it is long enough."""
        out: list[ClosedSegment] = []
        si = self._bank.si[self._slot]
        if si[_OPEN]:
            self._emit(int(si[_LEN]), int(si[_SEEN]), "flush", out)
            si[_OPEN] = 0
            si[_LEN] = 0
        self._flushed = True
        return out

    # -- internals -----------------------------------------------------------------------

    def _append(self, t: FloatArray, x: FloatArray, z: FloatArray) -> None:
        b, k = self._bank, self._slot
        n, m = int(b.si[k, _LEN]), t.shape[0]
        b.bt[k, n : n + m] = t
        b.bx[k, n : n + m] = x
        b.bz[k, n : n + m] = z
        b.si[k, _LEN] = n + m

    def _emit(
        self, length: int, closed_at: int, reason: CloseReason, out: list[ClosedSegment]
    ) -> None:
        b, k = self._bank, self._slot
        bx = b.bx[k, :length]
        if length >= self.min_samples and amplitude_deg(bx) >= self.params.min_amplitude_deg:
            start = int(b.si[k, _START])
            out.append(
                ClosedSegment(
                    start=start,
                    end=start + length,
                    t=b.bt[k, :length].copy(),
                    angles=bx.copy(),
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
        si = self._bank.si[self._slot]
        while k < m:
            room = hi - int(si[_LEN])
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
        b, k = self._bank, self._slot
        c = lo + int(np.argmin(b.bz[k, lo : hi + 1]))
        start = int(b.si[k, _START])
        self._emit(c, start + hi, "max_duration", out)
        rem = hi + 1 - c
        b.bt[k, :rem] = b.bt[k, c : hi + 1].copy()
        b.bx[k, :rem] = b.bx[k, c : hi + 1].copy()
        b.bz[k, :rem] = b.bz[k, c : hi + 1].copy()
        b.si[k, _LEN] = rem
        b.si[k, _START] = start + c

    def __repr__(self) -> str:
        return f"IncrementalSeg2(params={self.params!r}, fs={self.fs}, channels={self.channels})"


def push_rows(
    dets: Sequence[IncrementalSeg2], t: FloatArray, x: FloatArray
) -> list[list[ClosedSegment]]:
    """One sample for each detector: ``t`` ``(b,)``, ``x`` ``(b, channels)`` (C-contiguous,
    finite, checked by the caller), each detector once, none flushed.

    What each detector's own ``push(t[j], x[j])`` gives, with one compiled call for the
    detectors of each :class:`Seg2Bank` (all of them, once a bank has adopted them).
    """
    b = len(dets)
    code = np.empty(b, dtype=np.int64)
    length = np.empty(b, dtype=np.int64)
    bank = dets[0]._bank
    if all(d._bank is bank for d in dets):
        slots = np.fromiter((d._slot for d in dets), np.int64, b)
        _step_rows(slots, t, x, bank.si, bank.sf, bank.lx, bank.bt, bank.bx, bank.bz, code, length)
    else:
        for j, d in enumerate(dets):
            bk = d._bank
            _step_rows(
                np.array([d._slot]), t[j : j + 1], x[j : j + 1], bk.si, bk.sf, bk.lx, bk.bt,
                bk.bx, bk.bz, code[j : j + 1], length[j : j + 1],
            )  # fmt: skip
    closed = emit_closed(dets, code, length)
    return [closed.get(j, []) for j in range(b)]


def push_slots(
    bank: Seg2Bank,
    slots: npt.NDArray[np.int64],
    dets: Sequence[IncrementalSeg2],
    t: FloatArray,
    x: FloatArray,
) -> dict[int, list[ClosedSegment]]:
    """:func:`push_rows` for the detectors ``dets`` in slots ``slots`` of ``bank`` (one
    compiled call); returns the segments closed, by row, for the rows that closed one."""
    b = slots.shape[0]
    code = np.empty(b, dtype=np.int64)
    length = np.empty(b, dtype=np.int64)
    _step_rows(slots, t, x, bank.si, bank.sf, bank.lx, bank.bt, bank.bx, bank.bz, code, length)
    return emit_closed(dets, code, length)


def emit_closed(
    dets: Sequence[IncrementalSeg2],
    code: npt.NDArray[np.int64],
    length: npt.NDArray[np.int64],
) -> dict[int, list[ClosedSegment]]:
    """The segments a compiled step of one sample per detector closed (its ``code`` and
    ``length``, row j for ``dets[j]``), by row, for the rows that closed one."""
    out: dict[int, list[ClosedSegment]] = {}
    for j in np.flatnonzero(code).tolist():
        d = dets[j]
        segs: list[ClosedSegment] = []
        if code[j] == 1:
            d._emit(int(length[j]), d.samples_seen - 1, "rest", segs)
        else:
            d._cut(segs)
        if segs:
            out[j] = segs
    return out


__all__ = ["ClosedSegment", "IncrementalSeg2", "Seg2Bank", "emit_closed", "push_rows", "push_slots"]
