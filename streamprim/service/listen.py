"""``streamprim listen``: print segments and status changes as they arrive."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import sys
from collections import OrderedDict
from typing import IO

from streamprim.messages import validate_tracker_id
from streamprim.publish.broker import BrokerSettings
from streamprim.publish.subscriber import ConnectionEvent, SegmentEvent, StatusEvent, Subscriber
from streamprim.service.daemon import stop_on_signals
from streamprim.service.listeners import TABLE_HEADER, format_row

log = logging.getLogger(__name__)


def _is_count(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 10**18


def _status_line(ev: StatusEvent) -> str:
    s = ev.status
    counters = ", ".join(
        f"{k}={s[k]}"
        for k in ("frames", "segments", "serial_faults", "queue_depth")
        if _is_count(s.get(k))  # a status from a stranger may hold anything
    )
    return f"# {ev.topic.tracker} {ev.state}" + (f" ({counters})" if counters else "")


async def listen(
    broker: BrokerSettings,
    *,
    tracker: str = "+",
    json_lines: bool = False,
    client_id: str | None = None,
    count: int | None = None,
    seconds: float | None = None,
    show_status: bool = True,
    share: str | None = None,
    out: IO[str] | None = None,
) -> int:
    """Print until SIGINT/SIGTERM, ``count`` segments or ``seconds``; returns 0."""
    out = out if out is not None else sys.stdout
    if tracker != "+":
        validate_tracker_id(tracker)
    sub = Subscriber(
        broker, tracker=tracker, kinds=("segment", "status"), client_id=client_id, share=share
    )
    stop = asyncio.Event()
    # each tracker's last state shown, for at most 4096 trackers (whatever ids a stranger
    # publishes statuses under, the memory stays bounded)
    state: OrderedDict[str, str] = OrderedDict()
    n = 0
    header = False

    async def consume() -> None:
        nonlocal n, header
        async for ev in sub.events():
            if isinstance(ev, SegmentEvent):
                if json_lines:
                    out.write(ev.message.to_json() + "\n")
                else:
                    if not header:
                        out.write(TABLE_HEADER + "\n")
                        header = True
                    out.write(format_row(ev.message) + "\n")
                out.flush()
                n += 1
                if count is not None and n >= count:
                    return
            elif isinstance(ev, StatusEvent) and show_status:
                if state.get(ev.topic.tracker) != ev.state:
                    state[ev.topic.tracker] = ev.state
                    state.move_to_end(ev.topic.tracker)
                    if len(state) > 4096:
                        state.popitem(last=False)
                    if json_lines:
                        out.write(json.dumps(ev.status) + "\n")
                    else:
                        out.write(_status_line(ev) + "\n")
                    out.flush()
            elif isinstance(ev, ConnectionEvent) and not ev.connected:
                log.warning("lost the broker (%s); reconnecting", ev.reason)

    with stop_on_signals(stop):
        task = asyncio.ensure_future(consume())
        stopper = asyncio.ensure_future(stop.wait())
        try:
            await asyncio.wait(
                {task, stopper}, timeout=seconds, return_when=asyncio.FIRST_COMPLETED
            )
        finally:
            stopper.cancel()
            if not task.done():
                task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task  # re-raises a BrokerError (refused credentials)
    if sub.malformed:
        log.warning("skipped %d malformed messages", sub.malformed)
    return 0
