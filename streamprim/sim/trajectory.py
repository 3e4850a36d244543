"""Desired joint trajectories for the servo: segments' reconstructions on the simulation clock.

A :class:`TrajectoryPiece` is one segment's reconstruction at its own times (already
stretched to the segment's duration, e.g. by
``streamprim.primitives.reconstruction.trajectory_from_message``). A
:class:`DesiredTimeline` holds the pieces in time order and samples them on any time grid
(the simulation's timestep) with a cubic spline per piece, giving desired angles and
velocities; between pieces it holds the last pose (velocity zero), before the first piece
it holds the initial pose.

Successive reconstructions need not join: each is the projection of its own segment on
the primitives, and the next one may start a few degrees away from where the last one
ended. By default the timeline keeps that step (the trajectory is exactly the
reconstructions and the holds); with ``blend_s > 0`` it spreads the step over the first
``blend_s`` seconds of the new piece with a minimum-jerk ramp, so that the servo is never
asked for an instantaneous jump. ``docs/simulation.md`` reports the tracking error both ways.
"""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from streamprim.errors import SimulationError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class TrajectoryPiece:
    """One segment's desired trajectory.

    ``t``: ``(m,)`` seconds, strictly increasing, m >= 2; ``angles``: ``(m, 4)`` degrees,
    JOINTS order; ``label``: an integer carried into the sampled output (e.g. the segment's
    ``seq``), >= 0.
    """

    t: FloatArray
    angles: FloatArray
    label: int = 0

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=np.float64)
        a = np.asarray(self.angles, dtype=np.float64)
        if t.ndim != 1 or t.shape[0] < 2:
            raise SimulationError(f"trajectory piece needs t of shape (m,), m >= 2; got {t.shape}")
        if a.shape != (t.shape[0], 4):
            raise SimulationError(
                f"trajectory piece angles must have shape ({t.shape[0]}, 4); got {a.shape}"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(a))):
            raise SimulationError(f"trajectory piece {self.label}: non-finite time or angle")
        if np.any(np.diff(t) <= 0):
            raise SimulationError(f"trajectory piece {self.label}: times must strictly increase")
        if self.label < 0:
            raise SimulationError(f"trajectory piece label must be >= 0; got {self.label}")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "angles", a)

    @property
    def t_start(self) -> float:
        return float(self.t[0])

    @property
    def t_end(self) -> float:
        return float(self.t[-1])

    def shifted(self, offset_s: float) -> TrajectoryPiece:
        """The same piece ``offset_s`` seconds later."""
        return TrajectoryPiece(self.t + offset_s, self.angles, self.label)


def _min_jerk(tau: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Minimum-jerk ramp s(tau) from 0 to 1 on tau in [0, 1], and ds/dtau."""
    tau = np.clip(tau, 0.0, 1.0)
    s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
    ds = 30.0 * tau**2 * (1.0 - tau) ** 2
    return s, ds


class _SplinedPiece:
    def __init__(self, piece: TrajectoryPiece, offset: FloatArray, blend_s: float) -> None:
        from scipy.interpolate import CubicSpline

        self.piece = piece
        self.t_start = piece.t_start
        self.t_cut = piece.t_end  # a later piece may cut this one short
        self.spline = CubicSpline(piece.t, piece.angles, axis=0)
        self.velocity = self.spline.derivative()
        self.offset = offset  # (4,) step removed by the blend: held pose - piece start
        self.blend_s = blend_s
        self._end: tuple[float, FloatArray] | None = None  # (t_cut, pose) cache

    def end_pose(self) -> FloatArray:
        if self._end is None or self._end[0] != self.t_cut:
            a, _ = self.evaluate(np.array([self.t_cut]))
            self._end = (self.t_cut, np.asarray(a[0], dtype=np.float64))
        return self._end[1].copy()

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        a = np.asarray(self.spline(t), dtype=np.float64)
        v = np.asarray(self.velocity(t), dtype=np.float64)
        if self.blend_s > 0 and np.any(self.offset != 0):
            s, ds = _min_jerk((t - self.t_start) / self.blend_s)
            a = a + np.outer(1.0 - s, self.offset)
            v = v - np.outer(ds / self.blend_s, self.offset)
        return a, v


class DesiredTimeline:
    """Segments' trajectories in time order, sampled on the simulation's grid.

    ``initial_pose_deg``: ``(4,)`` pose held before the first piece (default: the first
    piece's start). ``blend_s``: seconds over which a step between the held pose and a new
    piece's start is smoothed (0: keep the step, the reconstruction exactly).
    """

    def __init__(self, initial_pose_deg: ArrayLike | None = None, *, blend_s: float = 0.0) -> None:
        if not (np.isfinite(blend_s) and blend_s >= 0):
            raise SimulationError(f"blend_s must be >= 0 seconds; got {blend_s!r}")
        self.blend_s = float(blend_s)
        self._initial = (
            None
            if initial_pose_deg is None
            else np.asarray(initial_pose_deg, dtype=np.float64).reshape(4)
        )
        self._pieces: list[_SplinedPiece] = []
        self._starts: list[float] = []

    @property
    def pieces(self) -> list[TrajectoryPiece]:
        return [p.piece for p in self._pieces]

    @property
    def end_time(self) -> float | None:
        """When the last piece ends (seconds), None while empty."""
        return self._pieces[-1].t_cut if self._pieces else None

    def hold_pose(self, t: float) -> FloatArray:
        """The pose the timeline holds at ``t`` if no piece is active there (degrees, (4,))."""
        i = bisect_right(self._starts, t) - 1
        if i < 0:
            if self._initial is not None:
                return self._initial.copy()
            if not self._pieces:
                raise SimulationError("empty timeline has no pose: give an initial pose")
            return np.array(self._pieces[0].piece.angles[0], dtype=np.float64)
        return self._pieces[i].end_pose()

    def add(self, piece: TrajectoryPiece) -> None:
        """Append a piece; it must not start before the previous piece starts.

        A piece that starts before the previous one ends cuts that one short there.
        """
        if self._pieces and piece.t_start < self._pieces[-1].t_start:
            raise SimulationError(
                f"trajectory piece {piece.label} starts at {piece.t_start:.4f} s, before the "
                f"previous piece ({self._pieces[-1].t_start:.4f} s): add pieces in time order"
            )
        if self._pieces:
            prev = self._pieces[-1]
            prev.t_cut = min(prev.t_cut, piece.t_start)
        held = (
            self.hold_pose(piece.t_start)
            if (self._pieces or self._initial is not None)
            else piece.angles[0]
        )
        offset = np.asarray(held - piece.angles[0], dtype=np.float64)
        self._pieces.append(_SplinedPiece(piece, offset, self.blend_s))
        self._starts.append(piece.t_start)

    def drop_before(self, t: float) -> None:
        """Forget pieces that ended before ``t`` (the pose they hold is kept)."""
        keep_from = 0
        for i, p in enumerate(self._pieces[:-1]):
            if p.t_cut < t and self._pieces[i + 1].t_start <= t:
                keep_from = i + 1
        if keep_from:
            self._initial = self._pieces[keep_from - 1].end_pose()
            del self._pieces[:keep_from]
            del self._starts[:keep_from]

    def sample(self, t: ArrayLike) -> tuple[FloatArray, FloatArray, IntArray]:
        """Desired angles ``(n, 4)`` deg, velocities ``(n, 4)`` deg/s and labels ``(n,)``.

        ``t``: ``(n,)`` seconds, non-decreasing. The label is the active piece's ``label``,
        -1 where the timeline holds a pose.
        """
        tt = np.asarray(t, dtype=np.float64).reshape(-1)
        n = tt.shape[0]
        angles = np.empty((n, 4), dtype=np.float64)
        vel = np.zeros((n, 4), dtype=np.float64)
        labels = np.full(n, -1, dtype=np.int64)
        if not self._pieces:
            if self._initial is None:
                raise SimulationError("empty timeline has no pose: give an initial pose")
            angles[:] = self._initial
            return angles, vel, labels
        first = self._pieces[0]
        before = tt < first.t_start
        angles[before] = self._initial if self._initial is not None else first.piece.angles[0]
        # only the pieces that can cover [t0, t1]: the one active at t0 and those after it
        lo = max(bisect_right(self._starts, float(tt[0])) - 1, 0) if n else 0
        hi = bisect_right(self._starts, float(tt[-1])) if n else 0
        for i in range(lo, hi):
            p = self._pieces[i]
            nxt = self._pieces[i + 1].t_start if i + 1 < len(self._pieces) else np.inf
            active = (tt >= p.t_start) & (tt <= p.t_cut) & (tt < nxt)
            if np.any(active):
                a, v = p.evaluate(tt[active])
                angles[active], vel[active] = a, v
                labels[active] = p.piece.label
            hold = (tt > p.t_cut) & (tt < nxt)
            if np.any(hold):
                angles[hold] = p.end_pose()
        return angles, vel, labels
