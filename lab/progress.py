"""A live progress line for long commands (``cgvf sim``, the launcher, sweeps).

On a terminal the line is rewritten in place (carriage return, padded to erase the previous
text) at most every ``tty_interval_s``; into a file or pipe - CI logs, a parent process -
a full line is written every ``log_interval_s`` so logs stay readable. The clock is
injected so tests decide when an update is due.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO


class ProgressLine:
    """One status line, updated in place on a TTY and throttled elsewhere.

    Parameters
    ----------
    stream : where to write (default ``sys.stderr``).
    clock : monotonic seconds, injected for tests.
    tty : force terminal behaviour on or off; default ``stream.isatty()``.
    tty_interval_s : minimum time between in-place redraws [s].
    log_interval_s : minimum time between lines when not a terminal [s].
    """

    def __init__(
        self,
        stream: TextIO | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        tty: bool | None = None,
        tty_interval_s: float = 0.1,
        log_interval_s: float = 5.0,
    ) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.clock = clock
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty()) if tty is None else tty
        self.interval_s = tty_interval_s if self.tty else log_interval_s
        self._last_write: float | None = None
        self._width = 0
        self._pending: str | None = None

    def update(self, text: str) -> bool:
        """Show ``text`` if an update is due; returns whether it was written."""
        now = self.clock()
        self._pending = text
        if self._last_write is not None and now - self._last_write < self.interval_s:
            return False
        self._write(text)
        self._last_write = now
        return True

    def _write(self, text: str) -> None:
        if self.tty:
            pad = max(self._width - len(text), 0)
            self.stream.write("\r" + text + " " * pad)
            self._width = len(text)
        else:
            self.stream.write(text + "\n")
        self._pending = None
        self.stream.flush()

    def finish(self, text: str | None = None) -> None:
        """Write the final state (``text`` or the last update not yet shown) and end the line."""
        final = text if text is not None else self._pending
        if final is not None:
            self._write(final)
        if self.tty and self._width:
            self.stream.write("\n")
            self.stream.flush()
        self._width = 0
