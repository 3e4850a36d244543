"""One exception tree for streamprim.

Every error a user can cause derives from :class:`StreamprimError`; foreign errors are
converted at the boundary with ``raise ... from``. Messages name what was expected and
what arrived, and where (file, line, field, value).
"""

from __future__ import annotations

from pathlib import Path


class StreamprimError(Exception):
    """Base of every error streamprim raises on purpose."""


class ConfigError(StreamprimError):
    """A configuration value (flag, environment variable, config file key) is invalid."""


class RecordingError(StreamprimError):
    """A recording (CSV or raw capture) is malformed.

    ``path``, ``line`` (1-based) and ``field`` locate the problem when known.
    """

    def __init__(
        self,
        message: str,
        *,
        path: str | Path | None = None,
        line: int | None = None,
        field: str | None = None,
    ) -> None:
        self.path = None if path is None else str(path)
        self.line = line
        self.field = field
        where = []
        if self.path is not None:
            where.append(self.path)
        if line is not None:
            where.append(f"line {line}")
        if field is not None:
            where.append(f"field {field!r}")
        self.reason = message
        super().__init__(
            f"{': '.join([', '.join(where)] if where else [])}{': ' if where else ''}{message}"
        )


class KinematicsError(StreamprimError):
    """Kinematics cannot be computed (bad calibration, degenerate sensor geometry)."""


class ModelError(StreamprimError):
    """A primitive model file is invalid, or a model is used before it is fitted."""


class NotFittedError(ModelError):
    """An estimator was used before ``fit``."""


class SegmentationError(StreamprimError):
    """Segmentation parameters or input are invalid."""


class DeviceError(StreamprimError):
    """The tracker (serial port, emulator) failed or cannot be reached."""


class BrokerError(StreamprimError):
    """The MQTT broker cannot be reached or refused us."""


class MessageError(StreamprimError):
    """A message received on a topic is malformed or violates the schema."""


class SimulationError(StreamprimError):
    """The MuJoCo simulation or rendering failed."""
