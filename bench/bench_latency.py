"""Omega publish -> neighbour receive latency over Zenoh, against raw UDP on loopback, in one run.

Variants (sender and receiver are separate OS processes, multiprocessing "spawn"):

- ``router``: both are clients of a ``python -m swarm.router`` process (the swarm's topology).
- ``peer``: the receiver is a peer listening on loopback, the sender a peer connected to it
  directly (no router hop).
- ``udp``: a raw UDP ping-pong between two processes on 127.0.0.1; one-way = RTT / 2.

The Zenoh latencies are one-way, measured directly: on one machine ``time.perf_counter`` is
CLOCK_MONOTONIC, shared by every process, so the sender stamps it into the RobotState's
``t_send`` and the receiver subtracts it on arrival (after decoding, as an agent would).
Messages go at the swarm's publish rate (default 50 Hz), because idle wake-ups, not throughput,
dominate at that rate. CPU per message is the processes' user+system time over the messages.

With ``--senders 1,10`` the receiver also hears K senders at once (a neighbour's real load).

Run: ``.venv/bin/python bench/bench_latency.py [--count 500] [--rate-hz 50] [--senders 1,10]``
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import socket
import subprocess
import sys
import time
from multiprocessing.synchronize import Event
from typing import Any

import numpy as np

WARMUP, MEASURE, DONE = 0.0, 1.0, 2.0  # the omega_rad[0] flag of each message
SWARM = "bench"
START_TIMEOUT_S = 30.0


def _cpu_s() -> float:
    # CLOCK_PROCESS_CPUTIME_ID: every thread of the process (Zenoh's runtime too), ns resolution.
    return time.process_time()


def _proc_cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _zenoh_receiver(mode: str, connect: list[str], listen: list[str], ready: Event, first: Event,
                    senders: int, results: Any) -> None:
    import zenoh

    from swarm.messages import RobotState, keys
    from swarm.zenoh_session import zenoh_config

    latencies_s: list[float] = []
    warm: set[int] = set()
    finished: set[int] = set()
    cpu_start = [0.0]

    def on_sample(sample: zenoh.Sample) -> None:
        now = time.perf_counter()
        msg = RobotState.from_bytes(sample.payload.to_bytes(), sample.key_expr)
        flag = msg.omega_rad[0]
        if flag == WARMUP:
            warm.add(msg.robot_id)
            if len(warm) == senders and not first.is_set():  # every sender's route exists
                cpu_start[0] = _cpu_s()
                first.set()
        elif flag == MEASURE:
            latencies_s.append(now - msg.t_send)
        elif flag == DONE:
            finished.add(msg.robot_id)

    config = zenoh_config(mode=mode, connect=connect or None, listen=listen or None)
    with zenoh.open(config) as session:
        session.declare_subscriber(keys.omega_all(SWARM), on_sample)
        ready.set()
        deadline = time.monotonic() + 600
        while len(finished) < senders and time.monotonic() < deadline:
            time.sleep(0.01)
        cpu = _cpu_s() - cpu_start[0]
    results.put(("receiver", latencies_s, cpu))


def _zenoh_sender(mode: str, connect: list[str], listen: list[str], ready: Event, first: Event,
                  robot_id: int, count: int, rate_hz: float, results: Any) -> None:
    import zenoh

    from swarm.messages import RobotState, keys
    from swarm.zenoh_session import zenoh_config

    config = zenoh_config(mode=mode, connect=connect or None, listen=listen or None)
    with zenoh.open(config) as session:
        publisher = session.declare_publisher(keys.omega(SWARM, robot_id))
        ready.wait(START_TIMEOUT_S)
        seq = 0
        deadline = time.monotonic() + START_TIMEOUT_S
        while not first.is_set() and time.monotonic() < deadline:  # until the route exists
            seq += 1
            warmup = RobotState(robot_id, seq, time.perf_counter(), (WARMUP, 0.0), (0.0, 0.0))
            publisher.put(warmup.to_bytes())
            first.wait(0.05)
        period = 1.0 / rate_hz
        cpu0 = _cpu_s()
        next_t = time.perf_counter()
        for _ in range(count):
            next_t += period
            time.sleep(max(0.0, next_t - time.perf_counter()))
            seq += 1
            measured = RobotState(robot_id, seq, time.perf_counter(), (MEASURE, 0.0), (0.0, 0.0))
            publisher.put(measured.to_bytes())
        cpu = _cpu_s() - cpu0
        for _ in range(20):  # DONE may be lost only if the session dies; repeat to be sure
            seq += 1
            publisher.put(RobotState(robot_id, seq, time.perf_counter(), (DONE, 0.0), (0.0, 0.0)).to_bytes())
            time.sleep(0.01)
    results.put(("sender", [], cpu))


def _udp_echo(port_out: Any, stop: Event) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.2)
        port_out.put(sock.getsockname()[1])
        while not stop.is_set():
            try:
                data, address = sock.recvfrom(2048)
            except TimeoutError:
                continue
            sock.sendto(data, address)


def bench_udp(count: int, rate_hz: float, payload: bytes) -> list[float]:
    """One-way latencies [s] = RTT / 2 of a UDP ping-pong to an echo process."""
    ctx = mp.get_context("spawn")
    port_q, stop = ctx.Queue(), ctx.Event()
    echo = ctx.Process(target=_udp_echo, args=(port_q, stop))
    echo.start()
    port = port_q.get(timeout=START_TIMEOUT_S)
    one_way: list[float] = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(1.0)
        sock.connect(("127.0.0.1", port))
        period = 1.0 / rate_hz
        next_t = time.perf_counter()
        for _ in range(count):
            next_t += period
            time.sleep(max(0.0, next_t - time.perf_counter()))
            t0 = time.perf_counter_ns()
            sock.send(payload)
            sock.recv(2048)
            one_way.append((time.perf_counter_ns() - t0) / 2e9)
    stop.set()
    echo.join(5)
    return one_way


def bench_zenoh(variant: str, count: int, rate_hz: float, senders: int = 1) -> dict[str, Any]:
    """Run one Zenoh variant ("router" or "peer") with ``senders`` publishing to one receiver.

    Returns the receiver's latencies [s], the messages lost, and CPU per message [s] (sender: the
    mean over senders of their CPU per message sent; receiver and router: per message delivered).
    """
    from swarm.zenoh_session import free_tcp_port, tcp_endpoint

    ctx = mp.get_context("spawn")
    ready, first, results = ctx.Event(), ctx.Event(), ctx.Queue()
    endpoint = tcp_endpoint(free_tcp_port())
    router = None
    if variant == "router":
        router = subprocess.Popen([sys.executable, "-m", "swarm.router", "--listen", endpoint],
                                  stdout=subprocess.PIPE, text=True)
        assert router.stdout is not None
        router.stdout.readline()
        rx_args: tuple[Any, ...] = ("client", [endpoint], [])
        tx_args: tuple[Any, ...] = ("client", [endpoint], [])
    else:
        rx_args = ("peer", [], [endpoint])
        tx_args = ("peer", [endpoint], [])
    processes = [ctx.Process(target=_zenoh_receiver, args=(*rx_args, ready, first, senders, results))]
    processes += [
        ctx.Process(target=_zenoh_sender, args=(*tx_args, ready, first, robot_id, count, rate_hz, results))
        for robot_id in range(1, senders + 1)
    ]
    for process in processes:
        process.start()
    router_cpu0 = _proc_cpu_s(router.pid) if router else 0.0
    latencies: list[float] = []
    sender_cpu, receiver_cpu = [], 0.0
    for _ in processes:
        role, values, cpu = results.get(timeout=count / rate_hz + 120)
        if role == "receiver":
            latencies, receiver_cpu = values, cpu
        else:
            sender_cpu.append(cpu)
    router_cpu = (_proc_cpu_s(router.pid) - router_cpu0) if router else 0.0
    for process in processes:
        process.join(10)
    if router is not None:
        router.terminate()
        router.wait(10)
        router.stdout.close()  # type: ignore[union-attr]
    delivered = max(len(latencies), 1)
    return {
        "latencies_s": latencies,
        "lost": count * senders - len(latencies),
        "cpu_per_msg_s": {"sender": float(np.mean(sender_cpu)) / count, "receiver": receiver_cpu / delivered,
                          "router": router_cpu / delivered},
    }


def _summary(latencies_s: list[float]) -> tuple[float, float, float]:
    a = np.asarray(latencies_s) * 1e6
    return float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.mean())


def main(argv: list[str] | None = None) -> int:
    """Run every variant and print a table of one-way latencies [us] and CPU per message."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=500, help="measured messages per variant")
    parser.add_argument("--rate-hz", type=float, default=50.0, help="publish rate")
    parser.add_argument("--senders", type=str, default="1",
                        help="comma-separated numbers of sender processes publishing to the one receiver")
    args = parser.parse_args(argv)

    from swarm.messages import RobotState

    payload = RobotState(1, 1, 0.0, (0.0, 0.0), (0.0, 0.0)).to_bytes()
    rows: dict[str, dict[str, Any]] = {}
    udp = bench_udp(args.count, args.rate_hz, payload)
    rows["udp (RTT/2)"] = {"latencies_s": udp, "lost": 0, "cpu_per_msg_s": {}}
    for senders in (int(k) for k in args.senders.split(",")):
        for variant in ("router", "peer"):
            rows[f"zenoh {variant} x{senders}"] = bench_zenoh(variant, args.count, args.rate_hz, senders)

    udp_p50 = _summary(udp)[0]
    print(f"{len(payload)}-byte RobotState, {args.count} messages at {args.rate_hz:g} Hz per variant, "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}")
    print(f"{'variant':<18} {'p50 us':>8} {'p99 us':>8} {'mean us':>8} {'x udp p50':>9} {'lost':>5}"
          "  cpu us/msg")
    for name, row in rows.items():
        p50, p99, mean = _summary(row["latencies_s"])
        cpu = " ".join(f"{k}={v * 1e6:.0f}" for k, v in row["cpu_per_msg_s"].items())
        print(f"{name:<18} {p50:8.0f} {p99:8.0f} {mean:8.0f} {p50 / udp_p50:9.1f} {row['lost']:5d}  {cpu}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
