"""Timing helpers: medians and spread over repeated runs after a warm-up."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any


def measure(
    fn: Callable[[], Any], *, repeat: int = 7, warmup: int = 1, number: int = 1
) -> dict[str, float]:
    """Time ``fn`` ``repeat`` times (each ``number`` calls) after ``warmup`` runs.

    Returns seconds per call: median, min, max, p10/p90 over the repeats, and the counts.
    """
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - t0) / number)
    samples.sort()
    return {
        "median_s": statistics.median(samples),
        "min_s": samples[0],
        "max_s": samples[-1],
        "p10_s": samples[max(0, int(0.1 * (len(samples) - 1)))],
        "p90_s": samples[int(0.9 * (len(samples) - 1))],
        "repeat": repeat,
        "warmup": warmup,
        "number": number,
    }


def percentiles(values: list[float], ps: tuple[float, ...] = (50, 90, 99)) -> dict[str, float]:
    """Percentiles (nearest-rank on the sorted values) of ``values``."""
    if not values:
        return {f"p{int(p)}": float("nan") for p in ps}
    v = sorted(values)
    out = {}
    for p in ps:
        k = min(len(v) - 1, max(0, round(p / 100 * (len(v) - 1))))
        out[f"p{int(p)}"] = v[k]
    out["n"] = len(v)
    return out
