"""An agent imports only what it runs: the paper's case needs neither scipy, sympy nor matplotlib."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from cgvf import diagnostics

ROOT = Path(__file__).resolve().parents[2]

AGENT = textwrap.dedent(
    """
    import sys
    import agent.cli
    from agent.agent import Agent, AgentConfig
    from swarm.scenario import load_scenario

    scenario = load_scenario(sys.argv[1])
    robot = Agent(AgentConfig(robot_id=scenario.robots.ids[0], scenario=scenario, duration_s=1.0),
                  lambda key, payload: None)
    robot.step(0.0)
    robot.step(0.02)
    print(" ".join(sorted({m.split(".")[0] for m in sys.modules} & {"scipy", "sympy", "matplotlib"})))
    """
)


def test_an_agent_of_the_paper_case_imports_no_scipy_sympy_or_matplotlib() -> None:
    done = subprocess.run([sys.executable, "-c", AGENT, str(ROOT / "scenarios" / "paper-torus.toml")],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == ""


@pytest.mark.parametrize("count", [2, 22, diagnostics._DENSE_MAX, diagnostics._DENSE_MAX + 1])
def test_omega_min_distance_all_pairs_agrees_with_the_tree(count: int) -> None:
    from scipy.spatial import cKDTree

    omega = np.random.default_rng(count).uniform(-3.0, 3.0, size=(count, 2))
    distance, _ = cKDTree(omega).query(omega, k=2)
    assert diagnostics.omega_min_distance(omega) == pytest.approx(float(distance[:, 1].min()), rel=1e-12)
