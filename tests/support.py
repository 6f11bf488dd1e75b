"""What many tests share (on ``sys.path`` through ``[tool.pytest.ini_options] pythonpath``)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any


def wait_for(predicate: Callable[[], bool], timeout_s: float, step_s: float = 0.02) -> bool:
    """Poll ``predicate`` every ``step_s`` until it holds or ``timeout_s`` passed; its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step_s)
    return predicate()


@contextmanager
def running(server: Any) -> Iterator[Any]:
    """Run ``server.run(stop)`` (a SimHost, a Bridge) in a thread for the block; stop it after."""
    stop = threading.Event()
    thread = threading.Thread(target=server.run, args=(stop,), daemon=True)
    thread.start()
    try:
        yield server
    finally:
        stop.set()
        thread.join(10)
        assert not thread.is_alive(), f"{type(server).__name__} did not stop"


@contextmanager
def serving(host: Any) -> Iterator[Any]:
    """Run a built ``simhost.host.SimHost`` for the block, then close its sockets."""
    try:
        with running(host):
            yield host
    finally:
        host.close()


# --- MAVLink 2 frames signed as an autopilot or a ground station signs them ---------------

SIGNING_EPOCH_UNIX_S = 1_420_070_400
"""MAVLink 2 signing timestamps count 10 us units since 2015-01-01 00:00 UTC."""


def signer(key: bytes | None, system: int = 1, component: int = 1) -> Any:
    """A pymavlink encoder for ``system``/``component``, signing with ``key`` (None: unsigned)."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)
    return mav


def pack(mav: Any, msg: Any) -> bytes:
    """One frame of ``msg`` from ``mav``, advancing its sequence number as a sender does."""
    frame = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return frame
