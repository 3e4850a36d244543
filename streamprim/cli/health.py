"""Exit 0 if a tracker's daemon is online, according to its retained MQTT status.

The daemon publishes streamprim/<tracker>/status (retained): "online" once connected,
refreshed every few seconds with its counters, and "offline" when it stops (also as its
MQTT last will, so a crash shows too). This command connects to the broker, reads that
retained status, and exits 0 if it says online, 1 otherwise with one line saying why.
It is the health check of the Docker image, and a probe for any supervisor.

  streamprim health --broker mqtt://localhost:1883 --tracker arm1

With --tracker + every tracker that has a retained status must be online. --max-age S
also fails an online status older than S seconds (a daemon that hangs while its
connection stays up); leave it out when the broker host's clock may differ from this one.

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
from typing import TYPE_CHECKING, Any, cast

if TYPE_CHECKING:
    from streamprim.publish.subscriber import Event

HELP = "check a daemon's retained MQTT status: exit 0 if online (for health checks)"
ORDER = 95
DEFAULT_BROKER = "mqtt://localhost:1883"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--broker",
        default=None,
        metavar="URL",
        help="MQTT broker, mqtt://[user:pass@]host[:port] or mqtts://... "
        f"(default: $STREAMPRIM_BROKER, else {DEFAULT_BROKER})",
    )
    p.add_argument(
        "--tracker",
        default=None,
        metavar="ID",
        help="tracker id, or + for every tracker with a status "
        "(default: $STREAMPRIM_TRACKER, else +)",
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


def _verdict(tracker: str, status: dict[str, Any], max_age: float | None) -> str | None:
    """None if healthy, else why not."""
    state = status.get("state")
    age = _age(status)
    if state != "online":
        since = f" ({age:.0f} s ago)" if age is not None else ""
        return f"tracker {tracker!r} is {state}{since}"
    if max_age is not None and age is not None and age > max_age:
        return f"tracker {tracker!r}: last online status is {age:.0f} s old (--max-age {max_age:g})"
    return None


async def _check(broker_url: str, tracker: str, within_s: float, max_age: float | None) -> int:
    from streamprim.errors import BrokerError
    from streamprim.publish.broker import BrokerSettings
    from streamprim.publish.subscriber import ConnectionEvent, StatusEvent, Subscriber

    settings = BrokerSettings.from_url(broker_url, connect_timeout_s=min(within_s, 5.0))
    sub = Subscriber(settings, tracker=tracker, kinds=("status",), backoff_max_s=0.5)
    statuses: dict[str, dict[str, Any]] = {}
    connected = False
    # Retained messages arrive right after the subscription; for "+" wait this long after
    # the first one for the others.
    grace_s = 0.3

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
                    statuses[ev.topic.tracker] = ev.status
                    if tracker != "+":
                        return
                    if first_at is None:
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
    if not statuses:
        if not connected:
            why = f"cannot reach the broker {settings.url} within {within_s:g} s"
        else:
            who = "any tracker" if tracker == "+" else f"tracker {tracker!r}"
            why = (
                f"no retained status from {who} on {settings.url} within {within_s:g} s "
                "(has its daemon ever connected to this broker?)"
            )
        print(f"streamprim health: unhealthy: {why}", file=sys.stderr)
        return 1
    problems = [p for t, s in sorted(statuses.items()) if (p := _verdict(t, s, max_age))]
    if problems:
        for p in problems:
            print(f"streamprim health: unhealthy: {p}", file=sys.stderr)
        return 1
    for t, s in sorted(statuses.items()):
        counters = ", ".join(f"{k} {s[k]}" for k in ("frames", "segments", "queue_depth") if k in s)
        print(f"{t}: online" + (f" ({counters})" if counters else ""))
    return 0


def run(args: argparse.Namespace) -> int:
    from streamprim.errors import ConfigError
    from streamprim.messages import validate_tracker_id

    broker = args.broker or os.environ.get("STREAMPRIM_BROKER") or DEFAULT_BROKER
    tracker = args.tracker or os.environ.get("STREAMPRIM_TRACKER") or "+"
    if tracker != "+":
        validate_tracker_id(tracker)
    if not args.timeout > 0:
        raise ConfigError(f"--timeout: expected a positive number of seconds, got {args.timeout}")
    return asyncio.run(_check(broker, tracker, float(args.timeout), args.max_age))
