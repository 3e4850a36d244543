"""Causal Butterworth low-pass stage for joint-angle streams.

``sosfilt`` with the filter state carried from one chunk to the next, so the output does not
depend on how the stream is chunked (whole, in chunks, one sample at a time: bit for bit the
same). The state is initialised in steady state at the first sample ever seen (as if the arm
had rested in that pose forever), so there is no start-up transient. Its batch twin is
:func:`streamprim.primitives.filtering.causal`.

A filter keeps its state in one slot of a :class:`FilterBank` (its own, or one shared by the
trackers of a process), so that one compiled call filters one sample of every filter of the
bank (:func:`process_rows`): the live service's step for all its trackers' frames of a loop
turn.

The filter delays the signal by its group delay: 7.7 samples (257 ms at 30 Hz) for slow
movement, rising towards the cutoff (see docs/segmentation.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NoReturn

import numpy as np
import numpy.typing as npt

from streamprim.errors import SegmentationError
from streamprim.jit import jit
from streamprim.primitives.filtering import (
    DEFAULT_CUTOFF,
    DEFAULT_ORDER,
    butterworth_sos,
    steady_state_zi,
)
from streamprim.stages.bank import SlotBank

FloatArray = npt.NDArray[np.float64]


@jit
def _sosfilt(coef: FloatArray, state: FloatArray, x: FloatArray, out: FloatArray) -> int:
    """``x`` ``(n, c)`` through the cascade ``coef`` ``(s, 5)`` = ``(b0, b1, b2, a1, a2)``
    per section, exactly as scipy's ``sosfilt`` computes it (transposed direct form II,
    section after section, the same bits), carrying ``state`` ``(c, 2 s)`` in place.

    Returns -1, or, when ``x`` holds a value that is not finite, the flat index of the
    first one, having left ``state`` and ``out`` alone."""
    for i in range(x.shape[0]):
        for ch in range(x.shape[1]):
            if not math.isfinite(x[i, ch]):
                return int(i * x.shape[1] + ch)
    for i in range(x.shape[0]):
        for ch in range(x.shape[1]):
            xc = x[i, ch]
            k = 0
            for sec in range(coef.shape[0]):
                xn = coef[sec, 0] * xc + state[ch, k]
                state[ch, k] = coef[sec, 1] * xc - coef[sec, 3] * xn + state[ch, k + 1]
                state[ch, k + 1] = coef[sec, 2] * xc - coef[sec, 4] * xn
                xc = xn
                k += 2
            out[i, ch] = xc
    return -1


@jit
def _sosfilt_rows(
    coef: FloatArray,
    state: FloatArray,
    slots: npt.NDArray[np.int64],
    x: FloatArray,
    out: FloatArray,
) -> int:
    """:func:`_sosfilt` of one sample ``x[j]`` for the filter in slot ``slots[j]`` (its
    coefficients ``coef[slot]`` ``(s, 5)``, its state ``state[slot]`` ``(c, 2 s)``), for
    each j: the same operations in the same order, so the same bits.

    Returns -1, or the first j whose sample is not finite, having changed nothing."""
    for j in range(x.shape[0]):
        for ch in range(x.shape[1]):
            if not math.isfinite(x[j, ch]):
                return j
    for j in range(x.shape[0]):
        f = slots[j]
        for ch in range(x.shape[1]):
            xc = x[j, ch]
            k = 0
            for sec in range(coef.shape[1]):
                xn = coef[f, sec, 0] * xc + state[f, ch, k]
                state[f, ch, k] = coef[f, sec, 1] * xc - coef[f, sec, 3] * xn + state[f, ch, k + 1]
                state[f, ch, k + 1] = coef[f, sec, 2] * xc - coef[f, sec, 4] * xn
                xc = xn
                k += 2
            out[j, ch] = xc
    return -1


class FilterBank(SlotBank):
    """The state of several :class:`CausalButterworth` filters with the same channels and
    number of sections, one slot each: ``coef`` ``(slots, s, 5)``, ``state``
    ``(slots, c, 2 s)``, ``ready`` ``(slots,)`` (the state is set: a first sample was
    seen)."""

    coef: FloatArray
    state: FloatArray
    ready: npt.NDArray[np.bool_]

    def __init__(self, channels: int, sections: int, size: int = 1) -> None:
        super().__init__(
            {
                "coef": ((sections, 5), np.float64, "zeros"),
                "state": ((channels, 2 * sections), np.float64, "zeros"),
                "ready": ((), np.bool_, "zeros"),
            },
            {"channels": channels, "sections": sections},
            size,
        )


class CausalButterworth:
    """Streaming low-pass filter with carried state.

    Args:
        order: Butterworth order (10 as the paper).
        cutoff: cutoff as a fraction of the Nyquist frequency (0.25: 3.75 Hz at 30 Hz).
        channels: number of columns of every chunk (4 joint angles).

    ``process(x)`` takes ``(n, channels)`` degrees and returns ``(n, channels)`` filtered
    degrees; ``n`` may be 0.
    """

    def __init__(
        self, order: int = DEFAULT_ORDER, cutoff: float = DEFAULT_CUTOFF, channels: int = 4
    ) -> None:
        if isinstance(channels, bool) or not isinstance(channels, int) or channels < 1:
            raise SegmentationError(f"channels must be an integer >= 1, got {channels!r}")
        self.order = order
        self.cutoff = cutoff
        self.channels = channels
        self._sos = butterworth_sos(order, cutoff)
        # (b0, b1, b2, a1, a2) of each section (a0 is 1)
        self._coef = np.ascontiguousarray(self._sos[:, [0, 1, 2, 4, 5]])
        # The carried state, per channel: [z0 of section 0, z1 of section 0, z0 of section 1,
        # ...], advanced in place by the compiled loop (a few microseconds for a live
        # one-sample chunk, where a call of sosfilt costs some 50), in a bank's slot
        self._bank = FilterBank(channels, self._coef.shape[0])
        self._slot = self._bank.take()
        self._bank.coef[self._slot] = self._coef
        self.samples_seen = 0

    @property
    def sections(self) -> int:
        """Second-order sections in the cascade (``ceil(order / 2)``)."""
        return int(self._coef.shape[0])

    @property
    def sos(self) -> FloatArray:
        """The second-order sections, ``(ceil(order / 2), 6)`` (a copy)."""
        return self._sos.copy()

    @property
    def _state(self) -> FloatArray | None:
        """This filter's state in its bank ``(channels, 2 sections)`` (a view), or None
        before the first sample."""
        b, k = self._bank, self._slot
        return b.state[k] if b.ready[k] else None

    @property
    def state(self) -> FloatArray | None:
        """The carried filter state ``(sections, 2, channels)``, or None before the first sample."""
        st = self._state
        return None if st is None else self._zi_array(st)

    def _zi_array(self, state: FloatArray) -> FloatArray:
        c, s = self.channels, self._coef.shape[0]
        return np.ascontiguousarray(state.reshape(c, s, 2).transpose(1, 2, 0))

    def process(self, x: npt.ArrayLike) -> FloatArray:
        """Filter the next chunk of the stream.

        Args:
            x: ``(n, channels)`` degrees (a ``(channels,)`` single sample is accepted too and
                returned as ``(1, channels)``).

        Returns:
            ``(n, channels)`` filtered degrees.

        Raises:
            SegmentationError: wrong shape or a non-finite value (the state is left unchanged).
        """
        arr = np.asarray(x, dtype=np.float64)
        if arr.ndim == 1 and arr.shape[0] == self.channels:
            arr = arr[np.newaxis, :]
        if arr.ndim != 2 or arr.shape[1] != self.channels:
            raise SegmentationError(
                f"CausalButterworth.process: expected shape (n, {self.channels}), got {arr.shape}"
            )
        n = arr.shape[0]
        if n == 0:
            return np.empty((0, self.channels), dtype=np.float64)
        arr = np.ascontiguousarray(arr)
        b, k = self._bank, self._slot
        if not b.ready[k]:
            # the first sample sets the steady state: check the chunk before using it
            if not np.isfinite(arr).all():
                self._not_finite(arr, int(np.flatnonzero(~np.isfinite(arr))[0]))
            zi0 = steady_state_zi(self._sos, arr[0])  # (s, 2, c)
            b.state[k] = zi0.transpose(2, 0, 1).reshape(self.channels, -1)
            b.ready[k] = True
        out = np.empty((n, self.channels))
        bad = _sosfilt(self._coef, b.state[k], arr, out)  # checks finiteness first
        if bad >= 0:
            self._not_finite(arr, bad)
        self.samples_seen += n
        return out

    def _not_finite(self, arr: FloatArray, flat: int) -> NoReturn:
        row, col = divmod(flat, self.channels)
        raise SegmentationError(
            f"CausalButterworth.process: sample {self.samples_seen + row}, column "
            f"{col} is {float(arr[row, col])!r}; angles must be finite"
        )

    def reset(self) -> None:
        """Forget the stream: the next sample starts it again in steady state."""
        self._bank.ready[self._slot] = False
        self.samples_seen = 0

    def clone(self) -> CausalButterworth:
        """A fresh filter with the same parameters (state not copied)."""
        return CausalButterworth(self.order, self.cutoff, self.channels)

    def __repr__(self) -> str:
        return (
            f"CausalButterworth(order={self.order}, cutoff={self.cutoff}, channels={self.channels})"
        )


def process_rows(filters: Sequence[CausalButterworth], x: FloatArray) -> FloatArray:
    """One sample for each filter: ``x`` ``(b, channels)`` (C-contiguous), each filter once.

    What each filter's own ``process(x[j])`` gives, bit for bit; one compiled call when all
    share one :class:`FilterBank` and have seen a sample before, else filter by filter.

    Raises:
        SegmentationError: a sample is not finite (no filter has changed).
    """
    b = len(filters)
    bank = filters[0]._bank
    if all(f._bank is bank and bank.ready[f._slot] for f in filters):
        out = process_slots(bank, np.fromiter((f._slot for f in filters), np.int64, b), x)
        if out is not None:
            for f in filters:
                f.samples_seen += 1
            return out
    bad_rows = np.flatnonzero(~np.isfinite(x).all(axis=1))
    if bad_rows.shape[0]:  # name it, as its filter's own process would
        j = int(bad_rows[0])
        filters[j].process(x[j])
    return np.concatenate([f.process(x[j]) for j, f in enumerate(filters)])


def process_slots(
    bank: FilterBank, slots: npt.NDArray[np.int64], x: FloatArray
) -> FloatArray | None:
    """:func:`process_rows` for the filters in slots ``slots`` (distinct, each having seen a
    sample: ``bank.ready``) of ``bank``, one compiled call; the caller counts each filter's
    ``samples_seen``. None, having changed nothing, where a sample is not finite."""
    out = np.empty_like(x)
    if _sosfilt_rows(bank.coef, bank.state, slots, x, out) >= 0:
        return None
    return out


__all__ = ["CausalButterworth", "FilterBank", "process_rows", "process_slots"]
