"""The neighbourhood scheme in one process: promises, deliveries and full-rate cover, no Zenoh.

N ``Agent`` objects of a scenario tick in one process (phases staggered, as ``cgvf up``'s), and
a stand-in for the router delivers each published state to the agents that subscribed to its
key: with the cells, a cell key to the agents whose block holds that cell, the slow key to all;
without them, every state to all. Reported per run:

- the speed promises robots send (``RobotState.speed_bound_rad_s``): max and percentiles, over
  the whole run and after the first seconds (the v of the liveness condition of
  docs/NETWORKED.md section 5);
- RobotState samples delivered per agent per second, scheme off and on;
- full-rate cover: of the (robot, neighbour within R) pairs at each tick, the fraction whose
  neighbour's latest state was heard on a cell key within two publish periods.

Transport delay is zero here: the cover measures geometry, the Zenoh test
(tests/integration/test_neighbourhood_zenoh.py) the re-subscription delay.

Run: ``.venv/bin/python -m bench.bench_neighbourhood [--duration 20] [--robots N]
[--scenario scenarios/paper-torus.toml]``.
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agent.agent import Agent, AgentConfig
from agent.neighbourhood import block
from swarm import messages as wire
from swarm.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def run(scenario_path: Path, duration_s: float, cell_rad: float | None, case: str | None) -> dict[str, Any]:
    overrides = {} if cell_rad is None else {"swarm.neighbourhood_cell_rad": cell_rad}
    scenario = load_scenario(scenario_path, case=case, overrides=overrides)
    swarm = scenario.swarm
    ids = list(scenario.robots.ids)
    agents: list[Agent] = []
    now = [0.0]
    delivered = dict.fromkeys(ids, 0)
    promises: list[tuple[float, float]] = []
    heard_full: dict[tuple[int, int], float] = {}  # (receiver, sender) -> t_send of last full-rate state

    def publisher(robot: int) -> Any:
        def publish(key: str, payload: bytes) -> None:
            if wire.parse_kind(key) != "omega":
                return
            msg = wire.RobotState.from_bytes(payload)
            if "/omega/a/" not in key:
                promises.append((msg.t_send, msg.speed_bound_rad_s))
            parts = key.split("/")
            cell = (int(parts[4]), int(parts[5])) if parts[3] == "c" else None
            for other in agents:
                if other.cfg.robot_id == robot:
                    continue
                if cell is not None:
                    own = other.own_cell()
                    assert other.cells is not None and own is not None
                    if cell not in block(own, other.cells.span):
                        continue
                if cell is not None or other.cells is None:
                    heard_full[(other.cfg.robot_id, robot)] = msg.t_send
                delivered[other.cfg.robot_id] += 1
                other.on_robot_state(payload, key, now[0])

        return publish

    for robot in ids:
        cfg = AgentConfig(robot_id=robot, scenario=scenario, duration_s=duration_s,
                          control_rate_hz=swarm.control_rate_hz, publish_rate_hz=swarm.publish_rate_hz,
                          neighbour_timeout_s=swarm.neighbour_timeout_s)
        agents.append(Agent(cfg, publisher(robot)))
    for agent in agents:
        agent.publish_initial(0.0)
    rate = swarm.control_rate_hz
    phases = np.random.default_rng(0).uniform(0, 1 / rate, len(agents))
    ticks = int(duration_s * rate)
    events = sorted((phases[i] + k / rate, i) for i in range(len(agents)) for k in range(ticks))
    big_r = scenario.law.sensing_radius
    fresh_s = 2.0 / swarm.publish_rate_hz
    pairs = covered = 0
    next_target = 0.0
    for t, i in events:
        now[0] = t
        if t >= next_target:  # the target, heard by all
            drift = agents[0].drift
            target = wire.TargetState(int(t * 1000) + 1, t, tuple(t * drift), tuple(drift))
            for agent in agents:
                agent.on_target_state(target.to_bytes(), wire.keys.target(swarm.id), t)
            next_target += 1.0 / scenario.target.rate_hz
        agents[i].step(t, t)
        me = agents[i]
        for other in agents:
            if other is me or other.t_last is None:
                continue
            if np.linalg.norm(me.omega[0] - other.omega[0]) < big_r:
                pairs += 1
                covered += t - heard_full.get((me.cfg.robot_id, other.cfg.robot_id), -np.inf) <= fresh_s
    bounds = np.array(promises)
    late = bounds[bounds[:, 0] >= 5.0, 1] if (bounds[:, 0] >= 5.0).any() else np.zeros(1)
    return {
        "cell_rad": swarm.neighbourhood_cell_rad,
        "samples_per_agent_s": sum(delivered.values()) / len(ids) / duration_s,
        "promise_max": float(bounds[:, 1].max()),
        "promise_p99": float(np.percentile(bounds[:, 1], 99)),
        "promise_p50": float(np.percentile(bounds[:, 1], 50)),
        "promise_max_after_5s": float(late.max()),
        "pairs_within_R_full_rate": covered / pairs if pairs else 1.0,
        "duplicates": sum(a.counters.states_duplicate for a in agents),
        "rejected": sum(a.rejects.total for a in agents),
    }


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="bench_neighbourhood", description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "paper-torus.toml")
    parser.add_argument("--case", default="case1")
    parser.add_argument("--robots", type=int, default=None,
                        help="N robots at the paper density (bench_scale.scenario_for)")
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--cells", default="0,default",
                        help="cell sides [rad] to run, 'default' = the scenario's")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if args.robots is not None:
        from bench.bench_scale import scenario_for

        work = Path(tempfile.mkdtemp(prefix="bench-cells-"))
        args.scenario, args.case = scenario_for(args.robots, args.duration, work), None
    for side in args.cells.split(","):
        cell = None if side == "default" else float(side)
        print(json.dumps(run(args.scenario, args.duration, cell, args.case)), flush=True)


if __name__ == "__main__":
    main()
