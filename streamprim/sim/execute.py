"""Classified segments executed on the arm: messages -> desired timeline -> servo -> report.

This is what ``streamprim simulate`` runs: the recording goes through the online path
(IK, causal Butterworth, the model's segmenter, the classifier: exactly
:func:`streamprim.primitives.classify.classify_recording`), each segment message is
rebuilt from its coefficients (or its nearest centroid) with
:func:`streamprim.primitives.reconstruction.trajectory_from_message`, stretched to its
duration and splined to the simulation's timestep, and the sequence is executed by the PD
servos with the last pose held in the gaps.

Three errors are reported, RMS in degrees, per joint and overall:

* **tracking**: simulated vs desired, every step from the first segment's start to the
  last one's end (holds included), and inside segments only;
* **reconstruction**: desired (the reconstructions) vs recorded, inside segments, where
  "recorded" is the causally filtered IK angles the classifier saw;
* **execution vs recorded**: simulated vs recorded, inside segments (both errors together).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from streamprim import JOINTS
from streamprim.errors import SimulationError
from streamprim.messages import SegmentMessage
from streamprim.sim.servo import ServoConfig
from streamprim.sim.simulator import ArmSimulator, Execution, TrackingError, tracking_error
from streamprim.sim.trajectory import DesiredTimeline, TrajectoryPiece

if TYPE_CHECKING:
    from streamprim.primitives.model import PrimitiveModel
    from streamprim.recordings import Recording

FloatArray = NDArray[np.float64]


def piece_from_message(
    msg: SegmentMessage,
    model: PrimitiveModel,
    *,
    source: str = "coefficients",
    offset_s: float = 0.0,
) -> TrajectoryPiece:
    """One message's reconstruction as a trajectory piece labelled with its ``seq``.

    ``source``: ``"coefficients"`` (the segment's own projection) or ``"centroid"`` (its
    nearest primitive). ``offset_s`` shifts it in time (the mirror plays segments later
    than they happened). Raises :class:`~streamprim.errors.ModelError` when the message
    was classified with another model.
    """
    from streamprim.primitives.reconstruction import trajectory_from_message

    t, angles = trajectory_from_message(msg, model, source=source)  # type: ignore[arg-type]
    return TrajectoryPiece(np.asarray(t) + offset_s, np.asarray(angles), label=msg.seq)


def timeline_from_messages(
    messages: Sequence[SegmentMessage],
    model: PrimitiveModel,
    *,
    source: str = "coefficients",
    blend_s: float = 0.0,
    initial_pose_deg: ArrayLike | None = None,
) -> DesiredTimeline:
    """The desired timeline of a sequence of segments (in time order, by ``t_start``).

    Before the first segment the arm holds ``initial_pose_deg`` (default: the first
    reconstruction's start pose).
    """
    tl = DesiredTimeline(initial_pose_deg, blend_s=blend_s)
    for msg in sorted(messages, key=lambda m: (m.t_start, m.seq)):
        tl.add(piece_from_message(msg, model, source=source))
    return tl


@dataclass(frozen=True)
class SimulationReport:
    """The outcome of executing a recording's segments (see the module docstring)."""

    execution: Execution
    messages: list[SegmentMessage]
    tracking: TrackingError
    tracking_in_segments: TrackingError
    reconstruction: TrackingError | None
    execution_vs_recorded: TrackingError | None
    per_segment: list[dict[str, Any]]
    settings: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (what ``streamprim simulate --json`` prints)."""
        return {
            "schema": "streamprim.simulation/1",
            "settings": self.settings,
            "segments": len(self.messages),
            "simulated_s": float(len(self.execution) * self.settings.get("timestep_s", 0.0)),
            "tracking": self.tracking.to_dict(),
            "tracking_in_segments": self.tracking_in_segments.to_dict(),
            "reconstruction": None
            if self.reconstruction is None
            else self.reconstruction.to_dict(),
            "execution_vs_recorded": (
                None if self.execution_vs_recorded is None else self.execution_vs_recorded.to_dict()
            ),
            "per_segment": self.per_segment,
        }


def execute_messages(
    messages: Sequence[SegmentMessage],
    model: PrimitiveModel,
    *,
    simulator: ArmSimulator | None = None,
    servo: ServoConfig | None = None,
    source: str = "coefficients",
    blend_s: float = 0.0,
) -> tuple[Execution, DesiredTimeline]:
    """Execute segments on a fresh arm from the first segment's start to the last one's end.

    The arm starts at rest with the right arm at the first reconstruction's start pose.
    """
    if not messages:
        raise SimulationError("no segments to execute: the recording produced none")
    tl = timeline_from_messages(messages, model, source=source, blend_s=blend_s)
    pieces = tl.pieces
    sim = simulator if simulator is not None else ArmSimulator(servo=servo)
    t0 = pieces[0].t_start
    sim.reset(pieces[0].angles[0], t=t0)
    t_end = max(p.t_end for p in pieces)
    return sim.run(tl, t_end + sim.dt / 2), tl


def _interp_angles(t_query: FloatArray, t: FloatArray, angles: FloatArray) -> FloatArray:
    return np.column_stack([np.interp(t_query, t, angles[:, j]) for j in range(4)])


def report_for(
    execution: Execution,
    messages: Sequence[SegmentMessage],
    recorded: tuple[FloatArray, FloatArray] | None,
    settings: dict[str, Any],
) -> SimulationReport:
    """Errors of an execution against its desired trajectory and the recorded angles.

    ``recorded``: ``(t (n,), angles (n, 4))`` what the classifier saw, or None.
    """
    ex = execution
    inside = ex.label >= 0
    recon = exe_rec = None
    rec_on_grid = None
    if recorded is not None:
        rt, ra = recorded
        rec_on_grid = _interp_angles(ex.t, np.asarray(rt), np.asarray(ra))
        recon = tracking_error(ex.desired[inside], rec_on_grid[inside])
        exe_rec = tracking_error(ex.actual[inside], rec_on_grid[inside])
    per_segment = []
    for msg in sorted(messages, key=lambda m: (m.t_start, m.seq)):
        sel = ex.label == msg.seq
        row: dict[str, Any] = {
            "seq": msg.seq,
            "t_start": msg.t_start,
            "t_end": msg.t_end,
            "cluster": msg.cluster,
            "known": msg.known,
            "tracking_rms_deg": tracking_error(ex.actual[sel], ex.desired[sel]).rms_overall,
        }
        if rec_on_grid is not None:
            row["reconstruction_rms_deg"] = tracking_error(
                ex.desired[sel], rec_on_grid[sel]
            ).rms_overall
        per_segment.append(row)
    return SimulationReport(
        execution=ex,
        messages=list(messages),
        tracking=ex.tracking(),
        tracking_in_segments=ex.tracking(in_segments_only=True),
        reconstruction=recon,
        execution_vs_recorded=exe_rec,
        per_segment=per_segment,
        settings=settings,
    )


def simulate_angles(
    t: ArrayLike,
    angles: ArrayLike,
    model: PrimitiveModel,
    *,
    servo: ServoConfig | None = None,
    source: str = "coefficients",
    blend_s: float = 0.0,
    simulator: ArmSimulator | None = None,
) -> SimulationReport:
    """Classify IK angles (``t`` ``(n,)`` s, ``angles`` ``(n, 4)`` deg) and execute them."""
    from streamprim.primitives.classify import classify_angles
    from streamprim.primitives.filtering import causal

    tt = np.asarray(t, dtype=np.float64)
    filt = causal(np.asarray(angles, dtype=np.float64), model.settings.sos())
    messages = classify_angles(tt, filt, model, filtered=True)
    if not messages:
        raise SimulationError(
            f"the recording ({tt.shape[0]} frames, {tt[-1] - tt[0] if tt.size else 0:.1f} s) "
            "has no segments under this model's segmenter: nothing to execute"
        )
    sim = simulator if simulator is not None else ArmSimulator(servo=servo)
    ex, _ = execute_messages(messages, model, simulator=sim, source=source, blend_s=blend_s)
    settings = {
        "model": model.model_id,
        "source": source,
        "blend_s": blend_s,
        "gravity_compensation": sim.servo.gravity_compensation,
        "timestep_s": sim.dt,
        "gains": {
            j: {"kp": sim.servo.gain(j).kp, "kd": sim.servo.gain(j).kd}
            for j in sim.humanoid.joint_names
            if j.startswith("r_")
        },
        "joints": list(JOINTS),
    }
    return report_for(ex, messages, (tt, filt), settings)


def simulate_recording(
    rec: Recording,
    model: PrimitiveModel,
    *,
    servo: ServoConfig | None = None,
    source: str = "coefficients",
    blend_s: float = 0.0,
    simulator: ArmSimulator | None = None,
) -> SimulationReport:
    """The offline path of ``streamprim simulate``: classify a recording, execute, report."""
    from streamprim.kinematics import recording_angles

    t, angles = recording_angles(rec)
    return simulate_angles(
        t, angles, model, servo=servo, source=source, blend_s=blend_s, simulator=simulator
    )
