"""Sweep grid parsing, CSV/Markdown writers and heatmaps (pure, no processes)."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from lab.sweep import (
    CSV_COLUMNS,
    CellResult,
    SweepError,
    cell_row,
    parse_grid,
    verdict,
    write_csv,
    write_heatmaps,
    write_markdown,
)

R_SAFE = 0.4


def _metrics(min_pair: float, phi: float = 1e-4, ok: bool = True) -> dict:
    return {
        "surface_convergence": {"max_abs_phi": phi, "ok": ok},
        "surface_maneuvering": {"max_rate_error": 2e-4, "ok": True},
        "ordering_flexible": {
            "centroid_error": 3e-4,
            "min_pair_distance_all_time": min_pair,
            "neighbour_distance_min": 0.45,
            "neighbour_distance_max": 0.55,
            "ok": min_pair > R_SAFE,
        },
        "links": {"received": 1000, "dropped": 100, "delayed": 900, "missed_deadlines": 2},
        "recorder": {"gaps_total": 0},
    }


def test_parse_grid_accepts_lists_and_names_the_flag_on_error() -> None:
    assert parse_grid("0, 0.05,0.1", "--delay") == [0.0, 0.05, 0.1]
    with pytest.raises(SweepError, match=r"--loss: 'x' is not a number"):
        parse_grid("0,x", "--loss")
    with pytest.raises(SweepError, match=r"--loss: .*\[0, 1\].*1.5"):
        parse_grid("0,1.5", "--loss", upper=1.0)
    with pytest.raises(SweepError, match=r"--delay: .*>= 0.*-1"):
        parse_grid("-1", "--delay")
    with pytest.raises(SweepError, match="--delay"):
        parse_grid("nan", "--delay")


def test_cell_row_flattens_metrics_and_judges_breach_against_r() -> None:
    row = cell_row(CellResult(0.1, 0.2, "completed", _metrics(0.43), 12.345), R_SAFE)
    assert set(row) == set(CSV_COLUMNS)
    assert row["min_pair_distance"] == 0.43 and row["breach"] is False
    assert row["link_drop_fraction"] == pytest.approx(0.1)
    assert row["wall_s"] == 12.35
    at_r = cell_row(CellResult(0.1, 0.2, "completed", _metrics(R_SAFE), 1.0), R_SAFE)
    assert at_r["breach"] is True  # the barrier needs d > r strictly
    dead = cell_row(CellResult(0.2, 0.3, "exit 1", {}, 1.0, note="agent-3 died"), R_SAFE)
    assert dead["min_pair_distance"] is None and dead["breach"] is None


def test_verdict_says_breach_failure_and_run_failure() -> None:
    ok = cell_row(CellResult(0, 0, "completed", _metrics(0.45), 1), R_SAFE)
    breach = cell_row(CellResult(0, 0.3, "completed", _metrics(0.2, ok=False), 1), R_SAFE)
    phi = cell_row(CellResult(0.1, 0, "completed", _metrics(0.45, phi=0.5, ok=False), 1), R_SAFE)
    dead = cell_row(CellResult(0.2, 0, "exit 1", {}, 1, note="agent-3 died"), R_SAFE)
    assert verdict(ok) == "holds"
    assert "BREACH" in verdict(breach)
    assert verdict(phi) == "breaks down: surface convergence not met"
    assert verdict(dead) == "run failed: exit 1 (agent-3 died)"


def test_csv_round_trip(tmp_path: Path) -> None:
    rows = [
        cell_row(CellResult(d, p, "completed", _metrics(0.41 + d), 1.0), R_SAFE)
        for d in (0.0, 0.1)
        for p in (0.0, 0.3)
    ]
    rows.append(cell_row(CellResult(0.2, 0.0, "exit 1", {}, 1.0), R_SAFE))
    write_csv(rows, tmp_path / "sweep.csv")
    with open(tmp_path / "sweep.csv") as f:
        read = list(csv.DictReader(f))
    assert list(read[0]) == list(CSV_COLUMNS)
    assert len(read) == 5
    assert float(read[3]["min_pair_distance"]) == pytest.approx(0.51)
    assert read[4]["min_pair_distance"] == "" and read[4]["status"] == "exit 1"


def test_markdown_names_breaching_cells_loudly(tmp_path: Path) -> None:
    rows = [
        cell_row(CellResult(0.0, 0.0, "completed", _metrics(0.45), 1.0), R_SAFE),
        cell_row(CellResult(0.2, 0.3, "completed", _metrics(0.31, ok=False), 1.0), R_SAFE),
    ]
    path = tmp_path / "sweep.md"
    write_markdown(rows, path, scenario_name="paper-torus", safe_radius=R_SAFE, engine="sim", duration_s=10)
    text = path.read_text()
    assert "**BREACH: some pair reached Omega-distance <= r in 1 cell(s): delay 0.2 s / loss 0.3.**" in text
    assert "does not hold in 1 of 2" in text
    table = [line for line in text.splitlines() if line.startswith("| ")]
    assert len(table) == 1 + 2  # header and one line per cell
    assert "0.3100" in table[2] and "BREACH" in table[2]
    assert "holds" in table[1]


def test_markdown_without_breach_says_so(tmp_path: Path) -> None:
    rows = [cell_row(CellResult(0.0, 0.0, "completed", _metrics(0.45), 1.0), R_SAFE)]
    path = tmp_path / "sweep.md"
    write_markdown(rows, path, scenario_name="s", safe_radius=R_SAFE, engine="swarm", duration_s=5)
    text = path.read_text()
    assert "No pair reached" in text and "BREACH" not in text
    assert "All 1 cells meet all three objectives." in text


def test_heatmaps_written_as_png_and_pdf(tmp_path: Path) -> None:
    rows = [
        cell_row(CellResult(d, p, "completed", _metrics(0.38 + d + p), 1.0), R_SAFE)
        for d in (0.0, 0.1)
        for p in (0.0, 0.1)
    ]
    rows[-1] = cell_row(CellResult(0.1, 0.1, "exit 1", {}, 1.0), R_SAFE)
    written = write_heatmaps(rows, tmp_path, R_SAFE)
    stems = ("min_pair_distance", "max_abs_phi", "centroid_error")
    expected = sorted(f"heatmap_{k}.{s}" for k in stems for s in ("png", "pdf"))
    assert sorted(p.name for p in written) == expected
    for path in written:
        assert path.stat().st_size > 1000
        head = path.read_bytes()[:4]
        assert head in (b"\x89PNG", b"%PDF")
