"""Run the live classifier daemon: FASTRAK -> angles -> segments -> MQTT.

Reads the tracker on --port (a serial device, or fastrak-sim://... for the in-process
emulator), classifies each movement segment against the primitive model, and publishes it on
streamprim/<tracker>/segment (QoS 1), with a retained status and model card. Several
trackers run in one process from a config file's [[tracker]] tables. SIGINT/SIGTERM: stop
reading, finish the segment in progress, deliver the queue, publish "offline", exit 0.

Example, with the emulator and a local Mosquitto:

    streamprim emulate --link /tmp/fastrak &
    streamprim run --port /tmp/fastrak --tracker arm1
"""

from __future__ import annotations

import argparse

from streamprim.cli._keys import BROKER_KEYS, PUBLISH_KEYS

HELP = "live daemon: classify a FASTRAK's movement and publish segments over MQTT"
ORDER = 60

RUN_KEYS = (
    "tracker.port",
    "model",
    *BROKER_KEYS,
    "tracker.id",
    *PUBLISH_KEYS,
    "serial.baud",
    "serial.stations",
    "tracker.calibration",
    "record_dir",
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from streamprim.service.commands import add_config_file_flag, add_config_flags

    add_config_flags(parser, RUN_KEYS)
    add_config_file_flag(parser)
    parser.add_argument(
        "--lsl",
        action="store_true",
        help="also open Lab Streaming Layer outlets (angles and segment markers)",
    )
    parser.add_argument(
        "--print",
        dest="print_segments",
        action="store_true",
        help="also print each segment on stdout (a table; JSON with --json)",
    )
    parser.add_argument("--json", action="store_true", help="with --print: JSON lines")


def run(args: argparse.Namespace) -> int:
    import asyncio

    from streamprim.service.commands import resolve_from_args
    from streamprim.service.live import run_live

    cfg = resolve_from_args(args, RUN_KEYS)
    return asyncio.run(
        run_live(cfg, lsl=args.lsl, print_segments=args.print_segments, json_lines=args.json)
    )
