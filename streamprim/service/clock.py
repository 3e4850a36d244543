"""Injected clocks and pacing: replay and live share one path; only the pacing differs.

A :class:`Pacer` maps device time to wall time at ``speed`` times real time and sleeps on an
injected :class:`Clock` until each chunk is due. ``speed=None`` (``--speed max``) never
sleeps at all. Tests inject a :class:`ManualClock`, which advances instantly when slept on
and records each sleep, so pacing is checked without waiting.
"""

from __future__ import annotations

import asyncio
import math
import time
from typing import Protocol

from streamprim.errors import ConfigError


class Clock(Protocol):
    def monotonic(self) -> float:
        """Seconds, monotonic."""

    async def sleep(self, seconds: float) -> None:
        """Wait ``seconds`` (> 0)."""


class SystemClock:
    """The real clock: ``time.monotonic`` and ``asyncio.sleep``."""

    def monotonic(self) -> float:
        return time.monotonic()

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(seconds)


class ManualClock:
    """A virtual clock for tests: ``sleep`` advances it at once and logs the request."""

    def __init__(self, start: float = 0.0) -> None:
        self.now = start
        self.sleeps: list[float] = []

    def monotonic(self) -> float:
        return self.now

    async def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += seconds
        await asyncio.sleep(0)


def parse_speed(text: str | float | None) -> float | None:
    """``"1"``, ``"N"`` (a positive number) or ``"max"`` (None: no pacing at all)."""
    if text is None:
        return 1.0
    if isinstance(text, str) and text.strip().lower() == "max":
        return None
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(
            f"--speed: expected a positive number (1 = real time) or 'max', got {text!r}"
        ) from None
    if not (math.isfinite(v) and v > 0):
        raise ConfigError(f"--speed: expected a positive number or 'max', got {text!r}")
    return v


class Pacer:
    """Holds each chunk back until ``origin + (t_device - t0) / speed`` on ``clock``."""

    def __init__(self, speed: float | None, clock: Clock | None = None) -> None:
        self.speed = speed
        self.clock = clock if clock is not None else SystemClock()
        self._origin: tuple[float, float] | None = None  # (device t0, clock t0)
        self.slept_s = 0.0

    def reset(self) -> None:
        """Start a new stream (its first chunk is due at once)."""
        self._origin = None

    def start(self, t_device: float) -> None:
        """Anchor the stream: device time ``t_device`` is now."""
        self._origin = (t_device, self.clock.monotonic())

    async def wait_until(self, t_device: float) -> None:
        if self.speed is None:
            return
        now = self.clock.monotonic()
        if self._origin is None:
            self._origin = (t_device, now)
            return
        t0, w0 = self._origin
        due = w0 + (t_device - t0) / self.speed
        if due > now:
            self.slept_s += due - now
            await self.clock.sleep(due - now)
