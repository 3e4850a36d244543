"""Checks at the command line's edge, on what a user hands a subcommand.

The library below assumes what these establish (a recording with frames, a model whose
numbers are sane, arithmetic that converges); a user's file need not satisfy any of it, so
each command checks here and says what is wrong, naming the file, instead of letting an
assertion or a numerical library's exception through.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from streamprim.errors import KinematicsError, ModelError, RecordingError, SimulationError

if TYPE_CHECKING:
    from streamprim.primitives.model import PrimitiveModel
    from streamprim.recordings import Recording

MAX_MODEL_VALUE = 1e6
"""Largest magnitude of a model's mean or centroid (degrees; real ones are hundreds)."""


def require_frames(rec: Recording, path: str | Path) -> Recording:
    """``rec`` if it holds at least one complete frame, else a :class:`RecordingError`."""
    if len(rec.t) == 0:
        why = (
            f"no data lines left: every one of its {rec.skipped} data lines was malformed "
            "and skipped (--skip-bad)"
            if rec.skipped
            else "no data lines (a header only)"
        )
        raise RecordingError(why, path=path)
    if len(rec.frames()) == 0:
        raise RecordingError(
            f"{len(rec.t)} station samples but no complete frame (one sample of each "
            "station in order)",
            path=path,
        )
    return rec


def require_inputs_frames(inputs: Any) -> None:
    """:func:`require_frames` for each of :func:`~streamprim.primitives.training.load_inputs`."""
    for item in inputs:
        require_frames(item.recording, item.name)


def check_model_numbers(model: PrimitiveModel, path: str | Path) -> PrimitiveModel:
    """Refuse a model whose numbers make every result overflow or mean nothing.

    The eigenmovements (``components``) are orthonormal by construction; the mean and the
    centroids are angles and projections in degrees. A file that passed its checksum but
    holds other numbers (edited and re-saved, or written by other code) is a
    :class:`ModelError` naming the field.
    """
    import numpy as np

    def bad(field: str, why: str) -> ModelError:
        return ModelError(f"{path}: model field {field!r}: {why}")

    for field in ("mean_", "components_", "centroids_", "eigenvalues_"):
        a = np.asarray(getattr(model, field, np.zeros(0)), dtype=np.float64)
        if not np.isfinite(a).all():
            raise bad(field.rstrip("_"), "holds values that are not finite numbers")
    comp = np.asarray(model.components_, dtype=np.float64)
    if comp.ndim == 2 and comp.size:
        top = float(np.abs(comp).max())
        if top > 1.0 + 1e-6:
            raise bad(
                "components",
                f"an entry of magnitude {top:.3g}: the eigenmovements are unit vectors; the "
                "file was not written by `streamprim train`, or was altered",
            )
        gram = comp @ comp.T
        dev = float(np.abs(gram - np.eye(comp.shape[0])).max())
        if not dev < 1e-6:
            raise bad(
                "components",
                f"the eigenmovements are not orthonormal (deviation {dev:.3g}); the file was "
                "not written by `streamprim train`, or was altered",
            )
    for field in ("mean_", "centroids_"):
        a = np.asarray(getattr(model, field), dtype=np.float64)
        top = float(np.abs(a).max()) if a.size else 0.0
        if top > MAX_MODEL_VALUE:
            raise bad(field.rstrip("_"), f"magnitude {top:.3g} exceeds {MAX_MODEL_VALUE:g}")
    return model


def load_checked_model(path: str | Path) -> PrimitiveModel:
    """Load a model file and :func:`check_model_numbers` it."""
    from streamprim.primitives.model import PrimitiveModel

    return check_model_numbers(PrimitiveModel.load(path), path)


@contextlib.contextmanager
def numeric_guard(what: str) -> Iterator[None]:
    """Turn a numerical failure on a user's data into a :class:`KinematicsError`.

    Linear algebra that does not converge, or arithmetic that overflows, on a recording's
    numbers says the numbers are wrong (positions far outside the tracker's range, a
    degenerate arm), not that the program is.
    """
    import numpy as np

    try:
        yield
    except (np.linalg.LinAlgError, FloatingPointError, OverflowError) as exc:
        raise KinematicsError(
            f"{what}: the computation failed on these numbers ({type(exc).__name__}: {exc}); "
            "check the recording's units and ranges (positions in cm, within the tracker's "
            "range)"
        ) from exc


RENDER_EXTRA = "plot"


def require_render_modules(path: str | Path) -> None:
    """Fail before any work when the modules that write ``path`` are not installed.

    MP4 needs imageio and imageio-ffmpeg; GIF and PNG frames need Pillow: all in the
    ``plot`` extra.
    """
    from streamprim.sim.render import output_kind

    kind = output_kind(path)
    modules = ("imageio", "imageio_ffmpeg") if kind == "mp4" else ("PIL",)
    for name in modules:
        try:
            __import__(name)
        except ImportError as exc:
            raise SimulationError(
                f"--render {str(path)!r}: writing {kind.upper()} needs the Python module "
                f"{name!r}, which is not installed: pip install 'streamprim[{RENDER_EXTRA}]'"
            ) from exc
