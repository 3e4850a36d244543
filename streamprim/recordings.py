"""Sensor recordings: the CSV contract (read, validate, write) and frame grouping.

A recording is what a FASTRAK (or a user's own tracker) reported: one row per station
sample. The format is a contract, documented in ``docs/recordings.md``::

    # units=cm
    # subject=s01
    t,station,x,y,z
    0.0,1,10.5,4.5,15.0
    0.008333333333333333,2,20.1,3.5,43.0
    ...

* The header is ``t,station,x,y,z``, optionally followed by ``azimuth,elevation,roll``
  (degrees) or ``q0,q1,q2,q3`` (unit quaternion, scalar first).
* ``t`` in seconds, non-decreasing; ``station`` an integer 1..4; positions in the
  transmitter frame, in cm unless a ``# units=in`` (or ``mm``, ``m``) line says otherwise;
  positions are converted to cm on reading.
* Lines starting with ``#`` are comments; ``# key=value`` comments are metadata.
  Blank lines are ignored.
* Rows come in frames: stations 1..s in order, one sample each (s is the ``# stations=N``
  metadata, else the highest station in the file that is not a phantom: a station with
  too few rows to be real is a damaged station number, its rows bad lines). A frame with a
  station missing is an error like any other bad line.
* Each position coordinate lies within ``position_limit_cm`` (default ±1000 cm); ``units``
  and ``stations`` metadata come before the first data line.

By default the first bad line fails the read with a :class:`RecordingError` naming the file,
line, field and value. With ``skip_bad=True`` bad lines (and the rows of incomplete frames)
are dropped and counted in :attr:`Recording.skipped`; nothing is dropped silently.

Reading takes one of three paths, each giving the same values (the correctly rounded double
of each number's text). A file whose data lines are all plain numbers (no blank lines or
comments among them) is parsed in one compiled pass (:mod:`streamprim.csvscan`: 72,000 rows
in about 15 ms here); otherwise ``np.loadtxt``'s C parser reads the data lines; only when
that fails does a line-by-line pass run, to locate the error or, with ``skip_bad``, to keep
the good lines.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from streamprim.csvscan import scan_rows
from streamprim.errors import RecordingError

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
OrientationKind = Literal["euler", "quaternion"]

MAX_STATIONS = 4
"""A FASTRAK has at most four receivers."""

BASE_COLUMNS: tuple[str, ...] = ("t", "station", "x", "y", "z")
EULER_COLUMNS: tuple[str, ...] = ("azimuth", "elevation", "roll")
QUATERNION_COLUMNS: tuple[str, ...] = ("q0", "q1", "q2", "q3")

UNITS_TO_CM: dict[str, float] = {"cm": 1.0, "in": 2.54, "mm": 0.1, "m": 100.0}
"""Length units the ``# units=`` metadata may name, and their size in cm."""

POSITION_LIMIT_CM = 1000.0
"""Default bound on each position coordinate read from a recording (cm, either sign): a
FASTRAK measures to about 300 cm from its source (long-range sources a few metres more), a
motion-capture room is a few metres across; anything beyond 10 m is damage, not motion."""

DATA_METADATA = frozenset({"units", "stations"})
"""Metadata keys that change how data lines read: they must come before the first one."""


def columns_for(kind: OrientationKind | None) -> tuple[str, ...]:
    """The CSV columns of a recording with this orientation kind."""
    if kind is None:
        return BASE_COLUMNS
    return BASE_COLUMNS + (EULER_COLUMNS if kind == "euler" else QUATERNION_COLUMNS)


# --------------------------------------------------------------------------------------
# frame grouping (shared by Recording.frames, the reader and stages.frames.FrameAssembler)


@dataclass(frozen=True)
class FrameGroups:
    """Rows grouped into frame candidates.

    ``starts``/``ends``: ``(g,)`` row index of each group's first row and one past its last;
    ``complete``: ``(g,)`` whether the group holds exactly the stations 1..s in order.
    A new group begins where the station number does not increase, or after station s.
    """

    starts: NDArray[np.intp]
    ends: NDArray[np.intp]
    complete: NDArray[np.bool_]


def group_stations(station: ArrayLike, stations: int) -> FrameGroups:
    """Group a station sequence ``(m,)`` into frames of ``stations`` (s) receivers."""
    st = np.asarray(station, dtype=np.int64)
    m = st.shape[0]
    if m == 0:
        e = np.zeros(0, dtype=np.intp)
        return FrameGroups(e, e.copy(), np.zeros(0, dtype=bool))
    brk = np.zeros(m, dtype=bool)
    brk[0] = True
    brk[1:] = (st[1:] <= st[:-1]) | (st[:-1] == stations)
    starts = np.flatnonzero(brk).astype(np.intp)
    ends = np.append(starts[1:], m).astype(np.intp)
    # within a group stations strictly increase, so "s rows starting at 1" is exactly 1..s
    complete = ((ends - starts) == stations) & (st[starts] == 1) & (st[ends - 1] == stations)
    return FrameGroups(starts, ends, complete)


def describe_group(station: NDArray[np.int64], start: int, end: int, stations: int) -> str:
    """Human-readable account of what is wrong with one incomplete group."""
    have = [int(s) for s in station[start:end]]
    missing = [s for s in range(1, stations + 1) if s not in have]
    miss = ", ".join(str(s) for s in missing)
    if missing:
        return (
            f"frame has stations {have}, station{'s' if len(missing) > 1 else ''} {miss} "
            f"missing (expected 1..{stations} in order)"
        )
    return f"frame has stations {have} (expected 1..{stations} in order)"  # pragma: no cover


# --------------------------------------------------------------------------------------
# data classes


@dataclass(frozen=True, eq=False)
class Frames:
    """Complete frames: one sample of each station 1..s.

    ``t``: ``(n,)`` s, the time of each frame's first station's sample;
    ``positions``: ``(n, s, 3)`` cm, stations in order 1..s;
    ``station_t``: ``(n, s)`` s, each station's own sample time;
    ``orientation``: ``(n, s, 3)`` az/el/roll deg or ``(n, s, 4)`` quaternion, or None.
    """

    t: FloatArray
    positions: FloatArray
    station_t: FloatArray
    orientation: FloatArray | None = None
    orientation_kind: OrientationKind | None = None

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def stations(self) -> int:
        """Number of stations per frame (s)."""
        return int(self.positions.shape[1])

    @classmethod
    def empty(
        cls, stations: int = MAX_STATIONS, orientation_kind: OrientationKind | None = None
    ) -> Frames:
        """No frames, with the given shape."""
        k = 0 if orientation_kind is None else (3 if orientation_kind == "euler" else 4)
        return cls(
            t=np.zeros(0),
            positions=np.zeros((0, stations, 3)),
            station_t=np.zeros((0, stations)),
            orientation=None if orientation_kind is None else np.zeros((0, stations, k)),
            orientation_kind=orientation_kind,
        )

    @staticmethod
    def concatenate(parts: list[Frames]) -> Frames:
        """Join frame batches in time order (all with the same stations and orientation)."""
        if not parts:
            return Frames.empty()
        ori = None
        if parts[0].orientation is not None:
            ori = np.concatenate([p.orientation for p in parts if p.orientation is not None])
        return Frames(
            t=np.concatenate([p.t for p in parts]),
            positions=np.concatenate([p.positions for p in parts]),
            station_t=np.concatenate([p.station_t for p in parts]),
            orientation=ori,
            orientation_kind=parts[0].orientation_kind,
        )

    def to_recording(self, metadata: dict[str, str] | None = None) -> Recording:
        """The station samples of these frames as a recording (row order 1..s per frame)."""
        n, s = self.t.shape[0], self.stations
        ori = None
        if self.orientation is not None:
            ori = self.orientation.reshape(n * s, self.orientation.shape[2]).copy()
        return Recording(
            t=self.station_t.reshape(n * s).copy(),
            station=np.tile(np.arange(1, s + 1, dtype=np.int8), n),
            xyz=self.positions.reshape(n * s, 3).copy(),
            orientation=ori,
            orientation_kind=self.orientation_kind,
            metadata=dict(metadata or {}),
        )


@dataclass(frozen=True, eq=False)
class Recording:
    """A sensor recording: one row per station sample, in time order.

    ``t``: ``(m,)`` float64 s, non-decreasing; ``station``: ``(m,)`` int8 in 1..4;
    ``xyz``: ``(m, 3)`` float64 cm, transmitter frame; ``orientation``: ``(m, 3)`` az/el/roll
    deg, ``(m, 4)`` quaternion scalar-first, or None; ``metadata``: the ``# key=value``
    lines (``units`` is always ``cm`` in memory: the reader converts and notes
    ``converted_from``); ``skipped``: bad lines dropped by ``read_recording(skip_bad=True)``.
    """

    t: FloatArray
    station: NDArray[np.int8]
    xyz: FloatArray
    orientation: FloatArray | None = None
    orientation_kind: OrientationKind | None = None
    metadata: dict[str, str] = field(default_factory=dict)
    skipped: int = 0

    def __post_init__(self) -> None:
        m = np.shape(self.t)[0] if np.ndim(self.t) == 1 else -1
        if m < 0:
            raise RecordingError(f"Recording.t must have shape (m,); got {np.shape(self.t)}")
        if np.shape(self.station) != (m,):
            raise RecordingError(
                f"Recording.station must have shape ({m},); got {np.shape(self.station)}"
            )
        if np.shape(self.xyz) != (m, 3):
            raise RecordingError(
                f"Recording.xyz must have shape ({m}, 3); got {np.shape(self.xyz)}"
            )
        if (self.orientation is None) != (self.orientation_kind is None):
            raise RecordingError("Recording.orientation and orientation_kind go together")
        if self.orientation is not None:
            k = 3 if self.orientation_kind == "euler" else 4
            if self.orientation_kind not in ("euler", "quaternion"):
                raise RecordingError(
                    "orientation_kind must be 'euler' or 'quaternion'; "
                    f"got {self.orientation_kind!r}"
                )
            if np.shape(self.orientation) != (m, k):
                raise RecordingError(
                    f"Recording.orientation ({self.orientation_kind}) must have shape ({m}, {k}); "
                    f"got {np.shape(self.orientation)}"
                )
        # store canonical dtypes (no copy when they already are)
        object.__setattr__(self, "t", np.asarray(self.t, dtype=np.float64))
        object.__setattr__(self, "station", np.asarray(self.station, dtype=np.int8))
        object.__setattr__(self, "xyz", np.asarray(self.xyz, dtype=np.float64))
        if self.orientation is not None:
            object.__setattr__(self, "orientation", np.asarray(self.orientation, np.float64))

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def stations(self) -> int:
        """Stations per frame: the ``stations`` metadata, else the highest station present."""
        declared = self.metadata.get("stations")
        if declared is not None:
            return _declared_stations(declared, None)
        return int(self.station.max()) if len(self) else MAX_STATIONS

    @property
    def duration(self) -> float:
        """Time from the first to the last sample, s."""
        return float(self.t[-1] - self.t[0]) if len(self) else 0.0

    def validate(self) -> None:
        """Check the contract (finite values, stations 1..4, time non-decreasing, complete
        frames); raise :class:`RecordingError` naming the first bad row."""
        _check_rows(self, source="<recording>", lines=None)
        self.frames()

    def frames(self) -> Frames:
        """Group the rows into complete frames of stations 1..s.

        Raises :class:`RecordingError` (naming the row and time) if any frame has a station
        missing; ``read_recording`` guarantees complete frames.
        """
        s = self.stations
        groups = group_stations(self.station, s)
        bad = np.flatnonzero(~groups.complete)
        if bad.size:
            g = int(bad[0])
            r = int(groups.starts[g])
            raise RecordingError(
                f"row {r} (t={float(self.t[r])!r} s): "
                + describe_group(self.station.astype(np.int64), r, int(groups.ends[g]), s)
            )
        return frames_from_rows(self, groups.starts, s)


def frames_from_rows(rec: Recording, starts: NDArray[np.intp], stations: int) -> Frames:
    """Frames from rows already known to be complete groups starting at ``starts``."""
    idx = starts[:, None] + np.arange(stations)[None, :]
    ori = None if rec.orientation is None else rec.orientation[idx]
    return Frames(
        t=rec.t[starts],
        positions=rec.xyz[idx],
        station_t=rec.t[idx],
        orientation=ori,
        orientation_kind=rec.orientation_kind,
    )


# --------------------------------------------------------------------------------------
# reading


def _declared_stations(value: str, where: str | None, line: int | None = None) -> int:
    try:
        s = int(value)
    except ValueError:
        s = -1
    if not 1 <= s <= MAX_STATIONS:
        raise RecordingError(
            f"metadata stations={value!r}: expected an integer 1..{MAX_STATIONS}",
            path=where,
            line=line,
            field="stations",
        )
    return s


def _parse_header(text: str, path: str, line: int) -> OrientationKind | None:
    cols = [c.strip().lower() for c in text.split(",")]
    for kind in (None, "euler", "quaternion"):
        if tuple(cols) == columns_for(kind):
            return kind
    expected = "t,station,x,y,z (optionally followed by azimuth,elevation,roll or q0,q1,q2,q3)"
    if not cols or cols[0] != "t":
        try:
            float(cols[0])
            looks = "no header line: the first data line comes before any header"
        except ValueError:
            looks = "wrong header"
        raise RecordingError(f"{looks}: expected {expected}; got {text!r}", path=path, line=line)
    wrong = None
    for i, c in enumerate(cols):
        allowed = (
            BASE_COLUMNS[i : i + 1]
            if i < len(BASE_COLUMNS)
            else EULER_COLUMNS[i - 5 : i - 4] + QUATERNION_COLUMNS[i - 5 : i - 4]
        )
        if c not in allowed:
            wrong = i
            break
    fld = cols[wrong] if wrong is not None else None
    raise RecordingError(
        f"wrong columns: expected {expected}; got {text!r} ({len(cols)} columns)",
        path=path,
        line=line,
        field=fld,
    )


@dataclass
class _Problem:
    line: int
    field: str | None
    message: str


def _parse_slow(
    data: list[str], lines: NDArray[np.intp], columns: tuple[str, ...], path: str, skip_bad: bool
) -> tuple[FloatArray, NDArray[np.intp], list[_Problem]]:
    """Line-by-line parse: keeps good rows, returns the problems found (in line order)."""
    ncol = len(columns)
    rows: list[list[float]] = []
    keep: list[int] = []
    problems: list[_Problem] = []
    for i, text in enumerate(data):
        parts = text.split(",")
        ln = int(lines[i])
        if len(parts) != ncol:
            problems.append(
                _Problem(
                    ln,
                    None,
                    f"expected {ncol} fields ({','.join(columns)}); got {len(parts)}: {text!r}",
                )
            )
        else:
            vals: list[float] = []
            for name, raw in zip(columns, parts, strict=True):
                s = raw.strip()
                try:
                    if "_" in s:  # Python's float() takes "1_0"; the contract does not
                        raise ValueError(s)
                    vals.append(float(s))
                except ValueError:
                    problems.append(_Problem(ln, name, f"not a number: {raw!r}"))
                    break
            else:
                rows.append(vals)
                keep.append(i)
                continue
        if not skip_bad:
            break
    arr = np.array(rows, dtype=np.float64).reshape(len(rows), ncol)
    return arr, lines[np.array(keep, dtype=np.intp)], problems


def _metadata_line(stripped: str, metadata: dict[str, str]) -> None:
    body = stripped[1:].strip()
    if "=" in body:
        k, v = body.split("=", 1)
        metadata[k.strip()] = v.strip()


def _refuse_late_metadata(stripped: str, path: str, line: int) -> None:
    body = stripped[1:].strip()
    key = body.split("=", 1)[0].strip().lower() if "=" in body else ""
    if key in DATA_METADATA:
        raise RecordingError(
            f"metadata {body!r} after data lines: {key} must be set before the first data "
            "line (it would change how the lines before it read)",
            path=path,
            line=line,
            field=key,
        )


def _split_lines(
    text: str, path: str = "<string>"
) -> tuple[dict[str, str], int | None, str, list[str], list[int]]:
    """Every line: metadata, the header's index and text, the data lines and their numbers.

    ``units`` or ``stations`` metadata after a data line is a :class:`RecordingError`."""
    metadata: dict[str, str] = {}
    header_at: int | None = None
    header = ""
    data: list[str] = []
    data_ln: list[int] = []
    for i, raw in enumerate(text.splitlines()):
        stripped = raw.strip()
        if not stripped:
            continue
        if stripped[0] == "#":
            if data:
                _refuse_late_metadata(stripped, path, i + 1)
            _metadata_line(stripped, metadata)
            continue
        if header_at is None:
            header_at, header = i, raw
            continue
        data.append(raw)
        data_ln.append(i + 1)
    return metadata, header_at, header, data, data_ln


_OTHER_BREAKS = frozenset("\r\x0b\x0c\x1c\x1d\x1e")  # str.splitlines' ASCII line breaks


def _split_head(text: str) -> tuple[dict[str, str], int, str, int] | None:
    """The lines up to the header: metadata, the header's index and text, and where the
    data starts; None unless the rest can go to :func:`scan_rows` (ASCII, no comments)."""
    if not text.isascii():
        return None
    metadata: dict[str, str] = {}
    pos = 0
    i = 0
    while True:
        nl = text.find("\n", pos)
        if nl < 0:
            return None  # no data after the header: the general path says what is wrong
        raw = text[pos : nl - 1] if nl > pos and text[nl - 1] == "\r" else text[pos:nl]
        if not _OTHER_BREAKS.isdisjoint(raw):
            return None
        stripped = raw.strip()
        if stripped and stripped[0] == "#":
            _metadata_line(stripped, metadata)
        elif stripped:
            if text.find("#", nl) >= 0:
                return None
            return metadata, i, raw, nl + 1
        pos, i = nl + 1, i + 1


def parse_recording(
    text: str,
    *,
    source: str = "<string>",
    skip_bad: bool = False,
    position_limit_cm: float = POSITION_LIMIT_CM,
) -> Recording:
    """Parse recording CSV text (see the module docstring); ``source`` names it in errors.

    A position coordinate beyond ``position_limit_cm`` (either sign, after conversion to
    cm) is a bad line like an unparsable one (``math.inf``: no bound)."""
    if not position_limit_cm > 0:
        raise RecordingError(f"position_limit_cm must be > 0; got {position_limit_cm!r}")
    path = source
    head = _split_head(text)
    arr: FloatArray | None = None
    if head is not None:
        metadata, header_at, header, data_at = head
        kind = _parse_header(header, path, header_at + 1)
        columns = columns_for(kind)
        arr = scan_rows(text[data_at:].encode("ascii"), len(columns))
    if arr is not None:
        # every line after the header is a data line
        lines = np.arange(header_at + 2, header_at + 2 + len(arr), dtype=np.intp)
        n_data = len(arr)
    else:
        # the general path: blank lines, comments among the data, bad lines
        metadata, found, header, data, data_ln = _split_lines(text, path)
        if found is None:
            raise RecordingError(
                "no header line: expected t,station,x,y,z (the file has no data either)",
                path=path,
            )
        header_at = found
        kind = _parse_header(header, path, header_at + 1)
        columns = columns_for(kind)
        lines = np.array(data_ln, dtype=np.intp)
        n_data = len(data)

    scale = 1.0
    units = metadata.get("units", "cm").strip().lower()
    if units not in UNITS_TO_CM:
        ln = next(
            (i + 1 for i, r in enumerate(text.splitlines()) if "units" in r and "#" in r), None
        )
        raise RecordingError(
            f"unknown units {metadata['units']!r}: expected one of {', '.join(UNITS_TO_CM)}",
            path=path,
            line=ln,
            field="units",
        )
    if units != "cm":
        scale = UNITS_TO_CM[units]
        metadata["converted_from"] = units
    metadata["units"] = "cm"
    if "stations" in metadata:
        _declared_stations(metadata["stations"], path)

    problems: list[_Problem] = []
    parse_problem: _Problem | None = None
    if arr is None and not data:
        arr = np.zeros((0, len(columns)))
    elif arr is None:
        try:
            arr = np.loadtxt(data, delimiter=",", dtype=np.float64, ndmin=2, comments=None)
            if arr.shape != (len(data), len(columns)):
                raise ValueError("column count")
        except ValueError:
            arr, lines, problems = _parse_slow(data, lines, columns, path, skip_bad)
            if problems and not skip_bad:
                # the slow pass stopped at the first unparsable line; the rows before it
                # are still checked below, so the error reported is the first bad line
                parse_problem = problems[0]
                problems = []

    rec_problems, keep = _row_checks(
        arr,
        columns,
        lines,
        metadata,
        position_limit=position_limit_cm / scale,
        scale=scale,
        infer_stations=True,
    )
    problems += rec_problems
    if not skip_bad and (problems or parse_problem is not None):
        cands = problems + ([parse_problem] if parse_problem is not None else [])
        p = min(cands, key=lambda q: q.line)
        if not problems and parse_problem is not None:
            fp = _frame_problem_before(arr[:, 1], lines, metadata)
            p = fp if fp is not None else p
        raise RecordingError(p.message, path=path, line=p.line, field=p.field)
    n_parse_bad = n_data - len(arr)
    arr, lines = arr[keep], lines[keep]

    rec = Recording(
        t=arr[:, 0].copy(),
        station=arr[:, 1].astype(np.int8),
        xyz=arr[:, 2:5] * scale if scale != 1.0 else arr[:, 2:5].copy(),
        orientation=None if kind is None else arr[:, 5:].copy(),
        orientation_kind=kind,
        metadata=metadata,
    )
    # frames: rows of a group that is not exactly stations 1..s are bad
    s = rec.stations
    groups = group_stations(rec.station, s)
    bad = np.flatnonzero(~groups.complete)
    if bad.size:
        if not skip_bad:
            g = int(bad[0])
            r0, r1 = int(groups.starts[g]), int(groups.ends[g])
            last = " (the last frame is cut short)" if r1 == len(rec) else ""
            raise RecordingError(
                describe_group(rec.station.astype(np.int64), r0, r1, s) + last,
                path=path,
                line=int(lines[r0]),
                field="station",
            )
        drop = np.zeros(len(rec), dtype=bool)
        for gi in bad.tolist():
            drop[groups.starts[gi] : groups.ends[gi]] = True
        g0 = int(bad[0])
        problems.append(
            _Problem(
                int(lines[groups.starts[g0]]),
                "station",
                describe_group(
                    rec.station.astype(np.int64), int(groups.starts[g0]), int(groups.ends[g0]), s
                ),
            )
        )
        keep_rows = ~drop
        ori = rec.orientation[keep_rows] if rec.orientation is not None else None
        n_drop = int(drop.sum())
        rec = Recording(
            t=rec.t[keep_rows],
            station=rec.station[keep_rows],
            xyz=rec.xyz[keep_rows],
            orientation=ori,
            orientation_kind=kind,
            metadata=metadata,
        )
        skipped_frames = n_drop
    else:
        skipped_frames = 0
    skipped = n_parse_bad + int((~keep).sum()) + skipped_frames
    if skipped:
        first = min(problems, key=lambda q: q.line)
        where = f"line {first.line}" + (f", field {first.field!r}" if first.field else "")
        log.warning(
            "%s: skipped %d bad line%s (first: %s: %s)",
            path,
            skipped,
            "" if skipped == 1 else "s",
            where,
            first.message,
        )
    object.__setattr__(rec, "skipped", skipped)
    return rec


def _frame_problem_before(
    station: FloatArray, lines: NDArray[np.intp], metadata: dict[str, str]
) -> _Problem | None:
    """An incomplete frame among the rows read before an unparsable line (the last group,
    which that line may have cut short, does not count)."""
    st = station.astype(np.int64)
    s = _declared_stations(metadata["stations"], None) if "stations" in metadata else MAX_STATIONS
    if "stations" not in metadata and st.size:
        s = int(st.max())
    g = group_stations(st, s)
    bad = np.flatnonzero(~g.complete[:-1]) if g.starts.size else np.zeros(0, dtype=np.intp)
    if not bad.size:
        return None
    r0, r1 = int(g.starts[bad[0]]), int(g.ends[bad[0]])
    # every parsed row lies before ``line``: the slow pass stopped there
    return _Problem(int(lines[r0]), "station", describe_group(st, r0, r1, s))


def _row_checks(
    arr: FloatArray,
    columns: tuple[str, ...],
    lines: NDArray[np.intp],
    metadata: dict[str, str],
    *,
    position_limit: float = math.inf,
    scale: float = 1.0,
    infer_stations: bool = False,
) -> tuple[list[_Problem], NDArray[np.bool_]]:
    """Vectorised per-row checks on parsed values: finite, position within
    ``position_limit`` (the file's units; ``scale`` converts them to cm for the message),
    station (with ``infer_stations`` and no ``stations`` metadata, the rows of a station
    too rare to be real: see :func:`_phantom_rows`), time order.

    Returns the first problem of each kind and the mask of rows to keep.
    """
    problems: list[_Problem] = []
    m = arr.shape[0]
    keep = np.ones(m, dtype=bool)
    if m == 0:
        return problems, keep
    finite = np.isfinite(arr)
    if not finite.all():
        bad_rows = ~finite.all(axis=1)
        r = int(np.flatnonzero(bad_rows)[0])
        c = int(np.flatnonzero(~finite[r])[0])
        problems.append(
            _Problem(
                int(lines[r]), columns[c], f"NaN or infinity is not allowed: {float(arr[r, c])!r}"
            )
        )
        keep &= ~bad_rows
    if math.isfinite(position_limit):
        far = keep[:, None] & (np.abs(arr[:, 2:5]) > position_limit)
        if far.any():
            bad_rows = far.any(axis=1)
            r = int(np.flatnonzero(bad_rows)[0])
            c = int(np.flatnonzero(far[r])[0])
            problems.append(
                _Problem(
                    int(lines[r]),
                    columns[2 + c],
                    f"position {float(arr[r, 2 + c]) * scale!r} cm is outside the tracker's "
                    f"range of ±{position_limit * scale:g} cm",
                )
            )
            keep &= ~bad_rows
    st = arr[:, 1]
    limit = MAX_STATIONS
    if "stations" in metadata:
        limit = _declared_stations(metadata["stations"], None)
    with np.errstate(invalid="ignore"):
        bad_st = keep & ((st != np.round(st)) | (st < 1) | (st > limit))
    if bad_st.any():
        r = int(np.flatnonzero(bad_st)[0])
        problems.append(
            _Problem(
                int(lines[r]),
                "station",
                f"station must be an integer 1..{limit}; got {_fmt(st[r])}",
            )
        )
        keep &= ~bad_st
    if infer_stations and "stations" not in metadata:
        phantom = _phantom_rows(st, keep)
        if phantom.any():
            r = int(np.flatnonzero(phantom)[0])
            sr = int(st[r])
            n_s = int((keep & (st == sr)).sum())
            problems.append(
                _Problem(
                    int(lines[r]),
                    "station",
                    f"station {sr} is in only {n_s} of {int(keep.sum())} rows: a damaged "
                    f"station number (if station {sr} is real, say '# stations={sr}')",
                )
            )
            keep &= ~phantom
    # time must not go backwards relative to the rows kept before it; a row below the
    # running maximum never raises it, so the maximum over all kept rows is a plain cummax
    idx = np.flatnonzero(keep)
    if idx.size > 1:
        t = arr[idx, 0]
        runmax = np.maximum.accumulate(t)
        back = np.zeros(idx.size, dtype=bool)
        back[1:] = t[1:] < runmax[:-1]
        if back.any():
            j = int(np.flatnonzero(back)[0])
            r = int(idx[j])
            problems.append(
                _Problem(
                    int(lines[r]),
                    "t",
                    f"time goes backwards: {float(arr[r, 0])!r} s after {float(runmax[j - 1])!r} s",
                )
            )
            keep[idx[back]] = False
    return problems, keep


PHANTOM_SHARE = 0.05
"""Without ``# stations=N``, a station above every frequent one with fewer rows than this
share of the most frequent station's is taken for damage (a tracker reports each of its
stations once a cycle, so the real ones come in nearly equal numbers)."""


def _phantom_rows(st: FloatArray, keep: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """The kept rows whose station is a phantom (see :data:`PHANTOM_SHARE`): a few rows
    naming a higher station must not make every real frame incomplete."""
    out = np.zeros(st.shape[0], dtype=bool)
    values, counts = np.unique(st[keep], return_counts=True)
    if values.size < 2:
        return out
    real = counts >= PHANTOM_SHARE * counts.max()
    top = values[real].max()
    rare = values[(values > top) & ~real]
    if rare.size:
        out = keep & np.isin(st, rare)
    return out


def _fmt(v: float) -> str:
    return str(int(v)) if math.isfinite(v) and v == int(v) else repr(float(v))


def read_recording(
    path: str | os.PathLike[str],
    *,
    skip_bad: bool = False,
    position_limit_cm: float = POSITION_LIMIT_CM,
) -> Recording:
    """Read a recording CSV file (the contract in ``docs/recordings.md``).

    Positions are returned in cm whatever the file's ``# units``; a coordinate beyond
    ``position_limit_cm`` is a bad line. Raises
    :class:`RecordingError` naming file, line, field and value on the first bad line, unless
    ``skip_bad``: then bad lines and incomplete frames are dropped and counted in
    :attr:`Recording.skipped` (and logged).
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise RecordingError(f"cannot read: {exc.strerror or exc}", path=p) from exc
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise RecordingError(
            f"not UTF-8 text (byte {raw[exc.start]:#04x} at offset {exc.start})", path=p, line=line
        ) from exc
    return parse_recording(
        text, source=str(p), skip_bad=skip_bad, position_limit_cm=position_limit_cm
    )


# --------------------------------------------------------------------------------------
# writing


def _check_rows(rec: Recording, source: str, lines: NDArray[np.intp] | None) -> None:
    cols = columns_for(rec.orientation_kind)
    parts = [rec.t[:, None], rec.station.astype(np.float64)[:, None], rec.xyz]
    if rec.orientation is not None:
        parts.append(rec.orientation)
    arr = np.hstack(parts) if len(rec) else np.zeros((0, len(cols)))
    rows = np.arange(len(rec), dtype=np.intp) if lines is None else lines
    problems, _ = _row_checks(arr, cols, rows, rec.metadata)
    if problems:
        p = min(problems, key=lambda q: q.line)
        raise RecordingError(f"row {p.line}: {p.message}", path=source, field=p.field)


def format_recording(rec: Recording) -> str:
    """The CSV text of a recording; every float is written with ``repr`` (shortest text that
    reads back to the same double), so writing and reading round-trip exactly."""
    meta = {k: v for k, v in rec.metadata.items() if k != "units"}
    out: list[str] = ["# units=cm"]
    for k, v in meta.items():
        ks, vs = str(k), str(v)
        if not ks or "=" in ks or len(f"{ks}{vs}x".splitlines()) > 1 or ks != ks.strip():
            raise RecordingError(f"metadata {ks!r}={vs!r} cannot be written as '# key=value'")
        out.append(f"# {ks}={vs.strip()}")
    out.append(",".join(columns_for(rec.orientation_kind)))
    t = rec.t.tolist()
    st = rec.station.tolist()
    xyz = rec.xyz.tolist()
    if rec.orientation is None:
        out.extend(
            f"{a!r},{s},{x!r},{y!r},{z!r}" for a, s, (x, y, z) in zip(t, st, xyz, strict=True)
        )
    else:
        ori = rec.orientation.tolist()
        out.extend(
            f"{a!r},{s},{x!r},{y!r},{z!r}," + ",".join(map(repr, o))
            for a, s, (x, y, z), o in zip(t, st, xyz, ori, strict=True)
        )
    out.append("")
    return "\n".join(out)


def write_recording(path: str | os.PathLike[str], rec: Recording) -> None:
    """Write ``rec`` as CSV (positions in cm, ``# units=cm``), after validating it.

    ``read_recording`` gives back exactly the same arrays and metadata.
    """
    p = Path(path)
    rec.validate()
    text = format_recording(rec)
    try:
        p.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise RecordingError(f"cannot write: {exc.strerror or exc}", path=p) from exc


__all__ = [
    "BASE_COLUMNS",
    "EULER_COLUMNS",
    "MAX_STATIONS",
    "POSITION_LIMIT_CM",
    "QUATERNION_COLUMNS",
    "UNITS_TO_CM",
    "FrameGroups",
    "Frames",
    "Recording",
    "columns_for",
    "format_recording",
    "frames_from_rows",
    "group_stations",
    "parse_recording",
    "read_recording",
    "write_recording",
]
