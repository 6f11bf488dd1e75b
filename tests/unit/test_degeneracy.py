"""The degeneracy warning over a whole run and before it, and its agreement with the report's
physical minimum distance."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from cgvf.diagnostics import (
    degeneracy,
    degeneracy_over_run,
    path_degeneracy,
    physical_min_distance_over_run,
)
from cgvf.metrics import compute_metrics
from cgvf.surfaces import Sphere, Torus
from lab.cli import degeneracy_ahead, run_sim
from swarm.rundir import read_run
from swarm.scenario import loads_scenario

SPHERE = Sphere(5.0)


def _pole_pass() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two robots 0.5 rad apart in longitude climb to within 0.1 degrees of the north pole at t = 5 s
    and come back down; a third stays on the equator. (t, omega, x on the sphere)."""
    t = np.linspace(0.0, 10.0, 201)
    latitude = np.radians(89.9) * np.sin(np.pi * t / 10.0)
    omega = np.zeros((len(t), 3, 2))
    omega[:, 0, 0] = omega[:, 1, 0] = latitude
    omega[:, 1, 1] = 0.5
    omega[:, 2] = [0.0, 2.0]
    x = SPHERE.evaluate(omega.reshape(-1, 2)).f.reshape(len(t), 3, 3)
    return t, omega, x


def test_a_pole_passed_mid_run_is_warned_about_though_the_final_sample_is_clean() -> None:
    t, omega, x = _pole_pass()
    assert degeneracy(SPHERE, omega[-1], x[-1]) is None  # what the report used to look at
    warning = degeneracy_over_run(SPHERE, t, omega, x)
    assert warning is not None
    assert warning.robots.tolist() == [0, 1]
    assert warning.t_s == pytest.approx(5.0)
    # 0.5 rad apart in Omega, a few millimetres apart physically
    assert warning.physical_min_distance < 0.01
    assert "robots 0 and 1, 0.5 rad apart in Omega then" in warning.message
    assert degeneracy_over_run(SPHERE, t[:20], omega[:20], x[:20]) is None


def test_the_warning_and_the_report_give_the_same_physical_minimum() -> None:
    t, omega, x = _pole_pass()
    x = x.copy()
    x[:10, 2] = np.nan  # a robot not heard yet in a recording
    warning = degeneracy_over_run(SPHERE, t, omega, x)
    zeros = np.zeros((len(t), 2))
    metrics = compute_metrics(t, x, omega, zeros, np.zeros_like(omega), np.full(len(t), 0.5), surface=SPHERE,
                              sensing_radius=0.6, safe_radius=0.4, rate_target=zeros[0])  # fmt: skip
    assert warning is not None
    assert metrics["physical_min_distance_all_time"] == warning.physical_min_distance
    assert metrics["physical_min_distance_t"] == warning.t_s
    assert physical_min_distance_over_run(x) == (warning.physical_min_distance, 100)


def test_path_degeneracy_warns_before_a_run_that_heads_for_a_pole() -> None:
    omega0 = np.array([[0.0, 0.0], [0.0, 0.5], [0.5, 0.0]])
    # drifting north at 0.1 rad/s reaches the pole within 20 s
    ahead = path_degeneracy(SPHERE, omega0, [0.0, 0.0], [0.1, 0.0], 20.0, 0.6)
    assert ahead is not None and "the formation's path" in ahead and "initial state" not in ahead
    # along the equator it never comes near
    assert path_degeneracy(SPHERE, omega0, [0.0, 0.0], [0.0, 0.5], 20.0, 0.6) is None
    # starting at the pole is named (robot 2, at latitude 2.06 rad, is past it)
    at_pole = path_degeneracy(SPHERE, omega0 + [1.56, 0.0], [1.56, 0.0], [0.0, 0.5], 1.0, 0.6)
    assert at_pole is not None and "initial state of robot(s) [0, 1]" in at_pole
    assert path_degeneracy(Torus(), omega0, [0.0, 0.0], [1.0, 1.0], 60.0, 0.6) is None


POLAR = """
name = "polar"
[surface]
kind = "sphere"
radius = 5.0
[target]
omega0 = [1.1, 0.0]
[robots]
count = 3
seed = 2
omega_spread_rad = 0.3
[run]
duration_s = 0.5
sample_dt_s = 0.1
metrics_window_s = 0.2
"""


def test_cgvf_sim_warns_at_load_time(tmp_path: Path) -> None:
    polar = loads_scenario(POLAR)
    out = io.StringIO()
    metrics = run_sim(polar, tmp_path, report=False, stdout=out)
    assert "warning: degenerate parametrization ahead" in out.getvalue()
    assert metrics["degeneracy_ahead"] == degeneracy_ahead(polar, read_run(tmp_path).arrays["omega"][0])
    equator = loads_scenario(POLAR.replace("omega0 = [1.1, 0.0]", "omega0 = [0.0, 0.0]"))
    assert degeneracy_ahead(equator, np.array([[0.0, 0.0], [0.0, 0.5], [0.5, 0.0]])) is None
