"""streamprim: live classification of arm movement into learned eigenmovement primitives.

The data flows bytes -> records -> frames -> angles -> segments -> messages:

* :mod:`fastrak` (in ``drivers/``) decodes what a Polhemus FASTRAK sends;
* :mod:`streamprim.recordings` reads and writes the CSV recording contract;
* :mod:`streamprim.kinematics` turns the four sensor positions into four joint angles;
* :mod:`streamprim.stages` holds the small streaming stages (frames, IK, filter, SEG-2);
* :mod:`streamprim.primitives` derives and applies the primitive model (PCA, k-means);
* :mod:`streamprim.service` runs the live / replay pipeline, :mod:`streamprim.publish` MQTT;
* :mod:`streamprim.sim` executes segments on a MuJoCo humanoid.
"""

from __future__ import annotations

__version__ = "0.1.0"

JOINTS: tuple[str, str, str, str] = ("sfe", "saa", "hr", "er")
"""The arm's four degrees of freedom, always in this order (degrees)."""

__all__ = ["JOINTS", "__version__"]
