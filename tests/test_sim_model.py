"""The MJCF humanoid: its right arm is the package's kinematics, exactly."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from streamprim.errors import SimulationError
from streamprim.kinematics.model import JOINT_RANGES_DEG, forward
from streamprim.resources import model_path
from streamprim.sim.humanoid import ARM_JOINTS, Humanoid


@pytest.fixture(scope="module")
def humanoid() -> Humanoid:
    return Humanoid()


def _pose(h: Humanoid, arm_deg: np.ndarray, extra: dict[str, float] | None = None) -> object:
    d = mujoco.MjData(h.model)
    d.qpos[:] = h.rest_qpos(arm_deg)
    for name, deg in (extra or {}).items():
        d.qpos[h.qpos_adr[h.joint_names.index(name)]] = np.deg2rad(deg)
    mujoco.mj_kinematics(h.model, d)
    return d


def test_shipped_model_is_found_as_a_package_resource(humanoid: Humanoid) -> None:
    assert humanoid.path == model_path("humanoid.xml")
    assert humanoid.path.is_file()


def test_segment_lengths_are_the_default_anthropometry(humanoid: Humanoid) -> None:
    a = humanoid.anthropometry()
    assert (a.upper_arm_cm, a.forearm_cm, a.hand_cm) == pytest.approx((30.0, 26.0, 19.0))


@pytest.mark.parametrize(
    "torso",
    [None, {"waist_flex": 20.0, "waist_lat": -10.0, "waist_twist": 30.0}],
    ids=["upright", "torso-swayed"],
)
def test_elbow_wrist_hand_equal_forward_kinematics(
    humanoid: Humanoid, torso: dict[str, float] | None
) -> None:
    rng = np.random.default_rng(7)
    lo = np.array([JOINT_RANGES_DEG[j][0] for j in ("sfe", "saa", "hr", "er")])
    hi = np.array([JOINT_RANGES_DEG[j][1] for j in ("sfe", "saa", "hr", "er")])
    angles = rng.uniform(lo, hi, size=(300, 4))
    ref = forward(angles, humanoid.anthropometry())
    for i, a in enumerate(angles):
        got = humanoid.arm_landmarks_cm(_pose(humanoid, a, torso))
        np.testing.assert_allclose(got["elbow"], ref.elbow[i], atol=1e-9)
        np.testing.assert_allclose(got["wrist"], ref.wrist[i], atol=1e-9)
        np.testing.assert_allclose(got["hand"], ref.hand[i], atol=1e-9)


def _hand_dir_world(h: Humanoid, arm: tuple[float, float, float, float]) -> np.ndarray:
    d = _pose(h, np.array(arm, dtype=float))
    p = h.world_points(d)
    v = p["hand"] - p["shoulder"]
    return np.asarray(v / np.linalg.norm(v))


def _forearm_dir_world(h: Humanoid, arm: tuple[float, float, float, float]) -> np.ndarray:
    d = _pose(h, np.array(arm, dtype=float))
    p = h.world_points(d)
    v = p["wrist"] - p["elbow"]
    return np.asarray(v / np.linalg.norm(v))


def test_joint_senses_in_the_world(humanoid: Humanoid) -> None:
    """The humanoid faces world +x with z up; its right side is world -y."""
    h = humanoid
    np.testing.assert_allclose(_hand_dir_world(h, (0, 0, 0, 0)), [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(_hand_dir_world(h, (90, 0, 0, 0)), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(_hand_dir_world(h, (180, 0, 0, 0)), [0, 0, 1], atol=1e-12)
    # abduction lifts the arm out to the right
    np.testing.assert_allclose(_hand_dir_world(h, (0, 85, 0, 0))[1], -np.sin(np.deg2rad(85)))
    # elbow flexion brings the forearm forward; external rotation turns it to the right
    np.testing.assert_allclose(_forearm_dir_world(h, (0, 0, 0, 90)), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(_forearm_dir_world(h, (0, 0, 90, 90)), [0, -1, 0], atol=1e-12)


def test_joint_ranges_are_the_documented_ones(humanoid: Humanoid) -> None:
    for name, row in zip(("sfe", "saa", "hr", "er"), humanoid.arm_range_deg, strict=True):
        assert tuple(row) == pytest.approx(JOINT_RANGES_DEG[name])
    assert all(humanoid.model.jnt_limited[humanoid.arm_joint_ids])


def test_masses_come_from_geometry_at_body_density(humanoid: Humanoid) -> None:
    m = humanoid.model
    assert tuple(m.opt.gravity) == pytest.approx((0.0, 0.0, -9.81))
    for body in ("r_upper_arm", "r_forearm"):
        b = m.body(body).id
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b]
        volume = 0.0
        for g in geoms:
            r, half = m.geom_size[g][0], m.geom_size[g][1]
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
                volume += np.pi * r**2 * 2 * half + 4 / 3 * np.pi * r**3
            elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE:
                volume += 4 / 3 * np.pi * r**3
            elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
                volume += 8 * float(np.prod(m.geom_size[g]))
        assert m.body_mass[b] == pytest.approx(1050.0 * volume, rel=1e-6)
    arm = m.body_mass[m.body("r_upper_arm").id] + m.body_mass[m.body("r_forearm").id]
    assert 3.0 < arm < 6.5  # an adult's arm weighs about 4-5 kg


def test_every_joint_has_a_servo_and_the_arm_joints_are_named(humanoid: Humanoid) -> None:
    assert humanoid.model.nu == humanoid.model.njnt
    assert [humanoid.joint_names[i] for i in humanoid.arm_joint_ids] == list(ARM_JOINTS)


def test_unloadable_mjcf_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body><geom size='x'/></body></worldbody></mujoco>")
    with pytest.raises(SimulationError, match=r"bad\.xml"):
        Humanoid(bad)
    no_arm = tmp_path / "noarm.xml"
    no_arm.write_text(
        "<mujoco><worldbody><body><joint name='j'/><geom size='0.1'/></body></worldbody>"
        "<actuator><position joint='j'/></actuator></mujoco>"
    )
    with pytest.raises(SimulationError, match="r_sfe"):
        Humanoid(no_arm)
