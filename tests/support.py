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
