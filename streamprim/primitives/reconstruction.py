"""Joint trajectories back from segment messages (paper section 5.5, figures 8 and 9).

A subscriber holding the model rebuilds a segment from its message alone:
``s = E_f p + mean`` from the message's coefficients ``p`` (or from its nearest centroid,
as the paper's section 6 reconstructs with clusters), plus, with position correction, the
position taken from the message's ``start_angles`` and ``end_angles``; the ``4 x points``
result is stretched to the segment's own duration by cubic spline
(:func:`~streamprim.primitives.vectors.devectorise_at`).

:func:`reconstruct_movement` sequences the segments of a movement on one time grid (figure
9). Segmenters leave rests out (SEG-2) or skip stretches (SEG-1); such gaps are filled by
a straight line in joint space from one segment's end to the next one's start
(``gaps="interpolate"``), by holding the last pose (``"hold"``), or left as NaN (``"nan"``).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from streamprim.errors import ModelError
from streamprim.messages import SegmentMessage
from streamprim.primitives.model import PrimitiveModel
from streamprim.primitives.vectors import devectorise_at

FloatArray = NDArray[np.float64]
Source = Literal["coefficients", "centroid"]


def message_vector(
    msg: SegmentMessage, model: PrimitiveModel, *, source: Source = "coefficients"
) -> FloatArray:
    """The ``(4 * points,)`` reconstructed segment vector of a message (degrees).

    Raises:
        ModelError: the message comes from another model, has the wrong number of
            coefficients, an unknown cluster, or lacks the start/end poses that the
            model's position correction needs.
    """
    if msg.model != model.model_id:
        raise ModelError(
            f"segment {msg.seq} of tracker {msg.tracker!r} was classified with model "
            f"{msg.model!r}, not {model.model_id!r}: its coefficients mean nothing here"
        )
    f = model.n_components_
    if source == "coefficients":
        if len(msg.coefficients) != f:
            raise ModelError(
                f"segment {msg.seq}: {len(msg.coefficients)} coefficients, the model has {f}"
            )
        p = np.asarray(msg.coefficients, dtype=np.float64)
    elif source == "centroid":
        if not 0 <= msg.cluster < model.n_clusters_:
            raise ModelError(
                f"segment {msg.seq}: cluster {msg.cluster} outside 0..{model.n_clusters_ - 1}"
            )
        p = model.centroids_[msg.cluster]
    else:
        raise ModelError(f"source {source!r}: expected 'coefficients' or 'centroid'")
    if model.position_correction != "none" and (msg.start_angles is None or msg.end_angles is None):
        raise ModelError(
            f"segment {msg.seq}: the model uses position correction "
            f"{model.position_correction!r}, which needs start_angles and end_angles"
        )
    return model.reconstruct(p, msg.start_angles, msg.end_angles)


def _segment_times(msg: SegmentMessage, model: PrimitiveModel, fs: float | None) -> FloatArray:
    duration = msg.t_end - msg.t_start
    if fs is None:
        if msg.n_samples is not None:
            n = msg.n_samples
        else:
            rate = msg.fs_hz if msg.fs_hz is not None else model.settings.fs_hz
            n = round(duration * rate) + 1
    else:
        if not fs > 0:
            raise ModelError(f"fs must be > 0 Hz, got {fs!r}")
        n = round(duration * fs) + 1
    return np.linspace(msg.t_start, msg.t_end, max(2, n))


def trajectory_from_message(
    msg: SegmentMessage,
    model: PrimitiveModel,
    fs: float | None = None,
    *,
    source: Source = "coefficients",
) -> tuple[FloatArray, FloatArray]:
    """Rebuild a segment's joint trajectory from its message.

    Args:
        msg: the segment message.
        model: the model that classified it (``msg.model == model.model_id``).
        fs: sample rate of the result, Hz; default: the segment's own samples
            (``n_samples`` equally spaced from ``t_start`` to ``t_end``).
        source: ``"coefficients"`` (the segment's projection) or ``"centroid"`` (its
            nearest centroid, the primitive).

    Returns:
        ``(t (n,), angles (n, 4))``: seconds from ``t_start`` to ``t_end`` inclusive, and
        degrees.
    """
    vec = message_vector(msg, model, source=source)
    t = _segment_times(msg, model, fs)
    u = (t - msg.t_start) / (msg.t_end - msg.t_start)
    u[0], u[-1] = 0.0, 1.0
    return t, devectorise_at(vec, u)


def reconstruct_movement(
    messages: Sequence[SegmentMessage],
    model: PrimitiveModel,
    fs: float | None = None,
    *,
    source: Source = "coefficients",
    gaps: Literal["interpolate", "hold", "nan"] = "interpolate",
    t: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """A whole movement by sequencing its segments (figure 9).

    Args:
        messages: the movement's segments (any order; sorted by ``t_start``).
        model: the model that classified them.
        fs: rate of the time grid, Hz (default: the first message's ``fs_hz``, else the
            model's rate). Ignored when ``t`` is given.
        source: as for :func:`trajectory_from_message`.
        gaps: what to put between segments (see the module docstring).
        t: evaluate on these times ``(n,)`` instead of a uniform grid (e.g. the original
            frame times, to compare with the original).

    Returns:
        ``(t (n,), angles (n, 4))``. Where segments overlap, the later one wins. Before the
        first and after the last segment: NaN (there is nothing to reconstruct there).
    """
    msgs = sorted(messages, key=lambda m: (m.t_start, m.seq))
    if not msgs:
        grid = np.zeros(0) if t is None else np.asarray(t, dtype=np.float64)
        return grid, np.full((grid.shape[0], 4), np.nan)
    if t is None:
        rate = fs or msgs[0].fs_hz or model.settings.fs_hz
        n = round((msgs[-1].t_end - msgs[0].t_start) * rate) + 1
        grid = np.linspace(msgs[0].t_start, msgs[-1].t_end, max(2, n))
    else:
        grid = np.asarray(t, dtype=np.float64)
    out = np.full((grid.shape[0], 4), np.nan)
    covered = np.zeros(grid.shape[0], dtype=bool)
    ends: list[tuple[float, FloatArray, float, FloatArray]] = []
    for msg in msgs:
        vec = message_vector(msg, model, source=source)
        span = msg.t_end - msg.t_start
        mask = (grid >= msg.t_start) & (grid <= msg.t_end)
        if mask.any():
            u = np.clip((grid[mask] - msg.t_start) / span, 0.0, 1.0)
            out[mask] = devectorise_at(vec, u)
            covered |= mask
        both = devectorise_at(vec, np.array([0.0, 1.0]))
        ends.append((msg.t_start, both[0], msg.t_end, both[1]))
    if gaps != "nan":
        for (_, _, t_prev, pose_prev), (t_next, pose_next, _, _) in itertools.pairwise(ends):
            gap = (grid > t_prev) & (grid < t_next) & ~covered
            if not gap.any():
                continue
            if gaps == "hold":
                out[gap] = pose_prev
            else:
                w = ((grid[gap] - t_prev) / (t_next - t_prev))[:, None]
                out[gap] = pose_prev + (pose_next - pose_prev) * w
    return grid, out
