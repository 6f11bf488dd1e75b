"""A vehicle's own time stamps mapped onto the bridge's clock.

LOCAL_POSITION_NED carries ``time_boot_ms``: when the vehicle's estimate was valid, on the vehicle's
clock. Stamping a pose with the time the bridge *processed* the datagram instead dates it too late
by however long it waited in the socket buffer while the bridge was busy; the agent then
extrapolates a stale position as if it were fresh, and the vehicle's reported x jumps backwards by
speed x wait (a busy 2-core machine does this to the bridge for tens of milliseconds at a time).

The map: every datagram gives ``t_local - boot_s`` = (the clocks' offset) + (that datagram's
latency), and latency >= 0, so the smallest value over a recent window is the offset plus the
smallest latency seen: a pose is dated ``boot_s + that minimum``, never later than it was processed
and late only by the best latency of the window (loopback: tens of microseconds). The window keeps
following clocks that drift apart (a real vehicle's oscillator, ppm); a vehicle clock that jumps
backwards (a reboot, or time_boot_ms wrapping after 49.7 days) starts the map afresh.
"""

from __future__ import annotations

from collections import deque

WINDOW_S = 10.0
"""How long a latency sample counts towards the minimum [s of the bridge's clock]."""

REBOOT_BACKWARDS_S = 0.5
"""A time_boot_ms this far behind the last one is a new boot of the vehicle, not reordering [s]."""


class VehicleTime:
    """Maps one vehicle's ``time_boot_ms`` onto the bridge's clock (see the module docstring)."""

    def __init__(self, window_s: float = WINDOW_S) -> None:
        if not window_s > 0:
            raise ValueError(f"window_s: must be > 0, got {window_s!r}")
        self.window_s = float(window_s)
        # (t_local, offset) with offsets increasing from the left: the left end is the minimum
        self._window: deque[tuple[float, float]] = deque()
        self._last_boot_s: float | None = None
        self.resets = 0

    def stamp(self, time_boot_ms: int, t_local: float) -> float:
        """The bridge-clock time at which a message stamped ``time_boot_ms`` was valid, given that
        it was processed at ``t_local``; always <= ``t_local``."""
        boot_s = time_boot_ms / 1000.0
        if self._last_boot_s is not None and boot_s < self._last_boot_s - REBOOT_BACKWARDS_S:
            self._window.clear()
            self.resets += 1
        self._last_boot_s = boot_s
        offset = t_local - boot_s
        window = self._window
        while window and window[-1][1] >= offset:
            window.pop()
        window.append((t_local, offset))
        while window[0][0] < t_local - self.window_s:
            window.popleft()
        return min(boot_s + window[0][1], t_local)
