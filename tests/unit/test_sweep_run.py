"""run_sweep's orchestration with an injected runner: every (engine, cell, seed) run once in grid
order, outputs written, a stored result reused on resume and re-run when the sweep changed."""

from __future__ import annotations

import csv
import io
from pathlib import Path

from lab.progress import ProgressLine
from lab.sweep import Cell, RunResult, SweepConfig, config_from_json, run_sweep


def _fake(calls: list[tuple[str, str, int]]):  # type: ignore[no-untyped-def]
    def run_one(engine: str, cell: Cell, seed: int, run_dir: Path, key: str) -> RunResult:
        calls.append((engine, cell.name, seed))
        closest = 0.45 - cell.delay_s - cell.loss + 0.001 * seed  # breaks down at the far corner
        figures = {
            "closest_after_start": closest, "margin_to_r": closest - 0.4, "min_pair_all_time": closest,
            "max_abs_phi": 1e-4 + cell.delay_s, "max_rate_error": 1e-4, "centroid_error": 1e-3 + cell.loss,
            "t_converge": 10.0 + seed, "breach": closest <= 0.4, "surface_ok": cell.delay_s < 0.1,
            "maneuvering_ok": True, "ordering_ok": closest > 0.4,
            "thresholds": {"max_abs_phi": 0.01, "max_rate_error": 0.01, "centroid_error": 0.01},
        }  # fmt: skip
        return RunResult(engine, cell, seed, "completed", figures, "", key)

    return run_one


def _quiet() -> ProgressLine:
    return ProgressLine(io.StringIO(), log_interval_s=0.0)


def test_run_sweep_runs_the_grid_with_seeds_and_writes_every_output(tmp_path: Path) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text('name = "grid"\n[robots]\ncount = 3\n[law]\nsafe_radius = 0.4\n')
    calls: list[tuple[str, str, int]] = []
    cfg = SweepConfig(scenario, tmp_path / "out", (0.0, 0.1), (0.0, 0.05), seeds=2, engines=("sim",),
                      duration_s=2.0)  # fmt: skip
    rows = run_sweep(cfg, run_one=_fake(calls), progress=_quiet())
    assert calls == [("sim", name, seed) for name in ("delay0_loss0", "delay0_loss0.05", "delay0.1_loss0",
                                                      "delay0.1_loss0.05") for seed in (0, 1)]
    assert [r["breaches"] for r in rows] == [0, 1, 2, 2]  # 0.45 - 0.05 = r: seed 0 breaches, seed 1 not
    assert rows[0]["closest_after_start_mean"] == 0.4505
    out = tmp_path / "out"
    with open(out / "sweep.csv") as f:
        assert len(list(csv.DictReader(f))) == 4
    with open(out / "runs.csv") as f:
        assert len(list(csv.DictReader(f))) == 8
    md = (out / "sweep.md").read_text()
    assert "BREACH" in md and "3 cell(s)" in md and "2 s per run" in md and "2 seed(s)" in md
    for stem in ("closest_after_start", "max_abs_phi", "centroid_error", "t_converge"):
        assert (out / f"heatmap_{stem}.png").exists() and (out / f"heatmap_{stem}.pdf").exists()
    assert (out / "cells" / "sim" / "delay0_loss0" / "seed1" / "result.json").exists()


def test_a_sweep_resumes_from_its_directory_and_reruns_what_changed(tmp_path: Path) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text('name = "grid"\n[robots]\ncount = 3\n[law]\nsafe_radius = 0.4\n')
    cfg = SweepConfig(scenario, tmp_path / "out", (0.0,), (0.0, 0.1), seeds=2, engines=("sim",),
                      duration_s=2.0)
    first: list[tuple[str, str, int]] = []
    run_sweep(cfg, run_one=_fake(first), progress=_quiet())
    assert len(first) == 4
    # an interrupted sweep: one result lost; the rest is reused
    (tmp_path / "out" / "cells" / "sim" / "delay0_loss0.1" / "seed1" / "result.json").unlink()
    again: list[tuple[str, str, int]] = []
    resumed = config_from_json(__import__("json").loads((tmp_path / "out" / "sweep.json").read_text()),
                               tmp_path / "out")
    assert resumed == SweepConfig(scenario.resolve(), tmp_path / "out", (0.0,), (0.0, 0.1), seeds=2,
                                  engines=("sim",), duration_s=2.0)
    rows = run_sweep(resumed, run_one=_fake(again), progress=_quiet())
    assert again == [("sim", "delay0_loss0.1", 1)]
    assert [r["runs"] for r in rows] == [2, 2]
    # more seeds: only the new ones run; another duration: everything runs again
    more: list[tuple[str, str, int]] = []
    run_sweep(SweepConfig(scenario, tmp_path / "out", (0.0,), (0.0, 0.1), seeds=3, engines=("sim",),
                          duration_s=2.0), run_one=_fake(more), progress=_quiet())  # fmt: skip
    assert more == [("sim", "delay0_loss0", 2), ("sim", "delay0_loss0.1", 2)]
    longer: list[tuple[str, str, int]] = []
    run_sweep(SweepConfig(scenario, tmp_path / "out", (0.0,), (0.0,), seeds=1, engines=("sim",),
                          duration_s=3.0), run_one=_fake(longer), progress=_quiet())  # fmt: skip
    assert longer == [("sim", "delay0_loss0", 0)]


def test_both_engines_are_compared_in_one_table(tmp_path: Path) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text('name = "grid"\n[robots]\ncount = 3\n[law]\nsafe_radius = 0.4\n')
    calls: list[tuple[str, str, int]] = []
    cfg = SweepConfig(scenario, tmp_path / "out", (0.0,), (0.0,), engines=("swarm", "sim"), duration_s=2.0)
    run_sweep(cfg, run_one=_fake(calls), progress=_quiet())
    assert calls == [("swarm", "delay0_loss0", 0), ("sim", "delay0_loss0", 0)]
    md = (tmp_path / "out" / "sweep.md").read_text()
    assert "## Engine `swarm`" in md and "## Engine `sim`" in md and "## `swarm` against `sim`" in md
    assert (tmp_path / "out" / "heatmap_closest_after_start_swarm.png").exists()
