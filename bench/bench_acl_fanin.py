"""Does the router's access control lose messages on its own? N client processes through one router.

At N = 100 the recorder of a ``cgvf up`` run hears a fraction of the agents' Diagnostics, and most of
the loss goes with the router's access control (bench/README.md, "Where N = 100's records go,
continued"). This bench takes the swarm away and keeps the rest: the run's own security files
(``swarm.zenoh_security``: usrpwd and the per-member rules of ``--robots`` agents), one
``python -m lab.router``, and one client process per robot with its agent's credentials putting a
sequence-numbered 208-byte payload on its Diagnostics key at 10 Hz. A subscriber with the recorder's
credentials counts what it hears of each robot. Optionally:

- ``--churn``: each client also re-declares a 3 x 3 block of cell subscribers every second (RingChannels
  on ``omega/c/x/y/*`` of a ``--grid`` x ``--grid`` grid, as the agents follow their cells), and with
  ``--grid`` < 20 puts a 60-byte state twice per period on its own cell's key, heard by every block that
  covers it;
- ``--busy K``: K CPU-bound processes run beside, so the machine is saturated as at N = 100.

Each variant (``--variants on,off``: the access control in the router's config, or removed from it)
prints what was sent and heard, and how many robots were heard and heard whole.

Run: ``.venv/bin/python -m bench.bench_acl_fanin --robots 100 --duration 20 --busy 6 --churn --grid 6``
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh

from swarm.messages import keys
from swarm.zenoh_security import swarm_members, write_run_security
from swarm.zenoh_session import free_tcp_port

SWARM = "acl"
CLIENT = r"""
import random, struct, sys, time
import zenoh

config, robot, key, start, duration, churn, grid = sys.argv[1:8]
robot, start, duration, churn, grid = int(robot), float(start), float(duration), churn == "1", int(grid)
rng = random.Random(robot)
with zenoh.open(zenoh.Config.from_file(config)) as session:
    diagnostics = session.declare_publisher(key)
    cell = (robot % grid, (robot // grid) % grid)
    state = session.declare_publisher(f"cgvf/acl/omega/c/{cell[0]}/{cell[1]}/{robot}")
    block, old = [], []
    while time.time() < start:
        time.sleep(0.01)
    k, due = 0, start
    while time.time() < start + duration:
        k += 1
        diagnostics.put(struct.pack("<II", robot, k) + bytes(200))
        if churn:
            if grid < 20:
                state.put(bytes(60))
            if k % 10 == 0:  # a new block each second; the one before goes
                for sub in old:
                    sub.undeclare()
                old = block
                cx, cy = rng.randrange(grid), rng.randrange(grid)
                block = [session.declare_subscriber(f"cgvf/acl/omega/c/{cx + a}/{cy + b}/*",
                                                    zenoh.handlers.RingChannel(64))
                         for a in (-1, 0, 1) for b in (-1, 0, 1)]
        due += 0.1
        if churn and grid < 20:
            time.sleep(max(0.0, due - 0.05 - time.time()))
            state.put(bytes(60))
        time.sleep(max(0.0, due - time.time()))
    time.sleep(1.0)
    print(k)
"""


def _variant(robots: int, access_control: bool, duration_s: float, churn: bool, grid: int) -> str:
    with tempfile.TemporaryDirectory() as tmp:
        endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        members = swarm_members(SWARM, range(robots), False)
        security = write_run_security(Path(tmp), SWARM, members, [endpoint])
        router_config = security.router_config
        if not access_control:  # the same router, usrpwd kept, the rules gone
            data = json.loads(router_config.read_text())
            del data["access_control"]
            router_config = router_config.parent / "router-open.json5"
            router_config.write_text(json.dumps(data))
            os.chmod(router_config, 0o600)
        router = subprocess.Popen(
            [sys.executable, "-m", "lab.router", "--listen", endpoint, "--zenoh-config", str(router_config)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
        )  # fmt: skip
        assert router.stdout is not None
        line = router.stdout.readline()
        if not line.startswith("router ready"):
            raise RuntimeError(f"bench_acl_fanin: router did not start: {line}")
        heard: dict[int, int] = {}
        lock = threading.Lock()

        def count(sample: zenoh.Sample) -> None:
            robot, _ = struct.unpack_from("<II", sample.payload.to_bytes())
            with lock:
                heard[robot] = heard.get(robot, 0) + 1

        counter = zenoh.open(zenoh.Config.from_file(str(security.config_for("recorder"))))
        subscriber = counter.declare_subscriber(keys.diag_all(SWARM), count)
        start = time.time() + 8.0 + 0.05 * robots  # every client connected and declared by then
        clients = [
            subprocess.Popen(
                [sys.executable, "-c", CLIENT, str(security.config_for(f"agent-{i}")), str(i),
                 keys.diag(SWARM, i), str(start), str(duration_s), "1" if churn else "0", str(grid)],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            )  # fmt: skip
            for i in range(robots)
        ]
        sent = []
        for client in clients:
            out, err = client.communicate(timeout=start - time.time() + duration_s + 60)
            if client.returncode != 0:
                raise RuntimeError(f"bench_acl_fanin: a client failed: {err[-500:]}")
            sent.append(int(out))
        time.sleep(0.5)
        subscriber.undeclare()
        counter.close()
        os.killpg(router.pid, signal.SIGINT)
        router.wait(10)
    got = sum(heard.values())
    whole = sum(1 for i in range(robots) if heard.get(i, 0) == sent[i])
    share = 100 * got / max(1, sum(sent))
    return (f"robots {robots}, access control {'on' if access_control else 'off'}: sent {sum(sent)}, "
            f"heard {got} ({share:.1f} %), robots heard {len(heard)}, heard whole {whole}")


def main() -> None:
    parser = argparse.ArgumentParser(prog="bench_acl_fanin", description=__doc__.split("\n")[0])
    parser.add_argument("--robots", type=int, default=100)
    parser.add_argument("--duration", type=float, default=20.0, help="seconds of puts [s]")
    parser.add_argument("--variants", default="on,off", help="access control on, off, or both in turn")
    parser.add_argument("--busy", type=int, default=0, help="CPU-bound processes beside")
    parser.add_argument("--churn", action="store_true", help="cell subscribers re-declared every second")
    parser.add_argument("--grid", type=int, default=20, help="cells per side; < 20 adds the states")
    args = parser.parse_args()
    variants = args.variants.split(",")
    if args.robots < 1 or args.duration <= 0 or args.busy < 0 or not 3 <= args.grid <= 1000 or \
            any(v not in ("on", "off") for v in variants):  # fmt: skip
        parser.error("--robots >= 1, --duration > 0, --busy >= 0, --grid in [3, 1000], --variants of on, off")
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
    try:
        for variant in variants:
            print(_variant(args.robots, variant == "on", args.duration, args.churn, args.grid), flush=True)
    finally:
        for process in busy:
            process.kill()


if __name__ == "__main__":
    main()
