"""The MuJoCo humanoid (``models/humanoid.xml``): loading, joint bookkeeping, arm landmarks.

The right arm's four hinges ``r_sfe, r_saa, r_hr, r_er`` are the package's joints
:data:`streamprim.JOINTS` in the kinematics convention (``docs/development.md``); the other
joints (left arm, waist, neck) hold :data:`REST_POSE_DEG` under their own servos.

MuJoCo works in radians and metres; this module's API speaks degrees and centimetres, as
the rest of the package does. ``mujoco`` is imported when a :class:`Humanoid` is built.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from streamprim import JOINTS
from streamprim.errors import SimulationError

if TYPE_CHECKING:
    from streamprim.kinematics.model import Anthropometry

FloatArray = NDArray[np.float64]

ARM_JOINTS: tuple[str, str, str, str] = ("r_sfe", "r_saa", "r_hr", "r_er")
"""MJCF names of the right arm's hinges, in :data:`streamprim.JOINTS` order."""

REST_POSE_DEG: Mapping[str, float] = MappingProxyType(
    {
        "l_sfe": 5.0,
        "l_saa": 8.0,
        "l_hr": 0.0,
        "l_er": 15.0,
        "waist_flex": 0.0,
        "waist_lat": 0.0,
        "waist_twist": 0.0,
        "neck_flex": 0.0,
        "neck_turn": 0.0,
    }
)
"""The pose the joints other than the right arm hold (degrees)."""

ARM_REST_DEG: tuple[float, float, float, float] = (0.0, 5.0, 0.0, 10.0)
"""The right arm's pose before any segment arrives (degrees, JOINTS order)."""

# The kinematics body frame (X forward, Y right, Z down) expressed in the torso's frame
# (MuJoCo: x forward, y left, z up): a half turn about x.
_BODY_IN_TORSO = np.diag([1.0, -1.0, -1.0])


def default_mjcf() -> Path:
    """The shipped ``humanoid.xml`` (works after an editable or a non-editable install)."""
    from streamprim.resources import HUMANOID_MJCF, model_path

    return model_path(HUMANOID_MJCF)


class Humanoid:
    """A loaded humanoid: the ``mujoco.MjModel`` plus the indices the servo and tests need.

    ``path``: an MJCF file (default: the shipped one). The file must name the right arm's
    joints :data:`ARM_JOINTS`, give each joint one actuator, and carry the sites
    ``r_shoulder``, ``r_elbow``, ``r_wrist``, ``r_hand``.
    """

    def __init__(self, path: str | Path | None = None) -> None:
        import mujoco

        self.path = Path(path) if path is not None else default_mjcf()
        try:
            spec = mujoco.MjSpec.from_file(str(self.path))
            # MuJoCo only evaluates gravity compensation when some body had a non-zero
            # gravcomp at compile time; mark every body so that the servo can switch it
            # on and off at run time (apply_servo writes body_gravcomp 1 or 0).
            for body in spec.bodies[1:]:
                body.gravcomp = 1.0
            self.model: Any = spec.compile()
        except (ValueError, OSError) as exc:
            raise SimulationError(f"cannot load MJCF humanoid {self.path}: {exc}") from exc
        m = self.model
        self.joint_names: tuple[str, ...] = tuple(
            mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)
        )
        missing = [j for j in ARM_JOINTS if j not in self.joint_names]
        if missing:
            raise SimulationError(
                f"{self.path}: the MJCF must define the right arm joints {ARM_JOINTS}; "
                f"missing {missing}"
            )
        for j in range(m.njnt):
            if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                raise SimulationError(
                    f"{self.path}: joint {self.joint_names[j]!r} is not a hinge; "
                    "the servo drives hinge joints only"
                )
        # one actuator per joint, found by its transmission target
        self.joint_actuator = np.full(m.njnt, -1, dtype=np.int64)
        for a in range(m.nu):
            self.joint_actuator[m.actuator_trnid[a, 0]] = a
        unactuated = [self.joint_names[j] for j in range(m.njnt) if self.joint_actuator[j] < 0]
        if unactuated:
            raise SimulationError(f"{self.path}: joints without a servo actuator: {unactuated}")
        self.qpos_adr = np.asarray(m.jnt_qposadr, dtype=np.int64)
        self.dof_adr = np.asarray(m.jnt_dofadr, dtype=np.int64)
        arm_ids = [self.joint_names.index(j) for j in ARM_JOINTS]
        self.arm_joint_ids = np.asarray(arm_ids, dtype=np.int64)
        self.arm_qpos = self.qpos_adr[self.arm_joint_ids]
        self.arm_dof = self.dof_adr[self.arm_joint_ids]
        self.arm_actuators = self.joint_actuator[self.arm_joint_ids]
        try:
            self.site_ids = {
                s: int(m.site(s).id) for s in ("r_shoulder", "r_elbow", "r_wrist", "r_hand")
            }
            self.torso_id = int(m.body("torso").id)
        except KeyError as exc:
            raise SimulationError(f"{self.path}: missing site or body: {exc}") from exc
        self.arm_range_deg: FloatArray = np.rad2deg(m.jnt_range[self.arm_joint_ids])

    # ---------------------------------------------------------------- poses
    def rest_qpos(self, arm_deg: ArrayLike | None = None) -> FloatArray:
        """The full ``qpos`` (radians, ``(nq,)``): the rest pose, the right arm at ``arm_deg``."""
        q = np.zeros(self.model.nq, dtype=np.float64)
        for name, deg in REST_POSE_DEG.items():
            if name in self.joint_names:
                q[self.qpos_adr[self.joint_names.index(name)]] = np.deg2rad(deg)
        arm = np.asarray(ARM_REST_DEG if arm_deg is None else arm_deg, dtype=np.float64)
        if arm.shape != (4,):
            raise SimulationError(f"arm pose must be 4 angles [sfe, saa, hr, er]; got {arm.shape}")
        q[self.arm_qpos] = np.deg2rad(arm)
        return q

    def arm_angles(self, qpos: ArrayLike) -> FloatArray:
        """The right arm's angles in degrees from ``qpos`` ``(nq,)`` or ``(n, nq)``."""
        q = np.asarray(qpos, dtype=np.float64)
        return np.asarray(np.rad2deg(q[..., self.arm_qpos]), dtype=np.float64)

    def anthropometry(self) -> Anthropometry:
        """The arm's segment lengths (cm) read from the MJCF, as a kinematics Anthropometry."""
        import mujoco

        from streamprim.kinematics.model import Anthropometry

        d = mujoco.MjData(self.model)
        mujoco.mj_kinematics(self.model, d)
        p = {s: d.site_xpos[i].copy() for s, i in self.site_ids.items()}
        upper = float(np.linalg.norm(p["r_elbow"] - p["r_shoulder"])) * 100.0
        fore = float(np.linalg.norm(p["r_wrist"] - p["r_elbow"])) * 100.0
        hand = float(np.linalg.norm(p["r_hand"] - p["r_wrist"])) * 100.0
        # rounded to a micrometre: the MJCF's lengths are decimal, the sums are not quite
        return Anthropometry.from_lengths(round(upper, 4), round(fore, 4), round(hand, 4))

    def body_frame(self, data: Any) -> tuple[FloatArray, FloatArray]:
        """The kinematics body frame in the world: ``(origin (3,) m, rotation (3, 3))``.

        Origin at the right shoulder centre; columns of the rotation are the body X (forward),
        Y (right), Z (down) axes in world coordinates. Follows the torso as it sways.
        """
        r_torso = np.asarray(data.xmat[self.torso_id], dtype=np.float64).reshape(3, 3)
        origin = np.asarray(data.site_xpos[self.site_ids["r_shoulder"]], dtype=np.float64)
        return origin.copy(), r_torso @ _BODY_IN_TORSO

    def arm_landmarks_cm(self, data: Any) -> dict[str, FloatArray]:
        """Elbow, wrist and hand (fingertip) positions in the body frame, cm, ``(3,)`` each.

        ``data`` must have had ``mj_kinematics`` (or ``mj_forward``) run on it.
        """
        origin, rot = self.body_frame(data)
        return {
            name: rot.T @ (np.asarray(data.site_xpos[self.site_ids[f"r_{name}"]]) - origin) * 100.0
            for name in ("elbow", "wrist", "hand")
        }

    def world_points(self, data: Any) -> dict[str, FloatArray]:
        """World positions (m, ``(3,)``) of the right arm's sites (shoulder..hand)."""
        return {
            name[2:]: np.asarray(data.site_xpos[i], dtype=np.float64).copy()
            for name, i in self.site_ids.items()
        }


def arm_joint_for(name: str) -> str:
    """MJCF joint name for a package joint name (``"sfe"`` -> ``"r_sfe"``)."""
    if name not in JOINTS:
        raise SimulationError(f"unknown arm joint {name!r}: expected one of {JOINTS}")
    return ARM_JOINTS[JOINTS.index(name)]
