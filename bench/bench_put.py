"""What one Zenoh put costs the thread that makes it, after a control period's sleep and back to back.

The agent publishes from its control loop once a tick, right after sleeping 20 ms: each put runs
on the caches the sleep left cold. This bench opens two client sessions on a ``lab.router`` of
its own, declares a DROP publisher on a key another session subscribes to and one on a key no one
subscribes to, and prints the thread CPU time (``time.thread_time_ns``) of one put of a
RobotState-sized payload (60 bytes), in alternating rounds:

- ``after a sleep``: one put after each ``--period`` sleep, as the agent's tick makes it;
- ``back to back``: ``--count`` puts in a row (warm caches);
- ``no-op after a sleep``: the same measurement around nothing, the measurement's own cold cost.

A put no one subscribes to goes nowhere (the client knows the router's subscribers) but is still a
call into Zenoh; that is why an ideal vehicle's inspection-only VelocityCommand is put only while a
subscriber matches (``agent.agent.run``).

Run: ``.venv/bin/python -m bench.bench_put [--count 500] [--period 0.02] [--rounds 2]``.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def after_sleep(action: Callable[[], object], count: int, period: float) -> float:
    """Thread CPU [us] of one ``action`` made right after a ``period`` sleep, mean of ``count``."""
    total = 0
    for _ in range(count):
        time.sleep(period)
        start = time.thread_time_ns()
        action()
        total += time.thread_time_ns() - start
    return total / count / 1e3


def back_to_back(action: Callable[[], object], count: int) -> float:
    """Thread CPU [us] of one ``action`` in ``count`` made in a row."""
    start = time.thread_time_ns()
    for _ in range(count):
        action()
    return (time.thread_time_ns() - start) / count / 1e3


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="bench_put", description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=500)
    parser.add_argument("--period", type=float, default=0.02, help="the sleep before each put [s]")
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args([] if argv is None else argv)

    import zenoh

    from swarm.zenoh_session import free_tcp_port, tcp_endpoint, zenoh_config

    endpoint = tcp_endpoint(free_tcp_port())
    router = subprocess.Popen(
        [sys.executable, "-m", "lab.router", "--listen", endpoint], cwd=ROOT,
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        assert router.stdout is not None and router.stdout.readline().startswith("router ready")
        with zenoh.open(zenoh_config(connect=[endpoint])) as listener, \
                zenoh.open(zenoh_config(connect=[endpoint])) as session:
            drop = zenoh.CongestionControl.DROP
            subscriber = listener.declare_subscriber("bench/put/heard", zenoh.handlers.RingChannel(64))
            heard = session.declare_publisher("bench/put/heard", congestion_control=drop)
            unheard = session.declare_publisher("bench/put/unheard", congestion_control=drop)
            deadline = time.monotonic() + 5.0
            while not heard.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.05)
            payload = bytes(60)
            print(f"bench_put: {os.cpu_count()} cores; {open('/proc/loadavg').read().strip()}")
            print("| round | put, a subscriber: after a sleep / back to back [us] "
                  "| put, no subscriber: after a sleep / back to back [us] | no-op after a sleep [us] |")
            print("|---|---|---|---|")
            for k in range(args.rounds):
                row = [
                    after_sleep(lambda: heard.put(payload), args.count, args.period),
                    back_to_back(lambda: heard.put(payload), 10 * args.count),
                    after_sleep(lambda: unheard.put(payload), args.count, args.period),
                    back_to_back(lambda: unheard.put(payload), 10 * args.count),
                    after_sleep(lambda: None, args.count, args.period),
                ]
                print(f"| {k + 1} | {row[0]:.1f} / {row[1]:.2f} | {row[2]:.1f} / {row[3]:.2f} | {row[4]:.1f} |",
                      flush=True)
            subscriber.undeclare()
            heard.undeclare()
            unheard.undeclare()
    finally:
        os.killpg(router.pid, signal.SIGINT)
        try:
            router.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(router.pid, signal.SIGKILL)
            router.wait()


if __name__ == "__main__":
    main(sys.argv[1:])
