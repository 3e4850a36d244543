"""The PD servo is the paper's equation 13, with the desired-velocity term; gravity option."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from streamprim.errors import ConfigError
from streamprim.sim.humanoid import Humanoid
from streamprim.sim.servo import (
    DEFAULT_GAINS,
    JointGains,
    ServoConfig,
    parse_gains,
    servo_control,
    servo_torque,
)
from streamprim.sim.simulator import ArmSimulator
from streamprim.sim.trajectory import DesiredTimeline, TrajectoryPiece


def test_actuator_force_is_equation_13() -> None:
    sim = ArmSimulator(Humanoid(), ServoConfig(gravity_compensation=False))
    m, d, h = sim.humanoid.model, sim.data, sim.humanoid
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = np.deg2rad(rng.uniform([-30, -20, -60, 10], [150, 70, 60, 140]))
        qd = rng.normal(0, 2.0, 4)
        q_des = q + np.deg2rad(rng.normal(0, 5, 4))
        qd_des = rng.normal(0, 2.0, 4)
        d.qpos[h.arm_qpos], d.qvel[h.arm_dof] = q, qd
        kp, kd = sim.kp[h.arm_actuators], sim.kd[h.arm_actuators]
        d.ctrl[h.arm_actuators] = servo_control(q_des, qd_des, kp, kd)
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(
            d.actuator_force[h.arm_actuators],
            servo_torque(q_des, qd_des, q, qd, kp, kd),
            rtol=1e-10,
            atol=1e-9,
        )
    assert kp.tolist() == [DEFAULT_GAINS[j].kp for j in ("r_sfe", "r_saa", "r_hr", "r_er")]


def _hold(gravity_compensation: bool, pose: tuple[float, ...]) -> np.ndarray:
    sim = ArmSimulator(Humanoid(), ServoConfig(gravity_compensation=gravity_compensation))
    sim.reset(pose)
    ex = sim.run(DesiredTimeline(pose), 1.5)
    return np.asarray(ex.actual[-1])


def test_gravity_compensation_removes_the_sag_that_gravity_causes() -> None:
    pose = (90.0, 0.0, 0.0, 0.0)  # arm straight forward: the largest gravity torque
    with_gc = _hold(True, pose)
    without = _hold(False, pose)
    np.testing.assert_allclose(with_gc, pose, atol=0.02)
    # without compensation the arm sags by about gravity torque / kp
    h = Humanoid()
    d = mujoco.MjData(h.model)
    d.qpos[:] = h.rest_qpos(pose)
    mujoco.mj_forward(h.model, d)
    g_torque = d.qfrc_bias[h.arm_dof[0]]  # N·m the servo must supply at sfe
    expected_sag = np.rad2deg(g_torque / DEFAULT_GAINS["r_sfe"].kp)
    sag = pose[0] - without[0]
    assert expected_sag > 0.3
    assert sag == pytest.approx(expected_sag, rel=0.15)


def test_desired_velocity_term_reduces_the_lag() -> None:
    """With thetadot_des the servo tracks a fast sinusoid better than with zero velocity."""
    t = np.arange(0, 2.0, 0.01)
    angles = np.column_stack(
        [60 + 40 * np.sin(2 * np.pi * 1.0 * t), 20 + 0 * t, 0 * t, 60 + 30 * np.sin(4 * t)]
    )
    tl = DesiredTimeline(angles[0])
    tl.add(TrajectoryPiece(t, angles))
    errs = []
    for with_velocity in (True, False):
        sim = ArmSimulator(Humanoid(), ServoConfig())
        sim.reset(angles[0])
        grid = sim.time + np.arange(sim.steps_until(2.0)) * sim.dt
        des, vel, lab = tl.sample(grid)
        ex = sim.run_desired(des, vel if with_velocity else np.zeros_like(vel), lab)
        errs.append(ex.tracking().rms_overall)
    assert errs[0] < 0.5 * errs[1]


def test_gains_are_configurable_and_validated() -> None:
    gains = parse_gains(["sfe=100:5", "r_er=50:2.5"])
    assert gains == {"r_sfe": JointGains(100.0, 5.0), "r_er": JointGains(50.0, 2.5)}
    sim = ArmSimulator(Humanoid(), ServoConfig().with_gains(**gains))
    a = sim.humanoid.joint_actuator[sim.humanoid.joint_names.index("r_sfe")]
    assert sim.humanoid.model.actuator_gainprm[a, 0] == 100.0
    assert sim.humanoid.model.actuator_biasprm[a, 2] == -5.0
    with pytest.raises(ConfigError, match="JOINT=KP:KD"):
        parse_gains(["sfe=100"])
    with pytest.raises(ConfigError, match="unknown joint 'r_wrist'"):
        parse_gains(["r_wrist=1:1"])
    with pytest.raises(ConfigError, match="kp must be a positive"):
        JointGains(-1.0, 1.0)
    with pytest.raises(ConfigError, match="must be numbers"):
        parse_gains(["sfe=a:b"])


def test_running_in_chunks_equals_one_run() -> None:
    t = np.linspace(0.1, 1.1, 40)
    angles = np.column_stack([90 * t, 10 + 20 * t, -30 * t, 100 * t])
    tl = DesiredTimeline((0.0, 5.0, 0.0, 10.0))
    tl.add(TrajectoryPiece(t, angles, label=4))
    whole = ArmSimulator(Humanoid())
    one = whole.run(tl, 1.5)
    chunked = ArmSimulator(Humanoid())
    parts = [chunked.run(tl, t_end) for t_end in (0.013, 0.4, 0.4, 0.77, 1.5)]
    two = type(one).concatenate(parts)
    np.testing.assert_array_equal(one.t, two.t)
    np.testing.assert_array_equal(one.actual, two.actual)
    np.testing.assert_array_equal(one.qpos, two.qpos)
    assert set(one.label.tolist()) == {-1, 4}
