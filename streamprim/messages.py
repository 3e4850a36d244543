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

# ------------------------------------------------------------------------- tracker ids
TRACKER_ID_MAX = 64
"""Longest tracker id, in characters (an MQTT topic level, a file name, a log field)."""

_TRACKER_BAD = re.compile(r"[/+#\x00-\x1f\x7f-\x9f\u2028\u2029]")


def validate_tracker_id(tracker: str) -> str:
    """Return ``tracker`` if it is a valid id, else raise :class:`MessageError`.

    The one rule for every place a tracker id enters (config, flags, topics, messages,
    spool files): 1 to :data:`TRACKER_ID_MAX` characters, none of ``/``, ``+`` or ``#``
    (MQTT topic syntax), no control character or line break, encodable as UTF-8.
    """
    if not isinstance(tracker, str) or not tracker:
        raise MessageError(f"invalid tracker id {_short(tracker)}: expected a non-empty string")
    if len(tracker) > TRACKER_ID_MAX:
        raise MessageError(
            f"invalid tracker id {_short(tracker)}: {len(tracker)} characters, "
            f"at most {TRACKER_ID_MAX}"
        )
    bad = _TRACKER_BAD.search(tracker)
    if bad is not None:
        raise MessageError(
            f"invalid tracker id {_short(tracker)}: character {bad.group()!r} at {bad.start()}; "
            "expected no '/', '+', '#', control characters or line breaks"
        )
    try:
        tracker.encode("utf-8")
    except UnicodeEncodeError as exc:
        raise MessageError(
            f"invalid tracker id {_short(tracker)}: not encodable as UTF-8 ({exc.reason})"
        ) from None
    return tracker


def _short(value: object, limit: int = 40) -> str:
    """``repr`` of a value, cut to ``limit`` characters (never echo a huge hostile value)."""
    r = repr(value)
    return r if len(r) <= limit else f"{r[:limit]}... ({len(r)} characters)"


# --------------------------------------------------------------------- bounded parsing
MAX_PAYLOAD_BYTES = 256 * 1024
"""Largest MQTT payload parsed (a segment is ~1 kB; a batch of angles at most ~60 kB)."""
MAX_DEPTH = 16
"""Deepest nesting of arrays and objects parsed (streamprim's own messages use 3)."""

_STRINGS = re.compile(rb'"[^"]*"')
_NOT_BRACKETS = re.compile(rb"[^\[\]{}]+")


def _depth_exceeds(raw: bytes, max_depth: int) -> bool:
    """Whether the JSON text nests arrays/objects deeper than ``max_depth``.

    Brackets inside strings do not count. Linear in the text (escapes, then strings, then
    everything but brackets removed by single passes; the depth is the running sum of the
    brackets left); a text with no more brackets than ``max_depth`` is not scanned at all.
    For a text that is not JSON the answer is an upper bound of how deep a parser could
    get into it before it finds the error.
    """
    if raw.count(b"[") + raw.count(b"{") <= max_depth:
        return False
    # inside a string, JSON reads escapes left to right: "\\" first, then '\"'
    s = raw.replace(b"\\\\", b"").replace(b'\\"', b"")
    s = _NOT_BRACKETS.sub(b"", _STRINGS.sub(b"", s))
    if s.count(b"[") + s.count(b"{") <= max_depth:
        return False
    import numpy as np

    a = np.frombuffer(s, dtype=np.uint8)
    step = np.where((a == 0x5B) | (a == 0x7B), 1, -1)
    return int(np.cumsum(step).max()) > max_depth


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")


# one decoder for every call: json.loads with any option builds a new one each time
_DECODER = json.JSONDecoder(parse_constant=_refuse_constant)


def parse_json(
    payload: str | bytes | bytearray | memoryview,
    *,
    what: str = "payload",
    max_bytes: int = MAX_PAYLOAD_BYTES,
    max_depth: int = MAX_DEPTH,
) -> Any:
    """Decode JSON received from outside, bounded: at most ``max_bytes`` bytes and
    ``max_depth`` levels of nesting, both checked before decoding; no ``NaN`` or
    ``Infinity``. Raises :class:`MessageError` (naming ``what``) for anything else.
    """
    raw = payload.encode("utf-8", "surrogatepass") if isinstance(payload, str) else bytes(payload)
    if len(raw) > max_bytes:
        raise MessageError(f"{what} is {len(raw)} bytes, more than {max_bytes}: not parsed")
    if _depth_exceeds(raw, max_depth):
        raise MessageError(f"{what} is nested deeper than {max_depth} levels: not parsed")
    try:
        return _DECODER.decode(raw.decode(json.detect_encoding(raw), "surrogatepass"))
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise MessageError(f"{what} is not valid JSON: {_short(str(exc), 120)}") from None


def parse_payload(
    payload: str | bytes | bytearray | memoryview,
    *,
    what: str = "payload",
    max_bytes: int = MAX_PAYLOAD_BYTES,
    max_depth: int = MAX_DEPTH,
) -> dict[str, Any]:
    """:func:`parse_json` of a message that must be a JSON object (every streamprim topic)."""
    obj = parse_json(payload, what=what, max_bytes=max_bytes, max_depth=max_depth)
    if not isinstance(obj, dict):
        raise MessageError(f"{what} must be a JSON object, got {type(obj).__name__}")
    return obj


# --------------------------------------------------------------- the segment's bounds
# The same bounds as docs/schema/segment.schema.json (a test keeps the two in step): what
# a real stream can produce, with a wide margin, and nothing that makes a consumer
# allocate, wait or overflow without limit.
MAX_SEQ = 2**53 - 1  # exact in every JSON implementation
MAX_CLUSTER = 1_000_000
MAX_TIME_S = 1e10  # device clock and Unix times (year 2286)
MAX_DURATION_S = 3600.0
MAX_N_SAMPLES = 1_000_000
MAX_FS_HZ = 10_000.0
MAX_COEFFICIENTS = 4096
MAX_COEFFICIENT = 1e6
MAX_DISTANCE = 1e6
MAX_ANGLE_DEG = 1e5
MAX_MODEL_ID = 128
MAX_SOURCE = 1024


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
        """Validate and build from a decoded JSON object; raises :class:`MessageError`.

        Enforces the schema (``docs/schema/segment.schema.json``) with its bounds: every
        number finite and within its range, vectors and strings of bounded length,
        ``duration_s`` (when present) equal to ``t_end - t_start``, and ``n_samples`` no
        more than the duration at ``fs_hz`` can hold.
        """
        if not isinstance(d, Mapping):
            raise MessageError(f"segment message must be a JSON object, got {type(d).__name__}")
        if d.get("schema") != SCHEMA:
            raise MessageError(
                f"field 'schema': expected {SCHEMA!r}, got {_short(d.get('schema'))}"
            )

        def num(
            key: str,
            *,
            optional: bool = False,
            lo: float = -MAX_TIME_S,
            hi: float = MAX_TIME_S,
            lo_open: bool = False,
        ) -> float | None:
            v = d.get(key)
            if v is None and optional:
                return None
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise MessageError(f"field {key!r}: expected a finite number, got {_short(v)}")
            try:
                f = float(v)
            except OverflowError:
                f = math.inf
            if not math.isfinite(f):
                raise MessageError(f"field {key!r}: expected a finite number, got {_short(v)}")
            if f > hi or f < lo or (lo_open and f == lo):
                rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
                raise MessageError(f"field {key!r}: {_short(v)} is out of range {rng}")
            return f

        def integer(key: str, *, optional: bool = False, lo: int = 0, hi: int) -> int | None:
            v = d.get(key)
            if v is None and optional:
                return None
            if isinstance(v, bool) or not isinstance(v, int):
                raise MessageError(f"field {key!r}: expected an integer, got {_short(v)}")
            if not lo <= v <= hi:
                raise MessageError(f"field {key!r}: {_short(v)} is out of range [{lo}, {hi}]")
            return v

        def vec(
            key: str,
            *,
            optional: bool = False,
            length: int | None = None,
            bound: float,
        ) -> tuple[float, ...] | None:
            v = d.get(key)
            if v is None and optional:
                return None
            if (
                not isinstance(v, list)
                or not v
                or (length is not None and len(v) != length)
                or len(v) > MAX_COEFFICIENTS
            ):
                want = (
                    f"a list of {length} numbers"
                    if length
                    else f"a list of 1 to {MAX_COEFFICIENTS} numbers"
                )
                got = f"a list of {len(v)}" if isinstance(v, list) else _short(v)
                raise MessageError(f"field {key!r}: expected {want}, got {got}")
            out = []
            for i, x in enumerate(v):
                if isinstance(x, bool) or not isinstance(x, int | float):
                    raise MessageError(f"field {key!r}[{i}]: expected a number, got {_short(x)}")
                try:
                    fx = float(x)
                except OverflowError:
                    fx = math.inf
                if not (math.isfinite(fx) and -bound <= fx <= bound):
                    raise MessageError(
                        f"field {key!r}[{i}]: {_short(x)} is not a finite number in "
                        f"[{-bound:g}, {bound:g}]"
                    )
                out.append(fx)
            return tuple(out)

        def string(key: str, *, optional: bool = False, max_len: int) -> str | None:
            v = d.get(key)
            if v is None and optional:
                return None
            if not isinstance(v, str) or not v:
                raise MessageError(f"field {key!r}: expected a non-empty string, got {_short(v)}")
            if len(v) > max_len:
                raise MessageError(
                    f"field {key!r}: {len(v)} characters, at most {max_len} ({_short(v)})"
                )
            return v

        known = d.get("known")
        if not isinstance(known, bool):
            raise MessageError(f"field 'known': expected true or false, got {_short(known)}")
        raw_tracker = d.get("tracker")
        try:
            tracker = validate_tracker_id(raw_tracker)  # type: ignore[arg-type]
        except MessageError as exc:
            raise MessageError(f"field 'tracker': {exc}") from None
        segmenter = string("segmenter", max_len=16)
        if segmenter not in ("seg1", "seg2"):
            raise MessageError(
                f"field 'segmenter': expected 'seg1' or 'seg2', got {_short(segmenter)}"
            )
        t_start, t_end = _req(num("t_start")), _req(num("t_end"))
        if not t_end > t_start:
            raise MessageError(
                f"fields 't_start'/'t_end': t_end ({t_end}) must exceed t_start ({t_start})"
            )
        duration = t_end - t_start
        if duration > MAX_DURATION_S:
            raise MessageError(
                f"fields 't_start'/'t_end': duration {duration:g} s exceeds {MAX_DURATION_S:g} s"
            )
        if d.get("duration_s") is not None:
            stated = _req(num("duration_s", lo=0.0, hi=MAX_DURATION_S, lo_open=True))
            if abs(stated - duration) > 1e-6 * max(1.0, duration):
                raise MessageError(
                    f"field 'duration_s': {stated:g} s, but t_end - t_start is {duration:g} s"
                )
        distance = _req(num("distance", lo=0.0, hi=MAX_DISTANCE))
        rms = _req(num("reconstruction_rms_deg", lo=0.0, hi=MAX_DISTANCE))
        fs_hz = num("fs_hz", optional=True, lo=0.0, hi=MAX_FS_HZ, lo_open=True)
        n_samples = integer("n_samples", optional=True, lo=2, hi=MAX_N_SAMPLES)
        if n_samples is not None and fs_hz is not None:
            most = int(2 * duration * fs_hz) + 16
            if n_samples > most:
                raise MessageError(
                    f"field 'n_samples': {n_samples} samples cannot fit {duration:g} s at "
                    f"{fs_hz:g} Hz (at most {most})"
                )
        return cls(
            tracker=tracker,
            seq=integer("seq", hi=MAX_SEQ),  # type: ignore[arg-type]
            t_start=t_start,
            t_end=t_end,
            cluster=integer("cluster", hi=MAX_CLUSTER),  # type: ignore[arg-type]
            distance=distance,
            known=known,
            coefficients=vec("coefficients", bound=MAX_COEFFICIENT),  # type: ignore[arg-type]
            reconstruction_rms_deg=rms,
            model=string("model", max_len=MAX_MODEL_ID),  # type: ignore[arg-type]
            segmenter=segmenter,
            published_at=num("published_at", optional=True),
            n_samples=n_samples,
            fs_hz=fs_hz,
            start_angles=vec("start_angles", optional=True, length=4, bound=MAX_ANGLE_DEG),
            end_angles=vec("end_angles", optional=True, length=4, bound=MAX_ANGLE_DEG),
            source=string("source", optional=True, max_len=MAX_SOURCE),
            detected_at=num("detected_at", optional=True),
        )

    @classmethod
    def from_json(cls, payload: str | bytes) -> SegmentMessage:
        """Parse (bounded: :func:`parse_payload`) and validate one segment message."""
        return cls.from_dict(parse_payload(payload, what="segment message"))


_FIELDS = tuple(f.name for f in fields(SegmentMessage) if f.name != "schema")
_VECTORS = frozenset({"coefficients", "start_angles", "end_angles"})
