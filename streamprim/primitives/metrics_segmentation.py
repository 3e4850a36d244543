"""Segmentation quality against ground truth: boundary precision, recall and F1.

A predicted segment contributes two boundary events, its start and its end (times in
seconds); so does each true stroke ``(start, end)`` of the corpus. Starts are matched to
starts and ends to ends, one to one, a pair matching when the two times differ by at most
``tolerance_s`` (default 150 ms, between 4 and 5 samples at 30 Hz). The matching has the
largest possible number of pairs (greedy in time order is optimal for this 1-D interval
problem). Then

    precision = matched / predicted events,  recall = matched / true events,
    F1 = 2 P R / (P + R)

(0 where undefined). ``offset_s`` is subtracted from the predicted times first, e.g. the
causal filter's known delay when scoring the live path's timing separately from its
segmentation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from streamprim.errors import SegmentationError
from streamprim.primitives.segmentation import Segment

DEFAULT_TOLERANCE_S = 0.15
"""Boundary tolerance, seconds."""


@dataclass(frozen=True)
class BoundaryScores:
    """Boundary detection quality (events are segment starts and ends)."""

    precision: float
    recall: float
    f1: float
    matched: int
    predicted: int
    true: int
    tolerance_s: float
    mean_abs_error_s: float
    """Mean |predicted - true| over matched events, s (nan when none matched)."""
    mean_signed_error_s: float
    """Mean (predicted - true) over matched events, s: positive when predictions lag."""

    @staticmethod
    def from_counts(
        matched: int, predicted: int, true: int, tolerance_s: float, errors: Sequence[float]
    ) -> BoundaryScores:
        """Scores from event counts and the signed errors of the matched pairs."""
        p = matched / predicted if predicted else 0.0
        r = matched / true if true else 0.0
        f1 = 2 * p * r / (p + r) if p + r > 0 else 0.0
        e = np.asarray(errors, dtype=np.float64)
        return BoundaryScores(
            precision=p,
            recall=r,
            f1=f1,
            matched=matched,
            predicted=predicted,
            true=true,
            tolerance_s=tolerance_s,
            mean_abs_error_s=float(np.mean(np.abs(e))) if e.size else float("nan"),
            mean_signed_error_s=float(np.mean(e)) if e.size else float("nan"),
        )


def match_events(
    predicted: npt.ArrayLike, true: npt.ArrayLike, tolerance_s: float
) -> list[tuple[int, int]]:
    """One-to-one matching of two sets of event times (s) within ``tolerance_s``.

    Returns:
        ``(i_predicted, i_true)`` index pairs into the sorted arrays, maximal in number.
    """
    p = np.sort(np.asarray(predicted, dtype=np.float64).ravel())
    q = np.sort(np.asarray(true, dtype=np.float64).ravel())
    pairs: list[tuple[int, int]] = []
    i = j = 0
    while i < p.size and j < q.size:
        d = p[i] - q[j]
        if abs(d) <= tolerance_s:
            pairs.append((i, j))
            i += 1
            j += 1
        elif d < 0:
            i += 1
        else:
            j += 1
    return pairs


def _intervals(
    x: Sequence[tuple[float, float]] | npt.ArrayLike, what: str
) -> npt.NDArray[np.float64]:
    arr = np.asarray(x, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 2))
    if arr.ndim != 2 or arr.shape[1] != 2 or not np.all(np.isfinite(arr)):
        raise SegmentationError(
            f"boundary_scores: {what} must be finite (start, end) pairs in seconds, got shape "
            f"{arr.shape}"
        )
    return arr


def boundary_scores(
    predicted: Sequence[tuple[float, float]] | npt.ArrayLike,
    true: Sequence[tuple[float, float]] | npt.ArrayLike,
    tolerance_s: float = DEFAULT_TOLERANCE_S,
    *,
    offset_s: float = 0.0,
) -> BoundaryScores:
    """Boundary precision / recall / F1 of predicted segments against true strokes.

    Args:
        predicted: ``(start, end)`` times of the predicted segments, s.
        true: ``(start, end)`` times of the true strokes, s (``CorpusItem.boundaries``).
        tolerance_s: largest |predicted - true| of a match, s.
        offset_s: subtracted from every predicted time first, s.

    Returns:
        :class:`BoundaryScores`.
    """
    if not (np.isfinite(tolerance_s) and tolerance_s >= 0):
        raise SegmentationError(f"boundary_scores: tolerance_s must be >= 0, got {tolerance_s!r}")
    p = _intervals(predicted, "predicted") - float(offset_s)
    q = _intervals(true, "true")
    matched = 0
    errors: list[float] = []
    for col in (0, 1):
        ps, qs = np.sort(p[:, col]), np.sort(q[:, col])
        pairs = match_events(ps, qs, tolerance_s)
        matched += len(pairs)
        errors.extend(float(ps[i] - qs[j]) for i, j in pairs)
    return BoundaryScores.from_counts(matched, 2 * len(p), 2 * len(q), float(tolerance_s), errors)


def segment_times(segments: Sequence[Segment], t: npt.ArrayLike) -> list[tuple[float, float]]:
    """``(t[start], t[end - 1])`` of each segment, seconds."""
    tt = np.asarray(t, dtype=np.float64)
    return [(float(tt[s.start]), float(tt[s.end - 1])) for s in segments]


def combine(scores: Sequence[BoundaryScores]) -> BoundaryScores:
    """Pool the event counts of several recordings (micro-average)."""
    if not scores:
        raise SegmentationError("combine: no scores to pool")
    matched = sum(s.matched for s in scores)
    # Reconstruct the pooled signed error mean from each recording's mean and count.
    num = sum(s.mean_signed_error_s * s.matched for s in scores if s.matched)
    den_abs = sum(s.mean_abs_error_s * s.matched for s in scores if s.matched)
    p = sum(s.predicted for s in scores)
    q = sum(s.true for s in scores)
    out = BoundaryScores.from_counts(matched, p, q, scores[0].tolerance_s, [])
    return BoundaryScores(
        precision=out.precision,
        recall=out.recall,
        f1=out.f1,
        matched=matched,
        predicted=p,
        true=q,
        tolerance_s=scores[0].tolerance_s,
        mean_abs_error_s=den_abs / matched if matched else float("nan"),
        mean_signed_error_s=num / matched if matched else float("nan"),
    )


__all__ = [
    "DEFAULT_TOLERANCE_S",
    "BoundaryScores",
    "boundary_scores",
    "combine",
    "match_events",
    "segment_times",
]
