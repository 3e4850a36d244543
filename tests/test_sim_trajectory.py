"""Desired trajectories: segments splined to the timestep, the last pose held in gaps."""

from __future__ import annotations

import numpy as np
import pytest

from streamprim.errors import SimulationError
from streamprim.sim.trajectory import DesiredTimeline, TrajectoryPiece


def _piece(t0: float, t1: float, a0: float, a1: float, label: int, n: int = 30) -> TrajectoryPiece:
    t = np.linspace(t0, t1, n)
    s = (t - t0) / (t1 - t0)
    return TrajectoryPiece(t, np.outer(a0 + (a1 - a0) * s**2, [1.0, 0.5, -1.0, 2.0]), label)


def test_pieces_are_splined_and_gaps_hold_the_last_pose() -> None:
    tl = DesiredTimeline((1.0, 2.0, 3.0, 4.0))
    tl.add(_piece(0.5, 1.5, 0.0, 10.0, 0))
    tl.add(_piece(2.0, 3.0, 10.0, 30.0, 1))
    grid = np.arange(0.0, 4.0, 0.002)
    a, v, lab = tl.sample(grid)
    before = grid < 0.5
    np.testing.assert_array_equal(a[before], np.tile([1.0, 2.0, 3.0, 4.0], (before.sum(), 1)))
    gap = (grid > 1.5) & (grid < 2.0)
    np.testing.assert_allclose(a[gap], np.tile([10.0, 5.0, -10.0, 20.0], (gap.sum(), 1)))
    assert np.all(v[gap] == 0)
    assert np.all(lab[gap] == -1)
    after = grid > 3.0
    np.testing.assert_allclose(a[after][:, 0], 30.0)
    inside = (grid >= 0.5) & (grid <= 1.5)
    assert np.all(lab[inside] == 0)
    # the spline of a quadratic is the quadratic; its derivative the velocity
    s = (grid[inside] - 0.5) / 1.0
    np.testing.assert_allclose(a[inside][:, 0], 10.0 * s**2, atol=1e-9)
    np.testing.assert_allclose(v[inside][:, 0], 20.0 * s, atol=1e-7)
    assert tl.end_time == 3.0


def test_a_step_between_pieces_is_kept_or_blended() -> None:
    grid = np.arange(0.0, 2.0, 0.002)
    exact = DesiredTimeline()
    exact.add(_piece(0.0, 1.0, 0.0, 10.0, 0))
    exact.add(_piece(1.0, 2.0, 20.0, 30.0, 1))
    a, _, _ = exact.sample(grid)
    i = np.searchsorted(grid, 1.0)
    assert a[i, 0] - a[i - 1, 0] > 9.0  # the reconstructions' own step
    blended = DesiredTimeline(blend_s=0.2)
    blended.add(_piece(0.0, 1.0, 0.0, 10.0, 0))
    blended.add(_piece(1.0, 2.0, 20.0, 30.0, 1))
    b, bv, _ = blended.sample(grid)
    assert np.max(np.abs(np.diff(b[:, 0]))) < 0.3  # no jump left
    np.testing.assert_allclose(b[grid >= 1.2], a[grid >= 1.2])  # exact after the blend
    # the velocity is the derivative of the blended angles
    np.testing.assert_allclose(
        np.gradient(b[:, 0], grid)[i + 5 : i + 90], bv[i + 5 : i + 90, 0], rtol=0.02, atol=0.5
    )


def test_overlapping_piece_cuts_the_previous_one_and_order_is_enforced() -> None:
    tl = DesiredTimeline()
    tl.add(_piece(0.0, 1.0, 0.0, 10.0, 0))
    tl.add(_piece(0.8, 1.8, 5.0, 6.0, 1))
    _, _, lab = tl.sample(np.array([0.7, 0.85, 1.5]))
    assert lab.tolist() == [0, 1, 1]
    with pytest.raises(SimulationError, match="time order"):
        tl.add(_piece(0.5, 0.9, 0.0, 1.0, 2))


def test_drop_before_keeps_the_held_pose() -> None:
    tl = DesiredTimeline()
    tl.add(_piece(0.0, 1.0, 0.0, 10.0, 0))
    tl.add(_piece(2.0, 3.0, 10.0, 20.0, 1))
    a_before, _, _ = tl.sample(np.array([3.5]))
    tl.drop_before(3.2)
    a_after, _, _ = tl.sample(np.array([3.5]))
    np.testing.assert_array_equal(a_before, a_after)
    assert len(tl.pieces) == 1


@pytest.mark.parametrize(
    ("t", "angles", "match"),
    [
        (np.array([0.0]), np.zeros((1, 4)), "m >= 2"),
        (np.array([0.0, 1.0]), np.zeros((2, 3)), r"shape \(2, 4\)"),
        (np.array([0.0, 0.0]), np.zeros((2, 4)), "strictly increase"),
        (np.array([0.0, 1.0]), np.array([[0, 0, 0, np.nan]] * 2), "non-finite"),
    ],
)
def test_bad_pieces_are_clear_errors(t: np.ndarray, angles: np.ndarray, match: str) -> None:
    with pytest.raises(SimulationError, match=match):
        TrajectoryPiece(t, angles)


def test_empty_timeline_needs_an_initial_pose() -> None:
    with pytest.raises(SimulationError, match="initial pose"):
        DesiredTimeline().sample(np.array([0.0]))
    a, v, lab = DesiredTimeline((1, 2, 3, 4)).sample(np.array([0.0, 1.0]))
    assert a.tolist() == [[1, 2, 3, 4]] * 2
    assert not v.any()
    assert lab.tolist() == [-1, -1]
