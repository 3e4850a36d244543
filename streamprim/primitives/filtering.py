"""Butterworth low-pass filtering of joint-angle streams (paper section 5.2).

The paper passes the angles through "a Butterworth filter of order 10 and normalized cutoff
frequency of 0.25". We follow scipy's convention for the normalised cutoff: it is a fraction
of the **Nyquist** frequency (``fs / 2``), so 0.25 at 30 Hz is 0.25 * 15 Hz = 3.75 Hz.

An order-10 design is numerically unstable as a transfer function (b, a); it is therefore
always built and applied as second-order sections (``sos``, shape ``(5, 6)`` for order 10).

Two ways to apply it:

* :func:`zero_phase` (``sosfiltfilt``): forward and backward, no phase delay, squared
  magnitude response. For offline analysis and figures only: it needs the whole signal.
* :func:`causal` (``sosfilt``): the batch equivalent of the streaming filter
  :class:`streamprim.stages.filter.CausalButterworth`, bit for bit. It starts in steady state
  at the first sample (as if the signal had rested there forever), so there is no start-up
  transient. It delays the signal: see :func:`group_delay_s` (about 257 ms at low
  frequencies at 30 Hz, 7.7 samples).
"""

from __future__ import annotations

import functools

import numpy as np
import numpy.typing as npt
from scipy import signal

from streamprim.errors import SegmentationError

FloatArray = npt.NDArray[np.float64]

DEFAULT_ORDER = 10
"""Filter order used by the paper."""

DEFAULT_CUTOFF = 0.25
"""Normalised cutoff, a fraction of the Nyquist frequency (0.25 at 30 Hz = 3.75 Hz)."""


def butterworth_sos(order: int = DEFAULT_ORDER, cutoff: float = DEFAULT_CUTOFF) -> FloatArray:
    """Design the low-pass Butterworth filter as second-order sections.

    Args:
        order: filter order (>= 1); 10 as in the paper.
        cutoff: -3 dB cutoff as a fraction of the Nyquist frequency, in (0, 1). In hertz it is
            ``cutoff * fs / 2`` (0.25 at 30 Hz: 3.75 Hz).

    Returns:
        ``sos``, shape ``(ceil(order / 2), 6)``, float64.

    Raises:
        SegmentationError: order or cutoff out of range.
    """
    if isinstance(order, bool) or not isinstance(order, int | np.integer) or order < 1:
        raise SegmentationError(f"filter order must be an integer >= 1, got {order!r}")
    cutoff_f = float(cutoff)
    if not (0.0 < cutoff_f < 1.0):
        raise SegmentationError(
            f"filter cutoff is a fraction of the Nyquist frequency and must lie in (0, 1), "
            f"got {cutoff!r}"
        )
    return _design(int(order), cutoff_f).copy()


@functools.lru_cache(maxsize=32)
def _design(order: int, cutoff: float) -> FloatArray:
    """The sections of one design, read-only (a design costs about 1.5 ms, and every stream
    and every recording filtered asks for one)."""
    sos = np.ascontiguousarray(
        signal.butter(order, cutoff, btype="lowpass", output="sos"), dtype=np.float64
    )
    sos.flags.writeable = False
    return sos


@functools.lru_cache(maxsize=32)
def _unit_zi(sos_bytes: bytes, sections: int) -> FloatArray:
    """``sosfilt_zi`` of the sections given by their bytes, read-only (0.8 ms a call)."""
    zi = np.asarray(
        signal.sosfilt_zi(np.frombuffer(sos_bytes, dtype=np.float64).reshape(sections, 6)),
        dtype=np.float64,
    )
    zi.flags.writeable = False
    return zi


def steady_state_zi(sos: FloatArray, first: FloatArray) -> FloatArray:
    """Initial filter state for a signal that has rested at ``first`` forever.

    Args:
        sos: ``(s, 6)`` second-order sections.
        first: ``(c,)`` the first sample of each channel.

    Returns:
        ``zi``, shape ``(s, 2, c)``, as ``scipy.signal.sosfilt(..., axis=0)`` wants it.
    """
    sos_ = np.ascontiguousarray(sos, dtype=np.float64)
    # (s, 2): the state of a unit step already settled
    zi_unit = (
        _unit_zi(sos_.tobytes(), sos_.shape[0])
        if sos_.ndim == 2 and sos_.shape[1] == 6
        else signal.sosfilt_zi(sos_)  # not sections: scipy says what is wrong
    )
    return np.ascontiguousarray(
        zi_unit[:, :, np.newaxis] * np.asarray(first, dtype=np.float64)[np.newaxis, np.newaxis, :]
    )


def _as_angles(angles: npt.ArrayLike, what: str) -> FloatArray:
    arr = np.asarray(angles, dtype=np.float64)
    if arr.ndim != 2:
        raise SegmentationError(f"{what}: expected angles shaped (n, channels), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise SegmentationError(
            f"{what}: angles must be finite; sample {int(bad[0])}, column {int(bad[1])} "
            f"is {arr[bad[0], bad[1]]!r}"
        )
    return arr


def causal(angles: npt.ArrayLike, sos: FloatArray | None = None) -> FloatArray:
    """Causal filtering, the batch equivalent of the streaming filter stage.

    Args:
        angles: ``(n, c)`` degrees (c = 4 joints normally), uniformly sampled.
        sos: sections from :func:`butterworth_sos` (default: order 10, cutoff 0.25).

    Returns:
        ``(n, c)`` filtered degrees; identical, bit for bit, to
        ``CausalButterworth(sos).process(angles)`` fed whole, in chunks or sample by sample.
    """
    arr = _as_angles(angles, "causal filter")
    sos_ = butterworth_sos() if sos is None else np.asarray(sos, dtype=np.float64)
    if arr.shape[0] == 0:
        return arr.copy()
    out, _ = signal.sosfilt(sos_, arr, axis=0, zi=steady_state_zi(sos_, arr[0]))
    return np.asarray(out, dtype=np.float64)


def zero_phase(angles: npt.ArrayLike, sos: FloatArray | None = None) -> FloatArray:
    """Zero-phase filtering (forward-backward ``sosfiltfilt``), for offline analysis.

    The effective magnitude response is the square of the Butterworth's (-6 dB at the
    cutoff), with no delay. Signals too short for scipy's default padding are padded with
    as much as they allow (no padding below 2 samples).

    Args:
        angles: ``(n, c)`` degrees.
        sos: sections from :func:`butterworth_sos` (default: order 10, cutoff 0.25).

    Returns:
        ``(n, c)`` filtered degrees.
    """
    arr = _as_angles(angles, "zero-phase filter")
    sos_ = butterworth_sos() if sos is None else np.asarray(sos, dtype=np.float64)
    n = arr.shape[0]
    if n < 2:
        return arr.copy()
    # scipy's default padlen for sos is 3 * (2 * len(sos) + 1 - min(zeros, poles count)).
    default_pad = 3 * (
        2 * len(sos_) + 1 - min(int((sos_[:, 2] == 0).sum()), int((sos_[:, 5] == 0).sum()))
    )
    padlen = min(default_pad, n - 1)
    return np.asarray(signal.sosfiltfilt(sos_, arr, axis=0, padlen=padlen), dtype=np.float64)


def group_delay_samples(sos: FloatArray, frequencies: npt.ArrayLike, fs: float) -> FloatArray:
    """Group delay of the causal filter, in samples, at the given frequencies.

    Args:
        sos: ``(s, 6)`` second-order sections.
        frequencies: ``(k,)`` Hz, in [0, fs / 2).
        fs: sampling rate, Hz.

    Returns:
        ``(k,)`` group delay in samples (sum of the sections' group delays).
    """
    f = np.atleast_1d(np.asarray(frequencies, dtype=np.float64))
    w = 2.0 * np.pi * f / float(fs)  # rad / sample
    w = np.where(w == 0.0, 1e-9, w)  # group_delay is singular exactly at 0 for some sections
    total = np.zeros_like(w)
    for sec in np.asarray(sos, dtype=np.float64):
        _, gd = signal.group_delay((sec[:3], sec[3:]), w=w)
        total += gd
    return total


def group_delay_s(sos: FloatArray, frequencies: npt.ArrayLike, fs: float) -> FloatArray:
    """Group delay of the causal filter in seconds at the given frequencies (Hz)."""
    return group_delay_samples(sos, frequencies, fs) / float(fs)


__all__ = [
    "DEFAULT_CUTOFF",
    "DEFAULT_ORDER",
    "butterworth_sos",
    "causal",
    "group_delay_s",
    "group_delay_samples",
    "steady_state_zi",
    "zero_phase",
]
