"""Subscribe to classified segments and print them as they arrive.

A readable live table on a terminal, or JSON lines with --json (segment objects, and status
changes as objects whose "schema" is "streamprim.status/1"). Reconnects by itself after a
broker restart. With --client-id the session is durable: segments published while this
subscriber was away reach it when it comes back. Malformed messages are logged and skipped.

    streamprim listen --tracker + --json
"""

from __future__ import annotations

import argparse

from streamprim.cli._keys import BROKER_KEYS

HELP = "print classified segments and status changes from MQTT as they arrive"
ORDER = 62

LISTEN_KEYS = BROKER_KEYS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from streamprim.service.commands import add_config_file_flag, add_config_flags

    add_config_flags(parser, LISTEN_KEYS)
    add_config_file_flag(parser)
    parser.add_argument(
        "--tracker",
        default="+",
        metavar="ID",
        help="tracker id, or + for every tracker (default +)",
    )
    parser.add_argument("--json", action="store_true", help="JSON lines instead of a table")
    parser.add_argument(
        "--client-id",
        default=None,
        metavar="ID",
        help="durable session under this client id (QoS 1 kept while away)",
    )
    parser.add_argument(
        "--count", type=int, default=None, metavar="N", help="exit 0 after N segments"
    )
    parser.add_argument(
        "--seconds", type=float, default=None, metavar="S", help="exit 0 after S seconds"
    )
    parser.add_argument("--no-status", action="store_true", help="do not print status changes")
    parser.add_argument(
        "--share",
        default=None,
        metavar="GROUP",
        help="join the MQTT 5 shared subscription $share/GROUP/...: listeners with the same "
        "group split the segments between them, each segment reaching one of them",
    )


def run(args: argparse.Namespace) -> int:
    import asyncio

    from streamprim.service.commands import resolve_from_args
    from streamprim.service.listen import listen

    cfg = resolve_from_args(args, LISTEN_KEYS)
    return asyncio.run(
        listen(
            cfg.broker,
            tracker=args.tracker,
            json_lines=args.json,
            client_id=args.client_id,
            count=args.count,
            seconds=args.seconds,
            show_status=not args.no_status,
            share=args.share,
        )
    )
