"""Raw FASTRAK captures as CSV recordings: the bridge from the driver's records to frames.

A raw capture (``streamprim record``'s format, or a plain byte dump of the serial line) is
decoded with the :mod:`fastrak` codec; :func:`decoded_to_recording` turns the decoded
records into a :class:`~streamprim.recordings.Recording` (positions in cm, the orientation
the output list carries, flagged records and incomplete frames left out and counted), and
:func:`read_capture` does both, converting the driver's errors at this boundary. ``streamprim
decode``, replay and ``streamprim simulate`` all read captures through here.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fastrak.capture import DecodedCapture

    from streamprim.recordings import Recording


def read_capture(
    path: str | Path, *, keep_flagged: bool = False, **settings: Any
) -> tuple[Recording, dict[str, int], DecodedCapture]:
    """Decode the capture at ``path`` and return its recording, what was left out, and the
    decoded capture (with the decoder's counters). ``settings`` go to
    :func:`fastrak.capture.decode_capture` (format, output lists, units, stations for a plain
    dump). A capture the driver cannot read is a :class:`~streamprim.errors.RecordingError`.
    """
    from fastrak.capture import decode_capture
    from fastrak.errors import CaptureError, FastrakError

    from streamprim.errors import RecordingError

    try:
        dec = decode_capture(path, **settings)
    except CaptureError as exc:  # it names the file already: say it once
        where = "" if exc.offset is None else f"byte {exc.offset}: "
        raise RecordingError(where + exc.reason, path=path) from exc
    except FastrakError as exc:
        raise RecordingError(str(exc), path=path) from exc
    rec, left = decoded_to_recording(dec, keep_flagged=keep_flagged, source=str(path))
    return rec, left, dec


def decoded_to_recording(
    dec: DecodedCapture,
    *,
    keep_flagged: bool = False,
    source: str | None = None,
    max_speed_cm_s: float | None = None,
) -> tuple[Recording, dict[str, int]]:
    """The CSV recording of a decoded capture and what was left out (counts).

    Positions become cm; the orientation columns are the first of Euler angles or the
    quaternion in the output list; flagged records (unless ``keep_flagged``), records whose
    position jumps further than an arm moves (:class:`~streamprim.stages.frames.JumpFilter`,
    ``max_speed_cm_s``) and the rows of incomplete frames are dropped.
    """
    import numpy as np

    from streamprim.errors import RecordingError
    from streamprim.recordings import Recording, group_stations
    from streamprim.stages.frames import MAX_SPEED_CM_S, JumpFilter

    table = dec.table
    pos = table.get("position")
    if pos is None:
        raise RecordingError(
            "the output list has no position item (2, 52 or 18): nothing to write",
            path=source,
        )
    kind: str | None = None
    first = None
    for f in dec.formats.values():
        for q in f.output_list.quantities:
            if q in ("euler", "quaternion"):
                first = q
                break
        if first:
            break
    ori = None
    if first is not None:
        ori = table.get(first)
        kind = first
    left: dict[str, int] = {"flagged": 0, "jumps": 0, "incomplete_frames": 0}
    keep = np.ones(len(table), bool)
    flagged = table.error != 32
    if not keep_flagged:
        keep &= ~flagged
        left["flagged"] = int(flagged.sum())
    if ori is not None:
        # a station whose own list lacks the orientation cannot be written with it
        keep &= np.isfinite(ori).all(axis=1)
    keep &= np.isfinite(pos).all(axis=1)
    idx = np.flatnonzero(keep)
    jumps = JumpFilter(MAX_SPEED_CM_S if max_speed_cm_s is None else max_speed_cm_s)
    idx = idx[jumps.keep(table.t[idx], table.station[idx], pos[idx] * dec.table.units.to_cm)]
    left["jumps"] = jumps.rejected
    station = table.station[idx]
    stations = int(max(dec.formats))
    groups = group_stations(station, stations)
    # the rows of the complete groups, in order: each group's start repeated over its
    # length, plus the position within it (one pass, not an arange per frame)
    starts = groups.starts[groups.complete].astype(np.intp)
    lengths = (groups.ends[groups.complete] - groups.starts[groups.complete]).astype(np.intp)
    first_out = np.cumsum(lengths) - lengths  # where each group's rows begin in the output
    rows = np.repeat(starts - first_out, lengths) + np.arange(int(lengths.sum()), dtype=np.intp)
    left["incomplete_frames"] = int(len(idx) - len(rows))
    sel = idx[rows]
    meta = {
        "stations": str(stations),
        "source": source or (dec.capture.path or "<capture>"),
        "decoded_records": str(len(table)),
        "rejected_records": str(dec.stats.rejected_total),
        "converted_from": dec.table.units.value,
        "time": "read times" if dec.timed else "120 Hz ticks",
    }
    if jumps.rejected:  # (a clean capture's CSV stays as it was)
        meta["jumps_rejected"] = str(jumps.rejected)
    rec = Recording(
        t=table.t[sel].astype(np.float64),
        station=table.station[sel],
        xyz=pos[sel] * dec.table.units.to_cm,
        orientation=None if ori is None else ori[sel],
        orientation_kind=kind,  # type: ignore[arg-type]
        metadata=meta,
    )
    return rec, left
