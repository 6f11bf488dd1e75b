"""Omega publish -> neighbour receive latency over Zenoh, against raw UDP on loopback, in one run.

Variants (every participant is a separate OS process, multiprocessing "spawn"):

- ``udp``: a raw UDP ping-pong between two processes on 127.0.0.1; one-way = RTT / 2.
- ``router xK``: K sender processes -> one receiver, all clients of a ``python -m lab.router``
  process (the swarm's topology).
- ``peer xK``: the same with no router: the receiver is a peer listening on loopback, each sender
  a peer connected to it.
- ``--all-to-all K``: K processes that each publish their Omega and subscribe to everyone's, as
  agents do, through the router and as a peer mesh (gossip lets the peers find each other).
- ``--express``: also the router variants with ``express=True`` publishers (no batching).

The Zenoh latencies are one-way, measured directly: on one machine ``time.perf_counter`` is
CLOCK_MONOTONIC, shared by every process, so the sender stamps it into the RobotState's
``t_send`` and the receiver subtracts it on arrival (after decoding, as an agent would).
Messages go at the swarm's publish rate (default 50 Hz) because at that rate idle wake-ups, not
throughput, dominate. CPU is each process's user+system time (all threads) over the measured phase.

Run: ``.venv/bin/python bench/bench_latency.py [--count 500] [--rate-hz 50] [--senders 1,20]
[--all-to-all 10] [--express]``
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from multiprocessing.sharedctypes import Synchronized
from multiprocessing.synchronize import Event
from typing import Any

import numpy as np

WARMUP, MEASURE, DONE = 0.0, 1.0, 2.0  # the omega_rad[0] flag of each message
SWARM = "bench"
START_TIMEOUT_S = 60.0


def _proc_cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@dataclass(frozen=True)
class _Role:
    robot_id: int
    publish: bool
    hear: frozenset[int]  # the senders this process must hear (empty: it does not subscribe)


def _bump_and_wait(counter: Synchronized[int], total: int, keep_busy: Any, deadline: float) -> None:
    with counter.get_lock():
        counter.value += 1
    while counter.value < total and time.monotonic() < deadline:
        keep_busy()


def _zenoh_worker(mode: str, connect: list[str], listen: list[str], role: _Role, express: bool,
                  count: int, rate_hz: float, warm_count: Synchronized[int], done_count: Synchronized[int],
                  workers: int, results: Any) -> None:
    import zenoh

    from swarm.messages import RobotState, keys
    from swarm.zenoh_session import zenoh_config

    latencies_s: list[float] = []
    warm: set[int] = set()
    finished: set[int] = set()

    def on_sample(sample: zenoh.Sample) -> None:
        now = time.perf_counter()
        msg = RobotState.from_bytes(sample.payload.to_bytes(), sample.key_expr)
        flag = msg.omega_rad[0]
        if flag == MEASURE:
            latencies_s.append(now - msg.t_send)
        elif flag == WARMUP:
            warm.add(msg.robot_id)
        elif flag == DONE:
            finished.add(msg.robot_id)

    config = zenoh_config(mode=mode, connect=connect or None, listen=listen or None)
    with zenoh.open(config) as session:
        if role.hear:
            # An agent does not need its own samples back; without this a session hears itself.
            session.declare_subscriber(keys.omega_all(SWARM), on_sample, allowed_origin=zenoh.Locality.REMOTE)
        publisher = session.declare_publisher(keys.omega(SWARM, role.robot_id), express=express)
        seq = [0]

        def send(flag: float) -> None:
            if role.publish:
                seq[0] += 1
                msg = RobotState(role.robot_id, seq[0], time.perf_counter(), (flag, 0.0), (0.0, 0.0))
                publisher.put(msg.to_bytes())

        deadline = time.monotonic() + START_TIMEOUT_S
        while not role.hear <= warm and time.monotonic() < deadline:  # routes propagate asynchronously
            send(WARMUP)
            time.sleep(0.05)
        _bump_and_wait(warm_count, workers, lambda: (send(WARMUP), time.sleep(0.05)), deadline)

        period = 1.0 / rate_hz
        cpu0, wall0 = time.process_time(), time.perf_counter()
        next_t = wall0
        for _ in range(count):
            next_t += period
            time.sleep(max(0.0, next_t - time.perf_counter()))
            send(MEASURE)
        if not role.publish:
            time.sleep(max(0.0, next_t - time.perf_counter()))
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0

        deadline = time.monotonic() + START_TIMEOUT_S
        while not role.hear <= finished and time.monotonic() < deadline:
            send(DONE)
            time.sleep(0.01)
        _bump_and_wait(done_count, workers, lambda: (send(DONE), time.sleep(0.01)), deadline)
    results.put((role, latencies_s, cpu, wall))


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


def bench_udp(count: int, rate_hz: float, payload: bytes) -> dict[str, Any]:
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
    return {"latencies_s": one_way, "lost": 0, "processes": 2, "cpu_pct": float("nan"), "router_pct": 0.0}


def bench_zenoh(topology: str, roles: list[_Role], count: int, rate_hz: float,
                express: bool = False) -> dict[str, Any]:
    """Run one Zenoh variant, ``topology`` "router" (clients of a router process) or "peer".

    Returns the latencies [s] of every measured message heard by every subscriber, how many of
    the expected deliveries were lost, the mean CPU per process [% of one core] and the router's.
    """
    from swarm.zenoh_session import free_tcp_port, tcp_endpoint

    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    warm_count, done_count = ctx.Value("i", 0), ctx.Value("i", 0)
    endpoint = tcp_endpoint(free_tcp_port())
    router = None
    if topology == "router":
        router = subprocess.Popen([sys.executable, "-m", "lab.router", "--listen", endpoint],
                                  stdout=subprocess.PIPE, text=True)
        assert router.stdout is not None
        router.stdout.readline()
    processes = []
    for index, role in enumerate(roles):
        if topology == "router":
            mode, connect, listen = "client", [endpoint], []
        elif index == 0:  # the first peer is the one everybody dials
            mode, connect, listen = "peer", [], [endpoint]
        else:
            mode, connect, listen = "peer", [endpoint], ["tcp/127.0.0.1:0"]
        worker_args = (mode, connect, listen, role, express, count, rate_hz, warm_count, done_count,
                       len(roles), results)
        processes.append(ctx.Process(target=_zenoh_worker, args=worker_args))
    for process in processes:
        process.start()
    router_cpu0, wall0 = (_proc_cpu_s(router.pid) if router else 0.0), time.perf_counter()
    latencies: list[float] = []
    cpu_pct: list[float] = []
    expected = 0
    for _ in processes:
        role, values, cpu, wall = results.get(timeout=count / rate_hz + 4 * START_TIMEOUT_S)
        latencies.extend(values)
        cpu_pct.append(100.0 * cpu / wall)
        expected += count * len(role.hear)
    router_pct = 0.0
    if router is not None:
        router_pct = 100.0 * (_proc_cpu_s(router.pid) - router_cpu0) / (time.perf_counter() - wall0)
    for process in processes:
        process.join(10)
    if router is not None:
        router.terminate()
        router.wait(10)
        router.stdout.close()  # type: ignore[union-attr]
    return {"latencies_s": latencies, "lost": expected - len(latencies), "processes": len(roles),
            "cpu_pct": float(np.mean(cpu_pct)), "router_pct": router_pct}


def fan_in(senders: int) -> list[_Role]:
    """One receiver (id 0) hearing ``senders`` senders (ids 1..K)."""
    ids = frozenset(range(1, senders + 1))
    return [_Role(0, publish=False, hear=ids)] + [_Role(i, publish=True, hear=frozenset()) for i in ids]


def all_to_all(count: int) -> list[_Role]:
    """``count`` agents, each publishing and hearing every other."""
    ids = frozenset(range(count))
    return [_Role(i, publish=True, hear=ids - {i}) for i in ids]


def _summary(latencies_s: list[float]) -> tuple[float, float, float]:
    a = np.asarray(latencies_s) * 1e6
    return float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.mean())


def main(argv: list[str] | None = None) -> int:
    """Run every variant and print one-way latencies [us], losses and CPU [% of a core]."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=500, help="measured messages per sender and variant")
    parser.add_argument("--rate-hz", type=float, default=50.0, help="publish rate")
    parser.add_argument("--senders", type=str, default="1",
                        help="comma-separated numbers of senders publishing to one receiver")
    parser.add_argument("--all-to-all", type=str, default="",
                        help="comma-separated numbers of agents each hearing all the others")
    parser.add_argument("--express", action="store_true", help="also router variants with express publishers")
    args = parser.parse_args(argv)

    from swarm.messages import RobotState

    payload = RobotState(1, 1, 0.0, (0.0, 0.0), (0.0, 0.0)).to_bytes()
    rows: dict[str, dict[str, Any]] = {"udp (RTT/2)": bench_udp(args.count, args.rate_hz, payload)}
    cases = [(f"x{k}", fan_in(int(k))) for k in args.senders.split(",") if k]
    cases += [(f"all-to-all {k}", all_to_all(int(k))) for k in args.all_to_all.split(",") if k]
    for label, roles in cases:
        rows[f"router {label}"] = bench_zenoh("router", roles, args.count, args.rate_hz)
        if args.express:
            rows[f"router express {label}"] = bench_zenoh("router", roles, args.count, args.rate_hz,
                                                          express=True)
        rows[f"peer {label}"] = bench_zenoh("peer", roles, args.count, args.rate_hz)

    udp_p50 = _summary(rows["udp (RTT/2)"]["latencies_s"])[0]
    print(f"{len(payload)}-byte RobotState, {args.count} messages per sender at {args.rate_hz:g} Hz, "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the end")
    print(f"{'variant':<28} {'procs':>5} {'p50 us':>8} {'p99 us':>8} {'mean us':>8} {'x udp':>6} {'lost':>5}"
          f" {'cpu %/proc':>10} {'router %':>8}")
    for name, row in rows.items():
        p50, p99, mean = _summary(row["latencies_s"])
        print(f"{name:<28} {row['processes']:5d} {p50:8.0f} {p99:8.0f} {mean:8.0f} {p50 / udp_p50:6.1f}"
              f" {row['lost']:5d} {row['cpu_pct']:10.1f} {row['router_pct']:8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
