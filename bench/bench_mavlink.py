"""MAVLink: agent command -> simhost applies it (latency at N = 22) and simhost capacity vs bare pymavlink.

Latency: three OS processes (multiprocessing spawn): the agent side (this process) publishes a
VelocityCommand per vehicle over Zenoh with a unique velocity code and its ``time.perf_counter()``
(CLOCK_MONOTONIC, shared by the machine's processes); the bridge process converts and streams
SET_POSITION_TARGET_LOCAL_NED at its setpoint rate over UDP; the simhost process stamps the first
setpoint carrying each code when its profile accepts it. The stream's period bounds the wait for
the next setpoint, so it is run at the scenario's 20 Hz and at 50 Hz.

Capacity: the simhost's work per physics tick (profiles, one-snapshot fleet step, due telemetry
packed and sent by UDP to a sink) timed flat out for N vehicles, against a bare pymavlink loop
that only packs and sends the same telemetry (LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT at
20 Hz, HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE at 1 Hz) in the same run. Vehicles per process =
simulated seconds per CPU second x N.

CPU (``--cpu``): the same bridge and simhost processes as in the paper run (signed MAVLink 2, physics
100 Hz, telemetry and setpoints 20 Hz, commands at 20 Hz per vehicle), their CPU read from
/proc/PID/stat over a window once every vehicle streams. ``--before TREE`` (a checkout of an
earlier commit, e.g. ``git archive main | tar -x -C /tmp/before``) runs the same measurement with
the children importing bridge/ and simhost/ from that tree, in the same run, side by side; this
process subscribes to every pose, as the agents and the recorder do. The bridge's CPU is also given
per MAVLink message it handled (received + sent): on a loaded machine a starved bridge handles
fewer, and that figure is the one that compares.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

CODE_STEP = 1e-3  # m/s per code: command k flies north at k mm/s, far below saturation
BENCH_KEY = bytes(range(32))  # the CPU rows sign, as the paper run does


def _use_tree(tree: str | None) -> None:
    """Make a spawned child import the project from ``tree`` (spawn copies the parent's sys.path)."""
    if tree is not None:
        sys.path.insert(0, tree)


def _simhost_child(
    count: int,
    ports_out: Any,
    results: Any,
    stop: Any,
    tree: str | None = None,
    physics_rate_hz: float = 200.0,
    signing_key: bytes | None = None,
) -> None:
    _use_tree(tree)
    from simhost.cli import SimhostConfig, build_host
    from simhost.profiles import Profile

    host = build_host(
        SimhostConfig(
            ids=tuple(range(count)),
            profiles=("ardupilot",) * count,
            start_ned_m=tuple((0.0, 3.0 * i, 0.0) for i in range(count)),
            base_port=0,
            prearm_delay_s=0.0,
            physics_rate_hz=physics_rate_hz,
            signing_key=signing_key,
            dynamics="ideal-lag",
        )
    )
    applied: dict[tuple[int, int], float] = {}

    def hook(index: int, profile: Profile) -> None:
        original = profile.accept_setpoint

        def accept(target: Any, t: float) -> bool:
            ok = original(target, t)
            if target.vel_ned_m_s is None:
                return ok
            code = int(round(float(target.vel_ned_m_s[0]) / CODE_STEP))
            if ok and code > 0:
                applied.setdefault((index, code), time.perf_counter())
            return ok

        profile.accept_setpoint = accept  # type: ignore[method-assign]

    for i, ep in enumerate(host.endpoints):
        hook(i, ep.profile)
    ports_out.send(host.ports)
    stop_event = threading.Event()
    threading.Thread(target=lambda: (stop.wait(), stop_event.set()), daemon=True).start()
    host.run(stop_event)
    results.send((applied, host.stats.overruns, host.stats.ticks, host.stats.time_lost_s))
    host.close()


def _bridge_child(
    ports: list[int],
    endpoint: str,
    rate_hz: float,
    ready: Any,
    stop: Any,
    tree: str | None = None,
    signing_key: bytes | None = None,
    counts: Any = None,
) -> None:
    _use_tree(tree)
    import zenoh

    from bridge.bridge import Bridge, VehicleLinkConfig
    from bridge.frames import VehicleTransform
    from bridge.startup import Phase, StartupConfig
    from swarm.zenoh_session import zenoh_config

    links = [
        VehicleLinkConfig(
            robot_id=i,
            url=f"udpout:127.0.0.1:{port}",
            transform=VehicleTransform((0.0, 0.0, 2.0)),
            startup=StartupConfig(takeoff_alt_m=2.0),
            setpoint_rate_hz=rate_hz,
            agent_timeout_s=5.0,
            signing_key=signing_key,
        )
        for i, port in enumerate(ports)
    ]
    t0 = time.monotonic()
    with zenoh.open(zenoh_config(mode="peer", connect=[endpoint], listen=[])) as session:
        bridge = Bridge(links, "bench", lambda: time.monotonic() - t0, session)
        stop_event = threading.Event()
        thread = threading.Thread(target=bridge.run, args=(stop_event,), daemon=True)
        thread.start()
        while not all(link.sequence.phase == Phase.STREAM for link in bridge.links.values()):
            time.sleep(0.1)

        def messages() -> int:
            return sum(link.stats.received + link.stats.sent for link in bridge.links.values())

        at_ready = messages()
        ready.set()
        stop.wait()
        stop_event.set()
        thread.join(10)
        if counts is not None:
            counts.send(messages() - at_ready)


def latency(count: int, rate_hz: float, commands: int) -> dict[str, float]:
    """p50/p99 [ms] from agent publish to the simhost accepting the setpoint, over ``count`` vehicles."""
    import zenoh

    from swarm.messages import VelocityCommand, keys
    from swarm.zenoh_session import free_tcp_port, tcp_endpoint, zenoh_config

    ctx = mp.get_context("spawn")
    endpoint = tcp_endpoint(free_tcp_port())
    stop = ctx.Event()
    ready = ctx.Event()
    ports_rx, ports_tx = ctx.Pipe(duplex=False)
    results_rx, results_tx = ctx.Pipe(duplex=False)
    with zenoh.open(zenoh_config(mode="peer", listen=[endpoint])) as session:
        sim = ctx.Process(target=_simhost_child, args=(count, ports_tx, results_tx, stop))
        sim.start()
        ports = ports_rx.recv()
        bridge = ctx.Process(target=_bridge_child, args=(ports, endpoint, rate_hz, ready, stop))
        bridge.start()
        if not ready.wait(120):
            stop.set()
            raise RuntimeError("bench_mavlink: vehicles did not reach the streaming phase in 120 s")
        publishers = [session.declare_publisher(keys.cmd("bench", i)) for i in range(count)]
        sent: dict[tuple[int, int], float] = {}
        period = 0.02  # the agents' 50 Hz control rate
        for k in range(1, commands + 1):
            t_next = time.perf_counter() + period
            for i, pub in enumerate(publishers):
                # ENU (0, v, 0) is NED north v: the code comes back as vx at the vehicle.
                sent[(i, k)] = time.perf_counter()
                pub.put(VelocityCommand(i, k, 0.0, (0.0, k * CODE_STEP, 0.0)).to_bytes())
            time.sleep(max(0.0, t_next - time.perf_counter()))
        time.sleep(0.5)
        stop.set()
        applied, overruns, ticks, _ = results_rx.recv()
        sim.join(20)
        bridge.join(20)
        for pub in publishers:
            pub.undeclare()
    lat = np.array([applied[key] - sent[key] for key in sent if key in applied]) * 1e3
    return {
        "p50_ms": float(np.percentile(lat, 50)),
        "p99_ms": float(np.percentile(lat, 99)),
        # Commands overtaken by a newer one before the next setpoint are never flown: expected.
        "applied_fraction": len(lat) / len(sent),
        "overrun_fraction": overruns / max(1, ticks),
    }


def _cpu_s(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far [s] (/proc/PID/stat, all its threads)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cpu(count: int, seconds: float, tree: str | None = None) -> dict[str, float]:
    """% of a core used by the bridge and by the simhost process for ``count`` signed vehicles
    flown as in the paper run (physics 100 Hz, telemetry, setpoints and commands 20 Hz), with the
    children importing the project from ``tree`` (None: this checkout)."""
    import zenoh

    from swarm.messages import VelocityCommand, keys
    from swarm.zenoh_session import free_tcp_port, tcp_endpoint, zenoh_config

    ctx = mp.get_context("spawn")
    endpoint = tcp_endpoint(free_tcp_port())
    stop = ctx.Event()
    ready = ctx.Event()
    ports_rx, ports_tx = ctx.Pipe(duplex=False)
    results_rx, results_tx = ctx.Pipe(duplex=False)
    rate_hz = 20.0
    with zenoh.open(zenoh_config(mode="peer", listen=[endpoint])) as session:
        sim = ctx.Process(
            target=_simhost_child, args=(count, ports_tx, results_tx, stop, tree, 100.0, BENCH_KEY)
        )
        sim.start()
        ports = ports_rx.recv()
        counts_rx, counts_tx = ctx.Pipe(duplex=False)
        bridge = ctx.Process(
            target=_bridge_child, args=(ports, endpoint, rate_hz, ready, stop, tree, BENCH_KEY, counts_tx)
        )
        bridge.start()
        if not ready.wait(120):
            stop.set()
            raise RuntimeError("bench_mavlink: vehicles did not reach the streaming phase in 120 s")
        publishers = [session.declare_publisher(keys.cmd("bench", i)) for i in range(count)]
        # the poses go somewhere, as to the agents and the recorder in the paper run
        poses = session.declare_subscriber(keys.pose_all("bench"), lambda _sample: None)
        period = 1.0 / rate_hz
        marks: dict[str, tuple[float, float, float]] = {}
        marks["start"] = (time.perf_counter(), _cpu_s(bridge.pid), _cpu_s(sim.pid))  # type: ignore[arg-type]
        t_next = time.perf_counter()
        for k in range(1, int(seconds * rate_hz) + 1):
            for i, pub in enumerate(publishers):
                pub.put(VelocityCommand(i, k, 0.0, (0.0, k * CODE_STEP, 0.0)).to_bytes())
            t_next += period
            time.sleep(max(0.0, t_next - time.perf_counter()))
        marks["end"] = (time.perf_counter(), _cpu_s(bridge.pid), _cpu_s(sim.pid))  # type: ignore[arg-type]
        stop.set()
        _, overruns, ticks, time_lost_s = results_rx.recv()
        messages = counts_rx.recv()
        sim.join(20)
        bridge.join(20)
        for pub in publishers:
            pub.undeclare()
        poses.undeclare()
    (w0, b0, s0), (w1, b1, s1) = marks["start"], marks["end"]
    wall = w1 - w0
    return {
        "bridge_pct": 100.0 * (b1 - b0) / wall,
        "simhost_pct": 100.0 * (s1 - s0) / wall,
        "overrun_fraction": overruns / max(1, ticks),
        "simhost_time_lost_s": time_lost_s,
        # the bridge's work is per message: this one does not fall when a starved bridge handles fewer
        "bridge_us_per_message": 1e6 * (b1 - b0) / max(1, messages),
        "bridge_messages_per_s": messages / wall,
    }


def capacity(count: int, sim_seconds: float) -> dict[str, float]:
    """Simulated seconds per CPU second for the simhost's tick and for a bare pymavlink telemetry loop."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from simhost.cli import SimhostConfig, build_host

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 16)  # never read: the kernel drops the excess
    sink_addr = sink.getsockname()
    host = build_host(
        SimhostConfig(
            ids=tuple(range(count)),
            profiles=("ardupilot",) * count,
            start_ned_m=tuple((0.0, 3.0 * i, 0.0) for i in range(count)),
            base_port=0,
        )
    )
    for peers in host.peers:
        peers[sink_addr] = float("inf")  # a peer that never expires
    dt = host.dt_s
    ticks = int(sim_seconds / dt)
    start = time.process_time()
    for k in range(ticks):
        host.tick(k * dt, dt)
    sim_cpu = time.process_time() - start
    host.close()

    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mavs = [mavlink.MAVLink(None, srcSystem=i + 1, srcComponent=1) for i in range(count)]
    fast_every = int(round(1.0 / (20.0 * dt)))
    slow_every = int(round(1.0 / dt))
    start = time.process_time()
    for k in range(ticks):
        for mav in mavs:
            frames = []
            if k % fast_every == 0:
                ms = int(k * dt * 1000)
                frames += [
                    mavlink.MAVLink_local_position_ned_message(ms, 1.0, 2.0, -3.0, 0.1, 0.2, 0.0),
                    mavlink.MAVLink_attitude_message(ms, 0.01, 0.02, 0.0, 0, 0, 0),
                    mavlink.MAVLink_global_position_int_message(
                        ms, 473977420, 85455940, 491000, 3000, 10, 20, 0, 0
                    ),
                ]
            if k % slow_every == 0:
                frames += [
                    mavlink.MAVLink_heartbeat_message(2, 3, 81, 4, 4, 3),
                    mavlink.MAVLink_sys_status_message(1, 1, 1, 100, 12600, 500, 100, 0, 0, 0, 0, 0, 0),
                    mavlink.MAVLink_extended_sys_state_message(0, 2),
                ]
            for msg in frames:
                out.sendto(msg.pack(mav), sink_addr)
                mav.seq = (mav.seq + 1) % 256
    bare_cpu = time.process_time() - start
    out.close()
    sink.close()
    return {
        "simhost_vehicles_per_core": count * sim_seconds / sim_cpu,
        "bare_vehicles_per_core": count * sim_seconds / bare_cpu,
        "simhost_us_per_vehicle_tick": sim_cpu / (ticks * count) * 1e6,
    }


def main(argv: list[str] | None = None) -> int:
    """Print the latency rows and the capacity rows."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=22)
    parser.add_argument("--commands", type=int, default=200, help="commands per vehicle (50 Hz)")
    parser.add_argument("--rates", default="20,50", help="bridge setpoint rates to measure [Hz]")
    parser.add_argument("--sim-seconds", type=float, default=5.0, help="simulated time for the capacity run")
    parser.add_argument("--cpu", action="store_true", help="print only the bridge / simhost CPU rows")
    parser.add_argument("--cpu-seconds", type=float, default=10.0, help="CPU measurement window [s]")
    parser.add_argument("--before", metavar="TREE", help="an earlier checkout to measure beside this one")
    parser.add_argument("--repeats", type=int, default=2, help="CPU runs per tree, interleaved")
    args = parser.parse_args(argv)
    if args.cpu:
        trees: list[tuple[str, str | None]] = [("this checkout", None)]
        if args.before:
            trees.insert(0, (f"before ({args.before})", str(Path(args.before).resolve())))
        n = args.vehicles
        print(
            f"MAVLink CPU, N = {n} signed vehicles, physics 100 Hz, telemetry/setpoints/commands 20 Hz,"
            f" {args.cpu_seconds:g} s window, load average {os.getloadavg()[0]:.1f} at start"
        )
        print(
            "| code | run | bridge % of a core | per vehicle | bridge us per message | messages/s "
            "| simhost % of a core | per vehicle | simhost ticks late | simhost time lost s |"
        )
        print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        for run in range(args.repeats):  # interleaved, so a change of load hits both alike
            for label, tree in trees:
                row = cpu(n, args.cpu_seconds, tree)
                print(
                    f"| {label} | {run + 1} | {row['bridge_pct']:.1f} | {row['bridge_pct'] / n:.2f} "
                    f"| {row['bridge_us_per_message']:.0f} | {row['bridge_messages_per_s']:.0f} "
                    f"| {row['simhost_pct']:.1f} | {row['simhost_pct'] / n:.2f} "
                    f"| {row['overrun_fraction']:.1%} | {row['simhost_time_lost_s']:.1f} |",
                    flush=True,
                )
        return 0
    print(f"MAVLink, N = {args.vehicles}, physics 200 Hz, telemetry 20 Hz")
    print("| setpoint rate Hz | p50 ms | p99 ms | commands flown | simhost ticks overrun |")
    print("|---:|---:|---:|---:|---:|")
    for rate in (float(r) for r in args.rates.split(",")):
        row = latency(args.vehicles, rate, args.commands)
        print(
            f"| {rate:g} | {row['p50_ms']:.1f} | {row['p99_ms']:.1f} | {row['applied_fraction']:.0%} "
            f"| {row['overrun_fraction']:.0%} |",
            flush=True,
        )
    cap = capacity(args.vehicles, args.sim_seconds)
    print("| loop | vehicles per core (real time) | us per vehicle-tick |")
    print("|---|---:|---:|")
    print(
        f"| simhost tick (profiles + fleet + telemetry) | {cap['simhost_vehicles_per_core']:.0f} "
        f"| {cap['simhost_us_per_vehicle_tick']:.1f} |"
    )
    bare_us = 1e6 / (cap["bare_vehicles_per_core"] * 200.0)
    print(
        f"| bare pymavlink pack+send of the same telemetry | {cap['bare_vehicles_per_core']:.0f} "
        f"| {bare_us:.1f} |"
    )
    print(f"ratio simhost / bare = {cap['simhost_vehicles_per_core'] / cap['bare_vehicles_per_core']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
