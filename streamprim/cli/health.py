"""Exit 0 if a tracker's daemon is online, according to its retained MQTT status.

The daemon publishes streamprim/<tracker>/status (retained): "online" once connected,
refreshed every few seconds with its counters, and "offline" when it stops (also as its
MQTT last will, so a crash shows too). This command connects to the broker, reads that
retained status, and exits 0 if it says online, 1 otherwise with one line saying why.
It is the health check of the Docker image, and a probe for any supervisor.

  streamprim health --broker mqtt://localhost:1883 --tracker arm1
  streamprim health --config /etc/streamprim/streamprim.toml

The broker and the trackers are resolved as `streamprim run` resolves them (flags, then
STREAMPRIM_* variables, then the config file): with a config file listing several
trackers, each must be online. With --tracker + every tracker that has a retained status
must be online. --max-age S also fails an online status older than S seconds (a daemon
that hangs while its connection stays up); leave it out when the broker host's clock may
differ from this one.

Exit status: 0 online; 1 offline, stale, no status, or broker unreachable (the broker URL
is shown without its password).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import time
from collections.abc import AsyncGenerator
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

if TYPE_CHECKING:
    from streamprim.publish.broker import BrokerSettings
    from streamprim.publish.subscriber import Event

HELP = "check a daemon's retained MQTT status: exit 0 if online (for health checks)"
ORDER = 95


def add_arguments(p: argparse.ArgumentParser) -> None:
    from streamprim.cli._keys import BROKER_KEYS
    from streamprim.service.commands import add_config_flags

    # the broker options every command that connects takes (URL, credentials, TLS)
    add_config_flags(p, BROKER_KEYS)
    p.add_argument(
        "--tracker",
        default=None,
        metavar="ID",
        help="tracker id, or + for every tracker with a status "
        "(default: $STREAMPRIM_TRACKER, the config file's trackers, else arm1)",
    )
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="the daemon's TOML config file, for its broker and trackers "
        "(default: $STREAMPRIM_CONFIG)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=5.0,
        metavar="S",
        help="give up after S seconds without a status (default 5)",
    )
    p.add_argument(
        "--max-age",
        type=float,
        default=None,
        metavar="S",
        help="also fail if the online status is older than S seconds (default: no limit)",
    )


def _age(status: dict[str, Any]) -> float | None:
    at = status.get("at")
    if isinstance(at, int | float) and not isinstance(at, bool):
        return time.time() - float(at)
    return None


def _verdict(tracker: str, status: dict[str, Any] | None, max_age: float | None) -> str | None:
    """None if healthy, else why not."""
    if status is None:
        return f"no retained status from tracker {tracker!r} (has its daemon ever connected?)"
    state = status.get("state")
    age = _age(status)
    if state != "online":
        since = f" ({age:.0f} s ago)" if age is not None else ""
        return f"tracker {tracker!r} is {state}{since}"
    if max_age is not None and age is not None and age > max_age:
        return f"tracker {tracker!r}: last online status is {age:.0f} s old (--max-age {max_age:g})"
    return None


async def _check(
    settings: BrokerSettings, trackers: list[str] | None, within_s: float, max_age: float | None
) -> int:
    """``trackers``: the ids that must be online; None: every tracker with a status."""
    from streamprim.errors import BrokerError
    from streamprim.publish.subscriber import ConnectionEvent, StatusEvent, Subscriber

    one = trackers[0] if trackers is not None and len(trackers) == 1 else "+"
    sub = Subscriber(settings, tracker=one, kinds=("status",), backoff_max_s=0.5)
    statuses: dict[str, dict[str, Any]] = {}
    connected = False
    # Retained messages arrive right after the subscription; when any tracker will do,
    # wait this long after the first for the others.
    grace_s = 0.3

    def complete() -> bool:
        return trackers is not None and all(t in statuses for t in trackers)

    async def read() -> None:
        nonlocal connected
        first_at: float | None = None
        events = cast("AsyncGenerator[Event, None]", sub.events())
        loop = asyncio.get_running_loop()
        try:
            while True:
                wait = None if first_at is None else max(0.0, first_at + grace_s - loop.time())
                try:
                    ev = await asyncio.wait_for(anext(events), wait)
                except TimeoutError:
                    return
                if isinstance(ev, ConnectionEvent):
                    connected = connected or ev.connected
                elif isinstance(ev, StatusEvent):
                    if trackers is None or ev.topic.tracker in trackers:
                        statuses[ev.topic.tracker] = ev.status
                    if complete():
                        return
                    if trackers is None and first_at is None:
                        first_at = loop.time()
        finally:
            await events.aclose()

    try:
        await asyncio.wait_for(read(), within_s)
    except TimeoutError:
        pass
    except BrokerError as exc:
        print(f"streamprim health: unhealthy: {exc}", file=sys.stderr)
        return 1
    if not connected:
        why = f"cannot reach the broker {settings.url} within {within_s:g} s"
        print(f"streamprim health: unhealthy: {why}", file=sys.stderr)
        return 1
    if trackers is None and not statuses:
        why = f"no retained status from any tracker on {settings.url} within {within_s:g} s"
        print(f"streamprim health: unhealthy: {why}", file=sys.stderr)
        return 1
    names = sorted(statuses) if trackers is None else trackers
    problems = [p for t in names if (p := _verdict(t, statuses.get(t), max_age))]
    if problems:
        for p in problems:
            print(f"streamprim health: unhealthy: {p}", file=sys.stderr)
        return 1
    for t in names:
        s = statuses[t]
        counters = ", ".join(
            f"{k} {s[k]}"
            for k in ("frames", "segments", "queue_depth")
            if isinstance(s.get(k), int) and not isinstance(s.get(k), bool)
        )
        print(f"{t}: online" + (f" ({counters})" if counters else ""))
    return 0


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from streamprim.cli._keys import BROKER_KEYS
    from streamprim.errors import ConfigError
    from streamprim.service.commands import resolve_from_args

    if not args.timeout > 0:
        raise ConfigError(f"--timeout: expected a positive number of seconds, got {args.timeout}")
    any_tracker = args.tracker == "+"
    if any_tracker:
        args.tracker = None
    if args.config is not None:
        args.config = str(args.config)
    cfg = resolve_from_args(args, (*BROKER_KEYS, "tracker.id"), os.environ)
    trackers = None if any_tracker else [t.id for t in cfg.trackers]
    settings = replace(cfg.broker, connect_timeout_s=min(float(args.timeout), 5.0))
    return asyncio.run(_check(settings, trackers, float(args.timeout), args.max_age))
