"""`cgvf sim` and `cgvf report` as real processes through the venv's console script."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.untimed  # offline simulations and their reports: nothing here is timed

REPO = Path(__file__).resolve().parents[2]
CGVF = Path(sys.executable).parent / "cgvf"


def _run(*args: str, timeout: float = 240.0) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run(
        [str(CGVF), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
        env=env,
        start_new_session=True,
    )


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    out = tmp_path_factory.mktemp("cli") / "paper"
    result = _run("sim", "scenarios/paper-torus.toml", "--duration", "5", "--out", str(out))
    return out, result


def test_console_script_is_installed() -> None:
    assert CGVF.exists(), "install the project: make venv"


def test_sim_paper_torus_short(sim_dir: tuple[Path, subprocess.CompletedProcess[str]]) -> None:
    out, result = sim_dir
    # 5 s is too short to converge: exit 1 means "ran fine, objectives not met"
    assert result.returncode in (0, 1), result.stderr
    assert "Traceback" not in result.stderr
    assert "sim t =" in result.stderr and "min pair distance" in result.stderr
    assert "surface convergence" in result.stdout and ("PASS" in result.stdout or "FAIL" in result.stdout)
    with np.load(out / "trajectory.npz") as data:
        assert data["x"].shape == (101, 22, 3)
        assert float(data["t"][-1]) == pytest.approx(5.0)
        assert float(np.min(data["min_pair_distance"])) > 0.4
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["source"] == "sim" and len(metrics["ordering"]) == 22
    assert metrics["ordering_flexible"]["min_pair_distance_all_time"] > 0.4
    assert (out / "figures" / "formation.pdf").exists()
    assert "duration_s = 5.0" in (out / "scenario.toml").read_text()


def test_report_subcommand_rereads_the_run(sim_dir: tuple[Path, subprocess.CompletedProcess[str]]) -> None:
    out, first = sim_dir
    (out / "figures" / "phi.png").unlink()
    result = _run("report", str(out))
    assert result.returncode == first.returncode, result.stderr
    assert (out / "figures" / "phi.png").exists()


def test_report_without_figures_writes_the_metrics_and_no_figure(
    sim_dir: tuple[Path, subprocess.CompletedProcess[str]], tmp_path: Path
) -> None:
    out, first = sim_dir
    copy = tmp_path / "copy"  # the run without its figures, and metrics.json without their names
    copy.mkdir()
    for name in ("trajectory.npz", "scenario.toml"):
        (copy / name).write_bytes((out / name).read_bytes())
    full = json.loads((out / "metrics.json").read_text())
    (copy / "metrics.json").write_text(json.dumps({k: v for k, v in full.items() if k != "figures"}))
    result = _run("report", str(copy), "--no-figures")
    assert result.returncode == first.returncode, result.stderr
    assert json.loads((copy / "metrics.json").read_text()) == {k: v for k, v in full.items() if k != "figures"}
    assert not (copy / "figures").exists()
    assert "surface convergence" in result.stdout and "figures:" not in result.stdout


def _parse(*args: str) -> subprocess.CompletedProcess[str]:
    """``cgvf ARGS`` in this process, for what its argument parser rejects: argparse's error()
    exits with SystemExit(2) before anything runs (asserted), so a process start would prove
    nothing more; stdout/stderr captured at the file descriptors, as a process's would be."""
    from lab import cli

    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(REPO)
        patch.setenv("MPLBACKEND", "Agg")
        with pytest.raises(SystemExit) as exited:
            cli.main(list(args))
    code = exited.value.code
    return subprocess.CompletedProcess(args, code if isinstance(code, int) else 1, "", "")


@pytest.mark.parametrize(
    ("args", "named", "by_the_parser"),
    [
        (("sim", "scenarios/paper-torus.toml", "--out", "x", "--duration", "-3"), "--duration", True),
        (("sim", "scenarios/paper-torus.toml", "--out", "x", "--seed", "one"), "--seed", True),
        (("sim", "scenarios/paper-torus.toml", "--out", "x", "--method", "euler"), "--method", True),
        (("sim", "scenarios/paper-torus.toml"), "--out", True),
        (("sim", "scenarios/paper-torus.toml", "--out", "x", "--case", "case9"), "case9", False),
        (("sim", "scenarios/no-such.toml", "--out", "x"), "no-such.toml", False),
        (("report", "/nonexistent/run"), "/nonexistent/run", False),
        (("simulate",), "simulate", True),
    ],
)
def test_bad_arguments_exit_2_with_one_line(
    args: tuple[str, ...], named: str, by_the_parser: bool, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    argv = [a if a != "x" else str(tmp_path / "x") for a in args]
    if by_the_parser:  # rejected by argparse: in process; the others run as real processes
        capfd.readouterr()
        result = _parse(*argv)
        result.stdout, result.stderr = capfd.readouterr()
    else:
        result = _run(*argv, timeout=60)
    assert result.returncode == 2
    lines = [line for line in result.stderr.splitlines() if line.strip() and not line.startswith("usage:")]
    assert len(lines) == 1, result.stderr
    assert named in lines[0] and "Traceback" not in result.stderr
    assert not (tmp_path / "x").exists()


def test_bad_scenario_value_exit_2_naming_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(
        (REPO / "scenarios" / "paper-torus.toml")
        .read_text()
        .replace("safe_radius = 0.4", "safe_radius = 0.7")
    )
    result = _run("sim", str(bad), "--out", str(tmp_path / "out"), timeout=60)
    assert result.returncode == 2
    assert (
        result.stderr.strip()
        == "cgvf sim: error: law.safe_radius: must be < law.sensing_radius (0.6), got 0.7"
    )


def test_missing_subcommand_module_does_not_break_cgvf(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from lab import cli

    monkeypatch.setitem(cli.SUBCOMMANDS, "ghost", ("swarm.no_such_module:register", "a module nobody wrote"))
    assert cli.main(["ghost", "--help"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["cgvf ghost: not available in this installation (No module named 'swarm.no_such_module')"]
    # the others still parse, and --help lists the table without importing it
    with pytest.raises(SystemExit) as info:
        cli.main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "ghost" in out and "sim" in out and "report" in out
    assert cli.build_parser().parse_args(["report", "somewhere"]).func is not None


def _paper_requirements(metrics: dict) -> None:
    """Issue 2's numbers for the paper's case."""
    of = metrics["ordering_flexible"]
    assert metrics["surface_convergence"]["max_abs_phi"] < 1e-3
    assert of["centroid_error"] < 1e-3
    assert 0.4 < of["neighbour_distance_min"] and of["neighbour_distance_max"] < 0.6
    assert of["min_pair_distance_all_time"] > 0.4
    # the upper bound above holds by construction (neighbours are pairs < R); this can fail
    assert of["isolated_robots"] == 0 and of["neighbour_graph_components"] == 1


@pytest.mark.slow
def test_shipped_paper_cases_end_in_different_orderings(
    tmp_path: Path, paper_sim_case1: tuple[Path, subprocess.CompletedProcess[str]]
) -> None:
    orderings = []
    for case in ("case1", "case2"):
        if case == "case1":  # the same command, run once for the session (tests/conftest.py)
            out, result = paper_sim_case1
        else:
            out = tmp_path / case
            argv = ("sim", "scenarios/paper-torus.toml", "--case", case, "--out", str(out), "--no-report")
            result = _run(*argv, timeout=900)
        assert result.returncode == 0, result.stdout + result.stderr  # every objective met
        metrics = json.loads((out / "metrics.json").read_text())
        _paper_requirements(metrics)
        orderings.append(metrics["ordering"])
    assert sorted(orderings[0]) == sorted(orderings[1]) == list(range(22))
    assert orderings[0] != orderings[1]


@pytest.mark.slow
def test_shipped_estimator_scenario_meets_the_papers_numbers(tmp_path: Path) -> None:
    result = _run(
        "sim", "scenarios/paper-torus-estimator.toml", "--out", str(tmp_path), "--no-report", timeout=900
    )
    assert result.returncode == 0, result.stdout + result.stderr  # every objective met
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    _paper_requirements(metrics)
    with np.load(tmp_path / "trajectory.npz") as data:
        error = np.linalg.norm(data["omega_hat"] - data["omega_target"][:, None, :], axis=2).max(axis=1)
    # Remark 2: the estimation error vanishes (exponentially; here: by orders of magnitude)
    assert error[-1] < 1e-6 < error[0]
