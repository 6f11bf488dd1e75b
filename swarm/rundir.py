"""Run directories: what ``cgvf sim`` and the swarm's recorder write and ``cgvf report`` reads.

Layout (docs/ARCHITECTURE.md, "Run directory")::

    DIR/scenario.toml      the resolved scenario
    DIR/trajectory.npz     columnar arrays, readable with numpy alone (np.load)
    DIR/metrics.json       objectives and statistics
    DIR/figures/           written by the report
    DIR/segments/          the swarm recorder's log of everything it heard, written as it goes
                           (recorder.segments); without segments/closed.json the run is partial
                           and cgvf report rebuilds trajectory.npz and metrics.json from it

Arrays (T samples, N robots, surface in R^n)::

    required  t (T,) [s], robot_ids (N,) int, x (T, N, n) [m], omega (T, N, 2) [rad],
              omega_target (T, 2) [rad]
    optional  omega_hat (T, N, 2) [rad], omega_rate (T, N, 2) [rad/s], eta (T, N, 2),
              u (T, N, n) [m/s], min_pair_distance (T,) [rad]
    extra     any other numeric array whose first axis has length T (e.g. the recorder's
              min_pair_distance_interpolated) is kept and passed through unchanged

Values may be NaN where a recorder did not hear a robot; shapes are never ragged.
Writes go to temporary names and are renamed, so a reader never sees half a file.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from .scenario import Scenario, load_scenario, scenario_to_toml

SCENARIO_FILE = "scenario.toml"
TRAJECTORY_FILE = "trajectory.npz"
METRICS_FILE = "metrics.json"
FIGURES_DIR = "figures"
SEGMENTS_DIR = "segments"
SEGMENT_LOG_FILE = "record.seg"
SEGMENTS_CLOSED_FILE = "closed.json"

REQUIRED_ARRAYS = ("t", "robot_ids", "x", "omega", "omega_target")
OPTIONAL_ARRAYS = ("omega_hat", "omega_rate", "eta", "u", "min_pair_distance")


class RunDirError(ValueError):
    """A run directory that cannot be written or read; the message names the file or array."""


@dataclass(frozen=True)
class Run:
    """A run directory in memory: its resolved scenario, arrays and metrics (``{}`` if none yet)."""

    path: Path
    scenario: Scenario
    arrays: Mapping[str, npt.NDArray[Any]]
    metrics: Mapping[str, Any]

    @property
    def figures_dir(self) -> Path:
        return self.path / FIGURES_DIR


def _shape_text(shape: tuple[int | str, ...]) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def validate_arrays(arrays: Mapping[str, Any], n: int | None = None) -> dict[str, npt.NDArray[Any]]:
    """Check names, dtypes and shapes; return the arrays as numpy arrays.

    Parameters
    ----------
    arrays : name -> array, see the module docstring.
    n : the surface's dimension, if known (x and u must then have n columns).

    Raises
    ------
    RunDirError
        Naming the first bad array and the expected shape.
    """
    missing = [name for name in REQUIRED_ARRAYS if name not in arrays]
    if missing:
        raise RunDirError(f"{missing[0]}: required array is missing")
    out: dict[str, npt.NDArray[Any]] = {}
    for name, value in arrays.items():
        arr = np.asarray(value)
        if arr.dtype.kind not in "iuf":
            raise RunDirError(f"{name}: must be a numeric array, got dtype {arr.dtype}")
        out[name] = arr
    t, ids = out["t"], out["robot_ids"]
    if t.ndim != 1 or len(t) == 0:
        raise RunDirError(f"t: must have shape (T,) with T >= 1, got {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise RunDirError("t: must be finite and strictly increasing")
    if ids.ndim != 1 or ids.dtype.kind not in "iu" or len(ids) == 0:
        raise RunDirError(
            f"robot_ids: must be a non-empty integer array of shape (N,), got {ids.dtype} {ids.shape}"
        )
    if len(np.unique(ids)) != len(ids):
        raise RunDirError("robot_ids: ids must be unique")
    count, samples = len(ids), len(t)
    x = out["x"]
    width = n if n is not None else (x.shape[2] if x.ndim == 3 else None)
    expected: dict[str, tuple[int | str, ...]] = {
        "x": (samples, count, width if width is not None else "n"),
        "omega": (samples, count, 2),
        "omega_target": (samples, 2),
        "omega_hat": (samples, count, 2),
        "omega_rate": (samples, count, 2),
        "eta": (samples, count, 2),
        "u": (samples, count, width if width is not None else "n"),
        "min_pair_distance": (samples,),
    }
    for name, shape in expected.items():
        if name in out and out[name].shape != shape:
            raise RunDirError(
                f"{name}: must have shape {_shape_text(shape)} (T={samples}, N={count}"
                f"{'' if width is None else f', n={width}'}), got {_shape_text(out[name].shape)}"
            )
    for name, arr in out.items():
        if (
            name not in expected
            and name not in ("t", "robot_ids")
            and (arr.ndim == 0 or arr.shape[0] != samples)
        ):
            raise RunDirError(
                f"{name}: an extra array must have T={samples} rows first, got {_shape_text(arr.shape)}"
            )
    return out


def _replace_atomically(path: Path, write: Any) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _json_ready(value: Any) -> Any:
    """numpy scalars/arrays -> Python; non-finite floats -> None (JSON has no NaN)."""
    if isinstance(value, Mapping):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating | float):
        number = float(value)
        return number if math.isfinite(number) else None
    return value


def write_metrics(directory: str | Path, metrics: Mapping[str, Any]) -> Path:
    """Write ``DIR/metrics.json`` (indented, NaN/inf as null), atomically."""
    path = Path(directory) / METRICS_FILE
    text = json.dumps(_json_ready(metrics), indent=2, sort_keys=False, allow_nan=False) + "\n"
    _replace_atomically(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    return path


def write_scenario(directory: str | Path, scenario: Scenario) -> Path:
    """Write ``DIR/scenario.toml`` alone (a recorder does at its start), creating DIR, atomically."""
    path = Path(directory)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunDirError(f"{path}: cannot create run directory: {exc}") from exc
    text = scenario_to_toml(scenario)
    _replace_atomically(path / SCENARIO_FILE, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    return path / SCENARIO_FILE


def is_partial(directory: str | Path) -> bool:
    """A run directory whose recorder log no recorder finished (it, or its launcher, was killed):
    its trajectory.npz and metrics.json, if any, are stale and must be rebuilt from the log."""
    segments = Path(directory) / SEGMENTS_DIR
    return (segments / SEGMENT_LOG_FILE).exists() and not (segments / SEGMENTS_CLOSED_FILE).exists()


def read_metrics(directory: str | Path) -> dict[str, Any]:
    """``DIR/metrics.json`` as a dict; ``{}`` when the file does not exist yet."""
    path = Path(directory) / METRICS_FILE
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise RunDirError(f"{path}: not valid JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise RunDirError(f"{path}: must hold a JSON object")
    return data


def write_run(
    directory: str | Path,
    scenario: Scenario,
    arrays: Mapping[str, Any],
    metrics: Mapping[str, Any] | None = None,
) -> Path:
    """Write a run directory (scenario.toml, trajectory.npz, metrics.json if given).

    Parameters
    ----------
    directory : created if missing; existing files of a run are replaced.
    scenario : the resolved scenario the run used.
    arrays : see the module docstring; validated before anything is written.
    metrics : objectives and statistics (JSON-serialisable; numpy scalars are converted).

    Returns
    -------
    Path
        The run directory.
    """
    checked = validate_arrays(arrays, scenario.n)
    path = Path(directory)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunDirError(f"{path}: cannot create run directory: {exc}") from exc
    text = scenario_to_toml(scenario)
    _replace_atomically(path / SCENARIO_FILE, lambda tmp: tmp.write_text(text, encoding="utf-8"))

    def save(tmp: Path) -> None:
        with tmp.open("wb") as handle:  # a file object: savez would append ".npz" to a name
            np.savez_compressed(handle, **checked)

    _replace_atomically(path / TRAJECTORY_FILE, save)
    if metrics is not None:
        write_metrics(path, metrics)
    return path


def read_run(directory: str | Path) -> Run:
    """Read and validate a run directory.

    Raises
    ------
    RunDirError
        Missing files or arrays, wrong shapes (naming the array and the expected shape).
    swarm.scenario.ScenarioError
        If ``scenario.toml`` is not a valid scenario.
    """
    path = Path(directory)
    if not path.is_dir():
        raise RunDirError(f"{path}: not a run directory (no such directory)")
    scenario_path = path / SCENARIO_FILE
    if not scenario_path.exists():
        raise RunDirError(f"{scenario_path}: missing (not a run directory?)")
    scenario = load_scenario(scenario_path)
    trajectory = path / TRAJECTORY_FILE
    if not trajectory.exists():
        raise RunDirError(f"{trajectory}: missing")
    try:
        with np.load(trajectory, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, ValueError) as exc:
        raise RunDirError(f"{trajectory}: cannot read: {exc}") from exc
    try:
        checked = validate_arrays(arrays, scenario.n)
    except RunDirError as exc:
        raise RunDirError(f"{trajectory}: {exc}") from exc
    return Run(path, scenario, checked, read_metrics(path))
