"""Forward kinematics follows the convention of docs/development.md."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from streamprim import JOINTS
from streamprim.errors import KinematicsError
from streamprim.kinematics import (
    JOINT_RANGES_DEG,
    Anthropometry,
    forward,
    in_range,
    joint_ranges_array,
    rotations,
    rx,
    ry,
    rz,
)

ANTH = Anthropometry()
EX, EY, EZ = np.eye(3)


def test_elementary_rotations_are_right_handed() -> None:
    np.testing.assert_allclose(rx(90) @ EY, EZ, atol=1e-12)
    np.testing.assert_allclose(ry(90) @ EZ, EX, atol=1e-12)
    np.testing.assert_allclose(rz(90) @ EX, EY, atol=1e-12)
    assert rz(np.zeros((5, 2))).shape == (5, 2, 3, 3)


def test_zero_pose_hangs_straight_down() -> None:
    p = forward([0, 0, 0, 0], ANTH)
    L = ANTH.upper_arm_cm
    np.testing.assert_allclose(p.shoulder[0], [0, 0, 0])
    np.testing.assert_allclose(p.elbow[0], [0, 0, L], atol=1e-12)
    np.testing.assert_allclose(p.wrist[0], [0, 0, L + ANTH.forearm_cm], atol=1e-12)
    np.testing.assert_allclose(p.hand[0], [0, 0, L + ANTH.forearm_cm + ANTH.hand_cm], atol=1e-12)
    # at the zero pose the segment frames coincide with the body axes
    np.testing.assert_allclose(p.r_shoulder[0], np.eye(3), atol=1e-12)
    offs = ANTH.offsets_array()
    np.testing.assert_allclose(p.sensors[0, 0], offs[0], atol=1e-12)
    np.testing.assert_allclose(p.sensors[0, 1:], offs[1:] + np.array([0.0, 0.0, L]), atol=1e-12)


@pytest.mark.parametrize(
    ("angles", "elbow_dir", "forearm_dir"),
    [
        ((90, 0, 0, 0), EX, EX),  # reaching forward horizontally
        ((180, 0, 0, 0), -EZ, -EZ),  # straight up
        ((-45, 0, 0, 0), (-EX + EZ) / np.sqrt(2), (-EX + EZ) / np.sqrt(2)),  # extension: back
        ((0, 90, 0, 0), EY, EY),  # abducted out to the right (singular pose)
        ((0, 0, 0, 90), EZ, EX),  # elbow flexed: forearm forward
        ((0, 0, 90, 90), EZ, EY),  # external rotation turns the forearm to the right
        ((0, 0, -90, 90), EZ, -EY),  # internal rotation: across the body
        ((90, 90, 0, 0), EY, EY),  # forward then horizontal abduction: to the right
        ((90, 0, 0, 90), EX, -EZ),  # arm forward, elbow flexed: forearm up
    ],
)
def test_known_poses(
    angles: tuple[float, ...], elbow_dir: np.ndarray, forearm_dir: np.ndarray
) -> None:
    p = forward(angles, ANTH, shoulder=(1.0, 2.0, 3.0))
    u = (p.elbow[0] - p.shoulder[0]) / ANTH.upper_arm_cm
    f = (p.wrist[0] - p.elbow[0]) / ANTH.forearm_cm
    np.testing.assert_allclose(u, elbow_dir, atol=1e-12)
    np.testing.assert_allclose(f, forearm_dir, atol=1e-12)
    np.testing.assert_allclose(p.shoulder[0], [1, 2, 3])


def test_saa_moves_horizontal_projection_when_arm_forward() -> None:
    p = forward([(90, a, 0, 0) for a in (0.0, 30.0, 60.0)], ANTH)
    u = p.elbow / ANTH.upper_arm_cm
    np.testing.assert_allclose(u[:, 2], 0.0, atol=1e-12)  # stays horizontal
    az = np.degrees(np.arctan2(u[:, 1], u[:, 0]))
    np.testing.assert_allclose(az, [0, 30, 60], atol=1e-9)


angle_st = st.tuples(
    *[st.floats(lo, hi, allow_nan=False) for lo, hi in (JOINT_RANGES_DEG[j] for j in JOINTS)]
)


@settings(max_examples=100, deadline=None)
@given(st.lists(angle_st, min_size=1, max_size=8))
def test_lengths_and_offsets_are_rigid(poses: list[tuple[float, float, float, float]]) -> None:
    anth = Anthropometry.from_lengths(31.0, 25.0, 18.5)
    sh = np.array([5.0, -3.0, 2.0])
    p = forward(np.array(poses), anth, shoulder=sh)
    n = len(poses)
    assert p.sensors.shape == (n, 4, 3)
    assert p.elbow.shape == (n, 3)
    assert len(p) == n
    np.testing.assert_allclose(np.linalg.norm(p.elbow - sh, axis=1), anth.upper_arm_cm)
    np.testing.assert_allclose(np.linalg.norm(p.wrist - p.elbow, axis=1), anth.forearm_cm)
    np.testing.assert_allclose(np.linalg.norm(p.hand - p.wrist, axis=1), anth.hand_cm)
    offs = anth.offsets_array()
    # each sensor stays at its fixed offset in its own segment's (rotating) frame
    local1 = np.einsum("nji,nj->ni", p.r_shoulder, p.sensors[:, 0] - sh)
    np.testing.assert_allclose(local1, np.broadcast_to(offs[0], (n, 3)), atol=1e-9)
    local = np.einsum("nji,nkj->nki", p.r_forearm, p.sensors[:, 1:] - p.elbow[:, None])
    np.testing.assert_allclose(local, np.broadcast_to(offs[1:], (n, 3, 3)), atol=1e-9)
    # rotations are proper
    r_sh, r_fa = rotations(np.array(poses))
    np.testing.assert_allclose(np.linalg.det(r_sh), 1.0)
    np.testing.assert_allclose(
        r_fa @ np.transpose(r_fa, (0, 2, 1)), np.broadcast_to(np.eye(3), (n, 3, 3)), atol=1e-12
    )


def test_offsets_rotate_with_their_segment() -> None:
    # humeral rotation alone leaves the elbow in place but carries sensor 1 around the arm
    p0, p1 = forward([[0, 0, 0, 0], [0, 0, 90, 0]], ANTH).sensors[:, 0]
    r = ANTH.offsets_array()[0]
    np.testing.assert_allclose(p0, r, atol=1e-12)
    np.testing.assert_allclose(p1, [-r[1], r[0], r[2]], atol=1e-12)
    # elbow flexion moves forearm sensors and not sensor 1
    q = forward([[0, 0, 0, 0], [0, 0, 0, 90]], ANTH).sensors
    np.testing.assert_allclose(q[0, 0], q[1, 0])
    assert np.linalg.norm(q[0, 3] - q[1, 3]) > 20


def test_per_pose_shoulder_translates_everything() -> None:
    angles = np.array([[10, 20, 30, 40], [50, 10, -20, 90]], dtype=float)
    sh = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, 7.0]])
    p = forward(angles, ANTH, shoulder=sh)
    q = forward(angles, ANTH)
    np.testing.assert_allclose(p.sensors - q.sensors, np.broadcast_to(sh[:, None], (2, 4, 3)))


def test_bad_shapes_and_anthropometry_are_refused() -> None:
    with pytest.raises(KinematicsError, match=r"shape \(n, 4\)"):
        forward(np.zeros((3, 3)), ANTH)
    with pytest.raises(KinematicsError, match="shoulder"):
        forward(np.zeros((3, 4)), ANTH, shoulder=np.zeros((2, 3)))
    with pytest.raises(KinematicsError, match="upper_arm_cm"):
        Anthropometry(upper_arm_cm=-1.0)
    with pytest.raises(KinematicsError, match="sensor_offsets_cm"):
        Anthropometry(sensor_offsets_cm=((0.0, 0.0, 1.0),))


def test_anthropometry_dict_round_trip_and_ranges() -> None:
    a = Anthropometry.from_lengths(28.0, 24.0, 17.0)
    assert Anthropometry.from_dict(a.to_dict()) == a
    assert joint_ranges_array().tolist() == [[-60, 180], [-45, 85], [-90, 90], [0, 150]]
    assert in_range([[0, 0, 0, 0], [0, 0, 0, 151]]).tolist() == [True, False]
