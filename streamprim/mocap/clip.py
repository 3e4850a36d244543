"""A parsed motion-capture clip: one skeleton and its per-frame channel values.

Both readers (:mod:`streamprim.mocap.bvh`, :mod:`streamprim.mocap.asf`) produce a
:class:`MocapClip`; everything after parsing (:mod:`streamprim.mocap.skeleton`) works on
it alone. A joint ``j`` has a parent (``-1`` for the root), a constant offset from its
parent's origin in the parent's frame (cm), a constant pre-rotation ``pre[j]`` (the identity
for BVH; the ASF's change of bone axes) and channels: per frame, its local rotation is
``pre[j] · R(a_1) · R(a_2) ...`` (elementary rotations about the joint's local axes, in
the order of ``rot_axes[j]``, left to right) and its local translation is its offset with
the components that have position channels replaced by them. The joint's frame in its
parent's frame is then ``(local rotation, local translation)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from streamprim.errors import RecordingError

FloatArray = NDArray[np.float64]

MAX_FILE_BYTES = 128 * 1024 * 1024
"""Largest motion-capture file read (bytes)."""

MAX_JOINTS = 1024
"""Most joints (BVH JOINT/ROOT entries, ASF bones) a skeleton may have."""

MAX_DEPTH = 128
"""Deepest joint nesting accepted."""

MAX_FRAMES = 2_000_000
"""Most frames a clip may have (over 4.5 h at 120 Hz)."""

MAX_VALUES = 50_000_000
"""Most channel values (frames x channels) a clip may hold in memory (400 MB)."""

MAX_ABS_VALUE = 1.0e7
"""Largest magnitude of any number in a file (offsets, lengths, channel values)."""


class MocapError(RecordingError):
    """A motion-capture file is malformed or cannot be used (names the file and line)."""


def read_text(path: str, what: str) -> str:
    """The text of a motion-capture file, refusing what is too big or not text."""
    import os

    try:
        size = os.stat(path).st_size
        if size > MAX_FILE_BYTES:
            raise MocapError(
                f"{what} file is {size} bytes; the limit is {MAX_FILE_BYTES}", path=path
            )
        with open(path, "rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise MocapError(f"cannot read: {exc.strerror or exc}", path=path) from exc
    if len(raw) > MAX_FILE_BYTES:
        raise MocapError(f"{what} file is over {MAX_FILE_BYTES} bytes", path=path)
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise MocapError(
            f"not a text file (byte {raw[exc.start]:#04x} at offset {exc.start})",
            path=path,
            line=line,
        ) from exc


@dataclass(frozen=True, eq=False)
class MocapClip:
    """One clip: the skeleton (``names``, ``parents``, ``offsets`` ``(J, 3)`` cm, ``pre``
    ``(J, 3, 3)``), its channels (``rot_axes[j]``/``rot_cols[j]``: elementary rotation axes
    0/1/2 in multiplication order and the ``motion`` column of each; ``pos_axes[j]``/
    ``pos_cols[j]`` likewise for translations), ``motion`` ``(frames, channels)`` (angles
    in the file's unit, positions in the file's unit), ``angle_scale`` (radians per angle
    unit), ``length_scale`` (cm per length unit), ``frame_time`` (s), and ``source`` (the
    file, for messages)."""

    source: str
    fmt: str
    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: FloatArray
    pre: FloatArray
    rot_axes: tuple[tuple[int, ...], ...]
    rot_cols: tuple[tuple[int, ...], ...]
    pos_axes: tuple[tuple[int, ...], ...]
    pos_cols: tuple[tuple[int, ...], ...]
    motion: FloatArray
    angle_scale: float
    length_scale: float
    frame_time: float

    @property
    def frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.frame_time

    @property
    def duration_s(self) -> float:
        return (self.frames - 1) * self.frame_time

    def index(self, name: str) -> int:
        """The joint called ``name`` (exact); ``KeyError`` if there is none."""
        return self.names.index(name)

    def children(self, j: int) -> list[int]:
        return [k for k, p in enumerate(self.parents) if p == j]

    def local_rotation(self, j: int) -> FloatArray:
        """``(frames, 3, 3)``: joint ``j``'s rotation in its parent's frame, every frame."""
        n = self.frames
        out = np.broadcast_to(self.pre[j], (n, 3, 3)).copy()
        for axis, col in zip(self.rot_axes[j], self.rot_cols[j], strict=True):
            out = out @ elementary(axis, self.motion[:, col] * self.angle_scale)
        return out

    def local_translation(self, j: int) -> FloatArray:
        """``(frames, 3)`` cm: joint ``j``'s origin in its parent's frame, every frame."""
        out = np.broadcast_to(self.offsets[j], (self.frames, 3)).copy()
        for axis, col in zip(self.pos_axes[j], self.pos_cols[j], strict=True):
            out[:, axis] = self.motion[:, col] * self.length_scale
        return out


def elementary(axis: int, angle_rad: FloatArray) -> FloatArray:
    """``(n, 3, 3)`` right-handed rotations about body axis ``axis`` (0 x, 1 y, 2 z)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    out = np.zeros((angle_rad.shape[0], 3, 3))
    i, k = [(1, 2), (2, 0), (0, 1)][axis]
    out[:, axis, axis] = 1.0
    out[:, i, i] = c
    out[:, k, k] = c
    out[:, i, k] = -s
    out[:, k, i] = s
    return out


__all__ = [
    "MAX_ABS_VALUE",
    "MAX_DEPTH",
    "MAX_FILE_BYTES",
    "MAX_FRAMES",
    "MAX_JOINTS",
    "MAX_VALUES",
    "MocapClip",
    "MocapError",
    "elementary",
    "read_text",
]
