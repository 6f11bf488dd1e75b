"""Late, silent, stalled and restarted robots (issue 11): no pair of acting robots reaches r.

Several ``Agent`` objects exchange real payloads in one process, in virtual time (as in
test_agent.py), with a schedule of what goes wrong: a robot whose process is paused (it does
not tick: a SIGSTOP, a starved process), one whose states are not delivered (its process runs,
its messages are lost), a token that vanishes and a fresh process for the same robot. A
paused robot is where the design says it is while it does not tick: moving with the drift from
its last Omega (what it coasts over when it resumes), so distances are measured there.
"""

from __future__ import annotations

from collections.abc import Callable, Collection

import numpy as np
import pytest
from support import phased_ticks, quiet_loggers, torus_scenario_toml

from agent.agent import Agent, AgentConfig
from swarm import messages as wire
from swarm.scenario import initial_state, loads_scenario

SCENARIO = torus_scenario_toml("six", robots=6, seed=3, duration_s=30.0)
R_SAFE = 0.4
RATE_HZ = 50.0


class Schedule:
    """A swarm of Agents in virtual time with faults injected per robot."""

    def __init__(self) -> None:
        self.scenario = loads_scenario(SCENARIO)
        self.swarm = self.scenario.swarm.id
        self.now = 0.0
        self.ids = list(self.scenario.robots.ids)
        self.agents: dict[int, Agent] = {robot: self._agent(robot) for robot in self.ids}
        self.muted: Callable[[int, float], bool] = lambda robot, t: False
        self.paused: Callable[[int, float], bool] = lambda robot, t: False
        self.target_silent: Callable[[float], bool] = lambda t: False
        self.dead: set[int] = set()
        self.min_distance = np.inf
        self.closest: tuple[float, int, int] | None = None
        for agent in self.agents.values():
            for robot in self.ids:
                agent.on_liveliness(robot, alive=True)

    def _agent(self, robot: int) -> Agent:
        cfg = AgentConfig(robot_id=robot, scenario=self.scenario, duration_s=60.0)
        return Agent(cfg, self._publisher(robot))

    def _publisher(self, robot: int) -> Callable[[str, bytes], None]:
        def publish(key: str, payload: bytes) -> None:
            if key.split("/")[2] != "omega" or self.muted(robot, self.now) or robot in self.dead:
                return
            for other, agent in self.agents.items():
                if other != robot and other not in self.dead:
                    agent.on_robot_state(payload, key, self.now)

        return publish

    def restart(self, robot: int) -> Agent:
        """A fresh process for ``robot``: its token reappears for everyone, it knows nothing."""
        self.dead.discard(robot)
        self.agents[robot] = fresh = self._agent(robot)
        for other, agent in self.agents.items():
            agent.on_liveliness(robot, alive=True)
            fresh.on_liveliness(other, alive=True)
        return fresh

    def kill(self, robot: int) -> None:
        self.dead.add(robot)
        for other, agent in self.agents.items():
            if other != robot:
                agent.on_liveliness(robot, alive=False)

    def where(self, robot: int, t: float) -> np.ndarray | None:
        """The robot's Omega at t if it acts: a paused one moves with the drift (it coasts)."""
        agent = self.agents[robot]
        if robot in self.dead or agent.t_last is None:
            return None
        return agent.omega[0] + (t - agent.t_last) * agent.drift

    def run(self, t_from: float, t_to: float, at: Callable[[float], None] | None = None) -> None:
        events = phased_ticks(self.ids, RATE_HZ, t_from, t_to)
        next_target = t_from
        for t, robot in events:
            self.now = t
            if at is not None:
                at(t)
            if t >= next_target:
                if not self.target_silent(t):
                    self._broadcast_target(t)
                next_target += 0.05
            if robot not in self.dead and not self.paused(robot, t):
                self.agents[robot].step(t)
            self._measure(t)

    def _broadcast_target(self, t: float) -> None:
        rate = self.agents[self.ids[0]].drift
        msg = wire.TargetState(int(t * 1000) + 1, t, tuple(t * rate), tuple(rate))
        for agent in self.agents.values():
            agent.on_target_state(msg.to_bytes(), wire.keys.target(self.swarm), t)

    def _measure(self, t: float) -> None:
        places = [(robot, self.where(robot, t)) for robot in self.ids]
        acting = [(robot, w) for robot, w in places if w is not None]
        for i, (a, wa) in enumerate(acting):
            for b, wb in acting[i + 1 :]:
                d = float(np.linalg.norm(wa - wb))
                if d < self.min_distance:
                    self.min_distance, self.closest = d, (round(t, 3), a, b)


@pytest.fixture(autouse=True)
def _quiet() -> None:
    quiet_loggers("cgvf.agent")


def _start(schedule: Schedule, skip: Collection[int] = ()) -> None:
    for robot, agent in schedule.agents.items():
        if robot not in skip:
            agent.publish_initial(0.0)


def test_a_robot_never_heard_is_avoided_until_it_joins_at_a_free_point() -> None:
    late = 2
    schedule = Schedule()
    _start(schedule, skip={late})
    schedule.paused = lambda robot, t: robot == late and t < 12.0
    schedule.run(0.0, 11.0)
    for robot, agent in schedule.agents.items():
        if robot != late:
            assert late in agent.neighbours, f"robot {robot} forgot robot {late}, never heard"
    schedule.run(11.0, 20.0)
    assert schedule.min_distance > R_SAFE, schedule.closest
    joiner = schedule.agents[late]
    assert joiner.counters.joined_at_s is not None and joiner.counters.joined_at_s >= 12.0 + 1.0
    assert all(late in a.in_law for r, a in schedule.agents.items() if r != late and late in a.neighbours)


def test_a_long_silent_robot_with_a_live_token_is_never_forgotten() -> None:
    silent = 5
    schedule = Schedule()
    _start(schedule)
    schedule.muted = lambda robot, t: robot == silent and 2.0 <= t < 16.0
    schedule.run(0.0, 13.0)
    for robot, agent in schedule.agents.items():
        if robot != silent:
            assert silent in agent.neighbours, f"robot {robot} forgot robot {silent} (silent, token alive)"
            assert silent not in agent.in_law  # out of the law after the timeout, still an obstacle
    schedule.run(13.0, 18.0)
    assert schedule.min_distance > R_SAFE, schedule.closest
    assert all(silent in a.in_law for r, a in schedule.agents.items() if r != silent)


def test_a_stalled_robot_coasts_over_the_stall_and_catches_up_within_its_promise() -> None:
    stalled = 3
    schedule = Schedule()
    _start(schedule)
    schedule.paused = lambda robot, t: robot == stalled and 4.0 <= t < 16.0
    schedule.run(0.0, 4.0)
    agent = schedule.agents[stalled]
    t_before, omega_before = agent.t_last, agent.omega[0].copy()
    assert t_before is not None
    cap_before = agent.promises.cap(t_before)
    schedule.run(4.0, 15.0)
    assert all(stalled in a.neighbours for r, a in schedule.agents.items() if r != stalled)
    ticks_before = agent.counters.ticks
    schedule.run(15.0, 16.0 + 1.0 / RATE_HZ)
    assert agent.counters.ticks == ticks_before + 1  # the first tick after the stall
    assert agent.t_last is not None
    missed = agent.t_last - t_before
    # it coasted over all but the last three periods (MAX_CATCH_UP_PERIODS), which it integrated
    assert agent.counters.coasted_s == pytest.approx(missed - 3.0 / RATE_HZ, abs=1e-9)
    deviation = np.linalg.norm(agent.omega[0] - omega_before - missed * agent.drift)
    assert deviation <= cap_before * 3.0 / RATE_HZ + 1e-9  # within what it promised before the stall
    schedule.run(16.0 + 1.0 / RATE_HZ, 20.0)
    assert schedule.min_distance > R_SAFE, schedule.closest


def test_a_restarted_robot_reenters_away_from_where_others_now_are() -> None:
    victim = 5
    schedule = Schedule()
    _start(schedule)
    schedule.run(0.0, 5.0)
    schedule.kill(victim)
    schedule.run(5.0, 9.0)
    assert all(victim not in a.neighbours for r, a in schedule.agents.items() if r != victim)
    # where a fresh process would start by the late-start convention: someone is there now
    omega0 = initial_state(schedule.scenario)[1][schedule.ids.index(victim)]
    center = omega0 + 9.0 * schedule.agents[0].drift
    nearest = min(np.linalg.norm(schedule.where(r, 9.0) - center) for r in schedule.ids if r != victim)
    assert nearest <= R_SAFE, "the test needs the convention point taken (choose another victim)"
    schedule.min_distance = np.inf
    fresh = schedule.restart(victim)
    schedule.run(9.0, 16.0)
    assert schedule.min_distance > R_SAFE, schedule.closest
    assert fresh.counters.joined_at_s is not None and fresh.counters.joined_at_s >= 10.0
    assert all(victim in a.in_law for r, a in schedule.agents.items() if r != victim)


def test_the_target_falling_silent_leaves_every_estimate_on_the_known_drift() -> None:
    schedule = Schedule()
    _start(schedule)
    schedule.target_silent = lambda t: 3.0 <= t < 8.0
    schedule.run(0.0, 7.9)
    for agent in schedule.agents.values():
        assert agent.t_last is not None
        assert agent.target[1] < 3.0  # nothing heard from the target for 5 s
        np.testing.assert_allclose(agent.omega_hat, agent.t_last * agent.drift, atol=1e-9)
    schedule.run(7.9, 12.0)
    assert schedule.min_distance > R_SAFE, schedule.closest


def test_a_stale_vehicle_pose_holds_the_command_at_zero_and_is_not_extrapolated() -> None:
    scenario = loads_scenario(SCENARIO)
    sent: list[wire.VelocityCommand] = []

    def publish(key: str, payload: bytes) -> None:
        if key.split("/")[2] == "cmd":
            sent.append(wire.VelocityCommand.from_bytes(payload))

    cfg = AgentConfig(robot_id=0, scenario=scenario, duration_s=10.0, vehicles="mavlink", pose_timeout_s=1.0)
    agent = Agent(cfg, publish)
    pose = wire.VehiclePose(0, 1, 0.0, (1.0, 2.0, 0.5), (3.0, 0.0, 0.0))
    agent.on_pose(pose.to_bytes(), wire.keys.pose(scenario.swarm.id, 0), 0.0)
    agent.step(0.0)
    agent.step(0.5)
    assert np.linalg.norm(sent[-1].vel_enu_m_s) > 0  # a fresh pose: the law's command
    np.testing.assert_allclose(agent.x[0], [1.0 + 3.0 * 0.5, 2.0, 0.5], atol=1e-9)
    agent.step(1.6)  # the pose is 1.6 s old
    assert sent[-1].vel_enu_m_s == (0.0, 0.0, 0.0)
    np.testing.assert_allclose(agent.x[0], [1.0, 2.0, 0.5])  # held, not extrapolated
    assert agent.counters.stale_pose_ticks == 1
    fresh = wire.VehiclePose(0, 2, 1.6, (1.0, 2.0, 0.5), (0.0, 0.0, 0.0))
    agent.on_pose(fresh.to_bytes(), wire.keys.pose(scenario.swarm.id, 0), 1.6)
    agent.step(1.7)
    assert not agent.pose_stale and np.linalg.norm(sent[-1].vel_enu_m_s) > 0


def test_a_bad_pose_timeout_is_rejected_by_name() -> None:
    with pytest.raises(ValueError, match="pose_timeout_s"):
        AgentConfig(robot_id=0, scenario=loads_scenario(SCENARIO), duration_s=1.0, pose_timeout_s=0.0)


def test_robots_late_together_all_join_and_keep_apart() -> None:
    """Every robot's first tick late (an overloaded start): each listens, then joins at its start
    point when that is free (the others' starts are more than r from it), else in the order of
    ids; none waits forever for another joiner."""
    schedule = Schedule()
    schedule.paused = lambda robot, t: t < 3.0 + 0.1 * robot
    schedule.run(0.0, 10.0)
    joined = {robot: agent.counters.joined_at_s for robot, agent in schedule.agents.items()}
    assert all(t is not None for t in joined.values()), joined
    assert schedule.min_distance > R_SAFE, schedule.closest


def test_the_command_line_sets_the_pose_timeout_and_the_join_listening() -> None:
    from pathlib import Path

    from agent.cli import agent_config_from_args, build_parser

    paper = str(Path(__file__).resolve().parents[2] / "scenarios" / "paper-torus.toml")
    argv = ["--scenario", paper, "--id", "0"]
    args = build_parser().parse_args([*argv, "--pose-timeout", "0.3", "--join-listen", "2"])
    cfg = agent_config_from_args(args)
    assert (cfg.pose_timeout_s, cfg.join_listen_s) == (0.3, 2.0)
    with pytest.raises(ValueError, match="join_listen_s"):
        agent_config_from_args(build_parser().parse_args([*argv, "--join-listen", "-1"]))
