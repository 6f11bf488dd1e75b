"""Where the bridge's loop spends its time: cProfile of ``Bridge.run`` for 22 signed vehicles.

The simhost child of ``bench/bench_mavlink.py`` flies the vehicles (physics 100 Hz, telemetry 20 Hz,
signed MAVLink 2 over UDP); the bridge runs in this process, in a thread profiled from its start,
and this process also publishes every vehicle's VelocityCommand at 20 Hz and subscribes to the poses,
as the agents do. Once every vehicle streams, the profile is cleared and ``--seconds`` of the
streaming phase are profiled. Printed: the MAVLink messages handled in that window and the
functions by their own time. The profiler inflates every call's time, Python's the most: read the
counts and the order, not the microseconds.

Run: ``.venv/bin/python -m bench.bench_bridge_profile [--seconds 15] [--top 25]``
"""

from __future__ import annotations

import argparse
import cProfile
import multiprocessing as mp
import pstats
import threading
import time


def main() -> None:
    parser = argparse.ArgumentParser(prog="bench_bridge_profile", description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=15.0, help="streaming time profiled [s]")
    parser.add_argument("--top", type=int, default=25, help="functions printed")
    parser.add_argument("--vehicles", type=int, default=22)
    args = parser.parse_args()
    if args.seconds <= 0 or args.top < 1 or not 1 <= args.vehicles <= 254:
        parser.error("--seconds > 0, --top >= 1, --vehicles in [1, 254]")

    import zenoh

    from bench.bench_mavlink import BENCH_KEY, CODE_STEP, _simhost_child
    from bridge.bridge import Bridge, VehicleLinkConfig
    from bridge.frames import VehicleTransform
    from bridge.startup import Phase, StartupConfig
    from swarm.messages import VelocityCommand, keys
    from swarm.zenoh_session import free_tcp_port, tcp_endpoint, zenoh_config

    count, rate_hz = args.vehicles, 20.0
    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    ports_rx, ports_tx = ctx.Pipe(duplex=False)
    results_rx, results_tx = ctx.Pipe(duplex=False)
    sim = ctx.Process(target=_simhost_child, args=(count, ports_tx, results_tx, stop, None, 100.0, BENCH_KEY))
    sim.start()
    ports = ports_rx.recv()
    links = [
        VehicleLinkConfig(
            robot_id=i, url=f"udpout:127.0.0.1:{port}", transform=VehicleTransform((0.0, 0.0, 2.0)),
            startup=StartupConfig(takeoff_alt_m=2.0), setpoint_rate_hz=rate_hz, agent_timeout_s=5.0,
            signing_key=BENCH_KEY,
        )  # fmt: skip
        for i, port in enumerate(ports)
    ]
    endpoint = tcp_endpoint(free_tcp_port())
    profile = cProfile.Profile()
    t0 = time.monotonic()
    try:
        with zenoh.open(zenoh_config(mode="peer", listen=[endpoint])) as agents, \
                zenoh.open(zenoh_config(mode="peer", connect=[endpoint], listen=[])) as session:  # fmt: skip
            bridge = Bridge(links, "bench", lambda: time.monotonic() - t0, session)
            stop_bridge = threading.Event()

            def serve() -> None:
                profile.enable()  # cProfile follows the thread that enables it
                try:
                    bridge.run(stop_bridge)
                finally:
                    profile.disable()

            thread = threading.Thread(target=serve, daemon=True)
            thread.start()
            deadline = time.monotonic() + 120.0
            while not all(link.sequence.phase == Phase.STREAM for link in bridge.links.values()):
                if time.monotonic() > deadline:
                    raise RuntimeError("bench_bridge_profile: the vehicles did not all stream in 120 s")
                time.sleep(0.1)
            publishers = [agents.declare_publisher(keys.cmd("bench", i)) for i in range(count)]
            poses = agents.declare_subscriber(keys.pose_all("bench"), lambda _sample: None)

            def handled() -> int:
                return sum(link.stats.received + link.stats.sent for link in bridge.links.values())

            profile.clear()
            start = handled()
            period, t_next = 1.0 / rate_hz, time.perf_counter()
            for k in range(1, int(args.seconds * rate_hz) + 1):
                for i, publisher in enumerate(publishers):
                    publisher.put(VelocityCommand(i, k, 0.0, (0.0, k * CODE_STEP, 0.0)).to_bytes())
                t_next += period
                time.sleep(max(0.0, t_next - time.perf_counter()))
            messages = handled() - start
            stop_bridge.set()
            thread.join(10)
            for publisher in publishers:
                publisher.undeclare()
            poses.undeclare()
    finally:
        stop.set()
        if results_rx.poll(20):  # the simhost's counts, sent as it stops (bench_mavlink.cpu reads them)
            results_rx.recv()
        sim.join(20)
    print(f"bench_bridge_profile: {count} vehicles, {args.seconds:g} s streaming, {messages} MAVLink messages "
          f"handled ({messages / args.seconds:.0f} a second)")  # fmt: skip
    pstats.Stats(profile).sort_stats("tottime").print_stats(args.top)


if __name__ == "__main__":
    main()
