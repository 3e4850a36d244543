"""Streaming stage: frames of four sensor positions -> joint angles (online inverse kinematics).

:class:`OnlineIK` is what ``streamprim classify``, ``streamprim angles`` and the live service
run between :class:`~streamprim.stages.frames.FrameAssembler` and the filter:

1. **Station time alignment.** A FASTRAK measures its receivers one after another in a
   120 Hz cycle, so station k of a frame is sampled ``(k - 1)/120`` s after station 1: in a
   fast reach the finger sensor would be read ~25 ms (a few cm) late. Each station is
   linearly interpolated to the frame time (station 1's sample time) between its sample in
   the previous frame and in this one; causal, no added latency. The first frame, and a frame
   after a gap longer than :data:`MAX_ALIGN_GAP_S`, are used as sampled.
2. **Calibration.** Without a calibration the stage buffers the first ``calibration_s``
   seconds (default :data:`DEFAULT_CALIBRATION_S`) of frames, runs
   :func:`~streamprim.kinematics.calibrate` on them, then emits the angles of the buffered
   frames and of every later frame. If the upper arm moved too little in that window it
   keeps buffering and retries every :data:`RETRY_S` s of data, up to ``max_calibration_s``;
   then (or at :meth:`OnlineIK.flush` with too little movement) it raises
   :class:`~streamprim.errors.KinematicsError`. Given a calibration, it emits from the first
   frame.
3. **Inverse kinematics** with the shoulder drift filter (:class:`~streamprim.kinematics.
   IKSolver`).

The output is identical whether frames arrive whole, in chunks, or one at a time (the
calibration window is fixed by time, not by chunk; each frame's solve is independent of its
batch; the carried state is explicit). :func:`recording_angles` is the batch equivalent.
:func:`process_many` runs several stages (trackers) at once, the same as each alone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from streamprim.errors import KinematicsError
from streamprim.jit import jit
from streamprim.kinematics.calibration import Calibration, ShoulderTracking, calibrate
from streamprim.kinematics.inverse import (
    IKBank,
    IKResult,
    IKSolver,
    angles_from_rotation,
    joint_positions,
    solve_many,
)
from streamprim.kinematics.receivers import (
    as_quaternions,
    attitudes,
    elbow_from_forearm,
    shoulder_and_forearm,
    shoulder_centres,
)
from streamprim.recordings import Frames, Recording

FloatArray = NDArray[np.float64]

DEFAULT_CALIBRATION_S = 10.0
"""Seconds of frames buffered for functional calibration when no calibration is given.

Measured on the synthetic corpus (docs/kinematics.md): 10 s gives ~20 % lower median angle
errors than 5 s and halves the worst humeral-rotation errors, because the elbow hinge is
pinned down by how far the elbow flexes in the window; longer helps little."""

DEFAULT_MAX_CALIBRATION_S = 30.0
"""Longest the stage buffers while the arm moves too little to calibrate."""

RETRY_S = 1.0
"""After a failed calibration, retry each time this much more data has arrived (s)."""

MAX_ALIGN_GAP_S = 0.2
"""Station time alignment only interpolates across gaps up to this long (s)."""


@jit
def _align_frames(
    t: FloatArray,
    pos: FloatArray,
    st: FloatArray,
    prev_pos: FloatArray,
    prev_st: FloatArray,
    first_raw: bool,
    max_gap: float,
    out: FloatArray,
) -> None:
    """Each station of frame ``i`` (``pos`` ``(n, s, 3)`` sampled at ``st`` ``(n, s)``)
    interpolated to the frame time ``t[i]`` from its previous sample (the frame before, or
    ``prev_pos``/``prev_st`` for the first; used as sampled when ``first_raw``), where that
    sample is earlier, at most ``max_gap`` s earlier, and the frame time lies between the two;
    else as sampled."""
    for i in range(pos.shape[0]):
        ti = t[i]
        for k in range(pos.shape[1]):
            if i == 0:
                pk = prev_pos[k]
                ps = prev_st[k]
            else:
                pk = pos[i - 1, k]
                ps = st[i - 1, k]
            span = st[i, k] - ps
            ok = span > 0.0 and span <= max_gap and ti >= ps and ti <= st[i, k]
            if ok and not (first_raw and i == 0):
                w = (ti - ps) / span
                for d in range(3):
                    out[i, k, d] = pk[d] + w * (pos[i, k, d] - pk[d])
            else:
                for d in range(3):
                    out[i, k, d] = pos[i, k, d]


@jit
def _align_rows(
    t: FloatArray,
    pos: FloatArray,
    st: FloatArray,
    prev_pos: FloatArray,
    prev_st: FloatArray,
    max_gap: float,
    out: FloatArray,
) -> None:
    """:func:`_align_frames` of one frame ``j`` of each of several streams (``t`` ``(b,)``,
    ``pos`` ``(b, s, 3)``, ``st`` ``(b, s)``, each stream's previous sample ``prev_pos[j]``,
    ``prev_st[j]``), frame by frame: the same arithmetic, so the same bits."""
    for j in range(pos.shape[0]):
        _align_frames(
            t[j : j + 1], pos[j : j + 1], st[j : j + 1], prev_pos[j], prev_st[j], False,
            max_gap, out[j : j + 1],
        )  # fmt: skip


@jit
def _align_slots(
    t: FloatArray,
    pos: FloatArray,
    st: FloatArray,
    prev_pos: FloatArray,
    prev_st: FloatArray,
    slots: NDArray[np.int64],
    max_gap: float,
    out: FloatArray,
) -> bool:
    """:func:`_align_rows` for streams whose previous samples are ``prev_pos[slots[j]]``,
    ``prev_st[slots[j]]`` (an :class:`~streamprim.kinematics.inverse.IKBank`'s), which then
    become this frame's. False, having changed nothing, where a frame time or a position
    is not finite (station times need not be: such a station is used as sampled)."""
    for j in range(pos.shape[0]):
        if not math.isfinite(t[j]):
            return False
        for k in range(pos.shape[1]):
            for d in range(3):
                if not math.isfinite(pos[j, k, d]):
                    return False
    for j in range(pos.shape[0]):
        s = slots[j]
        _align_frames(
            t[j : j + 1], pos[j : j + 1], st[j : j + 1], prev_pos[s], prev_st[s], False,
            max_gap, out[j : j + 1],
        )  # fmt: skip
        prev_pos[s] = pos[j]
        prev_st[s] = st[j]
    return True


STATIONS = 4


@dataclass(frozen=True, eq=False)
class IKChunk:
    """Angles for a run of frames.

    ``t`` ``(n,)`` s frame times; ``angles`` ``(n, 4)`` deg [sfe, saa, hr, er];
    ``shoulder_cm`` ``(n, 3)`` the tracked shoulder centre (transmitter frame);
    ``residual_cm`` ``(n,)`` RMS model-to-sensor distance of each frame's fit.
    """

    t: FloatArray
    angles: FloatArray
    shoulder_cm: FloatArray
    residual_cm: FloatArray
    from_attitudes: bool = False

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @classmethod
    def empty(cls) -> IKChunk:
        return cls(np.zeros(0), np.zeros((0, 4)), np.zeros((0, 3)), np.zeros(0))

    @staticmethod
    def concatenate(parts: list[IKChunk]) -> IKChunk:
        if not parts:
            return IKChunk.empty()
        return IKChunk(
            t=np.concatenate([p.t for p in parts]),
            angles=np.concatenate([p.angles for p in parts]),
            shoulder_cm=np.concatenate([p.shoulder_cm for p in parts]),
            residual_cm=np.concatenate([p.residual_cm for p in parts]),
            from_attitudes=any(p.from_attitudes for p in parts),
        )

    def joints(self, calibration: Calibration) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Shoulder, elbow, wrist ``(n, 3)`` cm in the body frame (origin: the calibrated
        shoulder centre; the shoulder row shows its drift). Angles from the receivers'
        attitudes place the joints with the lengths their fit found."""
        rcv = calibration.receivers
        if self.from_attitudes and rcv is not None:
            anth = replace(
                calibration.anthropometry, upper_arm_cm=rcv.upper_arm_cm, forearm_cm=rcv.forearm_cm
            )
            calibration = replace(calibration, anthropometry=anth)
        return joint_positions(self.angles, calibration, self.shoulder_cm)


class OnlineIK:
    """Frames in, joint angles out, calibrated from the first seconds or from a file.

    ``calibration``: use this calibration from the first frame (no buffering).
    ``calibration_s``: seconds buffered for functional calibration otherwise.
    ``max_calibration_s``: how long to keep buffering while the arm moves too little.
    ``align_stations``: interpolate each station to the frame time (recommended; without it
    the receivers' attitudes are not calibrated, and the angles come from the positions).
    ``body_rotation``, ``tracking``: passed to :func:`calibrate` (body axes, shoulder-drift
    filter) when the stage calibrates itself.

    State: the calibration (``calibration_``, None while buffering), the buffered frames,
    the previous frame (for the alignment) and the solver's shoulder filter.
    """

    def __init__(
        self,
        calibration: Calibration | None = None,
        *,
        calibration_s: float = DEFAULT_CALIBRATION_S,
        max_calibration_s: float = DEFAULT_MAX_CALIBRATION_S,
        align_stations: bool = True,
        body_rotation: tuple[tuple[float, float, float], ...] | None = None,
        tracking: ShoulderTracking | None = None,
    ) -> None:
        if not (calibration_s > 0 and np.isfinite(calibration_s)):
            raise KinematicsError(
                f"calibration_s must be a positive number of s; got {calibration_s!r}"
            )
        if not max_calibration_s >= calibration_s:
            raise KinematicsError(
                f"max_calibration_s ({max_calibration_s!r}) must be >= calibration_s "
                f"({calibration_s!r})"
            )
        self.calibration = calibration
        self.calibration_s = float(calibration_s)
        self.max_calibration_s = float(max_calibration_s)
        self.align_stations = bool(align_stations)
        self.body_rotation = body_rotation
        self.tracking = tracking
        # the stage's state (its previous frame) and its solver's live in a slot of an
        # IKBank: its own, or one shared by a process's trackers (IKBank.adopt)
        self._bank = IKBank()
        self._slot = self._bank.take()
        self.reset()

    # -- state -------------------------------------------------------------------------------

    def reset(self) -> None:
        """Back to the state right after construction (a given calibration is kept)."""
        self.calibration_: Calibration | None = self.calibration
        self._solver: IKSolver | None = (
            None if self.calibration is None else self._new_solver(self.calibration)
        )
        # (t (n,), aligned positions (n, 4, 3), aligned attitudes (n, 4, 3, 3) or None)
        self._buffer: list[tuple[FloatArray, FloatArray, FloatArray | None]] = []
        self._t0: float | None = None
        self._next_try: float | None = None
        self._bank.has_prev[self._slot] = False
        # the receivers' attitudes: the previous frame's (station alignment), the last sfe
        self._prev_quat: FloatArray | None = None
        self._prev_quat_st: FloatArray | None = None
        self._last_sfe_att: float | None = None

    def _new_solver(self, calibration: Calibration) -> IKSolver:
        return IKSolver(calibration, bank=self._bank, slot=self._slot)

    @property
    def _prev_pos(self) -> FloatArray | None:
        """The previous frame's positions ``(4, 3)`` as sampled, None before the first."""
        b, k = self._bank, self._slot
        return b.prev_pos[k] if b.has_prev[k] else None

    @property
    def _prev_st(self) -> FloatArray | None:
        """Its station times ``(4,)``."""
        b, k = self._bank, self._slot
        return b.prev_st[k] if b.has_prev[k] else None

    def clone(self) -> OnlineIK:
        """A fresh stage with the same parameters (no state)."""
        return OnlineIK(
            self.calibration,
            calibration_s=self.calibration_s,
            max_calibration_s=self.max_calibration_s,
            align_stations=self.align_stations,
            body_rotation=self.body_rotation,
            tracking=self.tracking,
        )

    @property
    def calibrated(self) -> bool:
        """Whether angles are being emitted (calibration given or done)."""
        return self._solver is not None

    @property
    def buffered(self) -> int:
        """Frames held while waiting for calibration."""
        return sum(int(b[0].shape[0]) for b in self._buffer)

    # -- processing --------------------------------------------------------------------------

    def process(self, frames: Frames) -> tuple[FloatArray, FloatArray]:
        """Frames in; ``(t (k,), angles (k, 4) deg)`` out for the frames now solvable."""
        out = self.process_detailed(frames)
        return out.t, out.angles

    def process_detailed(self, frames: Frames) -> IKChunk:
        """Like :meth:`process`, with the tracked shoulder and the fit residual."""
        if frames.stations != STATIONS:
            raise KinematicsError(
                f"inverse kinematics needs {STATIONS} stations per frame (upper arm, lower arm, "
                f"wrist, finger); got {frames.stations}"
            )
        n = len(frames)
        if n == 0:
            return IKChunk.empty()
        t = np.asarray(frames.t, dtype=np.float64)
        att = self._align_attitudes(frames)
        pos = self._align(frames)
        if self._solver is not None:
            return self._solve(t, pos, att)
        return self._buffer_and_maybe_calibrate(t, pos, att, final=False)

    def flush(self) -> IKChunk:
        """End of stream: calibrate on whatever is buffered (if not yet) and emit it.

        Raises :class:`KinematicsError` if the buffered frames cannot be calibrated.
        """
        if self._solver is not None or not self._buffer:
            return IKChunk.empty()
        return self._buffer_and_maybe_calibrate(np.zeros(0), np.zeros((0, 4, 3)), None, final=True)

    # -- internals ---------------------------------------------------------------------------

    def _align(self, frames: Frames) -> FloatArray:
        pos = np.ascontiguousarray(frames.positions, dtype=np.float64)
        st = np.ascontiguousarray(frames.station_t, dtype=np.float64)
        if not self.align_stations:
            return pos
        n = pos.shape[0]
        first_raw = self._prev_pos is None or self._prev_st is None
        prev_pos = pos[0] if self._prev_pos is None else self._prev_pos
        prev_st = st[0] if self._prev_st is None else self._prev_st
        out = np.empty_like(pos)
        if n:
            _align_frames(
                np.ascontiguousarray(frames.t, dtype=np.float64),
                pos, st, prev_pos, prev_st, first_raw, MAX_ALIGN_GAP_S, out,
            )  # fmt: skip
            b, k = self._bank, self._slot
            b.prev_pos[k] = pos[n - 1]
            b.prev_st[k] = st[n - 1]
            b.has_prev[k] = True
        return out

    def _align_attitudes(self, frames: Frames) -> FloatArray | None:
        """The receivers' attitudes ``(n, 4, 3, 3)`` at the frame times (each station's
        quaternion interpolated as its position is), or None without orientation."""
        if frames.orientation is None or frames.orientation_kind is None:
            self._prev_quat = self._prev_quat_st = None
            return None
        q = as_quaternions(frames.orientation, frames.orientation_kind)
        if not np.all(np.isfinite(q)):
            raise KinematicsError("receiver orientations must be finite")
        st = np.asarray(frames.station_t, dtype=np.float64)
        n = q.shape[0]
        if not self.align_stations or n == 0:
            return attitudes(q)
        first_raw = self._prev_quat is None or self._prev_quat_st is None
        pq = np.concatenate([q[:1] if self._prev_quat is None else self._prev_quat[None], q[:-1]])
        ps = np.concatenate(
            [st[:1] if self._prev_quat_st is None else self._prev_quat_st[None], st[:-1]]
        )
        t = np.asarray(frames.t, dtype=np.float64)[:, None]
        span = st - ps
        ok = (span > 0.0) & (span <= MAX_ALIGN_GAP_S) & (t >= ps) & (t <= st)
        if first_raw:
            ok[0] = False
        w = np.where(ok, (t - ps) / np.where(span > 0.0, span, 1.0), 1.0)
        pq = pq * np.where(np.sum(pq * q, axis=-1) < 0.0, -1.0, 1.0)[..., None]
        qa = pq + w[..., None] * (q - pq)
        qa /= np.linalg.norm(qa, axis=-1, keepdims=True)
        self._prev_quat, self._prev_quat_st = q[n - 1].copy(), st[n - 1].copy()
        return attitudes(qa)

    def _chunk(
        self, t: FloatArray, pos: FloatArray, res: IKResult, att: FloatArray | None
    ) -> IKChunk:
        """The chunk of solved frames: the angles and shoulder from the receivers' attitudes
        where the calibration has their mounts and the frames carry them, else the
        positions' (the fit residual is the positions' either way)."""
        calib = self.calibration_
        if att is None or calib is None or calib.receivers is None or not att.shape[0]:
            return IKChunk(
                t=t.copy(),
                angles=res.angles,
                shoulder_cm=res.shoulder_cm,
                residual_cm=res.residual_cm,
            )
        body = np.asarray(calib.body_rotation, dtype=np.float64)
        r_sh, f = shoulder_and_forearm(att, calib.receivers, body)
        angles, self._last_sfe_att = angles_from_rotation(
            r_sh, elbow_from_forearm(r_sh, f), self._last_sfe_att
        )
        return IKChunk(
            t=t.copy(),
            angles=angles,
            shoulder_cm=shoulder_centres(pos[:, 0], att, calib.receivers),
            residual_cm=res.residual_cm,
            from_attitudes=True,
        )

    def _solve(self, t: FloatArray, pos: FloatArray, att: FloatArray | None = None) -> IKChunk:
        assert self._solver is not None
        return self._chunk(t, pos, self._solver.solve(pos, t), att)

    def _buffer_and_maybe_calibrate(
        self, t: FloatArray, pos: FloatArray, att: FloatArray | None, *, final: bool
    ) -> IKChunk:
        if t.shape[0]:
            if self._t0 is None:
                self._t0 = float(t[0])
                self._next_try = self._t0 + self.calibration_s
            self._buffer.append((t, pos, att))
        assert self._t0 is not None
        assert self._next_try is not None
        all_t = np.concatenate([b[0] for b in self._buffer])
        all_p = np.concatenate([b[1] for b in self._buffer])
        all_a: FloatArray | None = None
        if all(b[2] is not None for b in self._buffer):
            all_a = np.concatenate([b[2] for b in self._buffer if b[2] is not None])
        while True:
            if final:
                cut = all_t.shape[0]
            else:
                # the window is every frame before the try time; it closes once a frame at
                # or past that time has arrived
                cut = int(np.searchsorted(all_t, self._next_try, side="left"))
                if cut >= all_t.shape[0]:
                    self._buffer = [(all_t, all_p, all_a)]
                    return IKChunk.empty()
            # at the end of the data, take what it can get (a live stream that waited its
            # longest gives up instead: its arm may yet move)
            last = self._next_try - self._t0 >= self.max_calibration_s
            try:
                calib = calibrate(
                    all_p[:cut],
                    all_t[:cut],
                    body_rotation=self.body_rotation,
                    tracking=self.tracking,
                    # the rigid fit of the attitudes takes each frame's stations at one
                    # time: without the alignment their 8-25 ms stagger skews it (the
                    # forearm's axis by tens of degrees, measured), so it is not made
                    attitudes=None if all_a is None or not self.align_stations else all_a[:cut],
                    last_resort=final,
                )
            except KinematicsError as exc:
                if final:
                    raise KinematicsError(
                        f"{exc} (end of data after {all_t[-1] - self._t0:.1f} s of frames)"
                    ) from exc
                if last:
                    raise KinematicsError(
                        f"{exc} (gave up after {self.max_calibration_s:g} s of frames)"
                    ) from exc
                self._next_try = min(self._next_try + RETRY_S, self._t0 + self.max_calibration_s)
                continue
            break
        self.calibration_ = calib
        self._solver = self._new_solver(calib)
        self._buffer = []
        return self._solve(all_t, all_p, all_a)


def process_many(
    stages: Sequence[OnlineIK], frames: Sequence[Frames]
) -> list[IKChunk | KinematicsError]:
    """:meth:`OnlineIK.process_detailed` for several stages (one per tracker) at once.

    The calibrated stages' frames are solved in one vectorised call
    (:func:`~streamprim.kinematics.inverse.solve_many`); a stage still calibrating buffers
    (or calibrates) on its own. Each result is what the stage's own ``process_detailed``
    gives, bit for bit; a stage whose frames cannot be solved gets its
    :class:`KinematicsError` in its place, and the others are not affected.
    """
    out: list[IKChunk | KinematicsError] = [IKChunk.empty()] * len(stages)
    work: list[tuple[IKSolver, FloatArray, FloatArray]] = []
    where: list[int] = []
    atts: list[FloatArray | None] = []
    for i, (stage, fr) in enumerate(zip(stages, frames, strict=True)):
        if len(fr) == 0:
            continue  # nothing to solve (as the pipeline never asked for it)
        try:
            if stage._solver is None or fr.stations != STATIONS:
                out[i] = stage.process_detailed(fr)
                continue
            t = np.asarray(fr.t, dtype=np.float64)
            att = stage._align_attitudes(fr)
            work.append((stage._solver, stage._align(fr), t))
            where.append(i)
            atts.append(att)
        except KinematicsError as exc:
            out[i] = exc
    if not work:
        return out
    try:
        results: list[IKResult | KinematicsError] = list(solve_many(work))
    except KinematicsError:
        # one tracker's frames are bad (the checks run before any state changes): solve each
        # on its own, so that only that one fails
        results = []
        for solver, pos, t in work:
            try:
                results.append(solver.solve(pos, t))
            except KinematicsError as exc:
                results.append(exc)
    for i, (_, pos, t), res, att in zip(where, work, results, atts, strict=True):
        out[i] = res if isinstance(res, KinematicsError) else stages[i]._chunk(t, pos, res, att)
    return out


def can_solve_rows(stage: OnlineIK) -> bool:
    """Whether ``stage`` takes the live case of :func:`solve_rows`: calibrated, aligning its
    stations, past its first frame."""
    return (
        stage._solver is not None
        and stage.align_stations
        and bool(stage._bank.has_prev[stage._slot])
        and (stage.calibration_ is None or stage.calibration_.receivers is None)
    )


def solve_rows(
    stages: Sequence[OnlineIK], t: FloatArray, pos: FloatArray, station_t: FloatArray
) -> FloatArray | None:
    """The live case of :func:`process_many`, together: one frame for each stage (each
    :func:`can_solve_rows`), ``t`` ``(b,)`` s, ``pos`` ``(b, 4, 3)`` cm, ``station_t``
    ``(b, 4)`` s, float64, C-contiguous.

    Returns the angles ``(b, 4)``: row j is what ``stages[j].process`` gives for that frame,
    bit for bit, with the stages' state advanced the same way; or None, having changed
    nothing, where a frame is not finite or the compiled solve is not available (then
    :func:`process_many`, which names the bad frame, tracker by tracker). Stages that share
    an :class:`~streamprim.kinematics.inverse.IKBank` (a batcher's trackers) are gathered
    from it and put back in one step each (:func:`solve_slots`).
    """
    bank = stages[0]._bank
    if all(stage._bank is bank for stage in stages):
        slots = np.fromiter((stage._slot for stage in stages), np.int64, len(stages))
        return solve_slots(bank, slots, t, pos, station_t)
    if not (np.isfinite(pos).all() and np.isfinite(t).all()):
        return None
    from streamprim.kinematics.inverse import solve_rows as solve

    solvers = [stage._solver for stage in stages]
    # concatenate + reshape: np.stack costs a Python-level call per tracker
    b = len(stages)
    prev_pos = np.concatenate([stage._prev_pos for stage in stages]).reshape(b, -1, 3)
    prev_st = np.concatenate([stage._prev_st for stage in stages]).reshape(b, -1)
    aligned = np.empty_like(pos)
    _align_rows(t, pos, station_t, prev_pos, prev_st, MAX_ALIGN_GAP_S, aligned)
    angles = solve([sv for sv in solvers if sv is not None], aligned, t)
    if angles is None:
        return None
    for j, stage in enumerate(stages):
        stage._bank.prev_pos[stage._slot] = pos[j]
        stage._bank.prev_st[stage._slot] = station_t[j]
    return angles


def solve_slots(
    bank: IKBank,
    slots: NDArray[np.int64],
    t: FloatArray,
    pos: FloatArray,
    station_t: FloatArray,
) -> FloatArray | None:
    """:func:`solve_rows` for the stages in slots ``slots`` (distinct; each calibrated,
    aligning, past its first frame) of ``bank``."""
    from streamprim.kinematics.inverse import compiled_solve_available
    from streamprim.kinematics.inverse import solve_slots as solve

    if not compiled_solve_available():
        return None
    aligned = np.empty_like(pos)
    if not _align_slots(
        t, pos, station_t, bank.prev_pos, bank.prev_st, slots, MAX_ALIGN_GAP_S, aligned
    ):
        return None
    return solve(bank, slots, aligned, t)


def recording_angles(
    rec: Recording,
    calibration: Calibration | None = None,
    *,
    calibration_s: float = DEFAULT_CALIBRATION_S,
) -> tuple[FloatArray, FloatArray]:
    """``(t (n,), angles (n, 4) deg)`` of a recording: exactly what :class:`OnlineIK` gives.

    ``calibration``: a calibration to use (else functional calibration on the first
    ``calibration_s`` seconds).
    """
    out = recording_ik(rec, calibration, calibration_s=calibration_s)[0]
    return out.t, out.angles


def recording_ik(
    rec: Recording,
    calibration: Calibration | None = None,
    *,
    calibration_s: float = DEFAULT_CALIBRATION_S,
) -> tuple[IKChunk, Calibration]:
    """The full online-IK output of a recording and the calibration it used."""
    stage = OnlineIK(calibration, calibration_s=calibration_s)
    frames = rec.frames()
    parts = [stage.process_detailed(frames), stage.flush()]
    assert stage.calibration_ is not None
    return IKChunk.concatenate(parts), stage.calibration_


__all__ = [
    "DEFAULT_CALIBRATION_S",
    "IKChunk",
    "OnlineIK",
    "can_solve_rows",
    "process_many",
    "recording_angles",
    "recording_ik",
    "solve_rows",
    "solve_slots",
]
