"""The agent's logic without a network: several Agent objects exchanging payloads in one process.

The transport is replaced by direct calls of the same ``on_*`` handlers the Zenoh callbacks
use, with the real wire format and the real link model; time is virtual. The real processes
over Zenoh are tested in tests/system.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from support import phased_ticks, quiet_loggers, torus_scenario_toml

from agent.agent import Agent, AgentConfig
from swarm import messages as wire
from swarm.scenario import loads_scenario

SCENARIO = torus_scenario_toml(
    "six", robots=6, seed=3, duration_s=10.0, target="heard_by = {heard_by}",
    sections="""
[estimator]
graph = "ring"
gain = 5.0
[link]
loss = {loss}
delay_s = {delay}
seed = 1
""",
)  # fmt: skip


class InProcessSwarm:
    def __init__(self, heard_by: str = '"all"', loss: float = 0.0, delay: float = 0.0) -> None:
        self.scenario = loads_scenario(SCENARIO.format(heard_by=heard_by, loss=loss, delay=delay))
        self.now = 0.0
        self.sent: dict[str, int] = {}
        self.muted: set[str] = set()  # kinds of message sent but not delivered
        self.agents: list[Agent] = []
        for robot in self.scenario.robots.ids:
            cfg = AgentConfig(robot_id=robot, scenario=self.scenario, duration_s=10.0)
            self.agents.append(Agent(cfg, self._publisher(robot)))

    def _publisher(self, robot: int):  # type: ignore[no-untyped-def]
        def publish(key: str, payload: bytes) -> None:
            kind = key.split("/")[2]
            self.sent[kind] = self.sent.get(kind, 0) + 1
            if kind in self.muted:
                return
            for other in self.agents:
                if other.cfg.robot_id == robot:
                    continue
                if kind == "omega":
                    other.on_robot_state(payload, key, self.now)
                elif kind == "estimate":
                    other.on_estimate(payload, key, self.now)

        return publish

    def broadcast_target(self, t: float) -> None:
        rate = self.agents[0].drift
        msg = wire.TargetState(int(t * 1000) + 1, t, tuple(t * rate), tuple(rate))
        for agent in self.agents:
            agent.on_target_state(msg.to_bytes(), wire.keys.target(self.scenario.swarm.id), t)

    def run(
        self, duration_s: float, rate_hz: float = 50.0, from_s: float = 0.0,
        after_step: Callable[[Agent, float], None] | None = None,
    ) -> list[float]:
        """Tick every agent from ``from_s`` (0: the start, after the initial announcements) to
        ``duration_s``; ``after_step(agent, t)`` after each tick."""
        if from_s == 0.0:
            for agent in self.agents:
                agent.publish_initial(0.0)
        events = phased_ticks(list(range(len(self.agents))), rate_hz, from_s, duration_s)
        distances = []
        next_target = from_s
        for t, i in events:
            self.now = t
            if t >= next_target:
                self.broadcast_target(t)
                next_target += 0.05
            self.agents[i].step(t)
            if after_step is not None:
                after_step(self.agents[i], t)
            omega = np.array([a.omega[0] for a in self.agents])
            d = np.linalg.norm(omega[:, None] - omega[None], axis=2) + 9 * np.eye(len(omega))
            distances.append(float(d.min()))
        return distances

    def centroid_error(self) -> float:
        omega = np.array([a.omega[0] for a in self.agents])
        return float(np.linalg.norm(omega.mean(axis=0) - self.agents[0].omega_hat))


@pytest.fixture(autouse=True)
def _quiet() -> None:
    quiet_loggers("cgvf.agent")


def test_agents_keep_the_barrier_and_gather_around_the_target() -> None:
    swarm = InProcessSwarm()
    start = swarm.centroid_error()
    distances = swarm.run(8.0)
    assert min(distances) > 0.4
    assert swarm.centroid_error() < 0.3 * start
    assert max(np.abs(a.law.phi).max() for a in swarm.agents) < 0.5
    assert "estimate" not in swarm.sent  # everyone hears the target: no estimator traffic


def test_with_delay_and_loss_no_pair_reaches_r() -> None:
    swarm = InProcessSwarm(loss=0.3, delay=0.15)
    distances = swarm.run(6.0)
    assert min(distances) > 0.4
    dropped = sum(a.link.totals().dropped for a in swarm.agents)
    assert dropped > 0  # the link model was really in the way


def test_robots_that_do_not_hear_the_target_estimate_it() -> None:
    swarm = InProcessSwarm(heard_by="[0]")
    swarm.run(8.0)
    errors = [float(np.linalg.norm(a.omega_hat - a.drift * a.t_last)) for a in swarm.agents]
    assert swarm.sent["estimate"] > 0
    assert max(errors) < 1e-2, errors


def test_a_malformed_or_forged_message_is_counted_and_changes_nothing() -> None:
    swarm = InProcessSwarm()
    agent = swarm.agents[0]
    before = dict(agent.neighbours)
    key = wire.keys.omega(swarm.scenario.swarm.id, 3)
    agent.on_robot_state(b"\x00garbage", key, 0.0)
    forged = wire.RobotState(4, 1, 0.0, (9.0, 9.0), (0.0, 0.0)).to_bytes()  # id 4 on robot 3's key
    agent.on_robot_state(forged, key, 0.0)
    assert agent.rejects.total == 2
    assert agent.rejects.as_dict() == {"magic": 1, "id_mismatch": 1}
    assert len(agent.inbox) == 0 and agent.neighbours.keys() == before.keys()


def test_estimates_no_longer_heard_are_dropped_after_the_timeout() -> None:
    # the states keep coming (so no in-law robot times out): only the estimates' own age drops them
    swarm = InProcessSwarm(heard_by="[0]")
    swarm.run(2.0)
    assert all(a.estimates for a in swarm.agents[1:])
    swarm.muted.add("estimate")
    timeout = swarm.agents[0].cfg.neighbour_timeout_s

    def no_estimate_older_than_the_timeout(agent: Agent, t: float) -> None:
        assert len(agent.in_law) == len(agent.neighbours), (agent.cfg.robot_id, t)
        ages = {robot_id: t - t_send for robot_id, (_, t_send) in agent.estimates.items()}
        assert all(age <= timeout for age in ages.values()), (agent.cfg.robot_id, t, ages)

    swarm.run(3.0, from_s=2.0, after_step=no_estimate_older_than_the_timeout)
    assert not any(a.estimates for a in swarm.agents), [sorted(a.estimates) for a in swarm.agents]


def test_a_robot_whose_token_comes_back_is_avoided_as_never_heard_at_the_next_tick() -> None:
    swarm = InProcessSwarm()
    swarm.run(1.0)
    agent = swarm.agents[0]
    agent.on_liveliness(5, alive=False)
    agent.step(1.02)
    assert 5 not in agent.neighbours
    agent.on_liveliness(5, alive=True)
    agent.step(1.04)  # robot 5 has sent nothing since its token came back
    assert 5 in agent.neighbours and 5 not in agent.heard


def test_a_robot_whose_token_vanishes_is_forgotten_at_the_next_tick() -> None:
    swarm = InProcessSwarm()
    swarm.run(1.0)
    agent = swarm.agents[0]
    assert 5 in agent.neighbours
    agent.on_liveliness(5, alive=False)
    agent.step(1.02)
    assert 5 not in agent.neighbours and agent.counters.neighbours_dropped >= 1
