"""The one-robot float forms a MAVLink agent runs every tick give what the vectorized forms give:
``curvature_point`` against ``Surface.second_derivatives``, ``lag_compensated_velocity_one``
against ``lag_compensated_velocity``, on every built-in surface (their closed forms) and on
expression surfaces (the fallback through numpy), and ``Agent._command`` against the latter."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from support import torus_scenario_toml

from agent.agent import Agent, AgentConfig
from cgvf.law import lag_compensated_velocity, lag_compensated_velocity_one
from cgvf.surfaces import (
    Cylinder,
    Ellipsoid,
    ExpressionSurface,
    GraphSurface,
    Plane,
    Sphere,
    Surface,
    Torus,
    curvature_point,
)
from swarm.scenario import loads_scenario

SURFACES: list[Surface] = [
    Torus(6.0, 2.0),
    Torus(3.0, 1.5),
    Ellipsoid(1.0, 2.0, 3.0),
    Sphere(2.5),
    Cylinder(1.5),
    Plane(),
    Plane([1.0, 2.0, 3.0, 4.0], [1.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 2.0]),
    ExpressionSurface(["cos(w1) * w2", "w1 + sin(w2)", "w1 * w2"]),
    GraphSurface("x**2 - y**2"),
]


@pytest.mark.parametrize("surface", SURFACES, ids=repr)
def test_curvature_point_is_second_derivatives_at_one_point(surface: Surface) -> None:
    rng = np.random.default_rng(7)
    for w1, w2 in rng.uniform(-3.5, 3.5, (50, 2)):
        bend = surface.second_derivatives(np.array([[w1, w2]]))
        f11, f12, f22 = curvature_point(surface, float(w1), float(w2))
        assert len(f11) == len(f12) == len(f22) == surface.n
        np.testing.assert_allclose(f11, bend.f11[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(f12, bend.f12[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(f22, bend.f22[0], rtol=0, atol=1e-12)


@pytest.mark.parametrize("surface", SURFACES, ids=repr)
def test_the_float_command_is_the_vectorized_one(surface: Surface) -> None:
    rng = np.random.default_rng(11)
    for _ in range(50):
        omega = rng.uniform(-3.5, 3.5, (1, 2))
        drift = rng.uniform(-1.0, 1.0, 2)
        u = rng.uniform(-2.0, 2.0, (1, surface.n))
        hold, lag, delay = rng.uniform(0.005, 0.05), rng.uniform(0.0, 0.5), rng.uniform(0.0, 0.2)
        point = surface.evaluate(omega)
        want = lag_compensated_velocity(u, omega, drift, point, surface, hold, lag, delay)[0]
        got = lag_compensated_velocity_one(
            tuple(u[0].tolist()), (float(omega[0, 0]), float(omega[0, 1])),
            (float(drift[0]), float(drift[1])), tuple(point.f1[0].tolist()), tuple(point.f2[0].tolist()),
            surface, hold, lag, delay,
        )  # fmt: skip
        assert isinstance(got, tuple) and all(type(v) is float for v in got)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_the_agent_sends_the_vectorized_command() -> None:
    scenario = loads_scenario(torus_scenario_toml("one", robots=1, seed=1, duration_s=10.0))
    cfg = AgentConfig(
        robot_id=0, scenario=scenario, duration_s=10.0, vehicles="mavlink", control_rate_hz=20.0,
        vehicle_lag_s=0.1, vehicle_delay_s=0.04,
    )  # fmt: skip
    agent = Agent(cfg, lambda key, payload: None)
    rng = np.random.default_rng(3)
    for _ in range(20):
        agent.omega = rng.uniform(-3.0, 3.0, (1, 2))
        point = agent.surface.evaluate(agent.omega)
        u = rng.uniform(-2.0, 2.0, (1, 3))
        # the agent's law in floats (cgvf.networked.LawFloats): u and the point it was evaluated at
        floats = tuple(tuple(field[0].tolist()) for field in point)
        law = SimpleNamespace(u=tuple(u[0].tolist()), point=floats)
        want = lag_compensated_velocity(u, agent.omega, agent.drift, point, agent.surface, 0.025, 0.1, 0.04)
        np.testing.assert_allclose(agent._command(law), want[0], rtol=0, atol=1e-12)
