"""Helpers for the simulation tests (no tests here): synthetic strokes and a small model.

The model is fitted in well under a second on synthetic minimum-jerk strokes through the
online path's causal filter and segmenter, so the simulation and mirror tests do not
depend on the shipped model's training.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from streamprim.primitives.filtering import causal
from streamprim.primitives.model import PrimitiveModel
from streamprim.primitives.training import cut_segments
from streamprim.primitives.vectors import vectorise

FS = 30.0


def strokes(seed: int, n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles at 30 Hz ``(t (m,), angles (m, 4))``: minimum-jerk strokes between
    random in-range poses, with rests between them and 0.2 deg of noise."""
    rng = np.random.default_rng(seed)
    lo, hi = np.array([-20.0, -10.0, -60.0, 5.0]), np.array([160.0, 70.0, 60.0, 140.0])
    pose = np.array([0.0, 5.0, 0.0, 10.0])
    parts = [np.tile(pose, (15, 1))]
    for _ in range(n):
        target = rng.uniform(lo, hi)
        s = np.linspace(0.0, 1.0, int(rng.uniform(0.6, 1.4) * FS))
        parts.append(pose + np.outer(s**3 * (10 - 15 * s + 6 * s**2), target - pose))
        pose = target
        parts.append(np.tile(pose, (int(rng.uniform(0.2, 0.6) * FS), 1)))
    a = np.vstack(parts)
    return np.arange(a.shape[0]) / FS, a + rng.normal(0.0, 0.2, a.shape)


def small_model(path: Path | None = None) -> PrimitiveModel:
    """A fitted model (f = 10, k = 8) on synthetic strokes; saved to ``path`` if given."""
    m = PrimitiveModel(
        components=10, clusters=8, known_rule="fixed", known_threshold=50.0, n_init=2
    )
    vecs = []
    for seed in range(12):
        _, a = strokes(seed)
        f = causal(a, m.settings.sos())
        vecs += [vectorise(f[s.start : s.end]) for s in cut_segments(f, m.settings)]
    m.fit(np.array(vecs))
    if path is not None:
        m.save(path)
        return PrimitiveModel.load(path)
    return m
