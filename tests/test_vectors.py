"""Segments to 400-D vectors and back (paper sections 5.4 and 5.5)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from streamprim.errors import SegmentationError
from streamprim.primitives.vectors import (
    MIN_SEGMENT_SAMPLES,
    devectorise,
    devectorise_at,
    vectorise,
    vectorise_many,
)


def _cubic(u: np.ndarray) -> np.ndarray:
    """Four different cubics of normalised time, one per DOF, degrees."""
    return np.stack(
        [
            10 + 50 * u - 20 * u**2 + 5 * u**3,
            -5 + 3 * u,
            30 * u**3,
            80 - 40 * u**2 + 10 * u**3,
        ],
        axis=1,
    )


def test_vector_is_dof_major_with_points_per_dof() -> None:
    n = 37
    seg = np.tile(np.array([1.0, 2.0, 3.0, 4.0]), (n, 1))
    seg[:, 0] += np.linspace(0, 9, n)
    v = vectorise(seg, points=100)
    assert v.shape == (400,)
    np.testing.assert_allclose(v[100:200], 2.0)
    np.testing.assert_allclose(v[200:300], 3.0)
    np.testing.assert_allclose(v[300:400], 4.0)
    np.testing.assert_allclose(v[:100], 1.0 + np.linspace(0, 9, 100), atol=1e-12)


def test_resampling_keeps_the_segment_s_first_and_last_samples_exactly() -> None:
    rng = np.random.default_rng(0)
    seg = np.cumsum(rng.normal(size=(23, 4)), axis=0)
    v = vectorise(seg, points=50).reshape(4, 50)
    assert np.array_equal(v[:, 0], seg[0])
    assert np.array_equal(v[:, -1], seg[-1])


def test_cubic_spline_reproduces_a_cubic_movement_exactly() -> None:
    # not-a-knot cubic splines reproduce cubic polynomials: resampling loses nothing
    n = 17
    seg = _cubic(np.linspace(0, 1, n))
    v = vectorise(seg)
    np.testing.assert_allclose(v.reshape(4, 100).T, _cubic(np.linspace(0, 1, 100)), atol=1e-9)
    back = devectorise(v, 61)
    np.testing.assert_allclose(back, _cubic(np.linspace(0, 1, 61)), atol=1e-9)


def test_sample_times_are_normalised_when_given() -> None:
    # irregular sampling of a movement linear in time: resampled on uniform time, it is linear
    t = np.array([0.0, 0.03, 0.1, 0.11, 0.2, 0.31, 0.33, 0.4])
    seg = np.stack([100 * t, -50 * t, 10 + 0 * t, 20 * t], axis=1)
    v = vectorise(seg, points=9, t=t).reshape(4, 9)
    u = np.linspace(0, 1, 9)
    np.testing.assert_allclose(v[0], 40 * u, atol=1e-9)
    np.testing.assert_allclose(v[1], -20 * u, atol=1e-9)
    back = devectorise(v.reshape(-1), t)
    np.testing.assert_allclose(back, seg, atol=1e-9)


def test_stretching_back_to_the_segment_s_duration_is_close_for_a_smooth_stroke() -> None:
    n = 45
    u = np.linspace(0, 1, n)
    mj = 10 * u**3 - 15 * u**4 + 6 * u**5
    seg = np.stack([20 + 60 * mj, 5 - 30 * mj, 40 * mj, 90 - 50 * mj], axis=1)
    back = devectorise(vectorise(seg), n)
    assert back.shape == (n, 4)
    assert np.max(np.abs(back - seg)) < 1e-3


def test_devectorise_at_evaluates_inside_the_segment() -> None:
    seg = _cubic(np.linspace(0, 1, 12))
    v = vectorise(seg, points=30)
    u = np.array([0.0, 0.25, 0.5, 1.0])
    np.testing.assert_allclose(devectorise_at(v, u), _cubic(u), atol=1e-9)


def test_vectorise_many_stacks_rows() -> None:
    segs = [_cubic(np.linspace(0, 1, n)) for n in (5, 9, 30)]
    out = vectorise_many(segs, points=20)
    assert out.shape == (3, 80)
    np.testing.assert_array_equal(out[1], vectorise(segs[1], points=20))
    assert vectorise_many([], points=20).shape == (0, 80)


@pytest.mark.parametrize("n", [0, 1, MIN_SEGMENT_SAMPLES - 1])
def test_segments_too_short_to_resample_are_refused(n: int) -> None:
    with pytest.raises(SegmentationError, match="too short to resample"):
        vectorise(np.zeros((n, 4)))


def test_a_segment_of_the_minimum_length_resamples() -> None:
    v = vectorise(_cubic(np.linspace(0, 1, MIN_SEGMENT_SAMPLES)))
    np.testing.assert_allclose(v.reshape(4, 100).T, _cubic(np.linspace(0, 1, 100)), atol=1e-9)


@pytest.mark.parametrize(
    ("seg", "kw", "match"),
    [
        (np.zeros((10, 3)), {}, r"expected \(n, 4\)"),
        (np.full((10, 4), np.nan), {}, "NaN"),
        (np.zeros((10, 4)), {"t": np.zeros(10)}, "strictly increasing"),
        (np.zeros((10, 4)), {"t": np.arange(9.0)}, "shape"),
        (np.zeros((10, 4)), {"points": 1}, "points"),
    ],
)
def test_bad_segments_are_refused_with_a_clear_error(
    seg: np.ndarray, kw: dict[str, object], match: str
) -> None:
    with pytest.raises(SegmentationError, match=match):
        vectorise(seg, **kw)  # type: ignore[arg-type]


def test_bad_vectors_are_refused_by_devectorise() -> None:
    with pytest.raises(SegmentationError, match="4 \\* points"):
        devectorise(np.zeros(401), 10)
    with pytest.raises(SegmentationError, match=">= 2"):
        devectorise(np.zeros(400), 1)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(min_value=4, max_value=240),
    seed=st.integers(min_value=0, max_value=2**32 - 1),
    scale=st.floats(min_value=1e-3, max_value=1e3),
)
def test_the_compiled_spline_is_scipy_s_not_a_knot_spline(n: int, seed: int, scale: float) -> None:
    """The resampling's compiled spline equals scipy's ``CubicSpline`` (not-a-knot) to
    rounding, on irregular knots, inside the segment and beyond its ends."""
    from scipy.interpolate import CubicSpline

    from streamprim.primitives.spline import not_a_knot

    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.uniform(0.01, 0.05, n))
    y = np.cumsum(rng.normal(0.0, scale, (n, 4)), axis=0)
    u = np.concatenate([np.linspace(x[0], x[-1], 100), rng.uniform(x[0] - 0.1, x[-1] + 0.1, 20)])
    ref = CubicSpline(x, y, axis=0, bc_type="not-a-knot")(u)
    got = not_a_knot(x, y, u)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-11 * max(1.0, float(np.abs(y).max())))
