"""The segment message: one classified segment, the unit every consumer receives.

The same object is printed by ``streamprim classify --json``, published on
``streamprim/<tracker>/segment`` and rebuilt by ``streamprim mirror``. Its JSON Schema is
``docs/schema/segment.schema.json`` (also shipped as ``streamprim/schema/``).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from streamprim.errors import MessageError

SCHEMA = "streamprim.segment/1"
_TRACKER_RE = re.compile(r"^[^/+#]+$")


def validate_tracker_id(tracker: str) -> str:
    """Return ``tracker`` if it is a valid id (non-empty, no ``/``, ``+`` or ``#``)."""
    if not isinstance(tracker, str) or not tracker or not _TRACKER_RE.match(tracker):
        raise MessageError(
            f"invalid tracker id {tracker!r}: expected a non-empty string without '/', '+' or '#'"
        )
    return tracker


def _req(v: float | None) -> float:
    if v is None:  # unreachable: required fields raise before returning None
        raise MessageError("missing required number")
    return v


@dataclass(frozen=True)
class SegmentMessage:
    """One classified segment. Times in seconds, angles in degrees."""

    tracker: str
    seq: int
    t_start: float
    t_end: float
    cluster: int
    distance: float
    known: bool
    coefficients: tuple[float, ...]
    reconstruction_rms_deg: float
    model: str
    segmenter: str
    published_at: float | None = None
    n_samples: int | None = None
    fs_hz: float | None = None
    start_angles: tuple[float, ...] | None = None
    end_angles: tuple[float, ...] | None = None
    source: str | None = None
    detected_at: float | None = None
    schema: str = field(default=SCHEMA)

    @property
    def duration_s(self) -> float:
        return self.t_end - self.t_start

    def to_dict(self) -> dict[str, Any]:
        """The JSON object: ``schema`` first, then the fields in their order (those that
        are None left out, except ``published_at``), the vectors as lists of floats, and
        ``duration_s`` last.

        Field by field rather than :func:`dataclasses.asdict`, whose recursive deep copy
        cost as much as classifying the segment (~0.1 ms a message, on the publisher's
        path of every segment)."""
        out: dict[str, Any] = {"schema": self.schema}
        for name in _FIELDS:
            v = getattr(self, name)
            if v is None:
                if name == "published_at":
                    out[name] = None
                continue
            out[name] = [float(x) for x in v] if name in _VECTORS else v
        out["duration_s"] = self.duration_s
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), separators=(",", ":"), allow_nan=False)

    def with_publication(
        self, *, seq: int | None = None, published_at: float | None = None
    ) -> SegmentMessage:
        from dataclasses import replace

        return replace(
            self,
            seq=self.seq if seq is None else seq,
            published_at=self.published_at if published_at is None else published_at,
        )

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SegmentMessage:
        """Validate and build from a decoded JSON object; raises :class:`MessageError`."""
        if not isinstance(d, Mapping):
            raise MessageError(f"segment message must be a JSON object, got {type(d).__name__}")
        if d.get("schema") != SCHEMA:
            raise MessageError(f"field 'schema': expected {SCHEMA!r}, got {d.get('schema')!r}")

        def num(key: str, *, optional: bool = False) -> float | None:
            v = d.get(key)
            if v is None and optional:
                return None
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise MessageError(f"field {key!r}: expected a finite number, got {v!r}")
            return float(v)

        def integer(key: str, *, optional: bool = False) -> int | None:
            v = d.get(key)
            if v is None and optional:
                return None
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise MessageError(f"field {key!r}: expected a non-negative integer, got {v!r}")
            return v

        def vec(
            key: str, *, optional: bool = False, length: int | None = None
        ) -> tuple[float, ...] | None:
            v = d.get(key)
            if v is None and optional:
                return None
            if not isinstance(v, list) or not v or (length is not None and len(v) != length):
                want = f"a list of {length} numbers" if length else "a non-empty list of numbers"
                raise MessageError(f"field {key!r}: expected {want}, got {v!r:.80}")
            out = []
            for i, x in enumerate(v):
                if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
                    raise MessageError(f"field {key!r}[{i}]: expected a finite number, got {x!r}")
                out.append(float(x))
            return tuple(out)

        def string(key: str, *, optional: bool = False) -> str | None:
            v = d.get(key)
            if v is None and optional:
                return None
            if not isinstance(v, str) or not v:
                raise MessageError(f"field {key!r}: expected a non-empty string, got {v!r}")
            return v

        known = d.get("known")
        if not isinstance(known, bool):
            raise MessageError(f"field 'known': expected true or false, got {known!r}")
        tracker = validate_tracker_id(string("tracker"))  # type: ignore[arg-type]
        segmenter = string("segmenter")
        if segmenter not in ("seg1", "seg2"):
            raise MessageError(f"field 'segmenter': expected 'seg1' or 'seg2', got {segmenter!r}")
        t_start, t_end = _req(num("t_start")), _req(num("t_end"))
        if not t_end > t_start:
            raise MessageError(
                f"fields 't_start'/'t_end': t_end ({t_end}) must exceed t_start ({t_start})"
            )
        distance = _req(num("distance"))
        rms = _req(num("reconstruction_rms_deg"))
        if distance < 0 or rms < 0:
            raise MessageError("fields 'distance' and 'reconstruction_rms_deg' must be >= 0")
        return cls(
            tracker=tracker,
            seq=integer("seq"),  # type: ignore[arg-type]
            t_start=t_start,
            t_end=t_end,
            cluster=integer("cluster"),  # type: ignore[arg-type]
            distance=distance,
            known=known,
            coefficients=vec("coefficients"),  # type: ignore[arg-type]
            reconstruction_rms_deg=rms,
            model=string("model"),  # type: ignore[arg-type]
            segmenter=segmenter,
            published_at=num("published_at", optional=True),
            n_samples=integer("n_samples", optional=True),
            fs_hz=num("fs_hz", optional=True),
            start_angles=vec("start_angles", optional=True, length=4),
            end_angles=vec("end_angles", optional=True, length=4),
            source=string("source", optional=True),
            detected_at=num("detected_at", optional=True),
        )

    @classmethod
    def from_json(cls, payload: str | bytes) -> SegmentMessage:
        try:
            d = json.loads(payload)
        except (ValueError, UnicodeDecodeError) as exc:
            raise MessageError(f"segment message is not valid JSON: {exc}") from exc
        return cls.from_dict(d)


_FIELDS = tuple(f.name for f in fields(SegmentMessage) if f.name != "schema")
_VECTORS = frozenset({"coefficients", "start_angles", "end_angles"})
