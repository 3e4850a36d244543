"""The exception tree of the ``fastrak`` driver, rooted at :class:`FastrakError`.

The driver is importable on its own, so it does not derive from streamprim's tree;
streamprim converts these at its boundary. Every message names what was expected and what
arrived (and where: station, step, file offset).
"""

from __future__ import annotations


class FastrakError(Exception):
    """Base of every error the ``fastrak`` package raises on purpose."""


class OutputListError(FastrakError, ValueError):
    """An output list (or its combination with a data format) is not one the device accepts."""


class EncodeError(FastrakError, ValueError):
    """Values cannot be encoded in a record (out of the field width, not finite, wrong count)."""


class ReplyError(FastrakError):
    """A reply record (``2``-record) is malformed, or the device answered with an error."""


class PortError(FastrakError):
    """The serial port (device path or URL) cannot be opened, or it vanished."""


class InitError(FastrakError):
    """A step of the initialisation sequence failed.

    ``step`` names the step, ``sent`` the bytes sent, ``received`` what came back (None when
    nothing did).
    """

    def __init__(
        self, message: str, *, step: str, sent: bytes = b"", received: bytes | None = None
    ) -> None:
        self.step = step
        self.sent = sent
        self.received = received
        self.reason = message
        got = "nothing" if received is None else repr(received[:80])
        super().__init__(f"init step {step!r}: {message} (sent {sent!r}, received {got})")


class TrackerClosedError(FastrakError):
    """The tracker connection was closed (by :meth:`close`) while it was being used."""


class CaptureError(FastrakError):
    """A raw capture file is malformed; ``path`` and ``offset`` locate the problem."""

    def __init__(self, message: str, *, path: str | None = None, offset: int | None = None):
        self.path = path
        self.offset = offset
        self.reason = message
        where = ", ".join(
            p for p in (path, None if offset is None else f"byte {offset}") if p is not None
        )
        super().__init__(f"{where}: {message}" if where else message)


class FaultSpecError(FastrakError, ValueError):
    """A fault specification for the emulator cannot be parsed."""


class MotionError(FastrakError, ValueError):
    """Motion arrays given to the emulator have the wrong shape or values."""


__all__ = [
    "CaptureError",
    "EncodeError",
    "FastrakError",
    "FaultSpecError",
    "InitError",
    "MotionError",
    "OutputListError",
    "PortError",
    "ReplyError",
    "TrackerClosedError",
]
