"""The simulated humanoid (MuJoCo): segments executed by PD servos, mirrored live, rendered.

* :mod:`streamprim.sim.humanoid`: the MJCF upper body (``models/humanoid.xml``) whose right
  arm is the package's kinematics convention;
* :mod:`streamprim.sim.servo`: the PD servo of the paper's eq. 13, gains, gravity option;
* :mod:`streamprim.sim.trajectory`: desired trajectories from segments' reconstructions;
* :mod:`streamprim.sim.simulator`: :class:`ArmSimulator`, stepping with ``mujoco.rollout``;
* :mod:`streamprim.sim.execute`: a recording's classified segments executed and scored
  (``streamprim simulate``);
* :mod:`streamprim.sim.mirror`: received segment messages played live (``streamprim
  mirror``);
* :mod:`streamprim.sim.render`: headless video (MP4, GIF, PNG frames);
* :mod:`streamprim.sim.evaluation`: tracking figures on the synthetic corpus.

MuJoCo itself is imported only when a model is loaded. For headless rendering, set
``MUJOCO_GL=egl`` (or ``osmesa``) before MuJoCo is first imported; see docs/simulation.md.
"""

from streamprim.sim.humanoid import ARM_JOINTS, Humanoid
from streamprim.sim.servo import DEFAULT_GAINS, JointGains, ServoConfig
from streamprim.sim.simulator import ArmSimulator, Execution, TrackingError, tracking_error
from streamprim.sim.trajectory import DesiredTimeline, TrajectoryPiece

__all__ = [
    "ARM_JOINTS",
    "DEFAULT_GAINS",
    "ArmSimulator",
    "DesiredTimeline",
    "Execution",
    "Humanoid",
    "JointGains",
    "ServoConfig",
    "TrackingError",
    "TrajectoryPiece",
    "tracking_error",
]
