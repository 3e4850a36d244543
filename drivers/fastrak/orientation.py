"""Orientation conversions in the FASTRAK's convention.

Euler angles are azimuth (about Z), elevation (about the new Y), roll (about the new X), in
degrees: ``R = Rz(az) · Ry(el) · Rx(roll)`` (manual glossary). The columns of ``R`` are the
receiver's x, y, z axes in the transmitter frame; output items 5, 6, 7 are its rows. The
quaternion is scalar first and represents the same rotation.

All functions take arrays with the angles/components in the last axis: ``(..., 3)`` Euler
degrees, ``(..., 4)`` quaternions, ``(..., 3, 3)`` matrices.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]


def euler_to_matrix(euler_deg: ArrayLike) -> F64:
    """``(..., 3)`` azimuth, elevation, roll (deg) -> ``(..., 3, 3)`` attitude matrices."""
    e: F64 = np.radians(np.asarray(euler_deg, np.float64))
    ca, sa = np.cos(e[..., 0]), np.sin(e[..., 0])
    ce, se = np.cos(e[..., 1]), np.sin(e[..., 1])
    cr, sr = np.cos(e[..., 2]), np.sin(e[..., 2])
    R = np.empty((*e.shape[:-1], 3, 3))
    R[..., 0, 0] = ca * ce
    R[..., 1, 0] = sa * ce
    R[..., 2, 0] = -se
    R[..., 0, 1] = ca * se * sr - sa * cr
    R[..., 1, 1] = ca * cr + sa * se * sr
    R[..., 2, 1] = ce * sr
    R[..., 0, 2] = ca * se * cr + sa * sr
    R[..., 1, 2] = sa * se * cr - ca * sr
    R[..., 2, 2] = ce * cr
    return R


def matrix_to_euler(R: ArrayLike) -> F64:
    """``(..., 3, 3)`` -> ``(..., 3)`` azimuth, elevation, roll in degrees (el in ±90)."""
    M = np.asarray(R, np.float64)
    az = np.arctan2(M[..., 1, 0], M[..., 0, 0])
    el = np.arcsin(np.clip(-M[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(M[..., 2, 1], M[..., 2, 2])
    out: F64 = np.degrees(np.stack([az, el, roll], axis=-1))
    return out


def quaternion_to_matrix(q: ArrayLike) -> F64:
    """``(..., 4)`` scalar-first quaternions (normalised here) -> ``(..., 3, 3)``."""
    Q = np.asarray(q, np.float64)
    Q = Q / np.linalg.norm(Q, axis=-1, keepdims=True)
    w, x, y, z = Q[..., 0], Q[..., 1], Q[..., 2], Q[..., 3]
    R = np.empty((*Q.shape[:-1], 3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quaternion(R: ArrayLike) -> F64:
    """``(..., 3, 3)`` -> ``(..., 4)`` scalar-first unit quaternions with q0 >= 0."""
    M = np.asarray(R, np.float64)
    m00, m11, m22 = M[..., 0, 0], M[..., 1, 1], M[..., 2, 2]
    # Shepperd's method, vectorised: take the largest of the four squared components
    tr = m00 + m11 + m22
    cand = np.stack([tr, m00, m11, m22], axis=-1)
    k = np.argmax(cand, axis=-1)
    q = np.empty((*M.shape[:-2], 4))
    s0 = np.sqrt(np.maximum(1 + tr, 1e-300)) * 2
    s1 = np.sqrt(np.maximum(1 + m00 - m11 - m22, 1e-300)) * 2
    s2 = np.sqrt(np.maximum(1 + m11 - m00 - m22, 1e-300)) * 2
    s3 = np.sqrt(np.maximum(1 + m22 - m00 - m11, 1e-300)) * 2
    r10, r01 = M[..., 1, 0], M[..., 0, 1]
    r20, r02 = M[..., 2, 0], M[..., 0, 2]
    r21, r12 = M[..., 2, 1], M[..., 1, 2]
    opts = [
        np.stack([s0 / 4, (r21 - r12) / s0, (r02 - r20) / s0, (r10 - r01) / s0], -1),
        np.stack([(r21 - r12) / s1, s1 / 4, (r01 + r10) / s1, (r02 + r20) / s1], -1),
        np.stack([(r02 - r20) / s2, (r01 + r10) / s2, s2 / 4, (r12 + r21) / s2], -1),
        np.stack([(r10 - r01) / s3, (r02 + r20) / s3, (r12 + r21) / s3, s3 / 4], -1),
    ]
    for i, o in enumerate(opts):
        sel = k == i
        q[sel] = o[sel]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q *= np.where(q[..., :1] < 0, -1.0, 1.0)
    return q


def euler_to_quaternion(euler_deg: ArrayLike) -> F64:
    return matrix_to_quaternion(euler_to_matrix(euler_deg))


def quaternion_to_euler(q: ArrayLike) -> F64:
    return matrix_to_euler(quaternion_to_matrix(q))


__all__ = [
    "euler_to_matrix",
    "euler_to_quaternion",
    "matrix_to_euler",
    "matrix_to_quaternion",
    "quaternion_to_euler",
    "quaternion_to_matrix",
]
