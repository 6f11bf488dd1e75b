"""The agent's receive path, in process: what one neighbour's RobotState costs an agent.

One ``agent.agent.Agent`` of the paper's case takes the RobotStates of its 21 neighbours per
tick, as ``run()`` hands them over after draining its RingChannel: ``on_robot_state`` (decode,
validate, sequence, link model, delay line) per sample, then ``_take_inbox`` at the tick. Printed:
microseconds of process time per message, and with ``--profile`` the cProfile top entries.
No Zenoh: this is the Python side only (the transport is the floor of ``bench_scale``).

Run: ``.venv/bin/python -m bench.bench_receive [--ticks 2000] [--profile]``.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="bench_receive", description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=2000)
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args([] if argv is None else argv)

    from agent.agent import Agent, AgentConfig
    from swarm import messages as wire
    from swarm.scenario import load_scenario

    scenario = load_scenario(ROOT / "scenarios" / "paper-torus.toml")
    ids = list(scenario.robots.ids)
    agent = Agent(AgentConfig(robot_id=ids[0], scenario=scenario, duration_s=1e9), lambda key, payload: None)
    swarm = scenario.swarm.id
    period = 0.02
    samples = [
        [
            (wire.RobotState(j, k + 1, k * period, (0.1 * j, 0.0), (0.5, 0.5), 1.0).to_bytes(),
             wire.keys.omega(swarm, j))
            for j in ids[1:]
        ]
        for k in range(args.ticks)
    ]  # fmt: skip

    def receive() -> None:
        last = -1.0
        for k, tick in enumerate(samples):
            t = k * period + 0.001
            for payload, key in tick:
                agent.on_robot_state(payload, key, t, last)
            agent._take_inbox(t)
            last = t

    profiler = cProfile.Profile() if args.profile else None
    started = time.process_time()
    if profiler is not None:
        profiler.enable()
    receive()
    if profiler is not None:
        profiler.disable()
    spent = time.process_time() - started
    count = args.ticks * (len(ids) - 1)
    print(f"bench_receive: {count} RobotStates, {1e6 * spent / count:.1f} us of process time each "
          f"(rx {agent.counters.messages_rx}, rejected {agent.rejects.total})")  # fmt: skip
    if profiler is not None:
        pstats.Stats(profiler).sort_stats("tottime").print_stats(14)


if __name__ == "__main__":
    main(sys.argv[1:])
