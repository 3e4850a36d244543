"""Arm kinematics: the model and forward kinematics, inverse kinematics, calibration."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from streamprim.kinematics.calibration import (
    Calibration,
    ShoulderTracking,
    body_rotation_for_yaw,
    calibrate,
)
from streamprim.kinematics.inverse import IKResult, IKSolver, inverse, joint_positions
from streamprim.kinematics.model import (
    JOINT_RANGES_DEG,
    SENSOR_NAMES,
    Anthropometry,
    ArmPose,
    forward,
    in_range,
    joint_ranges_array,
    rotations,
    rx,
    ry,
    rz,
)

if TYPE_CHECKING:
    from streamprim.recordings import Recording


def recording_angles(
    rec: Recording, calibration: Calibration | None = None, *, calibration_s: float = 10.0
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(t (n,), angles (n, 4) deg)`` of a recording, exactly as the online path computes
    them (:class:`streamprim.stages.ik.OnlineIK`: functional calibration on the first
    ``calibration_s`` seconds unless ``calibration`` is given)."""
    from streamprim.stages.ik import recording_angles as _recording_angles

    return _recording_angles(rec, calibration, calibration_s=calibration_s)


__all__ = [
    "JOINT_RANGES_DEG",
    "SENSOR_NAMES",
    "Anthropometry",
    "ArmPose",
    "Calibration",
    "IKResult",
    "IKSolver",
    "ShoulderTracking",
    "body_rotation_for_yaw",
    "calibrate",
    "forward",
    "in_range",
    "inverse",
    "joint_positions",
    "joint_ranges_array",
    "recording_angles",
    "rotations",
    "rx",
    "ry",
    "rz",
]
