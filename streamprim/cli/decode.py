"""Decode what a FASTRAK sent into a CSV recording, and say what was rejected and why.

CAPTURE is a raw capture made by `streamprim record` (its header holds the device settings
and every read's time) or a plain byte dump of a FASTRAK's serial output (give the settings
the device had: --format, --output-list, --units; the defaults are the power-up ones).

The CSV is the recording contract (docs/recordings.md): t, station, x, y, z in cm, then the
orientation the output list carries (azimuth, elevation, roll or q0..q3), whichever comes
first in the list. Records the device flagged (a BIT letter such as x: receiver out of the
motion box) are left out and counted, and so are the rows of frames left incomplete by a
rejected record.

t: from the read times in a raw capture (the first record at 0); in a plain dump, which has
none, the record's 120 Hz tick (one per record, damaged records keeping their ticks, see
docs/fastrak.md).

    streamprim decode ../shared/data/fastrak/capture-2013-09-28.raw \\
        --output-list 0,2,0,0,11,1 --units cm -o capture.csv
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fastrak.capture import DecodedCapture

    from streamprim.recordings import Recording

HELP = "decode a raw capture or byte dump of a FASTRAK into a CSV recording"
ORDER = 13


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("capture", metavar="CAPTURE", help="raw capture or plain byte dump")
    add_device_settings(parser, defaults=False)
    parser.add_argument("-o", "--output", required=True, metavar="OUT.csv", help="CSV to write")
    parser.add_argument(
        "--keep-flagged",
        action="store_true",
        help="keep records the device flagged with a BIT letter (not recommended)",
    )


def add_device_settings(parser: argparse.ArgumentParser, *, defaults: bool) -> None:
    """--format, --output-list, --units, --stations (shared with `streamprim record`)."""
    d = (lambda v: v) if defaults else (lambda v: None)
    parser.add_argument(
        "--format",
        choices=("ascii", "binary"),
        default=d("ascii"),
        help="data format (F = ascii, f = binary)"
        + (" (default: ascii)" if defaults else " (default: the capture's, else ascii)"),
    )
    parser.add_argument(
        "--output-list",
        default=d("2,1"),
        metavar="ITEMS",
        help="output list of every station, e.g. 2,4,1"
        + (" (default: 2,1)" if defaults else " (default: the capture's, else 2,4,1)"),
    )
    parser.add_argument(
        "--units",
        choices=("cm", "in"),
        default=d("cm"),
        help="position units"
        + (" (default: cm)" if defaults else " (default: the capture's, else in)"),
    )
    parser.add_argument(
        "--stations",
        default=d("1-4"),
        metavar="1-4",
        help="stations: a count or list such as 1-4, 4, 1,2"
        + (" (default: 1-4)" if defaults else " (default: the capture's, else those found)"),
    )


def parse_stations(text: str) -> tuple[int, ...]:
    """``"1-4"``, ``"4"`` (the first four), ``"1,2"`` -> a station tuple."""
    from streamprim.errors import ConfigError

    t = text.strip()
    try:
        if "-" in t:
            a, b = (int(x) for x in t.split("-", 1))
            out = tuple(range(a, b + 1))
        elif "," in t:
            out = tuple(sorted({int(x) for x in t.split(",") if x.strip()}))
        else:
            out = tuple(range(1, int(t) + 1))
    except ValueError:
        raise ConfigError(f"--stations: expected 1-4, 4 or 1,2; got {text!r}") from None
    if not out or any(s not in (1, 2, 3, 4) for s in out):
        raise ConfigError(f"--stations: stations are 1 to 4; got {text!r}")
    return out


def decoded_to_recording(
    dec: DecodedCapture, *, keep_flagged: bool = False, source: str | None = None
) -> tuple[Recording, dict[str, int]]:
    """The CSV recording of a decoded capture and what was left out (counts).

    Positions become cm; the orientation columns are the first of Euler angles or the
    quaternion in the output list; flagged records (unless ``keep_flagged``) and the rows
    of incomplete frames are dropped.
    """
    import numpy as np

    from streamprim.errors import RecordingError
    from streamprim.recordings import Recording, group_stations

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
    left: dict[str, int] = {"flagged": 0, "incomplete_frames": 0}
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
    station = table.station[idx]
    stations = int(max(dec.formats))
    groups = group_stations(station, stations)
    rows = np.concatenate(
        [
            np.arange(a, b)
            for a, b, ok in zip(groups.starts, groups.ends, groups.complete, strict=True)
            if ok
        ]
        or [np.zeros(0, np.intp)]
    ).astype(np.intp)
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
    rec = Recording(
        t=table.t[sel].astype(np.float64),
        station=table.station[sel],
        xyz=pos[sel] * dec.table.units.to_cm,
        orientation=None if ori is None else ori[sel],
        orientation_kind=kind,  # type: ignore[arg-type]
        metadata=meta,
    )
    return rec, left


def summary(dec: DecodedCapture, left: dict[str, int], rows: int) -> str:
    """Several lines: what was decoded, rejected (by reason), discarded, left out."""
    from fastrak.codec import REASONS
    from fastrak.records import describe_error

    st = dec.stats
    lines = [
        f"{st.records} records decoded ({', '.join(f'station {s}' for s in dec.formats)}; "
        f"{st.replies} replies), {rows} rows written",
        f"rejected {st.rejected_total} damaged records: "
        + (", ".join(f"{k} {st.rejected[k]}" for k in REASONS if st.rejected[k]) or "none"),
        f"discarded {st.bytes_discarded} of {st.bytes_in} bytes; lost framing {st.resyncs} times",
    ]
    if st.flagged:
        lines.append(
            "flagged by the device: "
            + ", ".join(f"'{k}' ({describe_error(k)}) {v}" for k, v in sorted(st.flagged.items()))
            + ("; left out" if left.get("flagged") else "; kept")
        )
    if left.get("incomplete_frames"):
        lines.append(f"left out {left['incomplete_frames']} rows of incomplete frames")
    if dec.capture.truncated_bytes:
        lines.append(f"the capture ends with {dec.capture.truncated_bytes} bytes of a cut chunk")
    return "\n".join(lines)


def decode_to_csv(
    capture: str | Path,
    output: str | Path,
    *,
    settings: dict[str, Any],
    keep_flagged: bool = False,
) -> tuple[DecodedCapture, dict[str, int], int]:
    """Decode ``capture`` and write the CSV ``output``; return (decoded, left out, rows)."""
    from fastrak.capture import decode_capture
    from fastrak.errors import FastrakError

    from streamprim.errors import DeviceError, RecordingError
    from streamprim.recordings import write_recording

    try:
        dec = decode_capture(Path(capture), **settings)
    except FastrakError as exc:
        raise RecordingError(str(exc), path=capture) from exc
    rec, left = decoded_to_recording(dec, keep_flagged=keep_flagged, source=str(capture))
    try:
        write_recording(output, rec)
    except FastrakError as exc:  # pragma: no cover - write_recording raises RecordingError
        raise DeviceError(str(exc)) from exc
    return dec, left, len(rec)


def settings_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """Decoder overrides from --format/--output-list/--units/--stations (None = not given)."""
    from fastrak.errors import FastrakError
    from fastrak.outputlist import Format, OutputList, Units

    from streamprim.errors import ConfigError

    out: dict[str, Any] = {}
    try:
        if args.format is not None:
            out["format"] = Format(args.format)
        if args.output_list is not None:
            out["output_list"] = OutputList.parse(args.output_list)
        if args.units is not None:
            out["units"] = Units.parse(args.units)
    except FastrakError as exc:
        raise ConfigError(str(exc)) from exc
    if args.stations is not None:
        out["stations"] = parse_stations(args.stations)
    return out


def run(args: argparse.Namespace) -> int:
    dec, left, rows = decode_to_csv(
        args.capture, args.output, settings=settings_from_args(args), keep_flagged=args.keep_flagged
    )
    print(summary(dec, left, rows), file=sys.stderr)
    print(f"wrote {args.output}", file=sys.stderr)
    return 0
