"""Arm kinematics: the model and forward kinematics, inverse kinematics, calibration."""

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

__all__ = [
    "JOINT_RANGES_DEG",
    "SENSOR_NAMES",
    "Anthropometry",
    "ArmPose",
    "forward",
    "in_range",
    "joint_ranges_array",
    "rotations",
    "rx",
    "ry",
    "rz",
]
