"""Swarm time: seconds since the run's epoch (docs/ARCHITECTURE.md, "Frames, units, time").

Every process gets the same ``--epoch`` (a ``time.time()`` value chosen by the launcher), so their
clocks agree to within the machine's wall-clock agreement. Within a process the clock advances
with ``time.monotonic()`` from the wall-clock reading taken at construction, so an NTP step
mid-run cannot make swarm time jump or run backwards. Tests inject :class:`VirtualClock`.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Protocol


class Clock(Protocol):
    """What processes need from a clock: swarm time now, and a way to wait for a swarm time."""

    def now(self) -> float:
        """Swarm time [s]."""
        ...

    def sleep_until(self, t_s: float, stop: threading.Event | None = None) -> bool:
        """Wait until swarm time ``t_s`` [s]; False if ``stop`` was set first."""
        ...


class SwarmClock:
    """Real swarm time ``t = time.time() - epoch`` [s], advancing monotonically.

    Parameters
    ----------
    epoch : float
        Wall-clock time (``time.time()``, seconds since 1970) that is swarm time zero.
    offset_s : float
        Added to every reading [s]: stands for a machine whose wall clock is that far ahead
        (negative: behind), so tests can give one process a wrong clock (issue 9, clocks).
    """

    def __init__(self, epoch: float, offset_s: float = 0.0) -> None:
        if not math.isfinite(epoch):
            raise ValueError(f"epoch: must be a finite time.time() value, got {epoch!r}")
        if not math.isfinite(offset_s):
            raise ValueError(f"clock_offset_s: must be a finite number of seconds, got {offset_s!r}")
        self.epoch = float(epoch)
        self.offset_s = float(offset_s)
        self._offset = time.time() - self.epoch - time.monotonic() + self.offset_s

    def now(self) -> float:
        return time.monotonic() + self._offset

    def sleep_until(self, t_s: float, stop: threading.Event | None = None) -> bool:
        remaining = t_s - self.now()
        if stop is None:
            if remaining > 0:
                time.sleep(remaining)
            return True
        if remaining > 0:
            return not stop.wait(remaining)
        return not stop.is_set()


class VirtualClock:
    """A clock that only moves when told to (tests); ``sleep_until`` jumps to the time asked for."""

    def __init__(self, t0_s: float = 0.0) -> None:
        self._t = float(t0_s)
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    def advance(self, dt_s: float) -> float:
        """Move forward by ``dt_s`` >= 0 [s]; returns the new time."""
        if not dt_s >= 0:
            raise ValueError(f"dt_s: must be >= 0, got {dt_s!r}")
        with self._lock:
            self._t += dt_s
            return self._t

    def sleep_until(self, t_s: float, stop: threading.Event | None = None) -> bool:
        if stop is not None and stop.is_set():
            return False
        with self._lock:
            self._t = max(self._t, t_s)
        return True
