"""The clock-offset safety test (issue 9, clocks): one robot's clock is off, and no pair reaches r.

Several ``Agent`` objects exchange real payloads in one process, in virtual time (as in
test_agent_stalls.py). Robot ``OFF`` reads every clock ``OFFSET_S`` ahead of the others: it ticks,
stamps and receives on that clock, as ``cgvf-agent --clock-offset-s`` does. Its neighbours then
misjudge the age of its messages by the offset: they place it ``OFFSET_S * |drift|`` behind along
the drift, and it places them as far ahead. Without a bound on the offset that breaches r; with
the exchanges ``swarm.clock_sync.ClockPinger`` makes (simulated here on the same virtual clocks,
a round trip of ``RTT_S``), or with a configured bound that covers the offset, it does not.
"""

from __future__ import annotations

import numpy as np
import pytest
from support import phased_ticks, quiet_loggers, torus_scenario_toml

from agent.agent import Agent, AgentConfig
from swarm.scenario import loads_scenario

SCENARIO = torus_scenario_toml(
    "clocks", robots=6, seed=3, duration_s=30.0, sections="[swarm]\nclock_offset_bound_s = {bound}"
)
R_SAFE = 0.4
RATE_HZ = 50.0
OFF = 2
OFFSET_S = 0.3
RTT_S = 0.004


class Swarm:
    """Agents in virtual (true) time; robot ``OFF``'s clock reads ``OFFSET_S`` ahead."""

    def __init__(self, bound_s: float, measure: bool, offset_s: float = OFFSET_S) -> None:
        self.scenario = loads_scenario(SCENARIO.format(bound=bound_s))
        self.ids = list(self.scenario.robots.ids)
        self.offset = {robot: offset_s if robot == OFF else 0.0 for robot in self.ids}
        self.now = 0.0
        self.measure = measure
        self.agents = {robot: self._agent(robot) for robot in self.ids}
        for agent in self.agents.values():
            for robot in self.ids:
                agent.on_liveliness(robot, alive=True)
        self.min_distance = np.inf

    def _agent(self, robot: int) -> Agent:
        cfg = AgentConfig(robot_id=robot, scenario=self.scenario, duration_s=60.0)

        def publish(key: str, payload: bytes) -> None:
            if key.split("/")[2] != "omega":
                return
            for other, agent in self.agents.items():
                if other != robot:
                    agent.on_robot_state(payload, key, self.now + self.offset[other])

        return Agent(cfg, publish)

    def _ping_all(self, t: float) -> None:
        """What every agent's pinger measures: a query at t, answered at t + RTT/2, back at t + RTT."""
        for robot, agent in self.agents.items():
            for peer in self.ids:
                if peer != robot:
                    mine, theirs = self.offset[robot], self.offset[peer]
                    agent.clock_offsets.add(peer, t + mine, t + RTT_S / 2 + theirs, t + RTT_S + mine)

    def run(self, t_to: float) -> float:
        for agent in self.agents.values():
            agent.publish_initial(0.0)
        events = phased_ticks(self.ids, RATE_HZ, 0.0, t_to)
        next_ping = 0.0
        for t, robot in events:
            self.now = t
            if self.measure and t >= next_ping:
                self._ping_all(t)
                next_ping += 1.0
            self.agents[robot].step(t + self.offset[robot])
            self._measure(t)
        return self.min_distance

    def _measure(self, t: float) -> None:
        places = []
        for robot, agent in self.agents.items():
            if agent.t_last is not None:  # its last tick, in true time, and the drift since
                places.append(agent.omega[0] + (t - (agent.t_last - self.offset[robot])) * agent.drift)
        for i, a in enumerate(places):
            for b in places[i + 1 :]:
                self.min_distance = min(self.min_distance, float(np.linalg.norm(a - b)))


@pytest.fixture(autouse=True)
def _quiet() -> None:
    quiet_loggers("cgvf.agent", "swarm.clock_sync")


@pytest.mark.parametrize("offset_s", [OFFSET_S, -OFFSET_S], ids=["ahead", "behind"])
def test_without_a_bound_the_offset_clock_breaches_r(offset_s: float) -> None:
    """The failure the bound prevents: ages taken at face value across clocks 0.3 s apart (the
    code before clock_sync did exactly this; it is what clock_offset_bound_s = 0 unmeasured does)."""
    assert Swarm(bound_s=0.0, measure=False, offset_s=offset_s).run(15.0) <= R_SAFE


@pytest.mark.parametrize("offset_s", [OFFSET_S, -OFFSET_S], ids=["ahead", "behind"])
def test_with_the_measured_offset_every_pair_stays_apart(offset_s: float) -> None:
    swarm = Swarm(bound_s=0.005, measure=True, offset_s=offset_s)
    assert swarm.run(15.0) > R_SAFE
    for robot, agent in swarm.agents.items():
        peer, theta = (0, -offset_s) if robot == OFF else (OFF, offset_s)  # the peer's clock minus ours
        offset, error = agent.clock_bounds.correction(peer)
        assert abs(offset - theta) <= error <= RTT_S
        if robot != OFF:
            assert agent.counters.clock_warnings == 1  # beyond max_clock_offset_s: warned, once


def test_a_configured_bound_that_covers_the_offset_is_safe_unmeasured() -> None:
    assert Swarm(bound_s=0.35, measure=False).run(15.0) > R_SAFE
