"""The agent's bookkeeping of N_i(t) and of the safety rule's rows, which it keeps between ticks
instead of recomputing them over every known robot at each one: after every tick they must be
what the definitions give from scratch.

- N_i(t) (``Agent.in_law``): exactly the known robots heard within ``neighbour_timeout_s``, their
  stamps corrected by the clock offsets in force;
- each cached row (``_Neighbour.row``): the last state heard with the correction in force.

Six agents in one process (tests/unit/test_agent.py's transport) through loss, robots that fall
silent for longer than the timeout and come back, a token that vanishes and reappears, and clock
corrections that change under way: each is a way a kept set could go stale. The same script with
``Agent.skip_idle_drop`` off (the whole pass of ``_drop_stale`` at every tick) must give the same
agents, bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable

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


def _scripted_run(
    on_tick: Callable[[Agent, float, set[int], int], None], skip_idle_drop: bool = True
) -> dict[int, Agent]:
    """The six agents through the script above (loss, silences, the token, corrections);
    ``on_tick(agent, t, law_before, generation_before)`` after each tick."""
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
        agents[robot].skip_idle_drop = skip_idle_drop
    assert all(a.cfg.neighbour_timeout_s == TIMEOUT_S for a in agents.values())
    for agent in agents.values():
        agent.publish_initial(0.0)
    who, gone_at, back_at = TOKEN_GONE
    token = True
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
        on_tick(agent, t, law_before, generation)
    return agents


def test_the_law_set_and_the_rows_kept_between_ticks_are_what_the_definitions_give() -> None:
    dropped: set[tuple[int, int]] = set()  # (agent, robot) pairs
    regained: set[tuple[int, int]] = set()
    corrected = [0]

    def check(agent: Agent, t: float, law_before: set[int], generation: int) -> None:
        robot = agent.cfg.robot_id
        corrected[0] += agent.clock_bounds.generation != generation
        assert agent.in_law == _by_definition(agent, t), (robot, t)
        _rows_hold(agent)
        dropped.update((robot, other) for other in law_before - agent.in_law)
        regained.update((robot, other) for other in agent.in_law - law_before)

    agents = _scripted_run(check)
    who = TOKEN_GONE[0]
    # every way the set could change happened: robots left N_i(t) and came back into it
    # (silences, the token), and corrections changed in the middle of the run
    for quiet in (*SILENT, who):
        others = {(robot, quiet) for robot in agents if robot != quiet}
        assert others <= dropped and others <= regained, (quiet, sorted(dropped), sorted(regained))
    assert corrected[0] >= 3, corrected
    assert agents[1].clock_bounds.correction(0)[0] != 0.0
    # where nothing is measured (one machine) no correction ever changes: the rows are never rebuilt
    assert all(a.clock_bounds.generation == 0 for robot, a in agents.items() if robot != 1)


def test_the_idle_tick_shortcut_changes_nothing() -> None:
    # Agent.skip_idle_drop returns from _drop_stale where its pass would change nothing: the
    # same script with the whole pass at every tick must give the same agents, bit for bit
    def snapshots(skip: bool) -> list[tuple[object, ...]]:
        seen: list[tuple[object, ...]] = []

        def snap(agent: Agent, t: float, law_before: set[int], generation: int) -> None:
            rows = sorted((robot_id, v.row) for robot_id, v in agent.neighbours.items() if v.row)
            seen.append((
                agent.cfg.robot_id, t, agent.x.tobytes(), agent.omega.tobytes(), sorted(agent.in_law),
                sorted(agent.neighbours), sorted(agent.heard), agent.counters.neighbours_dropped, rows,
            ))

        _scripted_run(snap, skip_idle_drop=skip)
        return seen

    shortcut, whole = snapshots(True), snapshots(False)
    assert len(shortcut) == len(whole) > 1000
    for a, b in zip(shortcut, whole, strict=True):
        assert a == b, (a[:2], b[:2])
