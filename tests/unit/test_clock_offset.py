"""``SwarmClock(offset_s=...)``: a process whose clock is off by a known amount (issue 9, clocks)."""

from __future__ import annotations

import math
import threading
import time

import pytest

from swarm.clock import SHORT_WAIT_S, SwarmClock, wait_or_stop


def test_offset_shifts_every_reading() -> None:
    epoch = time.time()
    plain, ahead, behind = (
        SwarmClock(epoch),
        SwarmClock(epoch, offset_s=0.5),
        SwarmClock(epoch, offset_s=-0.25),
    )
    t = plain.now()
    assert ahead.now() - t == pytest.approx(0.5, abs=0.02)
    assert behind.now() - t == pytest.approx(-0.25, abs=0.02)


def test_sleep_until_waits_for_the_offset_clock() -> None:
    clock = SwarmClock(time.time(), offset_s=10.0)
    assert clock.sleep_until(clock.now() - 1.0)  # already past on the offset clock: no wait
    assert clock.now() > 9.0


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_bad_offset_names_the_field(bad: float) -> None:
    with pytest.raises(ValueError, match="^clock_offset_s:"):
        SwarmClock(time.time(), offset_s=bad)


def test_a_short_wait_sleeps_and_a_long_one_ends_when_stopped() -> None:
    stop = threading.Event()
    started = time.monotonic()
    assert wait_or_stop(stop, 0.02) is False and time.monotonic() - started >= 0.02
    stop.set()
    assert wait_or_stop(stop, 0.01) is True  # a short wait still ends with what stop says
    stop.clear()
    threading.Timer(0.05, stop.set).start()
    started = time.monotonic()
    assert wait_or_stop(stop, 30.0) is True
    assert time.monotonic() - started < 30.0 - SHORT_WAIT_S  # the long wait was the event's
