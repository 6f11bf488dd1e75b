"""The meeting point as a real OS process (``python -m lab.router``), clients over loopback TCP."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator

import pytest
import support
import zenoh

from swarm.messages import RobotState, keys
from swarm.zenoh_session import free_tcp_port, tcp_endpoint, zenoh_config

DEADLINE_S = 15.0


def wait_for(predicate: Callable[[], bool], timeout_s: float = DEADLINE_S) -> bool:
    return support.wait_for(predicate, timeout_s, 0.01)


def start_router(endpoint: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "lab.router", "--listen", endpoint],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )


def stop(process: subprocess.Popen[str]) -> int:
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGINT)
    try:
        return process.wait(DEADLINE_S)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()
        raise
    finally:
        for stream in (process.stdout, process.stderr):
            if stream is not None:
                stream.close()


@pytest.fixture
def router() -> Iterator[tuple[str, subprocess.Popen[str]]]:
    endpoint = tcp_endpoint(free_tcp_port())
    process = start_router(endpoint)
    assert process.stdout is not None
    line = process.stdout.readline()  # blocks until the ready line or the process exits
    assert line.startswith("router ready"), (line, process.stderr.read() if process.stderr else "")
    yield endpoint, process
    stop(process)


def _exchange(endpoint: str, swarm: str) -> list[RobotState]:
    got: list[RobotState] = []
    with zenoh.open(zenoh_config(connect=[endpoint])) as a, zenoh.open(zenoh_config(connect=[endpoint])) as b:
        b.declare_subscriber(keys.omega(swarm, 1),
                             lambda s: got.append(RobotState.from_bytes(s.payload.to_bytes(), s.key_expr)))
        publisher = a.declare_publisher(keys.omega(swarm, 1))
        seq = 0

        def heard() -> bool:
            nonlocal seq
            seq += 1
            publisher.put(RobotState(1, seq, 0.0, (1.0, 2.0), (0.0, 0.0)).to_bytes())
            return bool(got)

        assert wait_for(heard)
    return got


def test_router_process_forwards_and_stops_on_sigint(router: tuple[str, subprocess.Popen[str]]) -> None:
    endpoint, process = router
    got = _exchange(endpoint, "rtest")
    assert got[0].omega_rad == (1.0, 2.0)
    assert stop(process) == 0


def test_client_waits_for_a_router_that_starts_later() -> None:
    endpoint = tcp_endpoint(free_tcp_port())
    opened: list[zenoh.Session] = []
    failed: list[BaseException] = []

    def open_client() -> None:
        try:
            opened.append(zenoh.open(zenoh_config(connect=[endpoint], connect_timeout_s=DEADLINE_S)))
        except zenoh.ZError as error:
            failed.append(error)

    thread = threading.Thread(target=open_client, daemon=True)
    thread.start()
    process = start_router(endpoint)
    try:
        thread.join(DEADLINE_S + 5)
        assert not failed and opened, failed
        opened[0].close()
    finally:
        stop(process)


def test_router_rejects_a_bad_endpoint() -> None:
    process = subprocess.run([sys.executable, "-m", "lab.router", "--listen", "localhost:7447"],
                             capture_output=True, text=True, timeout=DEADLINE_S)
    assert process.returncode == 2
    assert "zenoh listen" in process.stderr


_TOKEN_HOLDER = """
import sys, time, zenoh
from swarm.zenoh_session import zenoh_config
session = zenoh.open(zenoh_config(connect=[sys.argv[1]]))
token = session.liveliness().declare_token(sys.argv[2])
print("declared", flush=True)
time.sleep(120)
"""


def test_token_of_a_sigkilled_process_disappears(router: tuple[str, subprocess.Popen[str]]) -> None:
    endpoint, _ = router
    key = keys.alive("rtest", "agent", 5)
    present: set[str] = set()

    def on_change(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            present.add(str(sample.key_expr))
        else:
            present.discard(str(sample.key_expr))

    with zenoh.open(zenoh_config(connect=[endpoint])) as watcher:
        watcher.liveliness().declare_subscriber(keys.alive_all("rtest"), on_change, history=True)
        holder = subprocess.Popen([sys.executable, "-c", _TOKEN_HOLDER, endpoint, key],
                                  stdout=subprocess.PIPE, text=True, start_new_session=True)
        try:
            assert wait_for(lambda: key in present), "token never appeared"
            t_kill = time.monotonic()
            os.killpg(holder.pid, signal.SIGKILL)  # no chance to undeclare or close
            holder.wait(DEADLINE_S)
            assert wait_for(lambda: key not in present), "token of a dead process stayed"
            # the kernel closes the dead process's socket, so the router notices at once, not after a lease
            assert time.monotonic() - t_kill < 5.0
        finally:
            if holder.poll() is None:
                os.killpg(holder.pid, signal.SIGKILL)
                holder.wait()
            assert holder.stdout is not None
            holder.stdout.close()
