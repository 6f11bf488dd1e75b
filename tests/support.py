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


def stop_process_group(process: Any, timeout_s: float = 15.0) -> None:
    """SIGINT to ``process``'s group (started with ``start_new_session=True``), SIGKILL if it has
    not exited within ``timeout_s``; reaped either way."""
    import os
    import signal
    import subprocess

    os.killpg(process.pid, signal.SIGINT)
    try:
        process.wait(timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()


@contextmanager
def running_router() -> Iterator[str]:
    """A real ``python -m lab.router`` on a free loopback TCP port for the block: its endpoint."""
    import subprocess
    import sys

    from swarm.zenoh_session import free_tcp_port, tcp_endpoint

    where = tcp_endpoint(free_tcp_port())
    process = subprocess.Popen(
        [sys.executable, "-m", "lab.router", "--listen", where],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        assert process.stdout is not None
        line = process.stdout.readline()
        assert line.startswith("router ready"), line
        yield where
    finally:
        stop_process_group(process)
        for stream in (process.stdout, process.stderr):
            if stream is not None:
                stream.close()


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


# --- in-process agent swarms (tests/unit/test_agent*.py) -----------------------------------


def torus_scenario_toml(
    name: str, robots: int, seed: int, duration_s: float, *, target: str = "", sections: str = ""
) -> str:
    """Scenario TOML of the in-process agent tests: the paper's torus and law (k = 0.6, c = 3,
    sensing radius 0.6 rad, safe radius r = 0.4 rad), Omega*(0) = (0, 0), ``robots`` robots drawn
    from ``seed``, a run of ``duration_s`` [s]. ``target`` adds lines to ``[target]``; ``sections``
    adds whole tables. Braces in either are kept, so a caller may ``.format()`` the result."""
    return f"""
name = "{name}"
[surface]
kind = "torus"
[law]
k = 0.6
c = 3.0
sensing_radius = 0.6
safe_radius = 0.4
[target]
omega0 = [0.0, 0.0]
{target}
[robots]
count = {robots}
seed = {seed}
[run]
duration_s = {duration_s}
{sections}
"""


def quiet_loggers(*names: str) -> None:
    """Raise the named loggers to ERROR: tests that provoke the warnings on purpose."""
    import logging

    for name in names:
        logging.getLogger(name).setLevel(logging.ERROR)


def phased_ticks(
    robots: list[Any], rate_hz: float, t_from_s: float, t_to_s: float
) -> list[tuple[float, Any]]:
    """Every robot's ticks at ``rate_hz`` in [``t_from_s``, ``t_to_s``) [s], in time order.

    Each robot ticks at its own phase in [0, 1 / rate_hz), drawn from seed 0, as separate
    processes interleave; the list is ``(t_s, robot)`` sorted, the order an in-process swarm steps in.
    """
    import numpy as np

    phases = np.random.default_rng(0).uniform(0, 1 / rate_hz, len(robots))
    first, last = int(np.floor(t_from_s * rate_hz)), int(np.ceil(t_to_s * rate_hz))
    return sorted(
        (phases[i] + k / rate_hz, robot)
        for i, robot in enumerate(robots)
        for k in range(first, last)
        if t_from_s <= phases[i] + k / rate_hz < t_to_s
    )
