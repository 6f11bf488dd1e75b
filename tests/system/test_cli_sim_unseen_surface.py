"""`cgvf sim --method RK45` on a surface and initial conditions no shipped scenario uses.

The scenario is written here: a graph surface over a tilted ridge (scenarios/graph.toml is
0.5 sin(x) cos(y)), 18 robots, the target starting away from the origin. Integrated in absolute
Omega, RK45's tolerance-level noise failed surface maneuvering here; in the frame moving with
Omega* all three objectives are met.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.untimed  # an offline simulation: nothing here is timed

CGVF = Path(sys.executable).parent / "cgvf"

RIDGE = """\
name = "ridge-rk45"
description = "18 robots over a tilted ridge, a surface no shipped scenario uses"

[surface]
kind = "graph"
g = "0.8*sin(0.4*x + 0.3*y) + 0.2*cos(0.5*y)"

[law]
k = 0.8
c = 3.0
sensing_radius = 0.6
safe_radius = 0.4
m = [-1.0, 1.0]

[target]
omega0 = [2.0, -1.0]

[robots]
count = 18
seed = 5
position_spread_m = 2.0
omega_spread_rad = 1.6

[run]
duration_s = 50.0
metrics_window_s = 5.0
"""


@pytest.mark.slow
def test_rk45_meets_every_objective_on_an_unseen_surface(tmp_path: Path) -> None:
    scenario = tmp_path / "ridge.toml"
    scenario.write_text(RIDGE)
    out = tmp_path / "run"
    result = subprocess.run(
        [str(CGVF), "sim", str(scenario), "--method", "RK45", "--out", str(out), "--no-report"],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "MPLBACKEND": "Agg"},
        start_new_session=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["simulator"]["method"] == "RK45"
    assert metrics["thresholds"]["max_rate_error"] == 1e-3
    for name in ("surface_convergence", "surface_maneuvering", "ordering_flexible"):
        assert metrics[name]["ok"] is True, (name, metrics[name])
