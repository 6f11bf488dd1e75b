"""The agent publishes at its rates whatever its wake-up jitter (issue 13).

The loop wakes up at ``tick + lateness``, with a lateness that varies from tick to tick. Rates
kept on wake-up times skip a publication whenever a tick wakes up a little earlier in its period
than the last published one (at publish rate = control rate, about a third of the states went
missing); kept on the scheduled tick time, every due state goes out.
"""

from __future__ import annotations

import random

import pytest
from support import quiet_loggers, torus_scenario_toml

from agent.agent import Agent, AgentConfig
from swarm import messages as wire
from swarm.scenario import loads_scenario

SCENARIO = torus_scenario_toml(
    "rates", robots=4, seed=3, duration_s=10.0, sections="[swarm]\nneighbourhood_cell_rad = 1.2"
)


@pytest.fixture(autouse=True)
def _quiet() -> None:
    quiet_loggers("cgvf.agent")


def _count_published(publish_rate_hz: float, ticks: int, jitter_s: float) -> dict[str, int]:
    scenario = loads_scenario(SCENARIO)
    sent: dict[str, int] = {}

    def publish(key: str, payload: bytes) -> None:
        kind = key.split("/")[2]
        if wire.keys.is_omega_slow(key):  # the neighbourhood scheme's copy of a state sent on its cell
            kind = "omega-slow"
        sent[kind] = sent.get(kind, 0) + 1

    cfg = AgentConfig(
        robot_id=scenario.robots.ids[0], scenario=scenario, duration_s=10.0, publish_rate_hz=publish_rate_hz
    )
    agent = Agent(cfg, publish)
    rng = random.Random(7)
    period = 1.0 / cfg.control_rate_hz
    tick = 0.003
    for _ in range(ticks):
        agent.step(tick + rng.uniform(0.0, jitter_s), tick)
        tick += period
    return sent


def test_every_tick_publishes_its_state_at_publish_rate_equal_to_control_rate() -> None:
    sent = _count_published(50.0, ticks=250, jitter_s=0.004)
    assert sent["omega"] == 250
    assert sent["cmd"] == 250
    assert sent["diag"] == 50  # 10 Hz over 5 s
    assert sent["omega-slow"] == 25  # the slow copies, 5 Hz (T / 2.5) over 5 s


def test_a_lower_publish_rate_is_kept_exactly() -> None:
    sent = _count_published(25.0, ticks=250, jitter_s=0.004)
    assert sent["omega"] == 125
