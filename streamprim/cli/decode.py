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
    if dec.phantom_stations:
        lines.append(
            f"left out {dec.phantom_records} records of damaged station digits ("
            + ", ".join(f"station {s}: {n}" for s, n in sorted(dec.phantom_stations.items()))
            + ")"
        )
    if left.get("jumps"):
        lines.append(
            f"left out {left['jumps']} records whose position jumped further than an arm moves"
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
    from streamprim.captures import read_capture
    from streamprim.recordings import write_recording

    rec, left, dec = read_capture(Path(capture), keep_flagged=keep_flagged, **settings)
    write_recording(output, rec)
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
