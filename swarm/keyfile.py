"""The MAVLink 2 signing key in a file only its owner can read, never on a command line.

A key passed as an argument is readable by every local user in ``/proc/PID/cmdline``. The
launcher writes the run's key with :func:`write_signing_key_file` (mode 0600, created fresh) and
passes the path; the simhost and the bridge read it with :func:`read_signing_key_file`, which
refuses a file that anyone but its owner could read. The file holds 64 hex digits (32 bytes).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

KEY_BYTES = 32


def write_signing_key_file(path: Path, key: bytes) -> Path:
    """Create ``path`` (it must not exist) with mode 0600 holding ``key`` as hex; returns ``path``."""
    if len(key) != KEY_BYTES:
        raise ValueError(f"signing key: must be {KEY_BYTES} bytes, got {len(key)}")
    # O_EXCL: never write into a file someone else prepared (and may already hold open).
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    return path


def read_signing_key_file(path: str | Path, flag: str = "--signing-key-file") -> bytes:
    """The 32-byte key in ``path``; raises ValueError naming ``flag`` if the file is unsafe or malformed.

    Refused: not a regular file, owned by another user, or any group/other permission bit set.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError as exc:
        raise ValueError(f"{flag}: cannot open {path}: {exc.strerror}") from None
    with os.fdopen(fd, "rb") as f:
        # fstat on the open file: what was checked is what is read.
        info = os.fstat(f.fileno())
        if not stat.S_ISREG(info.st_mode):
            raise ValueError(f"{flag}: {path} is not a regular file")
        if info.st_uid != os.getuid():
            raise ValueError(f"{flag}: {path} belongs to uid {info.st_uid}, not to this user")
        mode = stat.S_IMODE(info.st_mode)
        if mode & 0o077:
            raise ValueError(
                f"{flag}: {path} has mode {mode:04o}; it must be readable by its owner only (chmod 600)"
            )
        text = f.read(4 * KEY_BYTES + 16)
    try:
        key = bytes.fromhex(text.decode("ascii").strip())
    except (UnicodeDecodeError, ValueError):
        raise ValueError(f"{flag}: {path} must hold {2 * KEY_BYTES} hex digits") from None
    if len(key) != KEY_BYTES:
        raise ValueError(f"{flag}: {path} must hold {2 * KEY_BYTES} hex digits, got {2 * len(key)}")
    return key
