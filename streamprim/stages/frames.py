"""Station samples -> frames of stations 1..s (the first stage of the online path).

A FASTRAK reports its receivers one after another in a shared 120 Hz cycle: station 1,
2, 3, 4, 1, 2, ... :class:`FrameAssembler` collects them into frames. A frame closes as soon
as station s arrives (no added latency); a sample whose station does not follow the previous
one (a dropped record, a resync) closes the group before it. A closed group that is not
exactly stations 1..s is *reported* (:class:`IncompleteFrame`), never merged into a
neighbouring frame and never silently dropped.

The grouping rule depends only on consecutive samples, so the output is identical whether
the samples are pushed whole, in chunks, or one at a time; :meth:`Recording.frames
<streamprim.recordings.Recording.frames>` uses the same rule.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from streamprim.errors import RecordingError
from streamprim.recordings import (
    MAX_STATIONS,
    Frames,
    OrientationKind,
    Recording,
    group_stations,
)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class IncompleteFrame:
    """A group of samples that was not a full frame.

    ``t``: time of its first sample, s; ``stations``: the stations that arrived, in order;
    ``missing``: the stations of 1..s that did not.
    """

    t: float
    stations: tuple[int, ...]
    missing: tuple[int, ...]


@dataclass(frozen=True, eq=False)
class AssembledFrames:
    """What one :meth:`FrameAssembler.push` produced: the complete frames, and the
    incomplete groups (in time order) that closed during it."""

    frames: Frames
    incomplete: tuple[IncompleteFrame, ...]


class FrameAssembler:
    """Streaming stage: station samples in, complete frames out.

    ``stations``: receivers per frame (s, 1..4). ``orientation_kind``: whether samples carry
    orientation (``"euler"`` 3 values, ``"quaternion"`` 4) or not (None).
    State: the samples of the frame in progress (fewer than s) and counters.
    """

    def __init__(
        self, stations: int = MAX_STATIONS, orientation_kind: OrientationKind | None = None
    ) -> None:
        if not 1 <= stations <= MAX_STATIONS:
            raise RecordingError(f"stations must be 1..{MAX_STATIONS}; got {stations!r}")
        if orientation_kind not in (None, "euler", "quaternion"):
            raise RecordingError(
                f"orientation_kind must be None, 'euler' or 'quaternion'; got {orientation_kind!r}"
            )
        self.stations = stations
        self.orientation_kind: OrientationKind | None = orientation_kind
        self._k = 0 if orientation_kind is None else (3 if orientation_kind == "euler" else 4)
        self.reset()

    def reset(self) -> None:
        """Forget the frame in progress and the counters."""
        self._t = np.zeros(0)
        self._st = np.zeros(0, dtype=np.int64)
        self._xyz = np.zeros((0, 3))
        self._ori = np.zeros((0, self._k))
        self.frames_out = 0
        """Complete frames emitted so far."""
        self.incomplete_count = 0
        """Incomplete groups reported so far."""

    def clone(self) -> FrameAssembler:
        """A fresh assembler with the same parameters (no state)."""
        return FrameAssembler(self.stations, self.orientation_kind)

    @property
    def pending(self) -> int:
        """Samples held for the frame in progress."""
        return int(self._t.shape[0])

    def push(
        self,
        t: ArrayLike,
        station: ArrayLike,
        xyz: ArrayLike,
        orientation: ArrayLike | None = None,
    ) -> AssembledFrames:
        """Add samples: ``t`` ``(m,)`` s, ``station`` ``(m,)`` 1..s, ``xyz`` ``(m, 3)`` cm,
        ``orientation`` ``(m, 3|4)`` when the assembler has an orientation kind.

        Returns the frames completed by these samples and the incomplete groups closed by
        them. Raises :class:`RecordingError` (state unchanged) on malformed input.
        """
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        st_in = np.atleast_1d(np.asarray(station))
        m = tt.shape[0]
        pos = np.asarray(xyz, dtype=np.float64)
        if m == 0 and pos.size == 0:
            pos = np.zeros((0, 3))
        if tt.ndim != 1 or st_in.shape != (m,) or pos.shape != (m, 3):
            raise RecordingError(
                f"push expects shapes t (m,), station (m,), xyz (m, 3); got {tt.shape}, "
                f"{st_in.shape}, {np.shape(xyz)}"
            )
        st = st_in.astype(np.int64)
        if m and (np.any(st != st_in) or st.min() < 1 or st.max() > self.stations):
            bad = st_in[(st != st_in) | (st < 1) | (st > self.stations)][0].item()
            raise RecordingError(
                f"station must be an integer 1..{self.stations}; got {bad!r}", field="station"
            )
        if self._k:
            if orientation is None:
                raise RecordingError(f"this assembler expects {self.orientation_kind} orientation")
            ori = np.asarray(orientation, dtype=np.float64)
            if m == 0 and ori.size == 0:
                ori = np.zeros((0, self._k))
            if ori.shape != (m, self._k):
                raise RecordingError(
                    f"orientation must have shape ({m}, {self._k}); got {np.shape(orientation)}"
                )
        else:
            ori = np.zeros((m, 0))
        all_t = np.concatenate([self._t, tt])
        all_st = np.concatenate([self._st, st])
        all_xyz = np.concatenate([self._xyz, pos])
        all_ori = np.concatenate([self._ori, ori])
        s = self.stations
        g = group_stations(all_st, s)
        ng = g.starts.shape[0]
        # every group but the last is closed; the last one too when it ended with station s
        closed = np.ones(ng, dtype=bool)
        if ng and all_st[-1] != s:
            closed[-1] = False
        done = g.complete & closed
        starts = g.starts[done]
        idx = starts[:, None] + np.arange(s)[None, :]
        frames = Frames(
            t=all_t[starts],
            positions=all_xyz[idx],
            station_t=all_t[idx],
            orientation=all_ori[idx] if self._k else None,
            orientation_kind=self.orientation_kind,
        )
        incomplete = tuple(
            self._describe(all_t, all_st, int(g.starts[i]), int(g.ends[i]))
            for i in np.flatnonzero(closed & ~g.complete).tolist()
        )
        rest = int(g.starts[-1]) if ng and not closed[-1] else all_t.shape[0]
        self._t, self._st = all_t[rest:].copy(), all_st[rest:].copy()
        self._xyz, self._ori = all_xyz[rest:].copy(), all_ori[rest:].copy()
        self.frames_out += len(frames)
        self.incomplete_count += len(incomplete)
        return AssembledFrames(frames, incomplete)

    def push_sample(
        self,
        t: float,
        station: int,
        xyz: ArrayLike,
        orientation: ArrayLike | None = None,
    ) -> AssembledFrames:
        """Add one sample (as a driver delivers them): ``xyz`` ``(3,)`` cm."""
        return self.push(
            [t],
            [station],
            np.asarray(xyz, dtype=np.float64).reshape(1, 3),
            None if orientation is None else np.asarray(orientation).reshape(1, -1),
        )

    def push_recording(self, rec: Recording) -> AssembledFrames:
        """Add every row of a recording."""
        return self.push(rec.t, rec.station, rec.xyz, rec.orientation)

    def flush(self) -> AssembledFrames:
        """End of stream: report the frame in progress (if any) as incomplete."""
        inc: tuple[IncompleteFrame, ...] = ()
        if self.pending:
            inc = (self._describe(self._t, self._st, 0, self.pending),)
            self.incomplete_count += 1
        self.reset_pending()
        return AssembledFrames(Frames.empty(self.stations, self.orientation_kind), inc)

    def reset_pending(self) -> None:
        """Drop the frame in progress, keeping the counters."""
        self._t = np.zeros(0)
        self._st = np.zeros(0, dtype=np.int64)
        self._xyz = np.zeros((0, 3))
        self._ori = np.zeros((0, self._k))

    def _describe(
        self, t: FloatArray, st: NDArray[np.int64], start: int, end: int
    ) -> IncompleteFrame:
        have = tuple(int(x) for x in st[start:end])
        missing = tuple(x for x in range(1, self.stations + 1) if x not in have)
        return IncompleteFrame(t=float(t[start]), stations=have, missing=missing)


__all__ = ["AssembledFrames", "FrameAssembler", "IncompleteFrame"]
