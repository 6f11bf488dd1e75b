"""The agent's bookkeeping of N_i(t) and of the safety rule's rows, which it keeps between ticks
instead of recomputing them over every known robot at each one: after every tick they must be
what the definitions give from scratch.

- N_i(t) (``Agent.in_law``): exactly the known robots heard within ``neighbour_timeout_s``, their
  stamps corrected by the clock offsets in force;
- each cached row (``_Neighbour.row``): the last state heard with the correction in force.

Six agents in one process (tests/unit/test_agent.py's transport) through loss, robots that fall
silent for longer than the timeout and come back, a token that vanishes and reappears, and clock
corrections that change under way: each is a way a kept set could go stale.
"""

from __future__ import annotations

import pytest
from support import phased_ticks, quiet_loggers, torus_scenario_toml

from agent.agent import Agent, AgentConfig
from swarm.scenario import loads_scenario

SCENARIO = torus_scenario_toml(
    "six", robots=6, seed=3, duration_s=12.0,
    sections="""
[link]
loss = 0.4
seed = 2
""",
)  # fmt: skip
TIMEOUT_S = 0.5  # AgentConfig's default neighbour_timeout_s
SILENT = {2: (1.0, 2.2), 4: (3.0, 3.8), 5: (5.0, 7.5)}  # robot: [from, to) it neither ticks nor sends
TOKEN_GONE = (3, 8.0, 8.3)  # robot 3's token vanishes at 8.0 s and is back at 8.3 s


@pytest.fixture(autouse=True)
def _quiet() -> None:
    quiet_loggers("cgvf.agent")


def _by_definition(agent: Agent, t: float) -> set[int]:
    bounds = agent.clock_bounds
    return {
        robot_id
        for robot_id, v in agent.neighbours.items()
        if t - (v.t_sent - bounds.correction(robot_id)[0]) <= TIMEOUT_S
    }


def _rows_hold(agent: Agent) -> None:
    for robot_id, v in agent.neighbours.items():
        if v.row is None:
            continue
        offset_s, error_s = agent.clock_bounds.correction(robot_id)
        expected = (*v.omega, v.t_sent - offset_s, v.speed_bound, v.speed_bound_before, error_s)
        assert v.row == expected, (agent.cfg.robot_id, robot_id)


def test_the_law_set_and_the_rows_kept_between_ticks_are_what_the_definitions_give() -> None:
    scenario = loads_scenario(SCENARIO)
    now = [0.0]
    agents: dict[int, Agent] = {}

    def publisher(robot: int):  # type: ignore[no-untyped-def]
        def publish(key: str, payload: bytes) -> None:
            if key.split("/")[2] == "omega":
                for other in agents.values():
                    if other.cfg.robot_id != robot:
                        other.on_robot_state(payload, key, now[0])

        return publish

    for robot in scenario.robots.ids:
        agents[robot] = Agent(AgentConfig(robot_id=robot, scenario=scenario, duration_s=12.0), publisher(robot))
    assert all(a.cfg.neighbour_timeout_s == TIMEOUT_S for a in agents.values())
    for agent in agents.values():
        agent.publish_initial(0.0)
    who, gone_at, back_at = TOKEN_GONE
    token = True
    dropped: set[tuple[int, int]] = set()  # (agent, robot) pairs
    regained: set[tuple[int, int]] = set()
    corrected = 0
    next_correction = 2.0
    for t, robot in phased_ticks(list(agents), 50.0, 0.0, 10.0):
        now[0] = t
        if token and gone_at <= t < back_at:
            token = False
            for agent in agents.values():
                agent.on_liveliness(who, alive=False)
        elif not token and t >= back_at:
            token = True
            for agent in agents.values():
                agent.on_liveliness(who, alive=True)
        if t >= next_correction:
            # robot 1 measures robot 0's clock 30-60 ms ahead, a little more each second: its
            # correction changes at its next refresh (swarm.clock_sync.ClockBounds)
            offset = 0.03 * (1.0 + (next_correction - 2.0) / 4.0)
            agents[1].clock_offsets.add(0, t - 0.001, t + offset, t + 0.001)
            next_correction += 1.0
        start, end = SILENT.get(robot, (0.0, 0.0))
        if start <= t < end:
            continue
        agent = agents[robot]
        law_before = set(agent.in_law)
        generation = agent.clock_bounds.generation
        agent.step(t)
        corrected += agent.clock_bounds.generation != generation
        assert agent.in_law == _by_definition(agent, t), (robot, t)
        _rows_hold(agent)
        dropped |= {(robot, other) for other in law_before - agent.in_law}
        regained |= {(robot, other) for other in agent.in_law - law_before}
    # every way the set could change happened: robots left N_i(t) and came back into it
    # (silences, the token), and corrections changed in the middle of the run
    for quiet in (*SILENT, who):
        others = {(robot, quiet) for robot in agents if robot != quiet}
        assert others <= dropped and others <= regained, (quiet, sorted(dropped), sorted(regained))
    assert corrected >= 3, corrected
    assert agents[1].clock_bounds.correction(0)[0] != 0.0
    # where nothing is measured (one machine) no correction ever changes: the rows are never rebuilt
    assert all(a.clock_bounds.generation == 0 for robot, a in agents.items() if robot != 1)
