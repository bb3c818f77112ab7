"""Time sources for the emulated controller.

Owns: the one small clock interface the emulator reads time from (``now()`` in seconds,
``sleep(dt_s)`` to let time pass) and its two implementations: ``MonotonicClock`` (real time,
for the pty server) and ``VirtualClock`` (time moves only when told to, so tests run faster
than real time and give the same result on every run). Must never: read the wall clock
(``time.time``), which can be stepped by an hour under a running robot.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    """What the controller and its transports need from a time source."""

    def now(self) -> float:
        """Seconds on a monotonic scale; only differences are meaningful."""

    def sleep(self, dt_s: float) -> None:
        """Let ``dt_s`` seconds pass (really, or by advancing virtual time)."""


class MonotonicClock:
    """Real time from ``time.monotonic``."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, dt_s: float) -> None:
        if dt_s > 0:
            time.sleep(dt_s)


class VirtualClock:
    """Time that advances only through ``advance`` (or ``sleep``, which is the same).

    Starts at ``start_s``. Thread-safe, because a test thread may advance it while a
    transport reads it.
    """

    def __init__(self, start_s: float = 0.0) -> None:
        self._now_s = float(start_s)
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._now_s

    def advance(self, dt_s: float) -> float:
        """Move time forward by ``dt_s`` seconds and return the new time.

        Raises ``ValueError`` for a negative step: monotonic time never runs backwards.
        """
        if dt_s < 0:
            raise ValueError(f"virtual time cannot run backwards (asked to advance by {dt_s} s)")
        with self._lock:
            self._now_s += dt_s
            return self._now_s

    def sleep(self, dt_s: float) -> None:
        if dt_s > 0:
            self.advance(dt_s)
