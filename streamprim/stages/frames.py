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

from collections.abc import Sequence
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

FAST_PUSH_MAX = 16
"""Pushes of at most this many samples (the live case: one record or one frame per call)
take a per-sample path in plain Python, which gives exactly the frames the array path
gives (the grouping rule looks at consecutive samples only) at a fraction of its cost."""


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

    _pt: list[float]
    _pst: list[int]
    _pxyz: list[list[float]]
    _pori: list[list[float]]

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
        self._one_frame = list(range(1, stations + 1))
        self.reset()

    def reset(self) -> None:
        """Forget the frame in progress and the counters."""
        self.reset_pending()
        self._empty = AssembledFrames(Frames.empty(self.stations, self.orientation_kind), ())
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
        return len(self._pt)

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
        if (
            isinstance(t, np.ndarray)
            and isinstance(station, np.ndarray)
            and isinstance(xyz, np.ndarray)
            and 0 < t.shape[0] <= FAST_PUSH_MAX
        ):
            fast = self._push_small(t, station, xyz, orientation)
            if fast is not None:
                return fast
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
        q = len(self._pt)
        all_t = np.concatenate([np.array(self._pt, dtype=np.float64), tt])
        all_st = np.concatenate([np.array(self._pst, dtype=np.int64), st])
        all_xyz = np.concatenate([np.array(self._pxyz, dtype=np.float64).reshape(q, 3), pos])
        all_ori = np.concatenate([np.array(self._pori, dtype=np.float64).reshape(q, self._k), ori])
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
        self._pt, self._pst = all_t[rest:].tolist(), all_st[rest:].tolist()
        self._pxyz, self._pori = all_xyz[rest:].tolist(), all_ori[rest:].tolist()
        self.frames_out += len(frames)
        self.incomplete_count += len(incomplete)
        return AssembledFrames(frames, incomplete)

    def _push_small(
        self,
        t: NDArray[np.generic],
        station: NDArray[np.generic],
        xyz: NDArray[np.generic],
        orientation: ArrayLike | None,
    ) -> AssembledFrames | None:
        """The per-sample path for a few samples; None (nothing changed) when the input is
        not plainly valid, so that :meth:`push` validates it and names what is wrong."""
        m = t.shape[0]
        if (
            t.ndim != 1
            or station.shape != (m,)
            or xyz.shape != (m, 3)
            or t.dtype.kind != "f"
            or station.dtype.kind not in "iu"
            or xyz.dtype.kind != "f"
        ):
            return None
        k = self._k
        ori_rows: list[list[float]] | None = None
        if k:
            if not isinstance(orientation, np.ndarray) or orientation.shape != (m, k):
                return None
            if orientation.dtype.kind != "f":
                return None
            ori_rows = orientation.tolist()
        elif orientation is not None:
            return None
        st_l: list[int] = station.tolist()
        if st_l == self._one_frame and not self._pt:
            # exactly one whole frame and nothing in progress (a live read of one cycle):
            # the frame is the chunk itself (copied)
            self.frames_out += 1
            s = self.stations
            st = t.astype(np.float64).reshape(1, s)  # copies, as _frames does
            return AssembledFrames(
                Frames(
                    t=st[:, 0].copy(),
                    positions=xyz.astype(np.float64).reshape(1, s, 3),
                    station_t=st,
                    orientation=None
                    if ori_rows is None
                    else np.array([ori_rows], dtype=np.float64),
                    orientation_kind=self.orientation_kind,
                ),
                (),
            )
        s = self.stations
        for x in st_l:
            if not 1 <= x <= s:
                return None
        return self._add(t.tolist(), st_l, xyz.tolist(), ori_rows)

    def _add(
        self,
        t_l: list[float],
        st_l: list[int],
        xyz_l: list[list[float]],
        ori_l: list[list[float]] | None,
    ) -> AssembledFrames:
        """Add validated samples one by one (the grouping rule of
        :func:`~streamprim.recordings.group_stations`: a group ends after station s, or
        before a sample whose station does not exceed the previous one's)."""
        s = self.stations
        pt, pst, pxyz, pori = self._pt, self._pst, self._pxyz, self._pori
        done_t: list[list[float]] = []
        done_xyz: list[list[list[float]]] = []
        done_ori: list[list[list[float]]] = []
        incomplete: list[IncompleteFrame] = []
        for i, x in enumerate(st_l):
            if pst and x <= pst[-1]:
                # the group in progress never ends with station s (that closes it), so a
                # group closed by what follows is always incomplete
                incomplete.append(self._incomplete(pt[0], pst))
                pt, pst, pxyz, pori = [], [], [], []
            pt.append(t_l[i])
            pst.append(x)
            pxyz.append(xyz_l[i])
            if ori_l is not None:
                pori.append(ori_l[i])
            if x == s:
                # stations strictly increase within a group: s of them ending at s is 1..s
                if len(pst) == s:
                    done_t.append(pt)
                    done_xyz.append(pxyz)
                    done_ori.append(pori)
                else:
                    incomplete.append(self._incomplete(pt[0], pst))
                pt, pst, pxyz, pori = [], [], [], []
        self._pt, self._pst, self._pxyz, self._pori = pt, pst, pxyz, pori
        self.incomplete_count += len(incomplete)
        if not done_t:
            if not incomplete:
                return self._empty
            return AssembledFrames(self._empty.frames, tuple(incomplete))
        self.frames_out += len(done_t)
        return AssembledFrames(
            self._frames(done_t, done_xyz, done_ori if ori_l is not None else None),
            tuple(incomplete),
        )

    def _frames(self, station_t: ArrayLike, xyz: ArrayLike, ori: ArrayLike | None) -> Frames:
        """Frames from each frame's station times ``(n, s)``, positions ``(n, s, 3)`` and
        orientations ``(n, s, k)`` (lists or arrays; copied)."""
        st = np.array(station_t, dtype=np.float64)
        return Frames(
            t=st[:, 0].copy(),
            positions=np.array(xyz, dtype=np.float64),
            station_t=st,
            orientation=None if ori is None else np.array(ori, dtype=np.float64),
            orientation_kind=self.orientation_kind,
        )

    def push_sample(
        self,
        t: float,
        station: int,
        xyz: ArrayLike,
        orientation: ArrayLike | None = None,
    ) -> AssembledFrames:
        """Add one sample (as a driver delivers them): ``xyz`` ``(3,)`` cm."""
        if (
            isinstance(t, float)
            and isinstance(station, int | np.integer)
            and not isinstance(station, bool)
            and 1 <= station <= self.stations
            and isinstance(xyz, np.ndarray)
            and xyz.shape == (3,)
            and xyz.dtype.kind == "f"
            and (orientation is None) == (self._k == 0)
        ):
            ori_l: list[list[float]] | None = None
            if orientation is not None:
                o = np.asarray(orientation, dtype=np.float64).reshape(-1)
                if o.shape == (self._k,):
                    ori_l = [o.tolist()]
            if orientation is None or ori_l is not None:
                return self._add([float(t)], [int(station)], [xyz.tolist()], ori_l)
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
            inc = (self._incomplete(self._pt[0], self._pst),)
            self.incomplete_count += 1
        self.reset_pending()
        return AssembledFrames(Frames.empty(self.stations, self.orientation_kind), inc)

    def reset_pending(self) -> None:
        """Drop the frame in progress, keeping the counters."""
        # the frame in progress as plain lists (fewer than s samples): times (s), stations,
        # xyz rows (cm), orientation rows
        self._pt = []
        self._pst = []
        self._pxyz = []
        self._pori = []

    def _describe(
        self, t: FloatArray, st: NDArray[np.int64], start: int, end: int
    ) -> IncompleteFrame:
        return self._incomplete(float(t[start]), st[start:end].tolist())

    def _incomplete(self, t: float, stations: list[int]) -> IncompleteFrame:
        have = tuple(int(x) for x in stations)
        missing = tuple(x for x in range(1, self.stations + 1) if x not in have)
        return IncompleteFrame(t=float(t), stations=have, missing=missing)


def take_whole_frames(
    assemblers: Sequence[FrameAssembler], station: NDArray[np.generic]
) -> NDArray[np.bool_]:
    """The live case for several assemblers at once, one chunk each: ``station`` ``(b, s)``.

    Row j is taken (True) when it is exactly one whole frame, stations 1..s in order, for
    an assembler with nothing in progress and no orientation: then that chunk *is* the
    frame (what ``push`` would return for it) and the assembler counts it. Other rows are
    left alone (False), for ``push``.
    """
    s = station.shape[1]
    ok: NDArray[np.bool_] = np.asarray((station == np.arange(1, s + 1)).all(axis=1))
    for j in np.flatnonzero(ok).tolist():
        a = assemblers[j]
        if a.stations != s or a._k or a._pt:
            ok[j] = False
        else:
            a.frames_out += 1
    return ok


# --------------------------------------------------------------------------------------
# continuity of each station's positions

MAX_SPEED_CM_S = 1000.0
"""Fastest a receiver on an arm moves (10 m/s: a hand's peak speed in a fast throw is
below it); a step beyond it in one cycle is damage (a flipped digit), not motion."""
JUMP_SLACK_CM = 0.5
"""Added to the step allowed, for the tracker's noise and rounding."""
MIN_STEP_S = 1.0 / 120.0
"""The shortest time between two samples of one station (the FASTRAK's 120 Hz cycle)."""


class JumpFilter:
    """Rejects the samples whose position jumps further than an arm can move.

    A record can be well formed and in range and still wrong: one flipped tens digit moves
    a receiver 10-90 cm in 1/120 s. That needs the station's previous samples, so it is a
    stage of the station stream, not of the codec (which checks each record on its own).

    The rule, per station, causal (no added latency): a sample is rejected when it is
    further than ``max_speed_cm_s * dt + JUMP_SLACK_CM`` (``dt`` at least
    :data:`MIN_STEP_S`) from both the last sample kept and the sample just before it. A
    lone spike is rejected and the sample after it kept (it is near the last one kept);
    after a real jump (a receiver back in range, samples lost) only the first sample is
    lost, since the second is near the first. State: the last sample kept and the last
    seen, per station; :attr:`rejected` counts.
    """

    def __init__(self, max_speed_cm_s: float = MAX_SPEED_CM_S) -> None:
        if not max_speed_cm_s > 0:
            raise RecordingError(f"max_speed_cm_s must be > 0; got {max_speed_cm_s!r}")
        self.max_speed = float(max_speed_cm_s)
        self.rejected = 0
        self._kept: dict[int, tuple[float, FloatArray]] = {}
        self._seen: dict[int, tuple[float, FloatArray]] = {}

    def _near(self, dt: FloatArray, step: FloatArray) -> NDArray[np.bool_]:
        out: NDArray[np.bool_] = step <= self.max_speed * np.maximum(dt, MIN_STEP_S) + (
            JUMP_SLACK_CM
        )
        return out

    def keep(self, t: ArrayLike, station: ArrayLike, xyz: ArrayLike) -> NDArray[np.bool_]:
        """Which of these samples (in stream order: ``t`` ``(m,)`` s, ``station`` ``(m,)``,
        ``xyz`` ``(m, 3)`` cm) to keep; the state carries over to the next call."""
        tt = np.asarray(t, dtype=np.float64).reshape(-1)
        st = np.asarray(station).reshape(-1)
        pos = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        ok = np.ones(tt.shape[0], dtype=bool)
        for s in np.unique(st).tolist():
            idx = np.flatnonzero(st == s)
            ts, ps = tt[idx], pos[idx]
            seen = self._seen.get(s)
            kept = self._kept.get(s)
            if seen is None:  # a station's first sample: nothing to compare with
                t_prev = np.concatenate([ts[:1], ts[:-1]])
                p_prev = np.concatenate([ps[:1], ps[:-1]])
            else:
                t_prev = np.concatenate([[seen[0]], ts[:-1]])
                p_prev = np.concatenate([seen[1][None, :], ps[:-1]])
            acc = self._near(ts - t_prev, np.linalg.norm(ps - p_prev, axis=1))
            if not acc.all():
                # the few samples far from the one before them: kept when near the last
                # sample kept (a loop over those only, in order)
                # (a station's first sample is always kept, so ``kept`` is set when
                # ``seen`` is; j == 0 is far only when compared with ``seen``)
                ref = kept if kept is not None else (float(ts[0]), ps[0])
                for j in np.flatnonzero(~acc).tolist():
                    if j > 0 and acc[j - 1]:
                        ref = (float(ts[j - 1]), ps[j - 1])
                    near = self._near(
                        np.array([ts[j] - ref[0]]), np.array([np.linalg.norm(ps[j] - ref[1])])
                    )
                    acc[j] = bool(near[0])
                    if acc[j]:
                        ref = (float(ts[j]), ps[j])
            good = np.flatnonzero(acc)
            if good.size:
                self._kept[s] = (float(ts[good[-1]]), ps[good[-1]].copy())
            self._seen[s] = (float(ts[-1]), ps[-1].copy())
            ok[idx] = acc
        self.rejected += int((~ok).sum())
        return ok


__all__ = [
    "AssembledFrames",
    "FrameAssembler",
    "IncompleteFrame",
    "JumpFilter",
    "take_whole_frames",
]
