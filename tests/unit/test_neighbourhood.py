"""The cell math and key sets of the neighbourhood scheme (agent/neighbourhood.py), pure."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.neighbourhood import CellScheme, block, block_span, cell_of, covered_radius, drifting_omega
from swarm import messages as wire
from swarm.scenario import ScenarioError, loads_scenario

SWARM = "cells"


def test_the_cell_is_that_of_omega_in_the_drifting_frame() -> None:
    assert drifting_omega((1.0, 2.0), 3.0, (-1.0, 1.0)) == (4.0, -1.0)
    assert cell_of((0.0, 0.0), 1.2) == (0, 0)
    assert cell_of((1.19, -0.01), 1.2) == (0, -1)
    assert cell_of((-2.4, 2.4), 1.2) == (-2, 2)
    scheme = CellScheme(SWARM, 3, 1.2, 0.6, 5.0)
    # a robot moving exactly with the drift never changes cell
    drift = (-1.0, 1.0)
    cells = {scheme.cell((0.5 + t * drift[0], 0.7 + t * drift[1]), t, drift) for t in np.linspace(0, 60, 601)}
    assert cells == {(0, 0)}


def test_the_block_covers_the_reach_around_any_point_of_the_cell() -> None:
    assert block_span(1.2, 0.6) == 1
    assert block_span(0.6, 0.6) == 1
    assert block_span(0.5, 0.6) == 2
    assert block_span(0.2, 0.6) == 3
    with pytest.raises(ValueError, match="neighbourhood_cell_rad"):
        block_span(0.0, 0.6)
    assert len(block((0, 0), 1)) == 9 and len(set(block((2, -3), 2))) == 25
    rng = np.random.default_rng(1)
    for side, reach in ((1.2, 0.6), (0.5, 0.6), (0.25, 0.6)):
        span = block_span(side, reach)
        for point in rng.uniform(-5, 5, (200, 2)):
            cell = cell_of(point, side)
            assert covered_radius(point, cell, side, span) >= span * side - 1e-12 >= reach - 1e-12
            # and a point just outside the reach in any direction is in a cell of the block
            for angle in np.linspace(0, 2 * math.pi, 16, endpoint=False):
                near = point + 0.999 * reach * np.array([math.cos(angle), math.sin(angle)])
                assert cell_of(near, side) in block(cell, span)


def test_a_state_goes_on_its_cell_and_every_slow_period_on_the_slow_key() -> None:
    scheme = CellScheme(SWARM, 7, 1.0, 0.6, 5.0)
    drift = (0.0, 0.0)
    sent = [scheme.publish_keys((2.5, -0.5), k / 50, drift, k / 50) for k in range(50)]
    assert all(keys[0] == wire.keys.omega_cell(SWARM, (2, -1), 7) for keys in sent)
    slow = [k for k, keys in enumerate(sent) if wire.keys.omega_slow(SWARM, 7) in keys]
    assert slow == [0, 10, 20, 30, 40]
    assert scheme.publish_keys((0.0, 0.0), 0.0, drift, None)[1] == wire.keys.omega_slow(SWARM, 7)
    # L = 1 < R + margin = 1.2: the block is 5 x 5 (the liveness margin, test_neighbourhood_margin.py)
    assert scheme.keys_to_hear((0, 0))[0] == wire.keys.omega_cell_all(SWARM, (-2, -2))
    assert len(scheme.keys_to_hear((0, 0))) == 25


def test_keys_spell_the_cells_and_the_robot_id_parses_from_each() -> None:
    assert wire.keys.omega_cell(SWARM, (-2, 3), 5) == "cgvf/cells/omega/c/-2/3/5"
    assert wire.keys.omega_slow(SWARM, 5) == "cgvf/cells/omega/a/5"
    k = wire.keys
    forms = (k.omega_cell(SWARM, (-2, 3), 5), k.omega_slow(SWARM, 5), k.omega(SWARM, 5))
    for key in forms:
        assert wire.parse_robot_id(key) == 5 and wire.parse_kind(key) == "omega"
        state = wire.RobotState(5, 1, 0.0, (0.0, 0.0), (0.0, 0.0))
        assert wire.RobotState.from_bytes(state.to_bytes(), key) == state
    with pytest.raises(wire.MessageError):  # a state under another robot's cell key is refused
        wire.RobotState.from_bytes(wire.RobotState(4, 1, 0.0, (0.0, 0.0), (0.0, 0.0)).to_bytes(),
                                   wire.keys.omega_cell(SWARM, (0, 0), 5))
    assert wire.keys.is_omega_slow(wire.keys.omega_slow(SWARM, 1))
    assert not wire.keys.is_omega_slow(wire.keys.omega_cell(SWARM, (0, 0), 1))


def test_the_other_keys_copy_is_a_duplicate_a_replay_is_not() -> None:
    scheme = CellScheme(SWARM, 0, 1.0, 0.6, 5.0)
    a = wire.RobotState(1, 1, 0.0, (0.0, 0.0), (0.0, 0.0)).to_bytes()
    b = wire.RobotState(1, 2, 0.0, (0.0, 0.0), (0.0, 0.0)).to_bytes()
    assert not scheme.duplicate(a, slow=False)
    assert scheme.duplicate(a, slow=True)
    assert not scheme.duplicate(b, slow=True)
    assert scheme.duplicate(b, slow=False)
    c = wire.RobotState(1, 3, 0.0, (0.0, 0.0), (0.0, 0.0)).to_bytes()
    assert not scheme.duplicate(c, slow=False)
    assert not scheme.duplicate(c, slow=False)  # the same key twice: the sequence guard's call


_SCENARIO = """
name = "cells"
[law]
sensing_radius = 0.6
safe_radius = 0.4
[robots]
count = 3
[swarm]
neighbour_timeout_s = 0.5
{extra}
"""


def test_scenario_defaults_and_bad_values_name_the_field() -> None:
    swarm = loads_scenario(_SCENARIO.format(extra="")).swarm
    assert swarm.neighbourhood_cell_rad == 0  # 3 robots: all-to-all
    large = loads_scenario(_SCENARIO.replace("count = 3", "count = 40").format(extra="")).swarm
    assert large.neighbourhood_cell_rad == pytest.approx(1.2)  # 2 R from NEIGHBOURHOOD_MIN_ROBOTS on
    assert swarm.neighbourhood_slow_rate_hz == pytest.approx(5.0)  # a period of T / 2.5
    off = loads_scenario(_SCENARIO.format(extra="neighbourhood_cell_rad = 0")).swarm
    assert off.neighbourhood_cell_rad == 0
    for extra, field in (("neighbourhood_slow_rate_hz = 2.0", "neighbourhood_slow_rate_hz"),
                         ("neighbourhood_slow_rate_hz = 40.0", "neighbourhood_slow_rate_hz"),
                         ("neighbourhood_cell_rad = -1", "neighbourhood_cell_rad")):
        with pytest.raises(ScenarioError, match=f"^swarm.{field}"):
            loads_scenario(_SCENARIO.format(extra=extra))


def test_an_agent_timeout_at_or_below_the_slow_period_is_refused() -> None:
    from agent.agent import AgentConfig

    scenario = loads_scenario(_SCENARIO.format(extra="neighbourhood_cell_rad = 1.2"))
    AgentConfig(robot_id=0, scenario=scenario, duration_s=1.0, neighbour_timeout_s=0.5)
    with pytest.raises(ValueError, match="^--neighbour-timeout-s"):
        AgentConfig(robot_id=0, scenario=scenario, duration_s=1.0, neighbour_timeout_s=0.2)


def test_a_slow_copy_overtaken_by_newer_cell_states_is_a_duplicate_not_a_reject() -> None:
    from agent.agent import Agent, AgentConfig

    scenario = loads_scenario(_SCENARIO.format(extra="neighbourhood_cell_rad = 1.2"))
    agent = Agent(AgentConfig(robot_id=0, scenario=scenario, duration_s=1.0), lambda key, payload: None)
    swarm = scenario.swarm.id

    def state(seq: int) -> bytes:
        return wire.RobotState(1, seq, 0.01 * seq, (0.0, 1.0), (0.0, 0.0), 0.05).to_bytes()

    cell = wire.keys.omega_cell(swarm, (0, 0), 1)
    agent.on_robot_state(state(11), cell, 0.2)  # the cell copy of 10 was lost
    agent.on_robot_state(state(12), cell, 0.2)
    agent.on_robot_state(state(10), wire.keys.omega_slow(swarm, 1), 0.2)  # its slow copy, late
    agent.on_robot_state(state(12), wire.keys.omega_slow(swarm, 1), 0.2)  # and one heard on both
    agent.on_robot_state(state(12), cell, 0.2)  # the same key twice: the guard's reject
    assert agent.counters.states_duplicate == 2
    assert agent.rejects.as_dict() == {"seq_backwards": 1}
    assert agent.counters.messages_rx == 2
