"""Swarm time: seconds since the run's epoch (docs/ARCHITECTURE.md, "Frames, units, time").

The epoch (a ``time.time()`` value) is fixed by the start barrier (``swarm.barrier``): the target
announces it once every process of the run is ready, and the others learn it at run time through
a :class:`PendingEpochClock`. ``--epoch`` given explicitly skips the barrier (tests, back-compat).
Every process then holds the same epoch, so their clocks agree to within the machine's (or the
machines') wall-clock agreement. Within a process the clock advances
with ``time.monotonic()`` from the wall-clock reading taken at construction, so an NTP step
mid-run cannot make swarm time jump or run backwards. Tests inject :class:`VirtualClock`.

Across machines the wall clocks differ, so the same epoch is a different instant on each. The
target announces the epoch, so its clock defines swarm time: an agent measures its offset to the
target's clock (``swarm.clock_sync.TargetClockFollower``) and :meth:`SwarmClock.discipline` applies
it. Before the agent runs a correction is a step; once it runs (:meth:`SwarmClock.hold_steps`) it
is slewed at ``SLEW_RATE``, so the clock never jumps and never runs backwards, and
:meth:`SwarmClock.reference_bound_s` bounds what is left (the slew still to go plus the
measurement's error).
"""

from __future__ import annotations

import math
import threading
import time
from typing import Protocol

RATE_BOUND = 1.0e-4
"""Bound on the relative rate of two machines' clocks [s/s]: crystal tolerance (tens of ppm) and
NTP/chrony frequency corrections of a disciplined clock (``swarm.clock_sync`` ages samples by it)."""

SLEW_RATE = 1.0e-4
"""Once a process runs, its clock's correction moves by at most this many seconds per second
[s/s]: as fast as two crystals drift apart (``RATE_BOUND``), so the discipline keeps up with
that while swarm time never jumps or runs backwards, and a peer's measurement of this clock
ages by at most this much more. Large corrections are made before the process runs."""


class Clock(Protocol):
    """What processes need from a clock: swarm time now, and a way to wait for a swarm time."""

    def now(self) -> float:
        """Swarm time [s]."""
        ...

    def sleep_until(self, t_s: float, stop: threading.Event | None = None) -> bool:
        """Wait until swarm time ``t_s`` [s]; False if ``stop`` was set first."""
        ...


SHORT_WAIT_S = 0.1
"""A wait of up to this long with a ``stop`` event is one ``time.sleep`` and then a look at the
event (:func:`wait_or_stop`): a control tick's sleep, 20-50 times a second, without the Python
condition variable that ``Event.wait`` runs; ``stop`` is then seen at most this late."""


def wait_or_stop(stop: threading.Event, seconds: float) -> bool:
    """Sleep ``seconds`` (> 0) unless ``stop`` is set first; True if it is set."""
    if seconds <= SHORT_WAIT_S:
        time.sleep(seconds)
        return stop.is_set()
    return stop.wait(seconds)


class _Disciplined:
    """Wall-clock reading advancing with ``time.monotonic()``, plus a correction toward a
    reference clock (the target's): what :class:`SwarmClock` and :class:`PendingEpochClock` share.

    :meth:`wall_now` is this machine's ``time.time()`` (with ``offset_s``), :meth:`reference_now`
    that plus the correction applied so far; swarm time is the latter minus the epoch. The
    correction's state is one tuple, replaced whole, so a reading in another thread never sees
    half an update.
    """

    epoch: float | None

    def _init_wall(self, offset_s: float) -> None:
        if not math.isfinite(offset_s):
            raise ValueError(f"clock_offset_s: must be a finite number of seconds, got {offset_s!r}")
        self.offset_s = float(offset_s)
        self._wall_base = time.time() - time.monotonic() + self.offset_s
        # (correction [s] at monotonic time mono, its target [s], monotonic() + offset = swarm
        # time when no slew runs (None before the epoch is known)); the correction moves from
        # its value at mono toward the target at SLEW_RATE
        self._state: tuple[float, float, float, float | None] = (0.0, time.monotonic(), 0.0, None)
        self._steps = True
        self._measured: tuple[float, float, float] | None = None
        """(monotonic time, correction [s], its error [s]) of the last measurement."""
        self._dlock = threading.Lock()
        self.corrections = 0
        """How many measurements moved the correction (a step before running, a slew after)."""

    def _correction(self, mono: float) -> float:
        c, c_mono, target, _ = self._state
        if c == target:
            return c
        room = SLEW_RATE * (mono - c_mono)
        return min(c + room, target) if target > c else max(c - room, target)

    def _set_state(self, corr_s: float, mono: float, target_s: float) -> None:
        offset = None if self.epoch is None else self._wall_base + corr_s - self.epoch
        self._state = (corr_s, mono, target_s, offset)

    def _swarm_now(self) -> float | None:
        """Swarm time now, None before the epoch is known."""
        mono = time.monotonic()
        c, c_mono, target, offset = self._state
        if offset is None:
            return None
        if c == target:
            return mono + offset
        room = SLEW_RATE * (mono - c_mono)
        corr = min(c + room, target) if target > c else max(c - room, target)
        return mono + offset + (corr - c)

    @property
    def correction_s(self) -> float:
        """The correction applied now [s] (added to this machine's wall clock)."""
        return self._correction(time.monotonic())

    def wall_now(self) -> float:
        """This machine's ``time.time()`` as the clock reads it [s since 1970], uncorrected (with
        ``offset_s``): what a measurement of the reference clock is taken against, so a
        measurement stays valid whatever the correction does after it."""
        return time.monotonic() + self._wall_base

    def reference_now(self) -> float:
        """:meth:`wall_now` plus the correction: this clock's estimate of the reference's time."""
        mono = time.monotonic()
        return mono + self._wall_base + self._correction(mono)

    def hold_steps(self) -> None:
        """From now on corrections are slewed, never stepped (call when the process starts to act)."""
        with self._dlock:
            self._steps = False

    def discipline(self, correction_s: float, error_s: float) -> bool:
        """A measurement: the reference clock reads ``correction_s`` ahead of :meth:`wall_now`,
        give or take ``error_s``. One within its error of the correction already aimed at changes
        nothing (correcting by that noise would move every stamp by it); a larger difference is
        stepped to before :meth:`hold_steps`, slewed to after. True if the aim moved."""
        if not (math.isfinite(correction_s) and math.isfinite(error_s) and error_s >= 0):
            raise ValueError(f"clock discipline: bad measurement {correction_s!r} +- {error_s!r}")
        with self._dlock:
            mono = time.monotonic()
            self._measured = (mono, correction_s, error_s)
            target = self._state[2]
            if abs(correction_s - target) <= error_s:
                return False
            current = self._correction(mono)
            self._set_state(correction_s if self._steps else current, mono, correction_s)
            self.corrections += 1
            return True

    def reference_bound_s(self) -> float | None:
        """How far this clock may be from the reference clock now [s] (None: never measured): the
        measured correction minus the one applied, the measurement's error, and what the two
        clocks may have drifted apart since. It covers a slew still under way and an offset left
        uncorrected for being within the error."""
        measured = self._measured
        if measured is None:
            return None
        mono = time.monotonic()
        t_measured, correction_s, error_s = measured
        return abs(correction_s - self._correction(mono)) + error_s + RATE_BOUND * (mono - t_measured)


class SwarmClock(_Disciplined):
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
        self.epoch = float(epoch)
        self._init_wall(offset_s)
        self._set_state(0.0, time.monotonic(), 0.0)

    def now(self) -> float:
        t = self._swarm_now()
        assert t is not None  # the epoch is known from construction
        return t

    def sleep_until(self, t_s: float, stop: threading.Event | None = None) -> bool:
        remaining = t_s - self.now()
        if stop is None:
            if remaining > 0:
                time.sleep(remaining)
            return True
        if remaining > 0:
            return not wait_or_stop(stop, remaining)
        return not stop.is_set()


UNKNOWN_EPOCH_S = 1.0e6
"""Before its epoch is known a :class:`PendingEpochClock` reads this far below zero, plus the
time since it was made: "before the epoch", monotonic, and never mistaken for a real swarm time."""


class StartTimeout(RuntimeError):
    """The start barrier did not fix an epoch within the configured time."""


class PendingEpochClock(_Disciplined):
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
    offset_s : float
        Added to every reading once the epoch is known, as :class:`SwarmClock`'s (tests of clocks
        that disagree).
    """

    def __init__(self, start_timeout_s: float = math.inf, offset_s: float = 0.0) -> None:
        if not start_timeout_s > 0:
            raise ValueError(f"start_timeout_s: must be > 0, got {start_timeout_s!r}")
        self.start_timeout_s = float(start_timeout_s)
        self._init_wall(offset_s)
        self._t0 = time.monotonic()
        self._known = threading.Event()
        self._lock = threading.Lock()
        self.epoch: float | None = None
        self._hold_at_epoch = False
        self.conflicts = 0

    @property
    def known(self) -> bool:
        return self._known.is_set()

    def hold_steps_once_known(self) -> None:
        """Slew, never step, from the moment the epoch is known (now, if it is): from then on
        peers may measure this clock (``swarm.clock_sync.OffsetEstimator.add`` rejects readings
        taken before), and a step would make their samples wrong."""
        with self._lock:
            self._hold_at_epoch = True
            if self.epoch is None:
                return
        self.hold_steps()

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
            with self._dlock:
                c, c_mono, target, _ = self._state
                self._set_state(c, c_mono, target)
                if self._hold_at_epoch:
                    self._steps = False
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
        t = self._swarm_now()
        if t is None:
            return time.monotonic() - self._t0 - UNKNOWN_EPOCH_S
        return t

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
            elif wait_or_stop(stop, remaining):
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
