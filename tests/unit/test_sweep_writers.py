"""Sweep grid parsing, per-run figures, per-cell statistics, CSV/Markdown writers and heatmaps
(pure, no processes)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest

from lab.sweep import (
    CSV_COLUMNS,
    RUN_COLUMNS,
    Cell,
    RunResult,
    SweepError,
    burst_table,
    cell_summary,
    eta_text,
    parse_grid,
    run_row,
    summarize,
    text_colour,
    time_to_stay_below,
    verdict,
    write_csv,
    write_heatmaps,
    write_markdown,
)

R_SAFE = 0.4
THRESHOLDS = {"max_abs_phi": 0.01, "max_rate_error": 0.01, "centroid_error": 0.01, "window_s": 5.0,
              "safe_radius": R_SAFE, "sensing_radius": 0.6}


def _figures(closest: float, phi: float = 1e-4, ok: bool = True, t_conv: float | None = 20.0) -> dict:
    return {
        "closest_after_start": closest, "margin_to_r": closest - R_SAFE, "min_pair_all_time": closest,
        "max_abs_phi": phi, "max_rate_error": 2e-4, "centroid_error": 3e-4,
        "t_converge_surface": t_conv, "t_converge_maneuvering": t_conv, "t_converge_ordering": t_conv,
        "t_converge": t_conv, "link_drop_fraction": 0.1, "wall_s": 1.0,
        "breach": closest <= R_SAFE, "surface_ok": ok, "maneuvering_ok": True,
        "ordering_ok": closest > R_SAFE,
        "link_received": 1000, "link_dropped": 100, "thresholds": THRESHOLDS,
    }  # fmt: skip


def _run(cell: Cell, seed: int, closest: float, engine: str = "sim", **kw: object) -> RunResult:
    return RunResult(engine, cell, seed, "completed", _figures(closest, **kw))  # type: ignore[arg-type]


def test_parse_grid_accepts_lists_and_names_the_flag_on_error() -> None:
    assert parse_grid("0, 0.05,0.1", "--delay") == [0.0, 0.05, 0.1]
    with pytest.raises(SweepError, match=r"--loss: 'x' is not a number"):
        parse_grid("0,x", "--loss")
    with pytest.raises(SweepError, match=r"--loss: .*\[0, 1\].*1.5"):
        parse_grid("0,1.5", "--loss", upper=1.0)
    with pytest.raises(SweepError, match=r"--burst: .*\[0, 1\).*1"):
        parse_grid("0,1", "--burst", upper=1.0, below=True)
    with pytest.raises(SweepError, match=r"--delay: .*>= 0.*-1"):
        parse_grid("-1", "--delay")
    with pytest.raises(SweepError, match="--delay"):
        parse_grid("nan", "--delay")


def test_burst_table_has_the_asked_stationary_loss_and_burst_length() -> None:
    from swarm.link import BurstConfig

    assert burst_table(0.0, 4.0) is None
    table = burst_table(0.2, 5.0)
    assert table is not None
    chain = BurstConfig(**table)
    assert chain.expected_loss == pytest.approx(0.2)
    assert 1.0 / chain.p_bad_to_good == pytest.approx(5.0)


def test_time_to_stay_below_is_the_last_crossing_not_the_first() -> None:
    t = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    assert time_to_stay_below(t, [5, 0.5, 2, 0.5, 0.4, 0.3], 1.0) == 3.0  # dipped at 1 s, came back
    assert time_to_stay_below(t, [0.1] * 6, 1.0) == 0.0
    assert time_to_stay_below(t, [5, 0.5, 0.5, 0.5, 0.5, 2], 1.0) is None  # not met at the end
    assert time_to_stay_below(t, [5, 0.5, math.nan, 0.5, 0.5, 0.5], 1.0) == 3.0  # NaN is not met


def test_summarize_gives_mean_sd_and_the_student_t_interval() -> None:
    mean, sd, half = summarize([1.0, 2.0, 3.0, None])
    assert (mean, sd) == (pytest.approx(2.0), pytest.approx(1.0))
    assert half == pytest.approx(4.302653 / math.sqrt(3), rel=1e-5)  # t(0.975, 2) = 4.3027
    assert summarize([2.0]) == (2.0, None, None)
    assert summarize([None]) == (None, None, None)


def test_cell_summary_counts_breaches_failures_and_convergence() -> None:
    cell = Cell(0.1, 0.2)
    results = [_run(cell, 0, 0.45), _run(cell, 1, 0.39, ok=False, t_conv=None),
               RunResult("sim", cell, 2, "exit 1", {}, "agent-3 died")]
    row = cell_summary("sim", cell, results)
    assert set(CSV_COLUMNS) <= set(row)
    assert (row["runs"], row["completed"], row["breaches"], row["converged"]) == (3, 2, 1, 1)
    assert row["closest_after_start_mean"] == pytest.approx(0.42)
    assert row["t_converge_mean"] == 20.0 and row["t_converge_sd"] is None  # one converged run
    assert "BREACH in 1/2" in verdict(row)
    ok = cell_summary("sim", cell, [_run(cell, 0, 0.45), _run(cell, 1, 0.46)])
    assert verdict(ok) == "holds (2/2 runs meet all three objectives)"
    slow = cell_summary("sim", cell, [_run(cell, 0, 0.45, ok=False, t_conv=None)])
    assert verdict(slow) == "not converged by the end in 1/1 run(s)"
    dead = cell_summary("sim", cell, [RunResult("sim", cell, 0, "exit 1", {}, "agent-3 died")])
    assert verdict(dead) == "run failed in 1/1: seed 0: exit 1 (agent-3 died)"


def test_csv_round_trip(tmp_path: Path) -> None:
    cells = [Cell(d, p) for d in (0.0, 0.1) for p in (0.0, 0.3)]
    rows = [cell_summary("sim", c, [_run(c, 0, 0.41 + c.delay_s), _run(c, 1, 0.43 + c.delay_s)])
            for c in cells]
    write_csv(rows, tmp_path / "sweep.csv")
    with open(tmp_path / "sweep.csv") as f:
        read = list(csv.DictReader(f))
    assert list(read[0]) == list(CSV_COLUMNS)
    assert len(read) == 4
    assert float(read[3]["closest_after_start_mean"]) == pytest.approx(0.52)
    assert float(read[3]["closest_after_start_sd"]) == pytest.approx(math.sqrt(2) * 0.01)
    runs = [run_row(_run(cells[0], 0, 0.45)), run_row(RunResult("sim", cells[1], 0, "exit 1"))]
    write_csv(runs, tmp_path / "runs.csv", RUN_COLUMNS)
    with open(tmp_path / "runs.csv") as f:
        read = list(csv.DictReader(f))
    assert read[0]["closest_after_start"] == "0.45" and read[0]["breach"] == "False"
    assert read[1]["closest_after_start"] == "" and read[1]["status"] == "exit 1"


def _markdown(tmp_path: Path, rows: list, engines: tuple[str, ...] = ("sim",)) -> str:
    path = tmp_path / "sweep.md"
    write_markdown(rows, path, scenario_name="paper-torus", thresholds=THRESHOLDS, engines=engines,
                   duration_s=60, seeds=2, start_window_s=1.0, burst_length=4.0)  # fmt: skip
    return path.read_text()


def test_markdown_states_thresholds_and_names_breaching_cells_loudly(tmp_path: Path) -> None:
    good, bad = Cell(0.0, 0.0), Cell(0.2, 0.3)
    rows = [cell_summary("sim", good, [_run(good, 0, 0.45), _run(good, 1, 0.46)]),
            cell_summary("sim", bad, [_run(bad, 0, 0.31, ok=False), _run(bad, 1, 0.45)])]
    text = _markdown(tmp_path, rows)
    assert ("**BREACH: some pair reached Omega-distance <= r in 1 cell(s): sim delay 0.2 s / loss 0.3.**"
            in text)
    assert "does not hold in 1 of 2" in text
    assert "max |phi| < 0.01 m" in text and "rate error < 0.01 rad/s" in text and "r = 0.4" in text
    assert "over t > 1 s" in text and "95 %" in text
    table = [line for line in text.splitlines() if line.startswith("| ")]
    assert len(table) == 1 + 2  # header and one line per cell
    assert "0.4550 ± 0.0635" in table[1] and "holds" in table[1]  # t(0.975, 1) * 0.01 / sqrt(2)
    assert "BREACH" in table[2]


def test_markdown_compares_the_engines_where_both_ran(tmp_path: Path) -> None:
    cell = Cell(0.1, 0.0)
    rows = [cell_summary("swarm", cell, [_run(cell, 0, 0.44, engine="swarm", t_conv=30.0)]),
            cell_summary("sim", cell, [_run(cell, 0, 0.45, t_conv=20.0)])]
    text = _markdown(tmp_path, rows, engines=("swarm", "sim"))
    assert "## `swarm` against `sim`" in text
    line = next(x for x in text.splitlines() if x.startswith("| delay 0.1 s / loss 0"))
    assert "-0.0100" in line and "+10.0" in line
    assert "No pair reached" in text and "All 2 cells meet all three objectives in every run." in text


def test_text_colour_follows_the_cell_luminance() -> None:
    assert text_colour((1.0, 1.0, 0.6, 1.0)) == "black"  # light yellow
    assert text_colour((0.0, 0.0, 0.35, 1.0)) == "white"  # dark blue
    assert text_colour((0.0, 0.4, 0.2, 1.0)) == "white"  # the dark green end of RdYlGn


def test_heatmaps_written_as_png_and_pdf_per_engine_and_extra_axes(tmp_path: Path) -> None:
    rows = []
    for engine in ("swarm", "sim"):
        for jitter in (0.0, 0.02):
            for d in (0.0, 0.1):
                for p in (0.0, 0.1):
                    c = Cell(d, p, jitter)
                    rows.append(cell_summary(engine, c, [_run(c, 0, 0.38 + d + p, engine=engine)]))
    failed = Cell(0.1, 0.1, 0.02)
    rows[-1] = cell_summary("sim", failed, [RunResult("sim", failed, 0, "exit 1")])
    written = write_heatmaps(rows, tmp_path, R_SAFE)
    assert len(written) == 2 * 2 * 4 * 2  # engines x jitters x figures x (png, pdf)
    assert (tmp_path / "heatmap_closest_after_start_sim_jitter0.02_burst0.png").exists()
    for path in written:
        assert path.stat().st_size > 1000
        assert path.read_bytes()[:4] in (b"\x89PNG", b"%PDF")


def test_eta_counts_only_the_runs_made_now() -> None:
    assert eta_text(0, 10, 0.0, 0) == "0/10 runs, 0:00 elapsed"
    assert eta_text(6, 10, 30.0, 2) == "6/10 runs, 0:30 elapsed, ETA 1:00"  # 4 resumed, 2 in 30 s
    assert eta_text(10, 10, 30.0, 10) == "10/10 runs, 0:30 elapsed"
