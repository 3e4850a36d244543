"""Segmentation of joint-angle signals into movement segments (paper section 5.3).

Both routines take already filtered angles ``(n, 4)`` in degrees, uniformly sampled at
``fs`` hertz (30 Hz for the FASTRAK), and return :class:`Segment` objects: sample indices
``[start, end)``, end exclusive.

Velocity (one scheme, used identically by the batch routines here and by the streaming
detector :class:`streamprim.stages.seg2.IncrementalSeg2`): the **backward difference**

    v[0] = 0,   v[i] = (theta[i] - theta[i-1]) * fs   for i >= 1      (deg/s)

It is causal (the velocity at sample i needs nothing after i), so the live detector needs no
lookahead to compute it; a central difference would cost one more sample of latency.

SEG-1 (zero-velocity crossings, "ZVC"):

1. per DOF, a ZVC is a sample k >= 1 where the sign of the velocity changes between v[k]
   and v[k+1] (a zero counts as its own sign, so entering and leaving an exact rest are
   ZVCs too); theta[k] is then a turning point or the edge of a rest;
2. the movement between two consecutive ZVCs of a DOF is significant when the angle changes
   by at least ``movement_threshold_deg``; a ZVC that bounds a significant movement (before
   or after it) is *marked*; the others (noise wiggles, oscillations in a rest) are ignored;
3. marked ZVCs of all DOFs are grouped in time order: a group holds the ZVCs less than
   ``coincidence_s`` (300 ms) after its first one; a group with ZVCs of more than one DOF
   (``min_dofs`` = 2 distinct DOFs) is a boundary, at the group's median sample;
4. a segment runs from one boundary to the next, both ends included (consecutive SEG-1
   segments share their boundary sample). Only stretches whose start and end are both
   boundaries are segments; what lies before the first and after the last boundary is
   dropped, and so are stretches with no significant movement (a rest between two
   boundaries) and stretches shorter than ``min_duration_s``.

SEG-2 (sum of squared angular velocities):

1. ``z[i] = sum_j v[i, j]**2`` in (deg/s)^2;
2. a sample is *moving* when ``z > threshold``; a maximal run of moving samples
   ``[a, b)`` makes the segment ``[a - 1, b)``: the samples ``a-1 .. b-1`` whose successive
   differences are all fast. Its end is certain at sample ``b``, the first slow sample
   (no lookahead beyond it). Rest stretches belong to no segment;
3. a segment longer than ``max_duration_s`` is cut: when the open segment ``[s, ...)``
   would exceed ``max_samples``, it is cut at the slowest sample
   ``c = argmin z[s + min_samples .. s + max_samples]`` (first one on ties), giving
   ``[s, c)``, and continues from ``c``. This bounds the memory of the live detector and the
   delay of every segment;
4. segments shorter than ``min_samples`` are dropped (they cannot be resampled to 100
   points meaningfully), and so are segments in which no DOF moves by at least
   ``min_amplitude_deg`` (max - min of its angle): bursts of measurement noise during a
   rest. Both checks need only the segment's own samples, so they cost no latency;
5. a run still moving at the end of the signal is a segment ending at ``n`` (the live
   detector's ``flush()`` gives the same).

``min_samples = max(4, round(min_duration_s * fs))`` and ``max_samples = round(max_duration_s
* fs)``.

Choosing the SEG-2 threshold: given (:class:`Seg2Params`), automatic from the signal
(:func:`auto_seg2_threshold`: the rest noise floor, found by splitting log10 z with Otsu's
method; no ground truth needed), or
calibrated as the paper did (:func:`calibrate_seg2_threshold`: the threshold with which each
recording yields about as many segments as its stimulus has repetitions).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from streamprim.errors import SegmentationError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

DEFAULT_FS = 30.0
"""The FASTRAK's frame rate with four receivers, Hz."""


@dataclass(frozen=True, order=True)
class Segment:
    """A segment of a signal: sample indices ``[start, end)``, end exclusive."""

    start: int
    end: int

    def __post_init__(self) -> None:
        if self.end <= self.start or self.start < 0:
            raise SegmentationError(
                f"Segment needs 0 <= start < end, got start={self.start}, end={self.end}"
            )

    @property
    def length(self) -> int:
        """Number of samples."""
        return self.end - self.start

    def duration_s(self, fs: float) -> float:
        """Duration in seconds at ``fs`` Hz (``length / fs``)."""
        return self.length / fs

    def times(self, t: npt.ArrayLike) -> tuple[float, float]:
        """``(t[start], t[end - 1])``: the times of its first and last samples, seconds."""
        tt = np.asarray(t, dtype=np.float64)
        return float(tt[self.start]), float(tt[self.end - 1])


def _check_positive(name: str, value: float, unit: str) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise SegmentationError(f"{name} must be a positive finite number of {unit}, got {value!r}")


def _check_fs(fs: float) -> float:
    _check_positive("fs", fs, "hertz")
    return float(fs)


@dataclass(frozen=True)
class Seg2Params:
    """SEG-2 parameters.

    Attributes:
        threshold: z threshold in (deg/s)^2; a sample is moving when z > threshold.
            The default suits IK angles of a FASTRAK at 30 Hz after the causal filter
            (tuned on the synthetic corpus, docs/segmentation.md).
        min_duration_s: shortest segment kept, seconds (at least 4 samples always).
        max_duration_s: longest segment, seconds; longer movement is cut at its slowest
            sample. Also bounds the live detector's memory and delay.
        min_amplitude_deg: a segment is kept only if at least one DOF moves by this much
            within it (max - min of its angle), degrees; 0 keeps all. It rejects bursts of
            measurement noise during rests, at no cost in latency.
    """

    threshold: float = 80.0
    min_duration_s: float = 0.3
    max_duration_s: float = 8.0
    min_amplitude_deg: float = 10.0

    def __post_init__(self) -> None:
        _check_positive("Seg2Params.threshold", self.threshold, "(deg/s)^2")
        _check_positive("Seg2Params.min_duration_s", self.min_duration_s, "seconds")
        _check_positive("Seg2Params.max_duration_s", self.max_duration_s, "seconds")
        a = self.min_amplitude_deg
        if not (isinstance(a, int | float) and math.isfinite(a) and a >= 0):
            raise SegmentationError(
                f"Seg2Params.min_amplitude_deg must be a finite number of degrees >= 0, got {a!r}"
            )

    def with_threshold(self, threshold: float) -> Seg2Params:
        """The same parameters with another threshold, (deg/s)^2."""
        return dataclasses.replace(self, threshold=float(threshold))

    def samples(self, fs: float) -> tuple[int, int]:
        """``(min_samples, max_samples)`` at ``fs`` Hz.

        Raises:
            SegmentationError: when max_samples would not exceed min_samples.
        """
        fs = _check_fs(fs)
        min_len = max(4, round(self.min_duration_s * fs))
        max_len = round(self.max_duration_s * fs)
        if max_len <= min_len:
            raise SegmentationError(
                f"Seg2Params: max_duration_s={self.max_duration_s} gives {max_len} samples at "
                f"{fs} Hz, which must exceed the minimum of {min_len} samples "
                f"(min_duration_s={self.min_duration_s})"
            )
        return min_len, max_len


@dataclass(frozen=True)
class Seg1Params:
    """SEG-1 parameters.

    Attributes:
        movement_threshold_deg: least change of one DOF's angle between two consecutive
            ZVCs for the movement to count as significant, degrees.
        coincidence_s: ZVCs of different DOFs closer than this make a boundary, seconds
            (300 ms in the paper).
        min_dofs: how many distinct DOFs need a ZVC in the group (2: "more than one DOF").
        min_duration_s: shortest segment kept, seconds (at least 4 samples always).
    """

    movement_threshold_deg: float = 5.0
    coincidence_s: float = 0.3
    min_dofs: int = 2
    min_duration_s: float = 0.2

    def __post_init__(self) -> None:
        _check_positive("Seg1Params.movement_threshold_deg", self.movement_threshold_deg, "degrees")
        _check_positive("Seg1Params.coincidence_s", self.coincidence_s, "seconds")
        _check_positive("Seg1Params.min_duration_s", self.min_duration_s, "seconds")
        if (
            isinstance(self.min_dofs, bool)
            or not isinstance(self.min_dofs, int)
            or self.min_dofs < 1
        ):
            raise SegmentationError(
                f"Seg1Params.min_dofs must be an integer >= 1, got {self.min_dofs!r}"
            )


def _as_angles(angles: npt.ArrayLike, what: str) -> FloatArray:
    arr = np.asarray(angles, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] < 1:
        raise SegmentationError(f"{what}: expected angles shaped (n, 4), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise SegmentationError(
            f"{what}: angles must be finite; sample {int(bad[0])}, column {int(bad[1])} is "
            f"{arr[bad[0], bad[1]]!r}"
        )
    return arr


def velocity_from_difference(diff: FloatArray, fs: float) -> FloatArray:
    """Velocity (deg/s) from backward differences ``theta[i] - theta[i-1]`` (degrees).

    The single place the scheme is written, so batch and stream compute the same bits.
    """
    return diff * fs


def z_from_velocity(v: FloatArray) -> FloatArray:
    """``z = sum_j v[:, j]**2``, (deg/s)^2, summed column by column in a fixed order.

    Summing explicitly (not ``np.sum(axis=1)``) keeps the bits independent of how the
    array is chunked, which the streaming detector relies on.
    """
    z = v[:, 0] * v[:, 0]
    for j in range(1, v.shape[1]):
        z = z + v[:, j] * v[:, j]
    return np.asarray(z, dtype=np.float64)


def velocities(angles: npt.ArrayLike, fs: float = DEFAULT_FS) -> FloatArray:
    """Angular velocities by backward difference, deg/s.

    Args:
        angles: ``(n, c)`` degrees.
        fs: sampling rate, Hz.

    Returns:
        ``(n, c)`` deg/s; row 0 is zero (the signal is taken to start at rest, as the causal
        filter does).
    """
    arr = _as_angles(angles, "velocities")
    fs = _check_fs(fs)
    v = np.zeros_like(arr)
    if arr.shape[0] > 1:
        v[1:] = velocity_from_difference(arr[1:] - arr[:-1], fs)
    return v


def z_signal(angles: npt.ArrayLike, fs: float = DEFAULT_FS) -> FloatArray:
    """SEG-2's z: the sum of squared angular velocities, (deg/s)^2, shape ``(n,)``."""
    return z_from_velocity(velocities(angles, fs))


def _resolve_seg2(params: Seg2Params | float | None) -> Seg2Params:
    if params is None:
        return Seg2Params()
    if isinstance(params, Seg2Params):
        return params
    return Seg2Params(threshold=float(params))


def split_long(
    z: FloatArray, start: int, end: int, min_len: int, max_len: int
) -> list[tuple[int, int, int]]:
    """Apply SEG-2's maximum-duration rule to one candidate segment ``[start, end)``.

    Returns ``(start, end, closed_at)`` pieces, pieces shorter than ``min_len`` included
    (the caller drops them). ``closed_at`` of a cut piece is the sample whose arrival forced
    the cut (``s + max_len``); the last piece gets ``closed_at = end``.
    """
    out: list[tuple[int, int, int]] = []
    s = start
    while end - s > max_len:
        i = s + max_len
        window = z[s + min_len : i + 1]
        c = s + min_len + int(np.argmin(window))
        out.append((s, c, i))
        s = c
    out.append((s, end, end))
    return out


def seg2_closing(
    angles: npt.ArrayLike, fs: float = DEFAULT_FS, params: Seg2Params | float | None = None
) -> list[tuple[Segment, int]]:
    """SEG-2, with the sample index at which each segment's end became certain.

    ``closed_at`` is the index of the first slow sample after the segment, the sample that
    forced a maximum-duration cut, or ``n`` for a segment still open at the end of the
    signal. The live detector emits each segment when it receives sample ``closed_at``.
    """
    arr = _as_angles(angles, "seg2")
    fs = _check_fs(fs)
    return seg2_from_z(z_signal(arr, fs), arr, fs, _resolve_seg2(params))


def amplitude_deg(angles: FloatArray) -> float:
    """Largest range (max - min) of one DOF's angle over the samples, degrees."""
    return float(np.max(angles.max(axis=0) - angles.min(axis=0)))


def seg2_from_z(
    z: npt.ArrayLike, angles: FloatArray, fs: float, params: Seg2Params
) -> list[tuple[Segment, int]]:
    """SEG-2 on a precomputed z ``(n,)`` (deg/s)^2 of ``angles`` ``(n, c)``:
    ``(segment, closed_at)`` pairs."""
    zz = np.asarray(z, dtype=np.float64)
    min_len, max_len = params.samples(fs)
    n = zz.shape[0]
    if n < 2:
        return []
    moving = zz > params.threshold
    moving[0] = False  # v[0] = 0 by definition: the signal starts at rest
    # Runs of moving samples [a, b): where `moving` switches on and off.
    padded = np.concatenate(([False], moving, [False]))
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    result: list[tuple[Segment, int]] = []
    for a, b in zip(edges[0::2].tolist(), edges[1::2].tolist(), strict=True):
        for s, e, c in split_long(zz, a - 1, b, min_len, max_len):
            if e - s >= min_len and amplitude_deg(angles[s:e]) >= params.min_amplitude_deg:
                result.append((Segment(s, e), c))
    return result


def seg2(
    angles: npt.ArrayLike, fs: float = DEFAULT_FS, params: Seg2Params | float | None = None
) -> list[Segment]:
    """SEG-2 segmentation (see the module docstring for the exact rules).

    Args:
        angles: ``(n, 4)`` filtered degrees, uniformly sampled.
        fs: sampling rate, Hz.
        params: :class:`Seg2Params`, or a bare threshold in (deg/s)^2, or None for defaults.

    Returns:
        Non-overlapping segments in time order.
    """
    return [seg for seg, _ in seg2_closing(angles, fs, params)]


def zero_velocity_crossings(v: npt.ArrayLike) -> list[IntArray]:
    """Per DOF, the samples k >= 1 where sign(v[k]) != sign(v[k + 1]).

    Args:
        v: ``(n, c)`` velocities (any unit).

    Returns:
        ``c`` integer arrays of sample indices, increasing.
    """
    vel = np.asarray(v, dtype=np.float64)
    sg = np.sign(vel)
    out: list[IntArray] = []
    for j in range(vel.shape[1]):
        change = np.flatnonzero(sg[1:-1, j] != sg[2:, j]) + 1
        out.append(np.asarray(change, dtype=np.int64))
    return out


def marked_zvcs(angles: npt.ArrayLike, fs: float, movement_threshold_deg: float) -> list[IntArray]:
    """Per DOF, the ZVCs that bound a significant movement (SEG-1 steps 1-2).

    Returns:
        ``c`` integer arrays of sample indices, increasing.
    """
    arr = _as_angles(angles, "marked_zvcs")
    v = velocities(arr, fs)
    out: list[IntArray] = []
    for j, zv in enumerate(zero_velocity_crossings(v)):
        if zv.size < 2:
            out.append(np.zeros(0, dtype=np.int64))
            continue
        idx = zv.astype(np.int64)
        moves = np.abs(np.diff(arr[idx, j]))
        significant = moves >= movement_threshold_deg
        mark = np.zeros(idx.size, dtype=bool)
        mark[:-1] |= significant
        mark[1:] |= significant
        out.append(idx[mark])
    return out


def seg1_boundaries(
    angles: npt.ArrayLike, fs: float = DEFAULT_FS, params: Seg1Params | None = None
) -> list[int]:
    """SEG-1 boundaries (step 3): sample indices where ZVCs of several DOFs coincide."""
    arr = _as_angles(angles, "seg1")
    fs = _check_fs(fs)
    p = Seg1Params() if params is None else params
    marked = marked_zvcs(arr, fs, p.movement_threshold_deg)
    events = sorted((int(k), j) for j, ks in enumerate(marked) for k in np.asarray(ks).tolist())
    boundaries: list[int] = []
    i = 0
    while i < len(events):
        first = events[i][0]
        j = i
        while j < len(events) and (events[j][0] - first) / fs < p.coincidence_s:
            j += 1
        group = events[i:j]
        if len({dof for _, dof in group}) >= p.min_dofs:
            samples = sorted(k for k, _ in group)
            m = len(samples)
            median = samples[(m - 1) // 2]  # lower median: an actual sample, deterministic
            if not boundaries or median > boundaries[-1]:
                boundaries.append(median)
        i = j
    return boundaries


def seg1(
    angles: npt.ArrayLike, fs: float = DEFAULT_FS, params: Seg1Params | None = None
) -> list[Segment]:
    """SEG-1 segmentation (see the module docstring for the exact rules).

    Args:
        angles: ``(n, 4)`` filtered degrees, uniformly sampled.
        fs: sampling rate, Hz.
        params: :class:`Seg1Params` (defaults when None).

    Returns:
        Segments in time order; consecutive ones share their boundary sample.
    """
    arr = _as_angles(angles, "seg1")
    p = Seg1Params() if params is None else params
    fs = _check_fs(fs)
    min_len = max(4, round(p.min_duration_s * fs))
    bounds = seg1_boundaries(arr, fs, p)
    out: list[Segment] = []
    for b0, b1 in itertools.pairwise(bounds):
        seg = Segment(b0, b1 + 1)
        if seg.length < min_len:
            continue
        piece = arr[seg.start : seg.end]
        if float(np.max(piece.max(axis=0) - piece.min(axis=0))) < p.movement_threshold_deg:
            continue  # a rest between two boundaries
        out.append(seg)
    return out


def otsu_threshold(values: npt.ArrayLike, bins: int = 256) -> float:
    """Otsu's threshold of a 1-D sample (the cut maximising the between-class variance)."""
    x = np.asarray(values, dtype=np.float64).ravel()
    x = x[np.isfinite(x)]
    if x.size < 2 or float(x.min()) == float(x.max()):
        raise SegmentationError(
            f"otsu_threshold: needs at least two distinct finite values, got {x.size} values"
        )
    hist, edges = np.histogram(x, bins=bins)
    centres = 0.5 * (edges[:-1] + edges[1:])
    w = hist.astype(np.float64)
    w0 = np.cumsum(w)
    w1 = w0[-1] - w0
    m0 = np.cumsum(w * centres)
    mu0 = m0 / np.where(w0 > 0, w0, 1)
    mu1 = (m0[-1] - m0) / np.where(w1 > 0, w1, 1)
    between = w0 * w1 * (mu0 - mu1) ** 2
    k = int(np.argmax(between[:-1]))
    return float(edges[k + 1])


def auto_seg2_threshold(
    recordings_angles: Sequence[npt.ArrayLike],
    fs: float = DEFAULT_FS,
    *,
    noise_factor: float = 1.0,
    relative_floor: float = 0.01,
) -> float:
    """A SEG-2 threshold without ground truth, from the distribution of z.

    1. z of all samples of all recordings is split in two classes by Otsu's threshold on
       ``log10(max(z, 1))``: on a log scale z is bimodal, rests (measurement noise) below,
       movement above.
    2. The noise floor is the median z of the lower class, the movement level the median
       of the upper one.
    3. threshold = max(``noise_factor`` x noise floor, ``relative_floor`` x movement level):
       at the rest noise level (bursts of noise above it are short and small, and SEG-2's
       ``min_amplitude_deg`` and ``min_duration_s`` reject them), but never below 1 % of
       the movement level (noise-free signals).

    Args:
        recordings_angles: filtered ``(n, 4)`` degree arrays, one per recording.
        fs: sampling rate, Hz.
        noise_factor: multiple of the noise floor.
        relative_floor: fraction of the movement level below which the threshold never goes.

    Returns:
        The threshold, (deg/s)^2.
    """
    zs = [z_signal(a, fs)[1:] for a in recordings_angles]
    z = np.concatenate(zs) if zs else np.zeros(0)
    if z.size < 2 or float(z.max()) <= 0.0:
        raise SegmentationError(
            "auto_seg2_threshold: needs recordings with movement (at least 3 samples and a "
            "non-zero velocity)"
        )
    logz = np.log10(np.maximum(z, 1.0))
    if float(logz.min()) == float(logz.max()):
        return float(relative_floor * float(np.median(z)))
    split = 10.0 ** otsu_threshold(logz)
    rest, moving = z[z < split], z[z >= split]
    noise = float(np.median(rest)) if rest.size else 0.0
    level = float(np.median(moving)) if moving.size else float(np.median(z))
    return max(noise_factor * noise, relative_floor * level, 1e-9)


def count_segments(
    recordings_angles: Sequence[npt.ArrayLike],
    threshold: float,
    fs: float = DEFAULT_FS,
    params: Seg2Params | None = None,
) -> list[int]:
    """Number of SEG-2 segments of each recording at the given threshold."""
    p = (Seg2Params() if params is None else params).with_threshold(threshold)
    arrays = [_as_angles(a, "count_segments") for a in recordings_angles]
    return [len(seg2_from_z(z_signal(a, fs), a, fs, p)) for a in arrays]


def calibrate_seg2_threshold(
    recordings_angles: Sequence[npt.ArrayLike],
    repetitions: Sequence[int],
    fs: float = DEFAULT_FS,
    params: Seg2Params | None = None,
    *,
    candidates: npt.ArrayLike | None = None,
) -> float:
    """The paper's calibration: the threshold that makes each recording yield about as many
    SEG-2 segments as its movement has repetitions.

    Every candidate threshold (default: 97 values log-spaced from 1 to 10^6 (deg/s)^2, 16 per
    decade) is scored by the total absolute miscount ``sum_r |segments_r - repetitions_r|``;
    the lowest score wins, and among equally good candidates the geometric middle of the
    best ones (the middle element) is taken, so the choice sits away from the edges.

    Args:
        recordings_angles: filtered ``(n, 4)`` degree arrays, one per recording.
        repetitions: how many times each recording's movement was repeated.
        fs: sampling rate, Hz.
        params: durations to use (its threshold is ignored).
        candidates: thresholds to try, (deg/s)^2.

    Returns:
        The threshold, (deg/s)^2.
    """
    if len(recordings_angles) != len(repetitions) or not recordings_angles:
        raise SegmentationError(
            f"calibrate_seg2_threshold: needs as many repetition counts as recordings (>= 1), "
            f"got {len(recordings_angles)} recordings and {len(repetitions)} counts"
        )
    reps = np.asarray(repetitions, dtype=np.int64)
    grid = (
        np.logspace(0.0, 6.0, 97)
        if candidates is None
        else np.asarray(candidates, dtype=np.float64).ravel()
    )
    if grid.size == 0 or not np.all(np.isfinite(grid)) or np.any(grid <= 0):
        raise SegmentationError("calibrate_seg2_threshold: candidates must be positive and finite")
    grid = np.sort(grid)
    base = Seg2Params() if params is None else params
    arrays = [_as_angles(a, "calibrate_seg2_threshold") for a in recordings_angles]
    zs = [z_signal(a, fs) for a in arrays]
    scores = np.array(
        [
            sum(
                abs(len(seg2_from_z(z, a, fs, base.with_threshold(float(g)))) - int(r))
                for z, a, r in zip(zs, arrays, reps.tolist(), strict=True)
            )
            for g in grid
        ]
    )
    best = np.flatnonzero(scores == scores.min())
    return float(grid[best[(best.size - 1) // 2]])


__all__ = [
    "DEFAULT_FS",
    "Seg1Params",
    "Seg2Params",
    "Segment",
    "amplitude_deg",
    "auto_seg2_threshold",
    "calibrate_seg2_threshold",
    "count_segments",
    "marked_zvcs",
    "otsu_threshold",
    "seg1",
    "seg1_boundaries",
    "seg2",
    "seg2_closing",
    "seg2_from_z",
    "split_long",
    "velocities",
    "velocity_from_difference",
    "z_from_velocity",
    "z_signal",
    "zero_velocity_crossings",
]
