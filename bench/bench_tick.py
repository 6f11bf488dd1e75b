"""The agent's tick, in process: what one control step of one robot costs, 21 neighbours, 50 Hz.

The paper's 22 robots as ``agent.agent.Agent`` objects in one process, exchanging their real
wire payloads through the same ``on_robot_state`` / ``on_target_state`` handlers the Zenoh
callbacks call (virtual time, random phases, a target at 20 Hz), for ``--seconds`` of swarm
time. Printed: microseconds of process time per ``Agent.step`` (the tick: inbox, sub-steps,
law, safety rule, publishing) and per received RobotState, averaged over all robots after the
first second; with ``--profile`` the cProfile top entries of the ticks; with ``--parts`` the thread
time of each part of the tick and of the receive path per call and per tick (each part wrapped, and
the wrappers add their own cost to every call, so the parts add up to a little more than the totals).
With ``--vehicles mavlink`` each agent flies a vehicle as a MAVLink agent does (a command every tick,
made for a lagging vehicle, x from the vehicle's pose): the vehicle flies the agent's last command
exactly and reports its pose (a ``VehiclePose`` through ``on_pose``) before each of the agent's ticks.

Before / after in one run: ``PYTHONPATH=/tmp/before .venv/bin/python bench/bench_tick.py`` runs
an earlier commit's agent (a git worktree) with this file.

Run: ``.venv/bin/python -m bench.bench_tick [--seconds 20] [--profile] [--parts] [--vehicles mavlink]``.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import random
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="bench_tick", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="swarm time simulated [s]")
    parser.add_argument("--rate", type=float, default=50.0, help="control = publish rate [Hz]")
    parser.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "paper-torus.toml",
                        help="its robots, all in this process (default: the paper's 22)")
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--parts", action="store_true", help="time each part of the tick and of receiving")
    parser.add_argument("--vehicles", choices=("ideal", "mavlink"), default="ideal",
                        help="mavlink: each agent flies a vehicle that reports its pose (default ideal)")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)

    import logging

    import agent.agent as agent_module
    from agent.agent import Agent, AgentConfig
    from cgvf.networked import core_name
    from swarm import messages as wire
    from swarm.scenario import load_scenario

    logging.getLogger("cgvf.agent").setLevel(logging.ERROR)
    parts = _time_parts(agent_module) if args.parts else None
    scenario = load_scenario(args.scenario)
    swarm = scenario.swarm.id
    ids = list(scenario.robots.ids)
    now = [0.0]
    agents: list[Agent] = []
    pending: list[tuple[bytes, str, int]] = []  # published, handed over before the next tick
    flying: dict[int, list[Any]] = {}  # mavlink: robot -> [t, position, velocity, pose seq]

    def publisher(robot: int) -> Callable[[str, bytes], None]:
        def publish(key: str, payload: bytes) -> None:
            kind = key.split("/")[2]
            if kind == "omega" and not wire.keys.is_omega_slow(key):
                pending.append((payload, key, robot))
            elif kind == "cmd" and robot in flying:
                flying[robot][2] = wire.VelocityCommand.from_bytes(payload).vel_enu_m_s

        return publish

    for robot in ids:
        cfg = AgentConfig(
            robot_id=robot, scenario=scenario, duration_s=args.seconds + 1.0,
            control_rate_hz=args.rate, publish_rate_hz=args.rate, vehicles=args.vehicles,
        )  # fmt: skip
        agents.append(Agent(cfg, publisher(robot)))
        if args.vehicles == "mavlink":
            flying[robot] = [0.0, tuple(agents[-1].x[0].tolist()), (0.0, 0.0, 0.0), 0]
    for robot_agent in agents:
        robot_agent.publish_initial(0.0)
    period = 1.0 / args.rate
    rng = random.Random(0)
    phases = [rng.uniform(0.0, period) for _ in agents]
    events = sorted(
        (phases[i] + k * period, i) for i in range(len(agents)) for k in range(int(args.seconds * args.rate))
    )
    drift = agents[0].drift
    target_key = wire.keys.target(swarm)
    step_s = receive_s = 0.0
    steps = received = 0
    next_target = 0.0
    profiler = cProfile.Profile() if args.profile else None
    takes_tick = "t_tick" in agent_module.Agent.step.__code__.co_varnames
    for t, i in events:
        now[0] = t
        measured = t >= 1.0
        started = time.process_time()
        if t >= next_target:
            target = wire.TargetState(int(t * 1000) + 1, t, tuple(t * drift), tuple(drift)).to_bytes()
            for robot_agent in agents:
                robot_agent.on_target_state(target, target_key, t)
            next_target += 0.05
        for payload, key, sender in pending:
            for j, robot_agent in enumerate(agents):
                if ids[j] != sender:
                    robot_agent.on_robot_state(payload, key, t)
                    received += measured
        pending.clear()
        vehicle = flying.get(ids[i])
        if vehicle is not None:  # the vehicle flies the last command up to now and says where it is
            t_last, pos, vel, seq = vehicle
            pos = tuple(p + (t - t_last) * v for p, v in zip(pos, vel, strict=True))
            vehicle[:] = [t, pos, vel, seq + 1]
            pose = wire.VehiclePose(ids[i], seq + 1, t, pos, vel).to_bytes()
            agents[i].on_pose(pose, wire.keys.pose(swarm, ids[i]), t)
        middle = time.process_time()
        if profiler is not None and measured:
            profiler.enable()
        if takes_tick:
            agents[i].step(t + rng.uniform(0.0, 0.002), t)
        else:
            agents[i].step(t + rng.uniform(0.0, 0.002))
        if profiler is not None:
            profiler.disable()
        done = time.process_time()
        if measured:
            receive_s += middle - started
            step_s += done - middle
            steps += 1
    states = sum(a.counters.messages_tx for a in agents)
    print(
        f"bench_tick ({Path(agent_module.__file__).resolve().parents[1]}, {core_name()} core): {steps} ticks, "
        f"{1e6 * step_s / steps:.1f} us per tick, {1e6 * receive_s / max(received, 1):.1f} us per RobotState "
        f"received; at {args.rate:g} Hz with {len(ids) - 1} neighbours: tick {100 * step_s / steps * args.rate:.2f} % "
        f"+ receive {100 * receive_s / max(received, 1) * (len(ids) - 1) * args.rate:.2f} % of a core; "
        f"{states} messages sent"
    )
    if profiler is not None:
        pstats.Stats(profiler).sort_stats("tottime").print_stats(18)
    if parts is not None:
        totals, calls = parts
        for name in sorted(totals, key=lambda k: -totals[k]):
            print(
                f"  {name:16s} {1e6 * totals[name] / calls[name]:7.1f} us a call, {calls[name]:6d} calls, "
                f"{1e6 * totals[name] / max(calls['step'], 1):7.1f} us a tick"
            )


PARTS = (
    "step", "_refresh_clocks", "_take_inbox", "_drop_stale", "_publish", "on_robot_state", "on_target_state",
)


def _time_parts(agent_module: Any) -> tuple[dict[str, float], dict[str, int]]:
    """Wrap the Agent's methods in ``PARTS`` and its integrator with thread-time counters
    (thread time: the machine is shared, and wall time would count the others' slices)."""
    totals: dict[str, float] = {}
    calls: dict[str, int] = {}

    def wrap(owner: Any, name: str) -> None:
        inner = getattr(owner, name)
        totals[name], calls[name] = 0.0, 0

        def timed(*args: Any, **kwargs: Any) -> Any:
            started = time.thread_time()
            try:
                return inner(*args, **kwargs)
            finally:
                totals[name] += time.thread_time() - started
                calls[name] += 1

        setattr(owner, name, timed)

    for name in PARTS:
        if hasattr(agent_module.Agent, name):
            wrap(agent_module.Agent, name)
    # the agent's integrator: advance_one_floats since the agent's state is floats (advance_one before)
    wrap(agent_module, "advance_one_floats" if hasattr(agent_module, "advance_one_floats") else "advance_one")
    return totals, calls


if __name__ == "__main__":
    main()
