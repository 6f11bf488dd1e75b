"""The swarm's processes run with ``swarm.zenoh_session.CHILD_RUNTIME``: a real router process and
a real client process under it exchange a RobotState both ways and shut down cleanly."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from swarm.zenoh_session import CHILD_RUNTIME, child_environment, free_tcp_port, tcp_endpoint

DEADLINE_S = 30.0

CLIENT = textwrap.dedent(
    """
    import sys, threading
    import zenoh
    from swarm.messages import RobotState, keys
    from swarm.zenoh_session import zenoh_config

    got = threading.Event()
    config = zenoh_config(mode="client", connect=[sys.argv[1]], connect_timeout_s=20.0)
    with zenoh.open(config) as session:
        sub = session.declare_subscriber(keys.omega("rt", 1), lambda s: got.set())
        with zenoh.open(config) as other:
            pub = other.declare_publisher(keys.omega("rt", 1))
            for _ in range(200):
                pub.put(RobotState(1, 1, 0.0, (0.1, 0.2), (0.0, 0.0), 1.0).to_bytes())
                if got.wait(0.05):
                    break
            pub.undeclare()
        sub.undeclare()
    print("heard" if got.is_set() else "deaf", flush=True)
    """
)


def test_child_environment_sets_the_runtime_unless_the_user_did() -> None:
    assert child_environment({"PATH": "/bin"}) == {"PATH": "/bin", "ZENOH_RUNTIME": CHILD_RUNTIME}
    mine = "(app: (worker_threads: 2))"
    assert child_environment({"ZENOH_RUNTIME": mine})["ZENOH_RUNTIME"] == mine


def test_a_router_and_two_sessions_under_the_child_runtime_talk_and_exit() -> None:
    endpoint = tcp_endpoint(free_tcp_port())
    env = child_environment(os.environ)
    router = subprocess.Popen([sys.executable, "-m", "lab.router", "--listen", endpoint], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)  # fmt: skip
    try:
        client = subprocess.run([sys.executable, "-c", CLIENT, endpoint], env=env, capture_output=True,
                                text=True, timeout=DEADLINE_S)  # fmt: skip
        assert client.returncode == 0, client.stderr[-2000:]
        assert client.stdout.strip() == "heard"
    finally:
        os.killpg(router.pid, signal.SIGINT)
        try:
            code = router.wait(DEADLINE_S)
        except subprocess.TimeoutExpired:
            os.killpg(router.pid, signal.SIGKILL)
            pytest.fail("the router did not exit on SIGINT under the child runtime")
    assert code == 0
