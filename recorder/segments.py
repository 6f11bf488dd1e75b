"""The recorder's segment log: every payload it receives, on disk as it arrives.

One append-only file, ``DIR/segments/record.seg``, of length-prefixed, checksummed records::

    header  magic b"CGVR" | body length u32 | crc32(body) u32          (little-endian)
    body    stream u8 | life u16 | t_receive_s f64 | key length u16 | key (UTF-8) | payload

``stream`` is one of :data:`STREAMS` (the Zenoh payload exactly as received, undecoded: decoding
happens when the log is replayed, so the callbacks stay as cheap as before) or ``life``, the
first record a recorder process writes (a JSON payload naming its pid and start time).
``life`` counts recorder processes that wrote to the directory, 0 for the first; a restarted
recorder appends with the next number, so a reader knows where one life ended and the next began.

Robust to ``kill -9`` mid-write: a reader stops at the first record whose header or body is
cut short, whose magic is wrong or whose checksum does not match, and reports the bytes it
ignored (:attr:`SegmentReader.torn_bytes`). A writer opening an existing log truncates such a
torn tail first, so what it appends stays readable.

Data reaches the operating system at each :meth:`SegmentWriter.flush` (the recorder flushes at
least every :data:`FLUSH_INTERVAL_S`), which is what survives the process being killed; the
machine losing power is not covered (no fsync per flush).
"""

from __future__ import annotations

import fcntl
import json
import os
import struct
import threading
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from swarm.rundir import SEGMENT_LOG_FILE as LOG_FILE
from swarm.rundir import SEGMENTS_CLOSED_FILE as CLOSED_FILE
from swarm.rundir import SEGMENTS_DIR

MAGIC = b"CGVR"
_HEADER = struct.Struct("<4sII")
_BODY_HEAD = struct.Struct("<BHdH")
MAX_BODY_BYTES = 1 << 24
"""A length beyond this is a corrupt header, not a record (Zenoh payloads here are < 1 MB)."""

STREAMS = ("diag", "target", "omega", "stats")
LIFE = "life"
_CODES = {name: code for code, name in enumerate((*STREAMS, LIFE))}
_NAMES = {code: name for name, code in _CODES.items()}

FLUSH_INTERVAL_S = 0.5
"""The recorder flushes the log at least this often: data on disk within a second."""


@dataclass(frozen=True)
class Record:
    """One logged payload: its stream, the recorder life that heard it, swarm time at reception."""

    stream: str
    life: int
    t_receive_s: float
    key: str
    payload: bytes


def encode(record: Record) -> bytes:
    """The bytes of one record (header and body)."""
    key = record.key.encode("utf-8")
    body = _BODY_HEAD.pack(_CODES[record.stream], record.life, record.t_receive_s, len(key)) + key
    body += record.payload
    return _HEADER.pack(MAGIC, len(body), zlib.crc32(body)) + body


class SegmentReader:
    """Iterate a log's intact records; after iterating, :attr:`valid_bytes` and :attr:`torn_bytes`
    say where the intact prefix ends and how much was ignored after it."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.valid_bytes = 0
        self.torn_bytes = 0
        self.records_read = 0

    def __iter__(self) -> Iterator[Record]:
        self.valid_bytes = self.torn_bytes = self.records_read = 0
        if not self.path.exists():
            return
        size = self.path.stat().st_size
        with self.path.open("rb") as handle:
            while True:
                record = self._next(handle)
                if record is None:
                    break
                self.valid_bytes = handle.tell()
                self.records_read += 1
                yield record
        self.torn_bytes = size - self.valid_bytes

    @staticmethod
    def _next(handle: BinaryIO) -> Record | None:
        header = handle.read(_HEADER.size)
        if len(header) < _HEADER.size:
            return None
        magic, length, crc = _HEADER.unpack(header)
        if magic != MAGIC or not _BODY_HEAD.size <= length <= MAX_BODY_BYTES:
            return None
        body = handle.read(length)
        if len(body) < length or zlib.crc32(body) != crc:
            return None
        code, life, t_receive_s, key_length = _BODY_HEAD.unpack_from(body)
        start = _BODY_HEAD.size
        if code not in _NAMES or start + key_length > length:
            return None
        try:
            key = body[start : start + key_length].decode("utf-8")
        except UnicodeDecodeError:
            return None
        return Record(_NAMES[code], life, t_receive_s, key, body[start + key_length :])


class SegmentLogBusy(RuntimeError):
    """Another live process holds the segment log of this run directory."""


def writer_alive(run_dir: str | Path) -> bool:
    """Whether a live recorder holds the log of ``run_dir`` (the directory is being recorded)."""
    path = log_path(run_dir)
    try:
        with path.open("rb") as handle:
            try:
                fcntl.flock(handle.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)
    except FileNotFoundError:
        return False
    return False


class SegmentWriter:
    """Append records to ``directory/segments/record.seg``, thread-safe, buffered in a fixed buffer.

    Opening an existing log (a restarted recorder) truncates a torn tail, takes the next life
    number and removes :data:`CLOSED_FILE`: the directory is a recording in progress again.
    """

    def __init__(self, run_dir: str | Path) -> None:
        self.directory = Path(run_dir) / SEGMENTS_DIR
        self.directory.mkdir(parents=True, exist_ok=True)
        self.path = self.directory / LOG_FILE
        self._file = self.path.open("ab")
        try:
            # Two writers would interleave their records. The kernel drops the lock with the
            # process, however it dies, so a killed recorder never blocks its restart.
            fcntl.flock(self._file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._file.close()
            raise SegmentLogBusy(f"{self.path}: another recorder is writing this run directory") from None
        reader = SegmentReader(self.path)
        lives = [record.life for record in reader if record.stream == LIFE]
        self.truncated_bytes = reader.torn_bytes
        self.life = max(lives) + 1 if lives else 0
        (self.directory / CLOSED_FILE).unlink(missing_ok=True)
        os.truncate(self.path, reader.valid_bytes)  # appends (O_APPEND) then follow the intact prefix
        self._lock = threading.Lock()
        self._last_flush_s = time.monotonic()
        started = {"pid": os.getpid(), "unix_s": time.time(), "truncated_bytes": self.truncated_bytes}
        self.append(LIFE, "", json.dumps(started).encode("utf-8"), 0.0)
        self.flush()

    def append(self, stream: str, key: str, payload: bytes, t_receive_s: float) -> None:
        data = encode(Record(stream, self.life, t_receive_s, key, payload))
        with self._lock:
            self._file.write(data)

    def flush(self) -> None:
        """Hand buffered records to the operating system (they then survive ``kill -9``)."""
        with self._lock:
            if not self._file.closed:
                self._file.flush()
            self._last_flush_s = time.monotonic()

    def flush_if_due(self, interval_s: float = FLUSH_INTERVAL_S) -> None:
        if time.monotonic() - self._last_flush_s >= interval_s:
            self.flush()

    def close(self) -> None:
        with self._lock:
            if not self._file.closed:
                self._file.flush()
                os.fsync(self._file.fileno())
                self._file.close()


def log_path(run_dir: str | Path) -> Path:
    return Path(run_dir) / SEGMENTS_DIR / LOG_FILE


def mark_closed(run_dir: str | Path) -> None:
    """Say the run directory was finished from the whole log (see :func:`swarm.rundir.is_partial`)."""
    path = log_path(run_dir)
    size = path.stat().st_size if path.exists() else 0
    (Path(run_dir) / SEGMENTS_DIR / CLOSED_FILE).write_text(json.dumps({"log_bytes": size}) + "\n")
