"""Run directories: round trip, shape validation naming the array, metrics merging."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from swarm.rundir import RunDirError, read_metrics, read_run, validate_arrays, write_metrics, write_run
from swarm.scenario import ScenarioError, loads_scenario

SCENARIO = """
name = "rundir"
[surface]
kind = "torus"
[robots]
count = 3
"""

T, N, n = 7, 3, 3


def _arrays(rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        "t": np.linspace(0.0, 0.3, T),
        "robot_ids": np.arange(N),
        "x": rng.normal(size=(T, N, n)),
        "omega": rng.normal(size=(T, N, 2)),
        "omega_hat": rng.normal(size=(T, N, 2)),
        "omega_target": rng.normal(size=(T, 2)),
        "omega_rate": rng.normal(size=(T, N, 2)),
        "eta": rng.normal(size=(T, N, 2)),
        "u": rng.normal(size=(T, N, n)),
        "min_pair_distance": rng.uniform(0.4, 1.0, size=T),
    }


def test_round_trip(tmp_path: Path) -> None:
    scenario = loads_scenario(SCENARIO)
    arrays = _arrays(np.random.default_rng(0))
    arrays["x"][2, 1] = np.nan  # a recorder that missed a sample
    metrics = {"source": "sim", "value": np.float64(1.5), "flag": np.bool_(True), "bad": float("inf")}
    write_run(tmp_path / "run", scenario, arrays, metrics)
    run = read_run(tmp_path / "run")
    assert run.scenario == scenario
    assert set(run.arrays) == set(arrays)
    for name, value in arrays.items():
        np.testing.assert_array_equal(run.arrays[name], value)
    assert run.metrics == {"source": "sim", "value": 1.5, "flag": True, "bad": None}
    # readable with numpy alone
    with np.load(tmp_path / "run" / "trajectory.npz") as data:
        assert data["x"].shape == (T, N, n)
    assert not list((tmp_path / "run").glob(".*tmp"))


def test_optional_arrays_may_be_absent_and_extras_pass_through(tmp_path: Path) -> None:
    scenario = loads_scenario(SCENARIO)
    full = _arrays(np.random.default_rng(1))
    arrays = {k: full[k] for k in ("t", "robot_ids", "x", "omega", "omega_target")}
    arrays["min_pair_distance_interpolated"] = np.ones(T)
    write_run(tmp_path, scenario, arrays)
    run = read_run(tmp_path)
    assert "u" not in run.arrays and run.metrics == {}
    np.testing.assert_array_equal(run.arrays["min_pair_distance_interpolated"], np.ones(T))


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [
        ("x", np.zeros((T, N, 2)), "x: must have shape (7, 3, 3)"),
        ("omega", np.zeros((T, N)), "omega: must have shape (7, 3, 2)"),
        ("omega_target", np.zeros((T + 1, 2)), "omega_target: must have shape (7, 2)"),
        ("u", np.zeros((T, N + 1, n)), "u: must have shape (7, 3, 3)"),
        ("eta", np.zeros((T, N, 3)), "eta: must have shape (7, 3, 2)"),
        ("min_pair_distance", np.zeros((T, 1)), "min_pair_distance: must have shape (7,)"),
        ("t", np.array([0.0, 0.1, 0.1, 0.2, 0.3, 0.4, 0.5]), "t: must be finite and strictly increasing"),
        ("robot_ids", np.array([0.0, 1.0, 2.0]), "robot_ids: must be a non-empty integer array"),
        ("robot_ids", np.array([0, 1, 1]), "robot_ids: ids must be unique"),
        ("extra_thing", np.zeros(T + 2), "extra_thing: an extra array must have T=7 rows first"),
        ("labels", np.array(["a"] * T), "labels: must be a numeric array"),
    ],
)
def test_bad_shapes_name_the_array(name: str, value: np.ndarray, message: str) -> None:
    arrays = _arrays(np.random.default_rng(2))
    arrays[name] = value
    with pytest.raises(RunDirError) as info:
        validate_arrays(arrays, n)
    assert message in str(info.value)


def test_missing_required_array_named() -> None:
    arrays = _arrays(np.random.default_rng(3))
    del arrays["omega_target"]
    with pytest.raises(RunDirError, match="omega_target: required array is missing"):
        validate_arrays(arrays)


def test_read_validates_what_is_on_disk(tmp_path: Path) -> None:
    scenario = loads_scenario(SCENARIO)
    write_run(tmp_path, scenario, _arrays(np.random.default_rng(4)))
    arrays = _arrays(np.random.default_rng(4))
    arrays["x"] = np.zeros((T, N, 2))  # written behind write_run's back
    np.savez(tmp_path / "trajectory.npz", **arrays)
    with pytest.raises(RunDirError, match=r"trajectory.npz: x: must have shape \(7, 3, 3\)"):
        read_run(tmp_path)


def test_read_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(RunDirError, match="not a run directory"):
        read_run(tmp_path / "nope")
    with pytest.raises(RunDirError, match="scenario.toml: missing"):
        read_run(tmp_path)
    (tmp_path / "scenario.toml").write_text("[robots]\ncount = -1\n")
    with pytest.raises(ScenarioError, match="robots.count"):
        read_run(tmp_path)
    (tmp_path / "scenario.toml").write_text(SCENARIO)
    with pytest.raises(RunDirError, match="trajectory.npz: missing"):
        read_run(tmp_path)


def test_metrics_file_round_trip_and_errors(tmp_path: Path) -> None:
    assert read_metrics(tmp_path) == {}
    write_metrics(tmp_path, {"a": {"b": [np.int64(1), np.nan]}})
    assert json.loads((tmp_path / "metrics.json").read_text()) == {"a": {"b": [1, None]}}
    (tmp_path / "metrics.json").write_text("{not json")
    with pytest.raises(RunDirError, match="metrics.json: not valid JSON"):
        read_metrics(tmp_path)
