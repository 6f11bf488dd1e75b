"""What the run's Zenoh security costs, side by side in one run: open router, usrpwd + access
control (the ``cgvf up`` default), and the same over mutual TLS (``--zenoh-tls``).

For each variant a ``python -m lab.router`` process is started; in this process a publisher
session (robot 1's credentials) and a subscriber session (robot 0's) connect to it. Printed:
the time to write the run's security files for ``--robots`` robots, the time to open a session
(handshake included), and the one-way latency publish -> receive through the router (the sender
stamps ``time.perf_counter`` into the payload; one process, one clock), at ``--rate-hz``.

Run: ``.venv/bin/python bench/bench_zenoh_security.py [--count 1000] [--rate-hz 200] [--robots 22]``
"""

from __future__ import annotations

import argparse
import os
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from swarm.zenoh_security import swarm_members, write_run_security
from swarm.zenoh_session import free_tcp_port, zenoh_config

SWARM = "bench"


def _router(endpoint: str, config: Path | None) -> subprocess.Popen[str]:
    argv = [sys.executable, "-m", "lab.router", "--listen", endpoint]
    if config is not None:
        argv += ["--zenoh-config", str(config)]
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                               start_new_session=True)
    assert process.stdout is not None and process.stdout.readline().startswith("router ready")
    return process


def _variant(name: str, tls: bool | None, count: int, rate_hz: float, robots: int) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        endpoint = f"{'tls' if tls else 'tcp'}/127.0.0.1:{free_tcp_port()}"
        write_s = float("nan")
        configs: dict[str, Path | None] = {"agent-0": None, "agent-1": None}
        router_config = None
        if tls is not None:
            start = time.perf_counter()
            security = write_run_security(Path(tmp), SWARM, swarm_members(SWARM, range(robots), False),
                                          [endpoint], tls=tls)
            write_s = time.perf_counter() - start
            router_config = security.router_config
            configs = {n: security.config_for(n) for n in configs}
        router = _router(endpoint, router_config)
        try:
            start = time.perf_counter()
            sub = zenoh.open(zenoh_config(mode="client", connect=[endpoint], config_file=configs["agent-0"]))
            open_s = time.perf_counter() - start
            pub = zenoh.open(zenoh_config(mode="client", connect=[endpoint], config_file=configs["agent-1"]))
            latencies: list[float] = []
            lock = threading.Lock()

            def on_sample(sample: zenoh.Sample) -> None:
                now = time.perf_counter()
                with lock:
                    latencies.append(now - struct.unpack("<d", sample.payload.to_bytes()[:8])[0])

            subscriber = sub.declare_subscriber(f"cgvf/{SWARM}/omega/*", on_sample)
            publisher = pub.declare_publisher(f"cgvf/{SWARM}/omega/1")
            time.sleep(0.5)  # interests settled
            with lock:
                latencies.clear()
            period = 1.0 / rate_hz
            next_t = time.perf_counter()
            for _ in range(count):
                publisher.put(struct.pack("<d", time.perf_counter()) + bytes(64))
                next_t += period
                time.sleep(max(0.0, next_t - time.perf_counter()))
            time.sleep(0.5)
            subscriber.undeclare()
            publisher.undeclare()
            pub.close()
            sub.close()
        finally:
            os.killpg(router.pid, signal.SIGINT)
            router.wait(15)
            if router.stdout is not None:
                router.stdout.close()
    lat = np.array(latencies) * 1e3
    return {"write_s": write_s, "open_ms": open_s * 1e3, "received": float(len(lat)),
            "p50_ms": float(np.percentile(lat, 50)), "p99_ms": float(np.percentile(lat, 99))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--count", type=int, default=1000)
    parser.add_argument("--rate-hz", type=float, default=200.0)
    parser.add_argument("--robots", type=int, default=22, help="robots whose credentials are written")
    args = parser.parse_args()
    print(f"{args.count} messages at {args.rate_hz:g} Hz per variant; files for {args.robots} robots")
    print(f"{'variant':<22} {'write files':>11} {'open':>9} {'received':>8} {'p50':>8} {'p99':>8}")
    base = None
    for name, tls in (("open router", None), ("usrpwd + acl", False), ("usrpwd + acl + mTLS", True)):
        r = _variant(name, tls, args.count, args.rate_hz, args.robots)
        base = base or r
        written = "-" if np.isnan(r["write_s"]) else f"{r['write_s']:.2f} s"
        print(f"{name:<22} {written:>11} {r['open_ms']:>6.1f} ms {r['received']:>8.0f} "
              f"{r['p50_ms']:>5.3f} ms {r['p99_ms']:>5.3f} ms  (p50 x{r['p50_ms'] / base['p50_ms']:.2f})")


if __name__ == "__main__":
    main()
