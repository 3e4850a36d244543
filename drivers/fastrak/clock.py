"""Clocks: the real monotonic clock, and a virtual one that tests and simulations advance.

Everything in the driver that needs time (read timestamps, the watchdog, backoff, the
emulator's 120 Hz cycle) takes a :class:`Clock`, so a test can run minutes of device time
in milliseconds without sleeping: a :class:`VirtualClock` jumps forward when something
waits on it.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    """Monotonic seconds, and a way to wait on them."""

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class SystemClock:
    """``time.monotonic``; ``sleep`` waits on an event so :meth:`interrupt` can cut it short."""

    def __init__(self) -> None:
        self._wake = threading.Event()

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self._wake.wait(seconds)
            self._wake.clear()

    def interrupt(self) -> None:
        """Wake a thread sleeping on this clock now."""
        self._wake.set()


class VirtualClock:
    """A clock that only moves when told to, or when someone sleeps on it.

    ``sleep(dt)`` advances the time by ``dt`` and returns at once, so code paced by this
    clock runs as fast as the CPU allows and gives the same result every time.
    """

    def __init__(self, start: float = 1000.0) -> None:
        self._t = float(start)
        self._lock = threading.Lock()

    def now(self) -> float:
        return self._t

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            with self._lock:
                self._t += seconds

    def advance(self, seconds: float) -> None:
        self.sleep(seconds)

    def set(self, t: float) -> None:
        with self._lock:
            if t < self._t:
                raise ValueError(f"a monotonic clock cannot go back (from {self._t} to {t})")
            self._t = float(t)


SYSTEM_CLOCK = SystemClock()
"""A shared system clock (its ``interrupt`` wakes every sleeper: give a component its own
:class:`SystemClock` when that matters)."""

__all__ = ["SYSTEM_CLOCK", "Clock", "SystemClock", "VirtualClock"]
