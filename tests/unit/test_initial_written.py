"""The launcher writes the generated initial states into the resolved scenario (issue 13).

Its children then read them instead of drawing them again from ``robots.seed``: the states must be
the generated ones exactly, and an agent reading them must not import ``numpy.random``.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

from swarm.scenario import (
    initial_state,
    load_scenario,
    loads_scenario,
    scenario_to_toml,
    with_explicit_initial,
)

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "scenarios" / "paper-torus.toml"


def test_written_initial_states_read_back_equal_to_the_generated_ones() -> None:
    scenario = load_scenario(PAPER)
    assert not scenario.robots.initial  # generated from robots.seed: what this test is about
    x0, omega0, _ = initial_state(scenario)
    resolved = loads_scenario(scenario_to_toml(with_explicit_initial(scenario)))
    assert [r.id for r in resolved.robots.initial] == list(scenario.robots.ids)
    x1, omega1, _ = initial_state(resolved)
    np.testing.assert_array_equal(x1, x0)  # bit for bit: floats round-trip through TOML
    np.testing.assert_array_equal(omega1, omega0)
    assert resolved.robots.ids == scenario.robots.ids and resolved.robots.seed == scenario.robots.seed


def test_explicit_initial_states_are_kept_as_written() -> None:
    scenario = with_explicit_initial(load_scenario(PAPER))
    assert with_explicit_initial(scenario) is scenario


AGENT = textwrap.dedent(
    """
    import sys
    import agent.cli
    import zenoh
    from agent.agent import Agent, AgentConfig
    from swarm.scenario import load_scenario

    scenario = load_scenario(sys.argv[1])
    robot = Agent(AgentConfig(robot_id=scenario.robots.ids[0], scenario=scenario, duration_s=1.0),
                  lambda key, payload: None)
    robot.step(0.0)
    robot.step(0.02)
    print("numpy.random" in sys.modules, "importlib.metadata" in sys.modules)
    """
)


def _agent_imports(scenario_file: Path) -> tuple[bool, bool]:
    """Whether an agent process imported (numpy.random, importlib.metadata)."""
    done = subprocess.run([sys.executable, "-c", AGENT, str(scenario_file)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    random, metadata = done.stdout.split()
    return random == "True", metadata == "True"


def test_an_agent_of_the_resolved_paper_case_imports_no_numpy_random(tmp_path: Path) -> None:
    resolved = tmp_path / "scenario.toml"
    resolved.write_text(scenario_to_toml(with_explicit_initial(load_scenario(PAPER))), encoding="utf-8")
    assert _agent_imports(resolved) == (False, False)  # nor the version lookup (only for --version)
    # the check can fail: drawing the states from robots.seed needs numpy.random
    assert _agent_imports(PAPER)[0]
