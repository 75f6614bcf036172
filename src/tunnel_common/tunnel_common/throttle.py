"""Throttled warnings: a problem that repeats (a malformed message at 30 Hz) is reported at most once
per period for each kind, never once per occurrence, and never silently dropped the first time."""

from __future__ import annotations

import math
import time
from collections.abc import Callable


class WarningThrottle:
    """``warn(key, text)`` emits ``text`` unless a warning of the same ``key`` was emitted less than
    ``period`` seconds ago (``math.inf``: once per key). The clock is injectable for tests."""

    def __init__(self, emit: Callable[[str], None], period: float,
                 clock: Callable[[], float] = time.monotonic):
        if not period > 0:
            raise ValueError(f"the warning period must be > 0 (got {period})")
        self._emit = emit
        self.period = period
        self._clock = clock
        self._last: dict[str, float] = {}
        self.suppressed = 0  # warnings not emitted because of the throttle

    def warn(self, key: str, text: str) -> bool:
        """Emit ``text`` if its kind is due; True when it was emitted."""
        now = self._clock()
        last = self._last.get(key)
        if last is not None and (math.isinf(self.period) or now - last < self.period):
            self.suppressed += 1
            return False
        self._last[key] = now
        self._emit(text)
        return True
