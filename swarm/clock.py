"""Swarm time: seconds since the run's epoch (docs/ARCHITECTURE.md, "Frames, units, time").

The epoch (a ``time.time()`` value) is fixed by the start barrier (``swarm.barrier``): the target
announces it once every process of the run is ready, and the others learn it at run time through
a :class:`PendingEpochClock`. ``--epoch`` given explicitly skips the barrier (tests, back-compat).
Every process then holds the same epoch, so their clocks agree to within the machine's (or the
machines') wall-clock agreement. Within a process the clock advances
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
    """

    def __init__(self, epoch: float) -> None:
        if not math.isfinite(epoch):
            raise ValueError(f"epoch: must be a finite time.time() value, got {epoch!r}")
        self.epoch = float(epoch)
        self._offset = time.time() - self.epoch - time.monotonic()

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


UNKNOWN_EPOCH_S = 1.0e6
"""Before its epoch is known a :class:`PendingEpochClock` reads this far below zero, plus the
time since it was made: "before the epoch", monotonic, and never mistaken for a real swarm time."""


class StartTimeout(RuntimeError):
    """The start barrier did not fix an epoch within the configured time."""


class PendingEpochClock:
    """Swarm time whose epoch is learnt while the process runs (the start barrier).

    Until :meth:`set_epoch`, :meth:`now` is ``-UNKNOWN_EPOCH_S`` plus the seconds since
    construction: every pre-epoch loop (announce the initial state, wait) runs unchanged, and no
    timestamp of that time can pass for one after the epoch. Once set, it is a :class:`SwarmClock`.
    The first epoch wins; a different later one is counted in ``conflicts`` and ignored, so a
    second announcer cannot move time under a running process.

    Parameters
    ----------
    start_timeout_s : float
        :meth:`check_start` raises :class:`StartTimeout` when the epoch is still unknown this long
        after construction [s].
    """

    def __init__(self, start_timeout_s: float = math.inf) -> None:
        if not start_timeout_s > 0:
            raise ValueError(f"start_timeout_s: must be > 0, got {start_timeout_s!r}")
        self.start_timeout_s = float(start_timeout_s)
        self._t0 = time.monotonic()
        self._offset: float | None = None
        self._known = threading.Event()
        self._lock = threading.Lock()
        self.epoch: float | None = None
        self.conflicts = 0

    @property
    def known(self) -> bool:
        return self._known.is_set()

    def set_epoch(self, epoch: float) -> bool:
        """Fix the epoch (``time.time()`` of swarm time 0); True if this call fixed it."""
        if not math.isfinite(epoch):
            raise ValueError(f"epoch: must be a finite time.time() value, got {epoch!r}")
        with self._lock:
            if self.epoch is not None:
                if epoch != self.epoch:
                    self.conflicts += 1
                return False
            self.epoch = float(epoch)
            self._offset = time.time() - self.epoch - time.monotonic()
        self._known.set()
        return True

    def wait_epoch(self, timeout_s: float | None = None, stop: threading.Event | None = None) -> bool:
        """Block until the epoch is known (True), ``timeout_s`` passes or ``stop`` is set (False)."""
        deadline = math.inf if timeout_s is None else time.monotonic() + timeout_s
        while not self._known.is_set():
            if stop is not None and stop.is_set():
                return False
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self._known.wait(min(remaining, 0.05))
        return True

    def waited_s(self) -> float:
        """Seconds since construction (how long this process has waited for the barrier so far)."""
        return time.monotonic() - self._t0

    def check_start(self) -> None:
        """Raise :class:`StartTimeout` if the epoch is unknown after ``start_timeout_s``."""
        if not self._known.is_set() and self.waited_s() > self.start_timeout_s:
            raise StartTimeout(
                f"start barrier: no epoch announced within {self.start_timeout_s:g} s "
                "(is the target running, and are all the processes it waits for?)"
            )

    def now(self) -> float:
        offset = self._offset
        if offset is None:
            return time.monotonic() - self._t0 - UNKNOWN_EPOCH_S
        return time.monotonic() + offset

    def sleep_until(self, t_s: float, stop: threading.Event | None = None) -> bool:
        # Before the epoch is known, waking when it is learnt matters more than the exact
        # deadline: wait in short slices.
        while True:
            remaining = t_s - self.now()
            if remaining <= 0:
                return not (stop is not None and stop.is_set())
            if not self.known:
                remaining = min(remaining, 0.05)
            if stop is None:
                time.sleep(remaining)
            elif stop.wait(remaining):
                return False
            if self.known and t_s - self.now() <= 0:
                return True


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
