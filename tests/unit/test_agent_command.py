"""The velocity an agent sends a lagging vehicle (AgentConfig.vehicle_lag_s): a first-order lag
tau, fed a command held for a control period, flown along the paper's torus at the target's drift.
The test flies such a vehicle (1 kHz, exact zero-order hold) on what ``Agent._command`` sends and
compares its velocity with the surface velocity the law asks for."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from support import torus_scenario_toml

from agent.agent import Agent, AgentConfig
from swarm.scenario import loads_scenario

SCENARIO = torus_scenario_toml("one", robots=1, seed=1, duration_s=10.0)


def _fly(
    lag_compensated_s: float, tau_s: float = 0.1, rate_hz: float = 20.0, duration_s: float = 4.0
) -> float:
    """Mean |vehicle velocity - F(Omega) dOmega*/dt| over the last 2 s [m/s]."""
    scenario = loads_scenario(SCENARIO)
    cfg = AgentConfig(
        robot_id=0, scenario=scenario, duration_s=10.0, vehicles="mavlink",
        control_rate_hz=rate_hz, vehicle_lag_s=lag_compensated_s,
    )  # fmt: skip
    agent = Agent(cfg, lambda key, payload: None)
    surface, drift = agent.surface, agent.drift
    omega0 = np.array([[0.3, -0.2]])

    def wanted(t: float) -> np.ndarray:  # the surface velocity of a robot moving with the drift
        p = surface.evaluate(omega0 + t * drift)
        return p.f1[0] * drift[0] + p.f2[0] * drift[1]

    dt, period = 1e-3, 1.0 / rate_hz
    v = wanted(0.0)
    command = v.copy()
    errors = []
    steps_per_tick = round(period / dt)
    for k in range(round(duration_s / dt)):
        t = k * dt
        if k % steps_per_tick == 0:
            agent.omega = omega0 + t * drift
            point = surface.evaluate(agent.omega)  # the agent's law in floats (cgvf.networked.LawFloats)
            law = SimpleNamespace(
                u=tuple(wanted(t).tolist()), omega_rate=tuple(drift.tolist()),
                point=tuple(tuple(field[0].tolist()) for field in point),
            )
            command = agent._command(law)
        if t > duration_s - 2.0:
            errors.append(np.linalg.norm(v - wanted(t)))
        v = v + (command - v) * (-np.expm1(-dt / tau_s))  # exact for a held command
    return float(np.mean(errors))


def test_the_command_makes_a_lagging_vehicle_fly_the_surface_velocity() -> None:
    plain = _fly(lag_compensated_s=0.0)
    compensated = _fly(lag_compensated_s=0.1)
    # without compensation the lag and the hold leave ~0.4 m/s of error at ~8 m/s on the torus
    # (0.003 m/s with it: measured)
    assert plain > 0.3, plain
    assert compensated < 0.03 * plain, (compensated, plain)


def test_compensating_the_wrong_lag_is_worse_than_the_right_one() -> None:
    right = _fly(lag_compensated_s=0.1)
    assert _fly(lag_compensated_s=0.2) > 5 * right
    assert _fly(lag_compensated_s=0.05) > 5 * right


def test_ideal_vehicles_get_the_law_s_u_unchanged() -> None:
    scenario = loads_scenario(SCENARIO)
    agent = Agent(AgentConfig(robot_id=0, scenario=scenario, duration_s=10.0), lambda key, payload: None)
    law = SimpleNamespace(u=(1.0, 2.0, 3.0), omega_rate=(-1.0, -1.0))  # the law in floats (LawFloats)
    assert agent._command(law) == (1.0, 2.0, 3.0)


def test_the_lag_is_validated() -> None:
    scenario = loads_scenario(SCENARIO)
    with pytest.raises(ValueError, match="vehicle_lag_s"):
        AgentConfig(robot_id=0, scenario=scenario, duration_s=10.0, vehicle_lag_s=-0.1)
