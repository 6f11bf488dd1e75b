"""Every shipped scenario keeps its formation away from degenerate points of its surface.

`cgvf sim` and `cgvf up` warn before a run whose formation heads for a point where the
parametrization degenerates (a sphere's poles: F2 = 0, Omega gaps no longer mean physical gaps).
A shipped scenario is an example users copy: none of them may draw that warning.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from lab.cli import degeneracy_ahead
from swarm.scenario import initial_state, load_scenario

SCENARIOS = sorted((Path(__file__).resolve().parents[2] / "scenarios").glob("*.toml"))


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_shipped_scenario_path_is_clear_of_degenerate_points(path: Path) -> None:
    scenario = load_scenario(path)
    _, omega0, _ = initial_state(scenario)
    assert degeneracy_ahead(scenario, omega0) is None
