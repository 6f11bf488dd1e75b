"""A 2-cell sweep with the default engine: one real ``cgvf up`` per cell."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest
from test_launcher_up import small_scenario

from swarm.procs import pids_with_tag

BIN = Path(sys.executable).parent


@pytest.mark.slow
def test_two_cell_swarm_sweep_applies_the_link_model_per_cell(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    scenario = small_scenario(tmp_path, robots=4, duration_s=6.0)
    run = subprocess.run(
        [str(BIN / "cgvf"), "sweep", str(scenario), "--delay", "0", "--loss", "0,0.3", "--out", str(out)],
        capture_output=True, text=True, timeout=900, start_new_session=True,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    with open(out / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["loss"], r["completed"], r["runs"]) for r in rows] == [("0.0", "1", "1"), ("0.3", "1", "1")]
    with open(out / "runs.csv") as f:
        runs = list(csv.DictReader(f))
    assert int(runs[0]["link_dropped"]) == 0
    assert int(runs[1]["link_dropped"]) > 0  # the cell's loss reached every agent
    for r in rows:
        assert r["breaches"] == "0"  # the safety rule holds on the real processes too
        assert float(r["margin_to_r_mean"]) > 0
    assert "| 0 | 0.3 |" in (out / "sweep.md").read_text()
    for cell in ("delay0_loss0", "delay0_loss0.3"):
        assert (out / "cells" / "swarm" / cell / "seed0" / "metrics.json").exists()
        assert (out / "cells" / "swarm" / cell / "timeseries.png").exists()
        assert (out / "logs" / f"{cell}_seed0.log").exists()
    assert pids_with_tag(str(out)) == []
