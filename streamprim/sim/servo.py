"""The PD servo of the paper's equation 13, one per joint.

    tau = k (theta_des - theta) + k_d (thetadot_des - thetadot)          (eq. 13)

It is realised with MuJoCo position actuators that also carry a velocity gain
(``force = kp (ctrl - q) - kv qdot``) by sending

    ctrl = theta_des + (k_d / k) thetadot_des,     kp = k,  kv = k_d,

which expands to exactly eq. 13. Why not compute the torques in Python each step: the
control sequence of a whole trajectory can then be computed ahead and stepped in C
(``mujoco.rollout``), and MuJoCo's ``implicitfast`` integrator treats the damping term
implicitly, so stiff gains stay stable at a 2 ms step. :func:`servo_torque` is eq. 13
written out; the tests check that the actuator force equals it.

Gains are SI: ``kp`` in N·m/rad, ``kd`` in N·m·s/rad (torques are physical quantities; the
angles the rest of the package uses are in degrees, converted at this boundary).

Gravity compensation (an option beyond the paper) is MuJoCo's per-body ``gravcomp``: each
body's weight is cancelled by a passive force, so the servo only tracks the dynamics.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from streamprim.errors import ConfigError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class JointGains:
    """One joint's servo gains: ``kp`` (N·m/rad, > 0) and ``kd`` (N·m·s/rad, >= 0)."""

    kp: float
    kd: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.kp) and self.kp > 0):
            raise ConfigError(f"servo gain kp must be a positive number (N·m/rad); got {self.kp!r}")
        if not (np.isfinite(self.kd) and self.kd >= 0):
            raise ConfigError(
                f"servo gain kd must be a non-negative number (N·m·s/rad); got {self.kd!r}"
            )


# Chosen for the shipped humanoid (right arm 4.9 kg, 75 cm). The shoulder's inertia about
# SFE/SAA is about 0.4 kg·m² with the arm extended: kp = 500 N·m/rad gives ~5.6 Hz natural
# frequency and kd = 25 N·m·s/rad about 0.9 of critical damping; HR (small inertia about
# the upper arm's axis) and ER (forearm and hand, ~0.1 kg·m² about the elbow) likewise.
# Stiff enough that the reconstructed corpus segments are tracked far inside the 2 deg RMS
# aim (docs/simulation.md has the figures, with and without gravity compensation), soft
# enough that the arm still moves like a body (about 9 deg of sag per 10 N·m unbalanced).
# The left arm, waist and neck only hold a pose.
DEFAULT_GAINS: Mapping[str, JointGains] = MappingProxyType(
    {
        "r_sfe": JointGains(500.0, 25.0),
        "r_saa": JointGains(500.0, 25.0),
        "r_hr": JointGains(150.0, 4.0),
        "r_er": JointGains(150.0, 6.0),
        "l_sfe": JointGains(300.0, 20.0),
        "l_saa": JointGains(300.0, 20.0),
        "l_hr": JointGains(150.0, 4.0),
        "l_er": JointGains(150.0, 6.0),
        "waist_flex": JointGains(4000.0, 250.0),
        "waist_lat": JointGains(4000.0, 250.0),
        "waist_twist": JointGains(3000.0, 150.0),
        "neck_flex": JointGains(150.0, 8.0),
        "neck_turn": JointGains(100.0, 5.0),
    }
)
"""Default gains per MJCF joint name."""


@dataclass(frozen=True)
class ServoConfig:
    """The servos of every joint, resolved once (from flags) and passed down.

    ``gains`` maps MJCF joint names to :class:`JointGains`; joints not named use
    :data:`DEFAULT_GAINS`. ``gravity_compensation`` cancels every body's weight (beyond the
    paper; the figures in ``docs/simulation.md`` say when it is on).
    """

    gains: Mapping[str, JointGains] = field(default_factory=lambda: dict(DEFAULT_GAINS))
    gravity_compensation: bool = True

    def gain(self, joint: str) -> JointGains:
        g = self.gains.get(joint)
        if g is not None:
            return g
        if joint in DEFAULT_GAINS:
            return DEFAULT_GAINS[joint]
        raise ConfigError(f"no servo gains for joint {joint!r}")

    def with_gains(self, **gains: JointGains) -> ServoConfig:
        merged = dict(self.gains)
        merged.update(gains)
        return replace(self, gains=merged)

    def scaled(self, factor: float) -> ServoConfig:
        """Every gain (kp and kd) multiplied by ``factor`` (for sensitivity studies)."""
        if not factor > 0:
            raise ConfigError(f"gain scale factor must be > 0; got {factor!r}")
        names = set(DEFAULT_GAINS) | set(self.gains)
        return replace(
            self,
            gains={
                j: JointGains(self.gain(j).kp * factor, self.gain(j).kd * factor) for j in names
            },
        )


def parse_gains(specs: Sequence[str]) -> dict[str, JointGains]:
    """Parse ``JOINT=KP:KD`` strings (e.g. ``r_sfe=2000:60``; ``sfe`` means ``r_sfe``)."""
    out: dict[str, JointGains] = {}
    for spec in specs:
        name, sep, rest = spec.partition("=")
        kp_s, sep2, kd_s = rest.partition(":")
        if not sep or not sep2:
            raise ConfigError(f"--gain {spec!r}: expected JOINT=KP:KD, e.g. r_sfe=2000:60")
        name = name.strip()
        if name in ("sfe", "saa", "hr", "er"):
            name = "r_" + name
        if name not in DEFAULT_GAINS:
            raise ConfigError(
                f"--gain {spec!r}: unknown joint {name!r}; expected one of {sorted(DEFAULT_GAINS)}"
            )
        try:
            out[name] = JointGains(float(kp_s), float(kd_s))
        except ValueError as exc:
            raise ConfigError(f"--gain {spec!r}: KP and KD must be numbers") from exc
    return out


def servo_torque(
    q_des: ArrayLike,
    qdot_des: ArrayLike,
    q: ArrayLike,
    qdot: ArrayLike,
    kp: ArrayLike,
    kd: ArrayLike,
) -> FloatArray:
    """Equation 13 (radians, rad/s in; N·m out), elementwise over joints."""
    return np.asarray(
        np.asarray(kp) * (np.asarray(q_des) - np.asarray(q))
        + np.asarray(kd) * (np.asarray(qdot_des) - np.asarray(qdot)),
        dtype=np.float64,
    )


def servo_control(
    q_des: ArrayLike, qdot_des: ArrayLike, kp: ArrayLike, kd: ArrayLike
) -> FloatArray:
    """The position-actuator target that makes the actuator force eq. 13 (radians)."""
    return np.asarray(
        np.asarray(q_des) + (np.asarray(kd) / np.asarray(kp)) * np.asarray(qdot_des),
        dtype=np.float64,
    )


def apply_servo(
    model: Any, joint_names: Sequence[str], joint_actuator: ArrayLike, config: ServoConfig
) -> tuple[FloatArray, FloatArray]:
    """Write ``config`` into a ``mujoco.MjModel``; return ``(kp, kd)`` per actuator ``(nu,)``.

    Sets each actuator to ``force = kp (ctrl - q) - kd qdot`` with no control or force
    limits (eq. 13 as written has none), and the bodies' ``gravcomp``.
    """
    acts = np.asarray(joint_actuator, dtype=np.int64)
    kp = np.zeros(model.nu, dtype=np.float64)
    kd = np.zeros(model.nu, dtype=np.float64)
    for j, name in enumerate(joint_names):
        a = int(acts[j])
        g = config.gain(name)
        kp[a], kd[a] = g.kp, g.kd
        model.actuator_gainprm[a, :] = 0.0
        model.actuator_biasprm[a, :] = 0.0
        model.actuator_gainprm[a, 0] = g.kp
        model.actuator_biasprm[a, 1] = -g.kp
        model.actuator_biasprm[a, 2] = -g.kd
        model.actuator_ctrllimited[a] = 0
        model.actuator_forcelimited[a] = 0
    model.body_gravcomp[:] = 1.0 if config.gravity_compensation else 0.0
    return kp, kd
