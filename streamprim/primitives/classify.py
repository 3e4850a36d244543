"""Classify segments against a model: what ``streamprim classify`` prints and the live
service publishes.

:class:`Classifier` turns one segment (its sample times and filtered angles) into a
:class:`~streamprim.messages.SegmentMessage`: vectorise (:mod:`.vectors`), project on the
eigenmovements, find the nearest centroid, decide known/unknown, and measure the RMS error
of the nearest centroid's reconstruction against the segment. The projection and the
nearest-centroid search use the fitted arrays directly in numpy (centroid norms
precomputed), not scikit-learn: :meth:`Classifier.project_nearest` is the hot path.

:func:`classify_recording` runs the whole online path of docs/development.md in batch:
:func:`streamprim.kinematics.recording_angles` -> causal Butterworth
(:func:`streamprim.primitives.filtering.causal`) -> the model's segmenter with the model's
parameters -> :class:`Classifier`, numbering segments from ``seq = 0``.
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from streamprim.errors import ModelError, SegmentationError
from streamprim.messages import SegmentMessage, validate_tracker_id
from streamprim.primitives.model import PrimitiveModel
from streamprim.primitives.vectors import devectorise, vectorise

if TYPE_CHECKING:
    from streamprim.recordings import Recording

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

FS_TOLERANCE = 0.05
"""Relative difference between a stream's rate and the model's beyond which we warn."""


class Classifier:
    """Classify segments with a fitted :class:`PrimitiveModel`.

    Holds only read-only copies of the model's arrays: one classifier may serve any number
    of streams (each call is independent).
    """

    def __init__(self, model: PrimitiveModel) -> None:
        model._check_fitted()
        self.model = model
        self.model_id = model.model_id
        self.segmenter = model.settings.segmenter
        self.points = model.points
        self.mode = model.position_correction
        self.threshold = float(model.known_threshold)
        self._components = np.ascontiguousarray(model.components_)  # (f, d)
        self._mean = np.ascontiguousarray(model.mean_)  # (d,)
        self._centroids = np.ascontiguousarray(model.centroids_)  # (k, f)
        self._centroid_sq = np.einsum("ij,ij->i", self._centroids, self._centroids)  # (k,)
        # precomputed so that the hot path is two matrix-vector products:
        # p = E_f^T s - E_f^T mean, and |c|^2 - 2 c.p (|p|^2 is the same for every c)
        self._proj_mean = self._components @ self._mean  # (f,)
        self._centroids2 = 2.0 * self._centroids  # (k, f)
        self._u = np.linspace(0.0, 1.0, self.points)
        for a in (
            self._components,
            self._mean,
            self._centroids,
            self._centroid_sq,
            self._proj_mean,
            self._centroids2,
        ):
            a.setflags(write=False)

    def _shape(self, vec: FloatArray) -> FloatArray:
        if self.mode == "none":
            return vec - self._mean
        blocks = vec.reshape(4, self.points)
        s = blocks[:, :1]
        e = blocks[:, -1:]
        off = (s + e) * 0.5 if self.mode == "midpoint" else s + (e - s) * self._u
        return (blocks - off).reshape(-1) - self._mean

    def _offset(self, vec: FloatArray) -> FloatArray:
        if self.mode == "none":
            return np.zeros_like(vec)
        blocks = vec.reshape(4, self.points)
        s = blocks[:, :1]
        e = blocks[:, -1:]
        off = (
            np.broadcast_to((s + e) * 0.5, blocks.shape)
            if self.mode == "midpoint"
            else (s + (e - s) * self._u)
        )
        return np.ascontiguousarray(off).reshape(-1)

    def project_nearest(self, vec: FloatArray) -> tuple[FloatArray, int, float]:
        """Projection ``(f,)``, nearest centroid and the distance to it (degrees) of one
        segment vector ``(d,)``."""
        if self.mode == "none":
            p = self._components @ vec - self._proj_mean
        else:
            p = self._components @ self._shape(vec)
        j = int(np.argmin(self._centroid_sq - self._centroids2 @ p))
        diff = self._centroids[j] - p
        return p, j, math.sqrt(float(diff @ diff))

    def classify(
        self,
        t_seg: ArrayLike,
        angles_seg: ArrayLike,
        *,
        tracker: str = "local",
        seq: int = 0,
        source: str | None = None,
        fs_hz: float | None = None,
    ) -> SegmentMessage:
        """Classify one segment.

        Args:
            t_seg: ``(m,)`` sample times, seconds, strictly increasing.
            angles_seg: ``(m, 4)`` filtered joint angles, degrees (``m >= 4``).
            tracker: tracker id for the message.
            seq: sequence number for the message.
            source: where the stream came from (port, file), or None.
            fs_hz: the stream's sample rate; default: measured from ``t_seg``.

        Returns:
            The message, ``published_at=None`` (the publisher stamps it).

        Raises:
            SegmentationError: a segment too short, misshapen or not finite.
        """
        validate_tracker_id(tracker)
        t = np.asarray(t_seg, dtype=np.float64)
        a = np.asarray(angles_seg, dtype=np.float64)
        if t.ndim != 1 or a.shape != (t.shape[0], 4):
            raise SegmentationError(
                f"segment: times {t.shape} and angles {a.shape} must be (m,) and (m, 4)"
            )
        vec = vectorise(a, self.points, t=t)
        p, j, dist = self.project_nearest(vec)
        rec = self._centroids[j] @ self._components + self._mean + self._offset(vec)
        rms = float(np.sqrt(np.mean((devectorise(rec, t) - a) ** 2)))
        m = t.shape[0]
        rate = fs_hz if fs_hz is not None else (m - 1) / float(t[-1] - t[0])
        return SegmentMessage(
            tracker=tracker,
            seq=seq,
            t_start=float(t[0]),
            t_end=float(t[-1]),
            cluster=j,
            distance=dist,
            known=dist <= self.threshold,
            coefficients=tuple(p.tolist()),
            reconstruction_rms_deg=rms,
            model=self.model_id,
            segmenter=self.segmenter,
            published_at=None,
            n_samples=m,
            fs_hz=float(rate),
            start_angles=tuple(a[0].tolist()),
            end_angles=tuple(a[-1].tolist()),
            source=source,
        )


def classify_angles(
    t: ArrayLike,
    angles: ArrayLike,
    model: PrimitiveModel,
    *,
    tracker: str = "local",
    source: str | None = None,
    filtered: bool = False,
    classifier: Classifier | None = None,
) -> list[SegmentMessage]:
    """The online path from joint angles on: causal filter (unless ``filtered``), the
    model's segmenter with the model's parameters, :class:`Classifier`.

    Args:
        t: ``(n,)`` frame times, seconds.
        angles: ``(n, 4)`` IK joint angles, degrees (already causally filtered with
            ``filtered=True``).
        model: the fitted model.
        tracker, source: for the messages.
        filtered: skip the filter.
        classifier: reuse a classifier of this model.

    Returns:
        One message per segment, ``seq`` from 0, in time order.
    """
    from streamprim.primitives.filtering import causal
    from streamprim.primitives.training import cut_segments, stream_rate

    tt = np.asarray(t, dtype=np.float64)
    raw = np.asarray(angles, dtype=np.float64)
    if raw.ndim != 2 or raw.shape != (tt.shape[0], 4):
        raise SegmentationError(f"angles {raw.shape} and times {tt.shape}: expected (n, 4), (n,)")
    if tt.shape[0] < 3:
        return []
    settings = model.settings
    rate = stream_rate(tt)
    if abs(rate - settings.fs_hz) > FS_TOLERANCE * settings.fs_hz:
        log.warning(
            "stream rate %.3g Hz differs from the model's %.3g Hz: the filter and the "
            "segmenter were tuned for the model's rate",
            rate,
            settings.fs_hz,
        )
    filt = raw if filtered else causal(raw, settings.sos())
    clf = classifier if classifier is not None else Classifier(model)
    if clf.model is not model:
        raise ModelError("classifier belongs to another model")
    out = []
    for seq, seg in enumerate(cut_segments(filt, settings)):
        out.append(
            clf.classify(
                tt[seg.start : seg.end],
                filt[seg.start : seg.end],
                tracker=tracker,
                seq=seq,
                source=source,
                fs_hz=rate,
            )
        )
    return out


def classify_recording(
    rec: Recording,
    model: PrimitiveModel,
    *,
    tracker: str = "local",
    source: str | None = None,
    classifier: Classifier | None = None,
) -> list[SegmentMessage]:
    """Classify every segment of a recording by the online path (see the module docstring)."""
    from streamprim.kinematics import recording_angles

    t, angles = recording_angles(rec)
    return classify_angles(t, angles, model, tracker=tracker, source=source, classifier=classifier)
