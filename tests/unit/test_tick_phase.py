"""Aligned ticks (``[swarm] tick_phase``, issue 13).

Aligned, every agent ticks at k / control_rate on the swarm clock and publishes its state and its
diagnostics in the same slots of their periods as every other agent, whenever it started: the
states of one tick then reach the router together and are forwarded in a few batches (bench/README.md,
"Aligned ticks"). Random, each agent keeps a phase of its own and still publishes at its rates.
"""

from __future__ import annotations

import pytest
from support import quiet_loggers, torus_scenario_toml

from agent.agent import Agent, AgentConfig, _slot, first_tick
from swarm.scenario import ScenarioError, loads_scenario

SCENARIO = torus_scenario_toml("phase", robots=4, seed=3, duration_s=10.0)


@pytest.fixture(autouse=True)
def _quiet() -> None:
    quiet_loggers("cgvf.agent")


def test_first_tick_is_on_the_schedule() -> None:
    assert first_tick(-1.0, 0.0, 0.02) == 0.0
    assert first_tick(0.0, 0.0, 0.02) == 0.0
    assert first_tick(0.031, 0.0, 0.02) == pytest.approx(0.04)
    assert first_tick(0.04, 0.0, 0.02) == pytest.approx(0.04)  # on a tick: that tick
    assert first_tick(0.0400000001, 0.0, 0.02) == pytest.approx(0.04)  # the schedule's rounding
    assert first_tick(0.005, 0.013, 0.02) == 0.013
    assert first_tick(0.020, 0.013, 0.02) == pytest.approx(0.033)


def test_slots_tolerate_the_schedules_rounding() -> None:
    tick = 0.0
    for k in range(3000):  # the loop's schedule, one period added at a time
        assert _slot(tick, 25.0) == k // 2
        assert _slot(tick, 10.0) == k // 5
        tick += 0.02


def _ticks_publishing(robot_id: int, start_tick: int, ticks: int, phase_s: float) -> dict[str, list[int]]:
    """The tick numbers (k of phase + k / 50 Hz) in which one agent published each kind."""
    scenario = loads_scenario(SCENARIO)
    sent: dict[str, list[int]] = {}
    k = start_tick

    def publish(key: str, payload: bytes) -> None:
        sent.setdefault(key.split("/")[2], []).append(k)

    cfg = AgentConfig(robot_id=robot_id, scenario=scenario, duration_s=10.0, publish_rate_hz=25.0)
    agent = Agent(cfg, publish)
    for k in range(start_tick, start_tick + ticks):
        tick = phase_s + k / cfg.control_rate_hz
        agent.step(tick + 0.003, tick)  # woken 3 ms late, as on a busy machine
    return sent


def test_aligned_agents_publish_in_the_same_ticks_whenever_they_started() -> None:
    first = _ticks_publishing(0, 0, 100, 0.0)
    late = _ticks_publishing(1, 7, 93, 0.0)  # started 7 ticks later, an odd tick
    for kind in ("omega", "diag"):
        every = 2 if kind == "omega" else 5  # 25 Hz and 10 Hz of a 50 Hz tick
        assert set(late[kind][1:]) <= set(first[kind]), kind  # its first one: at once
        assert all(k % every == 0 for k in first[kind]), (kind, first[kind][:10])
        assert all(k % every == 0 for k in late[kind][1:]), (kind, late[kind][:10])
    assert len(first["omega"]) == 50
    assert len(first["diag"]) == 20


def test_a_random_phase_keeps_the_rates() -> None:
    sent = _ticks_publishing(0, 0, 250, 0.0137)
    assert len(sent["omega"]) == 125
    assert len(sent["diag"]) == 50


def test_tick_phase_defaults_to_aligned_and_rejects_other_values() -> None:
    assert loads_scenario(SCENARIO).swarm.tick_phase == "aligned"
    mavlink = loads_scenario(SCENARIO, overrides={"swarm.vehicles": "mavlink"})
    assert mavlink.swarm.tick_phase == "random"  # the bridge's vehicles: phases of their own
    random_phase = SCENARIO + '\n[swarm]\ntick_phase = "random"\n'
    if "[swarm]" in SCENARIO:
        random_phase = SCENARIO.replace("[swarm]", '[swarm]\ntick_phase = "random"', 1)
    assert loads_scenario(random_phase).swarm.tick_phase == "random"
    with pytest.raises(ScenarioError, match=r"^swarm\.tick_phase: must be one of aligned \| random"):
        loads_scenario(random_phase.replace('"random"', '"staggered"'))
