"""Warnings about what arrives from outside, one by one but rate-limited.

A hostile publisher or a noisy serial line can produce thousands of faults a second; each
is worth a log line with what was wrong, but not thousands of them. :class:`RateLimitedLog`
logs each event until ``burst`` lines were written within ``interval_s``, then holds the
rest back and says how many it held back with the next line it writes.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable


class RateLimitedLog:
    """Log ``burst`` lines per ``interval_s`` at most; count the rest (``suppressed``)."""

    def __init__(
        self,
        logger: logging.Logger,
        *,
        level: int = logging.WARNING,
        burst: int = 10,
        interval_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.logger = logger
        self.level = level
        self.burst = burst
        self.interval_s = interval_s
        self.clock = clock
        self.events = 0
        self.suppressed = 0  # held back in total
        self._window_start = -float("inf")
        self._in_window = 0
        self._held = 0  # held back since the last line written

    def hold(self, n: int) -> None:
        """Count ``n`` more events without logging them (said with the next line)."""
        self.events += n
        self._held += n
        self.suppressed += n

    def __call__(self, msg: str, *args: object) -> bool:
        """Count one event; log it unless the limit is reached. True if it was logged."""
        self.events += 1
        now = self.clock()
        if now - self._window_start >= self.interval_s:
            self._window_start = now
            self._in_window = 0
        if self._in_window >= self.burst:
            self._held += 1
            self.suppressed += 1
            return False
        self._in_window += 1
        if self._held:
            msg = f"{msg} (and {self._held} more like it not logged)"
            self._held = 0
        self.logger.log(self.level, msg, *args)
        return True
