"""Serial faults are logged one by one (rate-limited), not only counted.

A real emulated FASTRAK (the in-process ``fastrak-sim://`` port) sends records with a BIT
letter (receiver out of the motion box) and truncated records; the live source leaves them
out, counts them, and says which and why in the log, at most 10 lines per 10 s.
"""

from __future__ import annotations

import asyncio
import logging

import pytest

from streamprim.publish.ratelimit import RateLimitedLog
from streamprim.service.sources import LiveSource


def test_flagged_and_rejected_records_are_logged_each(caplog: pytest.LogCaptureFixture) -> None:
    src = LiveSource(
        "fastrak-sim://faulty?stations=4&faults=oob@0.2:0.3,truncate=0.02",
        stations=4,
        tracker="arm1",
    )

    async def read() -> int:
        faults = 0
        loop = asyncio.get_running_loop()
        end = loop.time() + 2.0
        async for chunk in src.chunks():
            faults += chunk.faults
            if loop.time() > end:
                break
        return faults

    with caplog.at_level(logging.WARNING, logger="streamprim.service.sources"):
        faults = asyncio.run(read())
    lines = [r.getMessage() for r in caplog.records if "serial fault" in r.getMessage()]
    assert faults > 10
    assert any("flagged by the device: error/BIT letter 'x'" in ln for ln in lines), lines
    assert any("rejected by the decoder (" in ln for ln in lines), lines
    assert all(ln.startswith("tracker arm1: serial fault on fastrak-sim://") for ln in lines)
    assert 2 <= len(lines) <= 10  # within one 10 s window, the rest counted, not logged


def test_the_rate_limit_counts_what_it_holds_back(caplog: pytest.LogCaptureFixture) -> None:
    now = [0.0]
    rl = RateLimitedLog(logging.getLogger("t"), burst=3, interval_s=10.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="t"):
        for i in range(5):
            rl("fault %d", i)
        rl.hold(10)
        now[0] = 10.0
        rl("fault %d", 99)
    msgs = [r.getMessage() for r in caplog.records]
    assert msgs == ["fault 0", "fault 1", "fault 2", "fault 99 (and 12 more like it not logged)"]
    assert rl.events == 16
    assert rl.suppressed == 12
