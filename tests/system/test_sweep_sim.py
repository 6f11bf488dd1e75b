"""A sweep of the paper's case through the real command line with the networked simulator,
checked against what the design guarantees (cgvf/networked.py, the safety rule): no pair ever at
Omega-distance <= r, with no delay and loss and with 100 ms / 20 %, and the objectives met at
delay 0 once the run is long enough. Without the safety rule the same cells breach (a pair
reaches 0.29 rad at delay 0 and 0.004 rad at 100 ms / 20 %), so this test fails."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.untimed  # offline simulations: nothing here is timed

BIN = Path(sys.executable).parent
PAPER = Path(__file__).resolve().parents[2] / "scenarios" / "paper-torus.toml"
R_SAFE = 0.4


@pytest.mark.slow
def test_sim_sweep_of_the_paper_case_keeps_the_barrier_and_converges(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    argv = [str(BIN / "cgvf"), "sweep", str(PAPER), "--case", "case1", "--delay", "0,0.1", "--loss", "0,0.2",
            "--engine", "sim", "--duration", "30", "--out", str(out)]  # fmt: skip
    run = subprocess.run(argv, capture_output=True, text=True, timeout=900, start_new_session=True)
    assert run.returncode == 0, run.stdout + run.stderr
    with open(out / "sweep.csv") as f:
        rows = {(float(r["delay_s"]), float(r["loss"])): r for r in csv.DictReader(f)}
    assert sorted(rows) == [(0.0, 0.0), (0.0, 0.2), (0.1, 0.0), (0.1, 0.2)]
    for cell, r in rows.items():
        assert r["completed"] == "1" and r["breaches"] == "0", (cell, r)
        assert float(r["min_pair_all_time_mean"]) > R_SAFE, (cell, r)
        assert float(r["margin_to_r_mean"]) > 0, (cell, r)
    for cell in ((0.0, 0.2), (0.1, 0.2)):
        # 20 % Bernoulli loss over tens of thousands of messages: 4 sigma is about +-0.01
        assert 0.18 < float(rows[cell]["link_drop_fraction_mean"]) < 0.22
    ideal = rows[(0.0, 0.0)]
    assert ideal["objectives_met"] == "1" and ideal["converged"] == "1"
    assert float(ideal["t_converge_mean"]) < 25.0  # converged, and so judged met over the last 5 s
    assert float(ideal["max_abs_phi_mean"]) < 0.01
    md = (out / "sweep.md").read_text()
    assert md.count("\n| 0") == 4  # one table line per cell
    assert "r = 0.4" in md and "max |phi| < 0.01 m" in md
    assert "ETA" in run.stderr  # the progress line
    for stem in ("closest_after_start", "max_abs_phi", "centroid_error", "t_converge"):
        assert (out / f"heatmap_{stem}.png").stat().st_size > 1000
        assert (out / f"heatmap_{stem}.pdf").stat().st_size > 1000
    for cell in ("delay0_loss0", "delay0.1_loss0.2"):
        assert (out / "cells" / "sim" / cell / "seed0" / "trajectory.npz").exists()
        assert (out / "cells" / "sim" / cell / "timeseries.png").stat().st_size > 1000
    # resuming a finished sweep runs nothing again
    again = subprocess.run([str(BIN / "cgvf"), "sweep", "--resume", str(out)], capture_output=True, text=True,
                           timeout=300, start_new_session=True)  # fmt: skip
    assert again.returncode == 0, again.stdout + again.stderr
    assert "(0 run now)" in again.stderr
