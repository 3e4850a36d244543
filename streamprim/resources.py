"""Where the shipped resources are, after an editable or a non-editable install."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from streamprim.errors import StreamprimError

DEFAULT_MODEL = "default.npz"
HUMANOID_MJCF = "humanoid.xml"


def model_path(name: str = DEFAULT_MODEL) -> Path:
    """Path of a file shipped in ``models/`` (installed as the ``streamprim.models`` package)."""
    ref = resources.files("streamprim.models").joinpath(name)
    path = Path(str(ref))
    if not path.is_file():
        raise StreamprimError(
            f"packaged resource {name!r} not found at {path}; reinstall streamprim"
        )
    return path
