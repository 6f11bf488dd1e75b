"""run_sweep's orchestration with an injected cell runner: every cell run once in grid order,
outputs written, a breaking cell reported as such."""

from __future__ import annotations

import csv
import io
from pathlib import Path

from lab.progress import ProgressLine
from lab.sweep import CellResult, SweepConfig, run_sweep


def test_run_sweep_runs_the_grid_and_writes_every_output(tmp_path: Path) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text('name = "grid"\n[robots]\ncount = 3\n[law]\nsafe_radius = 0.4\n')
    calls: list[tuple[float, float, str]] = []

    def fake_cell(delay_s: float, loss: float, cell_dir: Path) -> CellResult:
        calls.append((delay_s, loss, cell_dir.name))
        min_pair = 0.45 - delay_s - loss  # breaks down at the far corner
        metrics = {
            "surface_convergence": {"max_abs_phi": 1e-4 + delay_s, "ok": delay_s < 0.1},
            "surface_maneuvering": {"max_rate_error": 1e-4, "ok": True},
            "ordering_flexible": {"centroid_error": 1e-3 + loss, "min_pair_distance_all_time": min_pair,
                                  "neighbour_distance_min": 0.45, "neighbour_distance_max": 0.5,
                                  "ok": min_pair > 0.4},
        }
        return CellResult(delay_s, loss, "completed", metrics, 0.1)

    cfg = SweepConfig(scenario, tmp_path / "out", (0.0, 0.1), (0.0, 0.05), engine="sim", duration_s=2.0)
    rows = run_sweep(cfg, run_cell=fake_cell, progress=ProgressLine(io.StringIO(), log_interval_s=0.0))
    assert calls == [(0.0, 0.0, "delay0_loss0"), (0.0, 0.05, "delay0_loss0.05"),
                     (0.1, 0.0, "delay0.1_loss0"), (0.1, 0.05, "delay0.1_loss0.05")]
    assert [r["breach"] for r in rows] == [False, True, True, True]
    out = tmp_path / "out"
    with open(out / "sweep.csv") as f:
        assert len(list(csv.DictReader(f))) == 4
    md = (out / "sweep.md").read_text()
    assert "BREACH" in md and "3 cell(s)" in md
    assert "2 s per cell" in md
    for stem in ("min_pair_distance", "max_abs_phi", "centroid_error"):
        assert (out / f"heatmap_{stem}.png").exists() and (out / f"heatmap_{stem}.pdf").exists()
