"""A tiny sweep through the real command line: 2 cells with the networked simulator."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest
from test_launcher_up import small_scenario

BIN = Path(sys.executable).parent


@pytest.mark.slow
def test_two_cell_sim_sweep_writes_table_csv_and_heatmaps(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    scenario = small_scenario(tmp_path, robots=6, duration_s=3.0)
    run = subprocess.run(
        [str(BIN / "cgvf"), "sweep", str(scenario), "--delay", "0,0.1", "--loss", "0.2",
         "--engine", "sim", "--out", str(out)],
        capture_output=True, text=True, timeout=600, start_new_session=True,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    with open(out / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["delay_s"], r["loss"], r["status"]) for r in rows] == [
        ("0.0", "0.2", "completed"), ("0.1", "0.2", "completed")
    ]
    for r in rows:
        # 20 % Bernoulli loss over thousands of messages: 4 sigma is about +-0.03
        assert 0.15 < float(r["link_drop_fraction"]) < 0.25, r
        assert r["min_pair_distance"] != "" and r["breach"] in ("True", "False")
        assert float(r["max_abs_phi"]) >= 0
    md = (out / "sweep.md").read_text()
    assert md.count("\n| 0") == 2  # one table line per cell
    assert "r = 0.4" in md
    assert "sweep [" in run.stderr  # the progress bar
    for stem in ("min_pair_distance", "max_abs_phi", "centroid_error"):
        assert (out / f"heatmap_{stem}.png").stat().st_size > 1000
        assert (out / f"heatmap_{stem}.pdf").stat().st_size > 1000
    for cell in ("delay0_loss0.2", "delay0.1_loss0.2"):
        assert (out / "cells" / cell / "trajectory.npz").exists()
        assert (out / "cells" / cell / "figures").is_dir()
