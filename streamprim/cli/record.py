"""Record what a FASTRAK sends: raw bytes with their read times, and/or the decoded CSV.

The tracker is initialised as the live service does it (stop, status check, units, station
states, output lists, format, status check, continuous), then every byte read is written to
the raw capture with its monotonic read time (docs/fastrak.md: the raw-capture format).
Stop it with Ctrl-C, or give --seconds.

-o FILE.csv writes the decoded recording only; any other name writes the raw capture (and
--csv also the decoded recording). Decoding afterwards with `streamprim decode` gives the
same CSV.

    streamprim record --port /dev/fastrak -o session.raw --csv session.csv --seconds 60
    streamprim record --port fastrak-sim://demo?stations=4 -o demo.csv --seconds 5
"""

from __future__ import annotations

import argparse
import sys

HELP = "record a FASTRAK: raw capture with read times and/or the decoded CSV recording"
ORDER = 12


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from streamprim.cli.decode import add_device_settings

    parser.add_argument("--port", required=True, metavar="DEVICE", help="serial device or URL")
    parser.add_argument(
        "-o", "--output", required=True, metavar="FILE", help="raw capture, or a .csv recording"
    )
    parser.add_argument("--csv", metavar="OUT.csv", help="also write the decoded recording")
    parser.add_argument(
        "--seconds", type=float, default=None, help="stop after this long (default: Ctrl-C)"
    )
    parser.add_argument("--baud", type=int, default=115200, help="baud rate (default 115200)")
    add_device_settings(parser, defaults=True)
    parser.add_argument(
        "--passive",
        action="store_true",
        help="do not initialise the tracker: capture what the port already sends",
    )
    parser.add_argument(
        "--reset-wait", type=float, default=15.0, help="seconds to wait after ^Y (default 15)"
    )


def run(args: argparse.Namespace) -> int:
    import os
    import signal
    import tempfile
    import threading
    from pathlib import Path

    from fastrak.capture import CaptureWriter
    from fastrak.clock import SystemClock
    from fastrak.errors import FastrakError, PortError
    from fastrak.outputlist import Format, OutputList, Units
    from fastrak.transport import Fastrak, FastrakConfig, open_port

    from streamprim.cli.decode import decode_to_csv, parse_stations, summary
    from streamprim.errors import ConfigError, DeviceError

    if args.seconds is not None and args.seconds <= 0:
        raise ConfigError(f"--seconds must be positive; got {args.seconds}")
    stations = parse_stations(args.stations)
    try:
        cfg = FastrakConfig(
            port=args.port,
            baudrate=args.baud,
            stations=stations,
            output_list=OutputList.parse(args.output_list),
            format=Format(args.format),
            units=Units.parse(args.units),
            reset_wait_s=args.reset_wait,
        )
    except FastrakError as exc:
        raise ConfigError(str(exc)) from exc
    out = Path(args.output)
    csv_out = Path(args.csv) if args.csv else (out if out.suffix.lower() == ".csv" else None)
    raw_path = out
    tmpdir = None
    if out.suffix.lower() == ".csv":
        tmpdir = tempfile.TemporaryDirectory(prefix="streamprim-record-")
        raw_path = Path(tmpdir.name) / "capture.raw"
    meta = {
        "port": cfg.port,
        "baud": cfg.baudrate,
        "format": cfg.format.value,
        "units": cfg.units.value,
        "stations": list(cfg.stations),
        "output_lists": {str(s): str(cfg.list_for(s)) for s in cfg.stations},
        "initialised": not args.passive,
    }
    stop = threading.Event()
    clock = SystemClock()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()
        clock.interrupt()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    records = 0
    try:
        with CaptureWriter(raw_path, meta) as cap:
            if args.passive:
                try:
                    port = open_port(cfg.port, baudrate=cfg.baudrate, timeout=0.05)
                except FastrakError as exc:
                    raise DeviceError(str(exc)) from exc
                end = None if args.seconds is None else clock.now() + args.seconds
                try:
                    while not stop.is_set() and (end is None or clock.now() < end):
                        data = port.read(max(1, port.in_waiting))
                        if data:
                            cap.write(data, clock.now())
                except Exception as exc:
                    raise DeviceError(f"{cfg.port}: {exc}") from exc
                finally:
                    port.close()
            else:
                trk = Fastrak(cfg, clock=clock, capture=cap)
                try:
                    status = trk.open()
                except (PortError, FastrakError) as exc:
                    raise DeviceError(str(exc)) from exc
                print(
                    f"recording {cfg.port}: firmware {status.firmware!r}, "
                    f"{len(cfg.stations)} station(s), list {cfg.list_for(cfg.stations[0])}, "
                    f"{cfg.format.value}, {cfg.units.value}",
                    file=sys.stderr,
                )
                end = None if args.seconds is None else clock.now() + args.seconds
                try:
                    while not stop.is_set() and (end is None or clock.now() < end):
                        records += len(trk.read(timeout=0.1))
                except FastrakError as exc:
                    raise DeviceError(str(exc)) from exc
                finally:
                    trk.close()
                    st = trk.stats
                    print(
                        f"{records} records; watchdog {st.watchdog_trips}, port lost "
                        f"{st.port_losses}, reopened {st.reopens}, initialised {st.inits}",
                        file=sys.stderr,
                    )
        if raw_path == out:
            print(f"wrote {out} ({os.path.getsize(out)} bytes)", file=sys.stderr)
        if csv_out is not None:
            # the capture's header holds the settings (given by the flags in both modes)
            dec, left, rows = decode_to_csv(raw_path, csv_out, settings={})
            print(summary(dec, left, rows), file=sys.stderr)
            print(f"wrote {csv_out}", file=sys.stderr)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if tmpdir is not None:
            tmpdir.cleanup()
    return 0
