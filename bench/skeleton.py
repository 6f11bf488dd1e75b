"""The floor: a process with an agent's Zenoh traffic and none of its work.

It opens a client session on the run's router, declares what ``agent.agent.run`` declares
(a RingChannel subscriber on every robot's Omega, drained once per control tick; a callback
subscriber on the target; a liveliness token and a liveliness subscriber on the agents'), and
publishes payloads of the agent's sizes at the agent's rates on the agent's keys: RobotState and
VelocityCommand at the publish rate (DROP; the command, as an ideal vehicle's, only while a
subscriber matches it), Diagnostics at the diagnostics rate and ProcessStats
at 1 Hz from a thread of their own (BLOCK). Samples are taken out of Zenoh as the agent takes
them (``payload.to_bytes()``, ``str(key_expr)``) and counted, not decoded. No law, no numpy.

With ``--role target`` it publishes TargetState at the target rate instead (the floor's
stand-in for ``cgvf target``). ``--hear K`` subscribes to K neighbours' keys only (one
RingChannel each), to measure what a smaller fan-in costs.

On exit it prints one JSON line: ticks, missed deadlines, samples received.

Run by ``bench/bench_scale.py``; by hand::

    python -m bench.skeleton --connect tcp/127.0.0.1:7447 --id 0 --count 22 --epoch <unix s> --duration 20
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import random
import signal
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

import zenoh

from swarm import messages as wire
from swarm.zenoh_session import zenoh_config

STATE_RING_SIZE = 4096  # as agent.agent.STATE_RING_SIZE


def payloads(robot_id: int, neighbours_in_diag: int) -> dict[str, bytes]:
    """Payloads of the agent's message sizes (3-D surface), encoded once."""
    three = (0.0, 0.0, 0.0)
    two = (0.0, 0.0)
    return {
        "omega": wire.RobotState(robot_id, 1, 0.0, two, two, 1.0).to_bytes(),
        "cmd": wire.VelocityCommand(robot_id, 1, 0.0, three).to_bytes(),
        "diag": wire.Diagnostics(
            robot_id=robot_id, seq=1, t_s=0.0, x=three, omega=two, omega_hat=two, omega_rate=two,
            phi=three, eta=two, u=three, min_neighbour_distance=1.0,
            neighbour_ids=tuple(range(neighbours_in_diag)), missed_deadlines=0, link_dropped=0,
            link_delayed=0, rx_rejected=0, t_compute_s=0.0,
        ).to_bytes(),  # fmt: skip
        "stats": wire.ProcessStats(
            robot_id=robot_id, seq=1, t_s=0.0, messages_rx=0, messages_tx=0, missed_deadlines=0,
            link_dropped=0, link_delayed=0, rx_rejected=0, cpu_s=0.0, rss_bytes=0.0,
        ).to_bytes(),  # fmt: skip
        "target": wire.TargetState(1, 0.0, two, two).to_bytes(),
    }


def run(args: argparse.Namespace, stop: threading.Event) -> dict[str, Any]:
    config = zenoh_config(mode="client", connect=[args.connect], connect_timeout_s=30.0)
    for setting in args.zenoh_json:
        path, value = setting.split("=", 1)
        config.insert_json5(path, value)
    swarm = args.swarm
    keys = wire.keys
    data = payloads(args.id, args.diag_neighbours)
    received = 0
    with zenoh.open(config) as session:
        if args.role == "target":
            drop = zenoh.CongestionControl.DROP
            publisher = session.declare_publisher(keys.target(swarm), congestion_control=drop)
            ticks = _loop(args, stop, 1.0 / args.target_rate, lambda t, t_tick: publisher.put(data["target"]))
            publisher.undeclare()
            return {"role": "target", "ticks": ticks[0], "missed": ticks[1]}

        block, drop = zenoh.CongestionControl.BLOCK, zenoh.CongestionControl.DROP
        state_pub = session.declare_publisher(keys.omega(swarm, args.id), congestion_control=drop)
        cmd_pub = session.declare_publisher(keys.cmd(swarm, args.id), congestion_control=drop)
        # as the agent with ideal vehicles: the command goes out while a subscriber matches it
        cmd_watched = [False]
        cmd_matching = cmd_pub.declare_matching_listener(
            lambda status: cmd_watched.__setitem__(0, status.matching)
        )
        cmd_watched[0] = cmd_pub.matching_status.matching
        diag_pub = session.declare_publisher(keys.diag(swarm, args.id), congestion_control=block)
        stats_pub = session.declare_publisher(keys.stats(swarm, "agent", args.id), congestion_control=block)
        outbox: queue.Queue[Any] = queue.Queue(maxsize=2000)

        def drain_outbox() -> None:
            while (item := outbox.get()) is not None:
                item[0].put(item[1])

        sender = threading.Thread(target=drain_outbox, daemon=True)
        sender.start()
        remote = zenoh.Locality.REMOTE
        if args.hear is None:
            heard = [keys.omega_all(swarm)]
        else:
            heard = [keys.omega(swarm, j) for j in range(args.count) if j != args.id][: args.hear]
        rings = [
            session.declare_subscriber(key, zenoh.handlers.RingChannel(STATE_RING_SIZE),
                                       allowed_origin=remote)
            for key in heard
        ]
        heard_target = [0]

        def on_target(sample: Any) -> None:
            sample.payload.to_bytes()
            str(sample.key_expr)
            heard_target[0] += 1

        target_sub = session.declare_subscriber(keys.target(swarm), on_target, allowed_origin=remote)
        liveliness = session.liveliness()
        token = liveliness.declare_token(keys.alive(swarm, "agent", args.id))
        watcher = liveliness.declare_subscriber(keys.alive_all(swarm, "agent"), lambda sample: None)
        publish_period = 1.0 / args.publish_rate
        diag_period = 1.0 / args.diagnostics_rate
        due = {"state": -math.inf, "diag": -math.inf, "stats": 1.0}

        def tick(t: float, t_tick: float) -> None:
            # rates on the scheduled tick time, as the agent keeps them (Agent.step)
            nonlocal received
            for ring in rings:
                while (sample := ring.try_recv()) is not None:
                    sample.payload.to_bytes()
                    str(sample.key_expr)
                    received += 1
            if t_tick - due["state"] >= publish_period - 1e-6:
                state_pub.put(data["omega"])
                if cmd_watched[0]:
                    cmd_pub.put(data["cmd"])
                due["state"] = t_tick
            if t_tick - due["diag"] >= diag_period - 1e-6:
                outbox.put_nowait((diag_pub, data["diag"]))
                due["diag"] = t_tick
            if t >= due["stats"]:
                outbox.put_nowait((stats_pub, data["stats"]))
                due["stats"] += 1.0

        ticks, missed = _loop(args, stop, 1.0 / args.control_rate, tick)
        outbox.put(None)
        sender.join(timeout=5.0)
        entities = (*rings, target_sub, watcher, token, cmd_matching, state_pub, cmd_pub, diag_pub, stats_pub)
        for entity in entities:
            entity.undeclare()
    return {"role": "agent", "id": args.id, "ticks": ticks, "missed": missed, "received": received,
            "target_received": heard_target[0]}  # fmt: skip


def _loop(args: argparse.Namespace, stop: threading.Event, period: float, work: Any) -> tuple[int, int]:
    """The agent's loop timing: its phase, a deadline per period, overruns counted and skipped."""
    epoch = args.epoch
    rng = random.Random((os.getpid() << 8) ^ args.id)
    phase = rng.uniform(0.0, period) if args.phase == "random" else float(args.phase) * period
    tick = max(phase, time.time() - epoch)
    ticks = missed = 0
    while not stop.is_set():
        wait = tick - (time.time() - epoch)
        if wait > 0 and stop.wait(wait):
            break
        t = time.time() - epoch
        if t >= args.duration:
            break
        work(t, tick)
        ticks += 1
        tick += period
        late = time.time() - epoch - tick
        if late > 0:
            skipped = int(late // period) + 1
            missed += skipped
            tick += skipped * period
    return ticks, missed


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="skeleton", description=__doc__.splitlines()[0])
    parser.add_argument("--connect", required=True, help="the router's endpoint")
    parser.add_argument("--swarm", default="floor")
    parser.add_argument("--role", choices=("agent", "target"), default="agent")
    parser.add_argument("--id", type=int, default=0)
    parser.add_argument("--count", type=int, required=True, help="robots in the swarm")
    parser.add_argument("--hear", type=int, default=None, help="subscribe to this many neighbours only")
    parser.add_argument("--epoch", type=float, required=True, help="swarm time 0 [unix s]")
    parser.add_argument("--duration", type=float, required=True, help="stop at this swarm time [s]")
    parser.add_argument("--control-rate", type=float, default=50.0)
    parser.add_argument("--publish-rate", type=float, default=50.0)
    parser.add_argument("--diagnostics-rate", type=float, default=10.0)
    parser.add_argument("--target-rate", type=float, default=20.0)
    parser.add_argument("--zenoh-json", action="append", default=[], metavar="PATH=JSON5",
                        help="a session config setting, e.g. transport/link/tx/queue/batching/enabled=false")
    parser.add_argument("--phase", default="0",
                        help="tick phase as a fraction of the period, or 'random' (default 0: aligned, "
                             "as the agent's [swarm] tick_phase)")
    parser.add_argument("--diag-neighbours", type=int, default=6, help="neighbour ids in a Diagnostics")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(json.dumps(run(args, stop)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
