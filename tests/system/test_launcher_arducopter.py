"""The paper's case on the simhost's default vehicle, the stock ArduCopter model (issue 10):
``cgvf up scenarios/paper-torus-arducopter.toml`` (22 robots, target slowed to the pace ``cgvf
check`` finds feasible, delay and lag compensated). The vehicles arm after SITL's 40 s pre-arm,
are flown to their start points and the run is judged at ``lab.report.AUTOPILOT_THRESHOLDS``
(the numbers behind them: bench/README.md "SITL"); the Omega-space barrier exactly.

35 s of the scenario's 60: a recorded 60 s run met every threshold from t = 25 s on (at 35 s max
|phi| 0.06 m, centroid error 0.06, rate error 0.015, each a fifth or less of its threshold), and
its closest pair was the start's (0.426 at t = 0, every later pair farther).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from lab.report import AUTOPILOT_THRESHOLDS
from swarm.procs import pids_with_tag

BIN = Path(sys.executable).parent
SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "paper-torus-arducopter.toml"
R_SAFE, R_SENSE = 0.4, 0.6
CONVERGED_BY_S = "35"


@pytest.mark.slow
def test_paper_case_on_stock_arducopter_models_meets_the_objectives(tmp_path: Path) -> None:
    out = tmp_path / "arducopter"
    up = subprocess.run(
        [str(BIN / "cgvf"), "up", str(SCENARIO), "--out", str(out), "--no-progress", "--no-figures",
         "--duration-s", CONVERGED_BY_S],
        capture_output=True, text=True, timeout=600.0, start_new_session=True,
    )  # fmt: skip
    print(up.stdout[-3000:])
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["source"] == "swarm-mavlink"
    assert {k: metrics["thresholds"][k] for k in AUTOPILOT_THRESHOLDS} == AUTOPILOT_THRESHOLDS
    assert metrics["recorder"]["robots_heard"] == list(range(22))
    assert metrics["surface_convergence"]["max_abs_phi"] < AUTOPILOT_THRESHOLDS["max_abs_phi"]
    assert metrics["surface_maneuvering"]["max_rate_error"] < AUTOPILOT_THRESHOLDS["max_rate_error"]
    flex = metrics["ordering_flexible"]
    assert flex["centroid_error"] < AUTOPILOT_THRESHOLDS["centroid_error"]
    assert R_SAFE < flex["neighbour_distance_min"] and flex["neighbour_distance_max"] < R_SENSE
    assert flex["min_pair_distance_all_time"] > R_SAFE
    assert up.returncode == 0, up.stdout[-3000:] + up.stderr
    assert pids_with_tag(str(out)) == []
