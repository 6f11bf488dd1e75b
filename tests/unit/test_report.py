"""The report on a short real simulation: metrics.json keys, merged keys kept, all figures written."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest

from lab.cli import run_sim
from lab.report import FIGURES, format_objectives, make_report
from swarm.rundir import read_run, write_metrics, write_run
from swarm.scenario import loads_scenario

SMALL = """
name = "small"
[surface]
kind = "torus"
[robots]
count = 5
seed = 3
[run]
duration_s = 2.0
sample_dt_s = 0.1
metrics_window_s = 1.0
"""

REQUIRED = [
    ("surface_convergence", "max_abs_phi"),
    ("surface_convergence", "ok"),
    ("surface_maneuvering", "max_rate_error"),
    ("surface_maneuvering", "ok"),
    ("ordering_flexible", "centroid_error"),
    ("ordering_flexible", "min_pair_distance_all_time"),
    ("ordering_flexible", "neighbour_distance_min"),
    ("ordering_flexible", "neighbour_distance_max"),
    ("ordering_flexible", "ok"),
]


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run")
    run_sim(loads_scenario(SMALL), out, report=False, stdout=io.StringIO())
    return out


def test_sim_writes_run_directory_with_metrics(sim_run: Path) -> None:
    metrics = json.loads((sim_run / "metrics.json").read_text())
    for section, key in REQUIRED:
        assert key in metrics[section], (section, key)
    assert metrics["source"] == "sim"
    assert sorted(metrics["ordering"]) == [0, 1, 2, 3, 4]
    assert isinstance(metrics["physical_min_distance"], float)
    run = read_run(sim_run)
    assert run.arrays["x"].shape == (21, 5, 3)
    # 2 s from scattered initial states cannot have converged: the verdict must say so
    assert metrics["surface_convergence"]["ok"] is False
    assert metrics["surface_convergence"]["max_abs_phi"] > 1e-3


def test_report_writes_all_figures_and_keeps_foreign_keys(sim_run: Path) -> None:
    previous = json.loads((sim_run / "metrics.json").read_text())
    write_metrics(sim_run, {**previous, "links": {"dropped": 3}, "recorder": {"gaps_total": 0}})
    metrics = make_report(sim_run)
    for name in FIGURES:
        for suffix in ("png", "pdf"):
            path = sim_run / "figures" / f"{name}.{suffix}"
            assert path.stat().st_size > 5000, path
    on_disk = json.loads((sim_run / "metrics.json").read_text())
    assert on_disk["links"] == {"dropped": 3} and on_disk["recorder"] == {"gaps_total": 0}
    assert on_disk["source"] == "sim"
    assert on_disk["surface_convergence"] == metrics["surface_convergence"]
    assert sorted(on_disk["figures"]) == sorted(FIGURES)


def test_report_recomputes_from_arrays(sim_run: Path, tmp_path: Path) -> None:
    """A swarm-like run (no eta, u, omega_rate, min_pair_distance) gets the same treatment."""
    run = read_run(sim_run)
    minimal = {k: run.arrays[k] for k in ("t", "robot_ids", "x", "omega", "omega_target")}
    write_run(tmp_path, run.scenario, minimal, {"source": "swarm"})
    metrics = make_report(tmp_path)
    assert metrics["source"] == "swarm"
    full = make_report(sim_run, figures=False)
    assert metrics["surface_convergence"]["max_abs_phi"] == pytest.approx(
        full["surface_convergence"]["max_abs_phi"]
    )
    assert metrics["ordering"] == full["ordering"]
    assert (tmp_path / "figures" / "coordination.png").exists()


def test_objectives_table_says_pass_and_fail() -> None:
    metrics = {
        "surface_convergence": {"max_abs_phi": 1e-6, "ok": True},
        "surface_maneuvering": {"max_rate_error": 0.5, "ok": False},
        "ordering_flexible": {
            "centroid_error": 1e-5,
            "min_pair_distance_all_time": 0.41,
            "neighbour_distance_min": 0.45,
            "neighbour_distance_max": 0.55,
            "ok": True,
        },
        "physical_min_distance": 1.2,
        "ordering": [2, 0, 1],
        "thresholds": {
            "max_abs_phi": 1e-3,
            "max_rate_error": 1e-3,
            "centroid_error": 1e-3,
            "safe_radius": 0.4,
            "sensing_radius": 0.6,
        },
    }
    table = format_objectives(metrics).splitlines()
    assert "PASS" in table[2] and "surface convergence" in table[2]
    assert "FAIL" in table[3] and "0.5 rad/s" in table[3]
    assert "final ordering: [2, 0, 1]" in table[-1]
    assert "1e-06 m" in table[2]


def test_each_check_prints_its_own_verdict() -> None:
    # a centroid failure: before, the barrier row carried objective 3's verdict ("0.426 rad > 0.4 FAIL")
    metrics = {
        "surface_convergence": {"max_abs_phi": 1e-6, "ok": True},
        "surface_maneuvering": {"max_rate_error": 1e-6, "ok": True},
        "ordering_flexible": {
            "centroid_error": 0.2, "min_pair_distance_all_time": 0.426, "neighbour_distance_min": 0.45,
            "neighbour_distance_max": 0.55, "isolated_robots": 0, "neighbour_graph_components": 1,
            "centroid_ok": False, "neighbours_ok": True, "barrier_ok": True, "cohesion_ok": True, "ok": False,
        },
        "physical_min_distance": 1.2,
        "physical_min_distance_all_time": 0.9,
        "physical_min_distance_t": 3.5,
        "thresholds": {"max_abs_phi": 1e-3, "max_rate_error": 1e-3, "centroid_error": 1e-3,
                       "safe_radius": 0.4, "sensing_radius": 0.6},
    }  # fmt: skip
    rows = {line.strip().split("  ")[0]: line for line in format_objectives(metrics).splitlines()}
    assert rows["3 ordering-flexible"].split()[-3] == "FAIL"
    assert "0.2 rad" in rows["(a) centroid"] and " FAIL" in rows["(a) centroid"]
    assert "0.426 rad" in rows["(b) barrier"] and " PASS" in rows["(b) barrier"]
    assert " PASS" in rows["(b) neighbours"] and " PASS" in rows["(b+) cohesion"]
    assert "0 alone, 1 component(s)" in rows["(b+) cohesion"]
    assert "physical min distance: 0.9 m over the run (t = 3.5 s), 1.2 m in the final window" in rows


class _Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_progress_line_in_place_on_tty_and_throttled_in_logs() -> None:
    from lab.progress import ProgressLine

    clock = _Clock()
    tty = io.StringIO()
    line = ProgressLine(tty, clock=clock, tty=True, tty_interval_s=0.1)
    assert line.update("t = 1.00 long text")
    assert not line.update("t = 1.01")  # too soon: not drawn
    clock.now = 0.2
    assert line.update("t = 2")
    line.finish()
    assert tty.getvalue() == "\rt = 1.00 long text\rt = 2" + " " * 13 + "\n"

    clock.now = 0.0
    log = io.StringIO()
    line = ProgressLine(log, clock=clock, tty=False, log_interval_s=5.0)
    for k in range(100):
        clock.now = 0.1 * k
        line.update(f"step {k}")
    line.finish()
    assert log.getvalue().splitlines() == ["step 0", "step 50", "step 99"]


def test_each_kind_of_run_is_judged_at_its_own_tolerance() -> None:
    from lab.report import MAVLINK_THRESHOLDS, NETWORKED_THRESHOLDS, SIM_THRESHOLDS, thresholds_for

    assert thresholds_for("sim") == SIM_THRESHOLDS
    assert thresholds_for("swarm") == thresholds_for("netsim") == NETWORKED_THRESHOLDS
    assert thresholds_for("swarm-mavlink") == MAVLINK_THRESHOLDS
    assert thresholds_for("swarm-mavlink", "ideal-lag") == MAVLINK_THRESHOLDS
    from lab.report import AUTOPILOT_THRESHOLDS

    assert thresholds_for("swarm-mavlink", "autopilot") == AUTOPILOT_THRESHOLDS != MAVLINK_THRESHOLDS
    # looser only where the vehicles lag; never looser than the networked swarm for ideal vehicles
    assert all(MAVLINK_THRESHOLDS[k] >= NETWORKED_THRESHOLDS[k] >= SIM_THRESHOLDS[k] for k in SIM_THRESHOLDS)


# ---------------------------------------------------------------------------------------
# Figures: the paper's Fig. 2 side by side, the robot colour bar, |phi| on a log axis, notes


@pytest.fixture(scope="module")
def second_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run2")
    run_sim(loads_scenario(SMALL.replace("seed = 3", "seed = 4")), out, report=False, stdout=io.StringIO())
    return out


def _texts(fig: object) -> list[str]:
    import matplotlib.text

    return [t.get_text() for t in fig.findobj(matplotlib.text.Text)]  # type: ignore[attr-defined]


def test_robot_colour_bar_ticks_whole_robots_only() -> None:
    import matplotlib.pyplot as plt
    import numpy as np

    from lab.report import _robot_colorbar

    for count in (5, 22, 100):
        ids = np.arange(10, 10 + count)
        fig, ax = plt.subplots()
        _robot_colorbar(fig, ax, ids)
        bar = fig.axes[-1]
        ticks = bar.get_yticks()
        assert len(ticks) <= 12 and np.all(ticks == np.round(ticks)), (count, ticks)
        assert ticks.min() >= 0 and ticks.max() <= count - 1
        labels = [t.get_text() for t in bar.get_yticklabels()]
        assert labels == [str(10 + int(t)) for t in ticks]  # labelled with the robots' ids
        assert bar.get_ylim() == (-0.5, count - 0.5)  # one band per robot, centred on its tick
        plt.close(fig)


def test_phi_on_a_log_axis_and_no_latex_label_in_any_figure(sim_run: Path) -> None:
    import matplotlib.pyplot as plt
    import numpy as np

    from cgvf.diagnostics import coordination_terms
    from lab.report import _eta, _fig_coordination, _fig_phi, _omega_hat, _surface_errors
    from swarm.scenario import build_law_params, build_surface

    run = read_run(sim_run)
    phi = _surface_errors(build_surface(run.scenario), run.arrays["x"], run.arrays["omega"])
    fig = _fig_phi(run, phi)
    plotted = [ax for ax in fig.axes if ax.get_lines()]
    assert len(plotted) == 3 and all(ax.get_yscale() == "log" for ax in plotted)
    assert all(np.all(line.get_ydata() > 0) for ax in plotted for line in ax.get_lines())
    plt.close(fig)
    c = build_law_params(run.scenario).c
    terms = coordination_terms(run.arrays["omega"], _omega_hat(run), _eta(run), c)
    fig = _fig_coordination(run, terms)
    fig.canvas.draw()
    texts = " ".join(_texts(fig))
    assert "epsilon" in texts  # the note is there, ...
    assert "replace_coordination" not in texts and "eq. (" not in texts  # ... without a \label name
    plt.close(fig)


def test_report_of_two_runs_writes_them_side_by_side(sim_run: Path, second_run: Path, tmp_path: Path) -> None:
    import matplotlib.pyplot as plt

    from lab.cli import main

    # the titles are read from the figure cgvf report itself saves, rather than from drawing it
    # a second time: the comparison figure is the costly part of this test
    captured: dict[str, list[str]] = {}
    original = plt.Figure.savefig

    def grab(self: plt.Figure, fname: object, *args: object, **kwargs: object) -> None:
        captured[str(fname)] = _texts(self)
        original(self, fname, *args, **kwargs)

    out = tmp_path / "compare"
    plt.Figure.savefig = grab  # type: ignore[method-assign]
    try:
        assert main(["report", str(sim_run), str(second_run), "--out", str(out)]) in (0, 1)
    finally:
        plt.Figure.savefig = original  # type: ignore[method-assign]
    for suffix in ("png", "pdf"):
        assert (out / f"cases.{suffix}").stat().st_size > 10_000
    assert (second_run / "figures" / "phi.png").exists()  # each run is reported too
    titles = captured[str(out / "cases.png")]
    for letter in "abcd":
        assert any(t.startswith(f"({letter}) ") for t in titles), titles


def test_report_out_without_a_second_run_is_a_one_line_error(
    sim_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from lab.cli import main

    assert main(["report", str(sim_run), "--out", "x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0]
