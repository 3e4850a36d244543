"""Arm kinematics: the model and forward kinematics, inverse kinematics, calibration."""
