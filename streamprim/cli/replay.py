"""Replay recordings through the live pipeline: the same stages, paced by --speed.

RECORDING is a CSV recording (docs/recordings.md) or a raw capture made by
`streamprim record`. Segments are published over MQTT when a broker is configured (--broker,
STREAMPRIM_BROKER or the config file) and printed otherwise (a table, or JSON lines with
--json). --speed 1 replays in real time, N at N times real time, max as fast as possible
(no sleeps at all). Several recordings play one after another on one tracker (seq
continues), or side by side as trackers ID-1, ID-2, ... with --parallel.

    streamprim replay corpus/s01-m01.csv --speed max --json
"""

from __future__ import annotations

import argparse

from streamprim.cli._keys import BROKER_KEYS, PUBLISH_KEYS

HELP = "replay CSV recordings or raw captures through the live pipeline (MQTT or stdout)"
ORDER = 61

REPLAY_KEYS = ("model", *BROKER_KEYS, "tracker.id", *PUBLISH_KEYS, "tracker.calibration")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from streamprim.service.commands import add_config_file_flag, add_config_flags

    parser.add_argument(
        "recordings", nargs="+", metavar="RECORDING", help="CSV recordings (.csv) or raw captures"
    )
    add_config_flags(parser, REPLAY_KEYS)
    add_config_file_flag(parser)
    parser.add_argument(
        "--speed",
        default="max",
        help="1 = real time, N = N times real time, max = no pacing (default)",
    )
    parser.add_argument("--json", action="store_true", help="print JSON lines, not a table")
    parser.add_argument(
        "--print",
        dest="print_segments",
        action="store_true",
        help="print segments even when publishing",
    )
    parser.add_argument(
        "--skip-bad",
        action="store_true",
        help="skip malformed lines of a CSV recording (counted and logged) "
        "instead of stopping at the first",
    )
    parser.add_argument(
        "--parallel",
        action="store_true",
        help="replay the recordings side by side, as trackers ID-1, ID-2, ...",
    )
    parser.add_argument("--lsl", action="store_true", help="also open LSL outlets")


def run(args: argparse.Namespace) -> int:
    import asyncio

    from streamprim.service.clock import parse_speed
    from streamprim.service.commands import resolve_from_args
    from streamprim.service.replay import replay

    cfg = resolve_from_args(args, REPLAY_KEYS, tracker_default="replay")
    speed = parse_speed(args.speed)
    publish = cfg.source.get("broker.url", "default") != "default"
    return asyncio.run(
        replay(
            cfg,
            args.recordings,
            speed=speed,
            publish=publish,
            print_segments=args.print_segments or not publish or args.json,
            json_lines=args.json,
            skip_bad=args.skip_bad,
            parallel=args.parallel,
            lsl=args.lsl,
        )
    )
