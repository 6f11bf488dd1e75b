"""The shipped scale scenarios (issue 13) load, are the paper's torus with more robots at the
density bench.bench_scale.scenario_for gives, and their generated initial states meet
Assumption 2. The reference simulator is not run here: at N = 50 and 100 it takes many minutes
(bench/README.md "Scale")."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.bench_scale import scenario_for
from swarm.scenario import initial_state, load_scenario

ROOT = Path(__file__).resolve().parents[2]
CASES = [("scale-50.toml", 50, 50.0, 25.0), ("scale-100.toml", 100, 20.0, 20.0)]


@pytest.mark.parametrize(("name", "robots", "control_hz", "publish_hz"), CASES)
def test_a_scale_scenario_is_the_papers_torus_with_more_robots(
    name: str, robots: int, control_hz: float, publish_hz: float, tmp_path: Path
) -> None:
    scenario = load_scenario(ROOT / "scenarios" / name)
    paper = load_scenario(ROOT / "scenarios" / "paper-torus.toml")
    assert scenario.robots.count == robots
    assert (scenario.swarm.control_rate_hz, scenario.swarm.publish_rate_hz) == (control_hz, publish_hz)
    assert (scenario.surface, scenario.law, scenario.target) == (paper.surface, paper.law, paper.target)
    made = load_scenario(scenario_for(robots, scenario.run.duration_s, tmp_path, control_hz))
    assert scenario.robots.omega_spread_rad == pytest.approx(made.robots.omega_spread_rad, abs=1e-3)
    x0, omega0, _ = initial_state(scenario)
    distance = np.linalg.norm(omega0[:, None] - omega0[None, :], axis=-1) + np.eye(robots) * 1e9
    assert float(distance.min()) > scenario.law.safe_radius  # Assumption 2
    assert x0.shape == (robots, 3)
