"""Telemetry logs (``.tlog``): every MAVLink message, both directions, as ground stations write them.

The format is MAVProxy's and QGroundControl's: for each message, an 8-byte big-endian uint64 of
microseconds since the Unix epoch, then the raw MAVLink frame (signature included). pymavlink's
``mavutil.mavlink_connection(path)`` and ``mavlogdump.py`` read it back.
"""

from __future__ import annotations

import struct
import threading
from pathlib import Path
from types import TracebackType

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append-only tlog file; thread-safe; flushed at most every ``flush_every`` messages.

    Parameters
    ----------
    path : path
        File to create (parent directories are made).
    flush_every : int
        Messages between flushes, so a live ``cgvf inspect`` sees data while bounding syscalls.
    """

    def __init__(self, path: str | Path, flush_every: int = 50) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("ab")
        self._lock = threading.Lock()
        self._flush_every = max(1, flush_every)
        self._pending = 0
        self.count = 0

    def write(self, frame: bytes, unix_s: float) -> None:
        """Record one raw MAVLink frame seen (sent or received) at Unix time ``unix_s`` [s]."""
        with self._lock:
            if self._file.closed:
                return
            self._file.write(_STAMP.pack(int(unix_s * 1e6)) + bytes(frame))
            self.count += 1
            self._pending += 1
            if self._pending >= self._flush_every:
                self._file.flush()
                self._pending = 0

    def close(self) -> None:
        """Flush and close."""
        with self._lock:
            if not self._file.closed:
                self._file.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
