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


def peak_memory_mib(fn: Callable[[], Any]) -> tuple[float, Any]:
    """Run ``fn`` once under :mod:`tracemalloc`; return (peak MiB allocated during the call,
    beyond what was allocated before it, and fn's result).

    numpy reports its array buffers to tracemalloc, so this counts the arrays a fit
    allocates (copies, distance matrices), not the input it was given. Timings are taken
    in separate runs: tracing slows Python-level allocation.
    """
    import gc
    import tracemalloc

    gc.collect()
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        res = fn()
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return (peak - base) / 2**20, res


def once(fn: Callable[[], Any]) -> tuple[float, Any]:
    """Seconds of one call of ``fn`` (for work too long to repeat), and its result."""
    t0 = time.perf_counter()
    res = fn()
    return time.perf_counter() - t0, res


def loglog_slope(sizes: list[float], times: list[float]) -> float:
    """Least-squares slope of log(time) against log(size): 1 is linear, 2 quadratic."""
    import math

    pts = [(math.log(s), math.log(t)) for s, t in zip(sizes, times, strict=True) if t > 0]
    if len(pts) < 2:
        return float("nan")
    mx = sum(p[0] for p in pts) / len(pts)
    my = sum(p[1] for p in pts) / len(pts)
    sxx = sum((p[0] - mx) ** 2 for p in pts)
    sxy = sum((p[0] - mx) * (p[1] - my) for p in pts)
    return sxy / sxx if sxx > 0 else float("nan")
