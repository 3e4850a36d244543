"""Motion capture (BVH, ASF/AMC) turned into FASTRAK-like sensor recordings with their truth.

``streamprim import`` (:func:`streamprim.mocap.importer.import_files`); the modules: ``bvh``
and ``asf`` read the files into a :class:`~streamprim.mocap.clip.MocapClip`; ``skeleton``
finds the arm and the trunk and evaluates the arm's motion; ``truth`` gives the true angles
(and compares estimates with them); ``sensors`` places the receivers; ``importer`` ties them
together. See ``docs/recordings.md``, "Importing motion capture".
"""

from __future__ import annotations

from streamprim.mocap.clip import MocapClip, MocapError
from streamprim.mocap.importer import (
    ImportedClip,
    ImportOptions,
    import_clip,
    import_files,
    load_clips,
)
from streamprim.mocap.truth import Truth, compare_to_truth, read_truth

__all__ = [
    "ImportOptions",
    "ImportedClip",
    "MocapClip",
    "MocapError",
    "Truth",
    "compare_to_truth",
    "import_clip",
    "import_files",
    "load_clips",
    "read_truth",
]
