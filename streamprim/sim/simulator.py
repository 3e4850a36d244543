"""Executing desired trajectories on the humanoid's right arm under the PD servo.

:class:`ArmSimulator` owns one ``mujoco.MjData``; :meth:`ArmSimulator.run` advances it
along a :class:`~streamprim.sim.trajectory.DesiredTimeline` on the simulation's time grid
and returns an :class:`Execution` (desired and actual angles per step). The whole control
sequence of a call is computed ahead (:func:`streamprim.sim.servo.servo_control`) and
stepped in C by ``mujoco.rollout``, so no Python runs per step; a run can be split into any
number of calls (as the live mirror does) and gives the same result.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from streamprim import JOINTS
from streamprim.errors import SimulationError
from streamprim.sim.humanoid import Humanoid
from streamprim.sim.servo import ServoConfig, apply_servo, servo_control
from streamprim.sim.trajectory import DesiredTimeline

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class TrackingError:
    """RMS and maximum of (actual - desired), degrees; ``per_joint`` ``(4,)`` JOINTS order."""

    rms_per_joint: FloatArray
    rms_overall: float
    max_abs_per_joint: FloatArray
    samples: int

    def to_dict(self) -> dict[str, object]:
        return {
            "rms_deg": {j: float(v) for j, v in zip(JOINTS, self.rms_per_joint, strict=True)},
            "rms_overall_deg": float(self.rms_overall),
            "max_abs_deg": {
                j: float(v) for j, v in zip(JOINTS, self.max_abs_per_joint, strict=True)
            },
            "samples": self.samples,
        }


def tracking_error(actual: ArrayLike, desired: ArrayLike) -> TrackingError:
    """Error statistics of ``actual`` vs ``desired``, both ``(n, 4)`` degrees.

    ``rms_overall`` is the RMS over all joints and samples together.
    """
    a = np.asarray(actual, dtype=np.float64)
    d = np.asarray(desired, dtype=np.float64)
    if a.shape != d.shape or a.ndim != 2 or a.shape[1] != 4:
        raise SimulationError(f"tracking error needs two (n, 4) arrays; got {a.shape}, {d.shape}")
    if a.shape[0] == 0:
        nan4 = np.full(4, np.nan)
        return TrackingError(nan4, float("nan"), nan4, 0)
    e = a - d
    return TrackingError(
        rms_per_joint=np.sqrt(np.mean(e**2, axis=0)),
        rms_overall=float(np.sqrt(np.mean(e**2))),
        max_abs_per_joint=np.max(np.abs(e), axis=0),
        samples=int(a.shape[0]),
    )


@dataclass(frozen=True)
class Execution:
    """What the arm did, one row per simulation step.

    ``t`` ``(n,)`` s: the step's start time; ``desired`` / ``desired_velocity`` ``(n, 4)``
    deg, deg/s: the servo's targets over that step; ``actual`` / ``actual_velocity``
    ``(n, 4)``: the right arm's state at ``t``; ``label`` ``(n,)``: the active trajectory
    piece's label (e.g. the segment's ``seq``), -1 in holds; ``qpos`` ``(n, nq)`` radians:
    the whole body's pose at ``t`` (for rendering).
    """

    t: FloatArray
    desired: FloatArray
    desired_velocity: FloatArray
    actual: FloatArray
    actual_velocity: FloatArray
    label: IntArray
    qpos: FloatArray

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def tracking(self, *, in_segments_only: bool = False) -> TrackingError:
        """Tracking error actual vs desired, over every step or only inside pieces."""
        sel = self.label >= 0 if in_segments_only else slice(None)
        return tracking_error(self.actual[sel], self.desired[sel])

    @staticmethod
    def concatenate(parts: list[Execution]) -> Execution:
        if not parts:
            raise SimulationError("nothing to concatenate")
        return Execution(
            *(np.concatenate([getattr(p, f) for p in parts]) for f in _EXECUTION_FIELDS)
        )


_EXECUTION_FIELDS = (
    "t",
    "desired",
    "desired_velocity",
    "actual",
    "actual_velocity",
    "label",
    "qpos",
)


class ArmSimulator:
    """The humanoid under PD servos (eq. 13), driven along desired trajectories.

    ``humanoid``: a loaded :class:`Humanoid` (default: the shipped model; the simulator
    writes its servo settings into the model, so give each simulator its own).
    ``servo``: gains and gravity compensation.
    """

    def __init__(self, humanoid: Humanoid | None = None, servo: ServoConfig | None = None) -> None:
        import mujoco

        self.humanoid = humanoid if humanoid is not None else Humanoid()
        self.servo = servo if servo is not None else ServoConfig()
        m = self.humanoid.model
        self.kp, self.kd = apply_servo(
            m, self.humanoid.joint_names, self.humanoid.joint_actuator, self.servo
        )
        self.data: Any = mujoco.MjData(m)
        self.dt = float(m.opt.timestep)
        self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self._nstate = int(mujoco.mj_stateSize(m, self._spec))
        # rest targets for every joint (radians), the right arm's replaced per step
        self._rest_ctrl = np.zeros(m.nu, dtype=np.float64)
        rest = self.humanoid.rest_qpos()
        for j in range(m.njnt):
            self._rest_ctrl[self.humanoid.joint_actuator[j]] = rest[self.humanoid.qpos_adr[j]]
        self._arm_act = self.humanoid.arm_actuators
        self._arm_kp = self.kp[self._arm_act]
        self._arm_kd = self.kd[self._arm_act]
        self._step = 0
        self._t0 = 0.0
        self.reset()

    @property
    def time(self) -> float:
        """Simulation time (s): the start time of the next step."""
        return self._t0 + self._step * self.dt

    def reset(self, arm_deg: ArrayLike | None = None, t: float = 0.0) -> None:
        """Rest pose (right arm at ``arm_deg``, degrees), zero velocity, clock at ``t`` s."""
        import mujoco

        mujoco.mj_resetData(self.humanoid.model, self.data)
        self.data.qpos[:] = self.humanoid.rest_qpos(arm_deg)
        self.data.ctrl[:] = self._rest_ctrl
        mujoco.mj_forward(self.humanoid.model, self.data)
        self._t0 = float(t)
        self._step = 0
        self.data.time = self._t0

    def arm_angles(self) -> FloatArray:
        """The right arm's current angles, degrees ``(4,)``."""
        return self.humanoid.arm_angles(self.data.qpos)

    def _grid(self, n: int) -> FloatArray:
        """Start times (s) of the next ``n`` steps."""
        return np.asarray(self._t0 + (self._step + np.arange(n)) * self.dt, dtype=np.float64)

    def steps_until(self, t_end: float) -> int:
        """How many steps take the clock from now to ``t_end`` (rounded to the grid)."""
        return max(0, round((t_end - self._t0) / self.dt) - self._step)

    def run(self, timeline: DesiredTimeline, t_end: float) -> Execution:
        """Advance to ``t_end`` (s) following ``timeline``; returns the steps taken."""
        n = self.steps_until(t_end)
        t = self._grid(n)
        desired, velocity, labels = timeline.sample(t)
        return self.run_desired(desired, velocity, labels)

    def run_desired(
        self,
        desired_deg: ArrayLike,
        velocity_deg_s: ArrayLike,
        labels: ArrayLike | None = None,
    ) -> Execution:
        """Take one step per row of ``desired_deg`` ``(n, 4)`` (and its velocity, deg/s)."""
        from mujoco import rollout

        m, d = self.humanoid.model, self.data
        des = np.asarray(desired_deg, dtype=np.float64)
        vel = np.asarray(velocity_deg_s, dtype=np.float64)
        n = des.shape[0]
        if des.shape != (n, 4) or vel.shape != (n, 4):
            raise SimulationError(
                f"desired angles and velocities must both be (n, 4); got {des.shape}, {vel.shape}"
            )
        lab = np.full(n, -1, dtype=np.int64) if labels is None else np.asarray(labels, np.int64)
        t = self._grid(n)
        ctrl = np.broadcast_to(self._rest_ctrl, (n, m.nu)).copy()
        ctrl[:, self._arm_act] = servo_control(
            np.deg2rad(des), np.deg2rad(vel), self._arm_kp, self._arm_kd
        )
        state0 = np.empty(self._nstate, dtype=np.float64)
        import mujoco

        d.time = self.time
        mujoco.mj_getState(m, d, state0, self._spec)
        bad = int(mujoco.mjtWarning.mjWARN_BADQACC)
        bad_before = int(d.warning[bad].number)
        if n:
            states, _ = rollout.rollout(
                m,
                d,
                state0[None, :],
                ctrl[None, :, :],
                initial_warmstart=np.asarray(d.qacc_warmstart)[None, :].copy(),
            )
            states = states[0]
            # MuJoCo resets a diverging simulation (and counts a warning) rather than
            # returning NaN; either way the run is not what the servo did
            if int(d.warning[bad].number) != bad_before or not np.all(np.isfinite(states)):
                raise SimulationError(
                    f"simulation diverged between t={t[0]:.3f} s and {t[-1]:.3f} s; "
                    "lower the servo gains or check the desired trajectory"
                )
            # states[k] is after step k; the pose at the start of step k is states[k - 1]
            before = np.vstack([state0[None, :], states[:-1]])
            mujoco.mj_setState(m, d, states[-1], self._spec)
            d.ctrl[:] = ctrl[-1]
            mujoco.mj_forward(m, d)
        else:
            before = np.empty((0, self._nstate), dtype=np.float64)
        nq, nv = m.nq, m.nv
        qpos = before[:, 1 : 1 + nq]
        qvel = before[:, 1 + nq : 1 + nq + nv]
        self._step += n
        return Execution(
            t=t,
            desired=des.copy(),
            desired_velocity=vel.copy(),
            actual=np.rad2deg(qpos[:, self.humanoid.arm_qpos]),
            actual_velocity=np.rad2deg(qvel[:, self.humanoid.arm_dof]),
            label=lab,
            qpos=np.ascontiguousarray(qpos),
        )
