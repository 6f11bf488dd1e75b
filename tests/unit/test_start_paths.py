"""Flying vehicles to their start points apart (bridge.start_paths): the altitude-layer rule."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from bridge.start_paths import path_separation_m, plan_start_paths, segment_distance_m

CLEARANCE_M = 2.0


def _dense(path: np.ndarray, step_m: float = 0.05) -> np.ndarray:
    """Points every ``step_m`` along a polyline: an independent check of the closed-form distance."""
    points = [path[0]]
    for a, b in itertools.pairwise(path):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step_m)))
        points.extend(a + (b - a) * (k / n) for k in range(1, n + 1))
    return np.array(points)


def _sampled_separation(a: np.ndarray, b: np.ndarray) -> float:
    pa, pb = _dense(a), _dense(b)
    return float(np.min(np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=2)))


def test_segment_distance_matches_known_cases() -> None:
    o = np.zeros(3)
    assert segment_distance_m(o, np.array([1.0, 0, 0]), np.array([0.5, 1, 0]), np.array([0.5, 1, 5])) == 1.0
    assert segment_distance_m(o, o, np.array([3.0, 4, 0]), np.array([3.0, 4, 0])) == 5.0
    # crossing at right angles one above the other
    assert segment_distance_m(
        np.array([-1.0, 0, 0]), np.array([1.0, 0, 0]), np.array([0, -1.0, 2]), np.array([0, 1.0, 2])
    ) == pytest.approx(2.0)


def test_crossing_paths_fly_on_layers_clearance_apart() -> None:
    # Four legs, two straight and two diagonal, all meet over (0, 0).
    here = np.array([[-10.0, 0, 0], [0, -10.0, 0], [-10.0, -10.0, 0], [10.0, -10.0, 0]])
    start = np.array([[10.0, 0, 5], [0, 10.0, 5], [10.0, 10.0, 5], [-10.0, 10.0, 5]])
    plan = plan_start_paths(here, start, CLEARANCE_M)
    assert plan.unresolved == ()
    layers = sorted(p.transfer_up_m for p in plan.paths)
    assert all(b - a >= CLEARANCE_M - 1e-9 for a, b in itertools.pairwise(layers))
    for a, b in itertools.combinations(plan.paths, 2):
        assert path_separation_m(a.waypoints_enu_m, b.waypoints_enu_m) >= CLEARANCE_M - 1e-9
        assert _sampled_separation(a.waypoints_enu_m, b.waypoints_enu_m) >= CLEARANCE_M - 0.05
    for path, end in zip(plan.paths, start, strict=True):
        np.testing.assert_allclose(path.waypoints_enu_m[-1], end)


def test_a_leg_over_a_column_flies_above_the_columns_top() -> None:
    # Vehicle 1 takes off under its start at 12 m; vehicle 0's leg passes right over that column.
    here = np.array([[-10.0, 0, 0], [0.0, 0, 0]])
    start = np.array([[10.0, 0, 3], [0.0, 0, 12]])
    plan = plan_start_paths(here, start, CLEARANCE_M)
    assert plan.paths[1].transfer_up_m is None
    assert plan.paths[0].transfer_up_m == pytest.approx(12 + CLEARANCE_M)
    assert plan.unresolved == ()
    assert _sampled_separation(plan.paths[0].waypoints_enu_m, plan.paths[1].waypoints_enu_m) >= 1.95


def test_independent_vehicles_stay_low() -> None:
    # Legs far apart share the lowest layer: clearance above their own ends.
    here = np.array([[0.0, 0, 0], [0.0, 50, 0]])
    start = np.array([[10.0, 0, 4], [10.0, 50, 6]])
    plan = plan_start_paths(here, start, CLEARANCE_M)
    assert [p.transfer_up_m for p in plan.paths] == [pytest.approx(4 + 2), pytest.approx(6 + 2)]


def test_what_layers_cannot_separate_is_reported() -> None:
    # Each passes over the other's take-off point: a cycle that altitudes alone cannot solve.
    here = np.array([[0.0, 0, 0], [5.0, 0, 0]])
    start = np.array([[10.0, 0, 3], [-5.0, 0, 3]])
    plan = plan_start_paths(here, start, CLEARANCE_M)
    assert [(a, b) for a, b, _ in plan.unresolved] == [(0, 1)]
    assert plan.unresolved[0][2] < CLEARANCE_M


@pytest.mark.parametrize(
    ("here", "start", "clearance", "message"),
    [
        (np.zeros((2, 3)), np.zeros((3, 3)), 2.0, r"need two \(N, 3\) arrays"),
        (np.full((1, 3), np.nan), np.zeros((1, 3)), 2.0, "must be finite"),
        (np.zeros((1, 3)), np.zeros((1, 3)), 0.0, "clearance_m"),
    ],
)
def test_bad_input_is_named(here: np.ndarray, start: np.ndarray, clearance: float, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        plan_start_paths(here, start, clearance)
