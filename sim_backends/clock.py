"""Clocks for the simulated rig: real time, or modelled time that a ``sleep`` advances at once.

``now()`` measures intervals (monotonic for the real clock); ``wall()`` gives
POSIX seconds for timestamps.  A ``SimClock`` started at ``time.time()``
keeps POSIX-like time, so its ``now()`` and ``wall()`` agree.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float: ...

    def sleep(self, dt: float) -> None: ...

    def wall(self) -> float: ...


class RealClock:
    """Wall time: monotonic ``now()``, POSIX ``wall()``."""

    def now(self) -> float:
        return time.monotonic()

    def wall(self) -> float:
        return time.time()

    def sleep(self, dt: float) -> None:
        if dt > 0:
            time.sleep(dt)


class SimClock:
    """Modelled time: ``sleep`` advances time instantly.  Thread-safe."""

    def __init__(self, start: float = 0.0):
        self._t = float(start)
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    wall = now

    def sleep(self, dt: float) -> None:
        if dt > 0:
            self.advance(dt)

    def advance(self, dt: float) -> None:
        with self._lock:
            self._t += float(dt)

    def advance_to(self, t: float) -> None:
        """Time is at least ``t`` (two threads waiting for their own ends overlap, not add up)."""
        with self._lock:
            self._t = max(self._t, float(t))
