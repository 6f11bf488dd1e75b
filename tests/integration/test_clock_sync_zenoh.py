"""Clock offsets measured over real Zenoh (issue 9, clocks): a ``cgvf-agent --clock-offset-s 0.3``
process answers its clock queryable, this test measures it as 0.3 +- its error bound, and the agent
measures this test's clock and warns that it is beyond ``swarm.max_clock_offset_s``."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import support
import zenoh

from lab.router import run_router
from swarm.clock import SwarmClock
from swarm.clock_sync import ClockPinger, ClockServer, OffsetEstimator
from swarm.messages import keys
from swarm.zenoh_session import child_environment, free_tcp_port, tcp_endpoint, zenoh_config

ROOT = Path(__file__).resolve().parents[2]
SWARM = "demo"  # the scenario's swarm.id
OFFSET_S = 0.3
DEADLINE_S = 30.0


@pytest.fixture
def router_endpoint() -> Iterator[str]:
    endpoint = tcp_endpoint(free_tcp_port())
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(
        target=run_router, args=([endpoint], stop), kwargs={"on_ready": ready.set}, daemon=True
    )
    thread.start()
    assert ready.wait(10.0), "router did not open"
    yield endpoint
    stop.set()
    thread.join(10.0)


def test_a_peer_with_an_offset_clock_is_measured_within_its_error_bound(
    router_endpoint: str, tmp_path: Path
) -> None:
    epoch = time.time()
    log_path = tmp_path / "agent-0.log"
    with log_path.open("w") as log_file:
        agent = subprocess.Popen(
            [sys.executable, "-m", "agent.cli", "--scenario", str(ROOT / "scenarios" / "paper-torus.toml"),
             "--id", "0", "--epoch", repr(epoch), "--duration-s", "60", "--clock-offset-s", str(OFFSET_S),
             "--connect", router_endpoint],
            cwd=ROOT, env=child_environment(os.environ), stdout=log_file, stderr=subprocess.STDOUT,
            start_new_session=True,
        )  # fmt: skip
    try:
        with zenoh.open(zenoh_config(mode="client", connect=[router_endpoint])) as session:
            clock = SwarmClock(epoch)  # this test is robot 1, with a right clock
            server = ClockServer(session, SWARM, 1, clock)
            token = session.liveliness().declare_token(keys.alive(SWARM, "agent", 1))
            estimator = OffsetEstimator()
            pinger = ClockPinger(session, SWARM, 1, clock, estimator, lambda: {0})
            five_readings = lambda: pinger.ping(0) and len(_samples(estimator)) >= 5  # noqa: E731
            assert support.wait_for(five_readings, DEADLINE_S, 0.05), (
                f"no clock reading from the agent: {log_path.read_text()[-2000:]}"
            )
            estimate = estimator.estimate(0, clock.now())
            assert estimate is not None
            print(f"measured {estimate.offset_s:+.5f} s +- {estimate.error_s:.5f} s")
            assert abs(estimate.offset_s - OFFSET_S) <= estimate.error_s
            assert estimate.error_s < 0.1  # a bound that says something (loopback, min-RTT of the window)
            # the agent measures this test's clock, 0.3 s behind its own, and says so
            warning = re.compile(r"robot 0: robot 1's clock is ([-+][0-9.]+) s off \(\+- ([0-9.]+) s\)")
            assert support.wait_for(lambda: warning.search(log_path.read_text()), DEADLINE_S, 0.1), (
                log_path.read_text()[-2000:]
            )
            found = warning.search(log_path.read_text())
            assert found is not None
            assert abs(float(found[1]) + OFFSET_S) <= float(found[2]) + 1e-4  # the line rounds to 0.1 ms
            assert server.malformed == 0
            token.undeclare()
            server.close()
    finally:
        os.killpg(agent.pid, signal.SIGINT)
        try:
            agent.wait(10.0)
        except subprocess.TimeoutExpired:
            os.killpg(agent.pid, signal.SIGKILL)
            agent.wait()
    assert "Traceback" not in log_path.read_text()


def _samples(estimator: OffsetEstimator) -> list[object]:
    return list(estimator._samples.get(0, ()))
