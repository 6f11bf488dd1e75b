"""The agent's receive path, in process: what one neighbour's RobotState costs an agent.

One ``agent.agent.Agent`` of the paper's case takes the RobotStates of its 21 neighbours per
tick, as ``run()`` hands them over after draining its RingChannel: ``on_robot_states`` (decode,
validate, sequence, link model, delay line) on the tick's batch, then ``_take_inbox`` at the tick.
Printed: microseconds of process time per message, for the agent's shortcut (``fast``) and for
every state through ``wire.decode_or_count`` (``checked``, ``Agent.fast_receive`` off), and,
where ``swarm/_wire.c`` is built, for the shortcut on its Python reference (``python take``), in
alternating rounds of one run; with ``--profile`` the cProfile top entries of one ``fast`` round.
No Zenoh: this is the Python side only (the transport is the floor of ``bench_scale``).

Run: ``.venv/bin/python -m bench.bench_receive [--ticks 2000] [--rounds 3] [--profile]``.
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
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args([] if argv is None else argv)

    from agent.agent import Agent, AgentConfig
    from swarm import messages as wire
    from swarm.scenario import load_scenario

    scenario = load_scenario(ROOT / "scenarios" / "paper-torus.toml")
    ids = list(scenario.robots.ids)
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
    count = args.ticks * (len(ids) - 1)

    def receive(fast: bool, profiler: cProfile.Profile | None = None, python_take: bool = False) -> float:
        compiled_take = wire._WIRE
        if python_take:
            wire._WIRE = None
        try:
            return _receive(fast, profiler)
        finally:
            wire._WIRE = compiled_take

    def _receive(fast: bool, profiler: cProfile.Profile | None) -> float:
        agent = Agent(AgentConfig(robot_id=ids[0], scenario=scenario, duration_s=1e9), lambda key, payload: None)
        agent.fast_receive = fast
        last = -1.0
        if profiler is not None:
            profiler.enable()
        started = time.process_time()
        for k, tick in enumerate(samples):
            t = k * period + 0.001
            agent.on_robot_states(tick, t, last)
            agent._take_inbox(t)
            last = t
        spent = time.process_time() - started
        if profiler is not None:
            profiler.disable()
        if agent.counters.messages_rx != count or agent.rejects.total:
            raise SystemExit(f"bench_receive: rx {agent.counters.messages_rx} of {count}, "
                             f"rejected {agent.rejects.total}")  # fmt: skip
        return 1e6 * spent / count

    if args.profile:
        profiler = cProfile.Profile()
        receive(True, profiler)
        pstats.Stats(profiler).sort_stats("tottime").print_stats(14)
        return
    print(f"bench_receive: {count} RobotStates a round, us of process time each "
          f"(the shortcut's take: {wire.take_name()})")  # fmt: skip
    for round_ in range(1, args.rounds + 1):
        fast, checked = receive(True), receive(False)
        line = f"round {round_}: fast {fast:.2f}, checked {checked:.2f} (fast / checked {fast / checked:.2f})"
        if wire._WIRE is not None:
            python = receive(True, python_take=True)
            line += f"; python take {python:.2f} (fast / python take {fast / python:.2f})"
        print(line)


if __name__ == "__main__":
    main(sys.argv[1:])
