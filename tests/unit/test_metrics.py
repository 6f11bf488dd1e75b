"""Metrics of Definition 1 on hand-made trajectories whose answers are known."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cgvf.metrics import compute_metrics, formation_ordering
from cgvf.surfaces import Plane

PLANE = Plane([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
R, r = 0.6, 0.4
RATE = np.array([1.0, 0.0])


def _trajectory(phi_offset: float = 0.0, rate_error: float = 0.0, gap: float = 0.5) -> dict[str, np.ndarray]:
    """Three robots in a row along w2, moving with the target at RATE, on the plane z = 0."""
    t = np.linspace(0.0, 10.0, 101)
    base = np.array([[0.0, -gap], [0.0, 0.0], [0.0, gap]])
    target = t[:, None] * RATE
    omega = base[None] + target[:, None, :]
    x = np.concatenate([omega, np.zeros((len(t), 3, 1))], axis=2)
    x[t >= 7.0, 1, 2] += phi_offset  # robot 1 lifted off the plane late in the run
    rate = np.broadcast_to(RATE, omega.shape).copy()
    rate[-1, 2, 0] += rate_error
    return {"t": t, "x": x, "omega": omega, "omega_target": target, "omega_rate": rate,
            "min_pair_distance": np.full(len(t), gap)}  # fmt: skip


def _metrics(traj: dict[str, np.ndarray], **kwargs: object) -> dict:
    return compute_metrics(**traj, surface=PLANE, sensing_radius=R, safe_radius=r, rate_target=RATE, **kwargs)


def test_perfect_formation_passes_with_exact_numbers() -> None:
    metrics = _metrics(_trajectory())
    assert metrics["surface_convergence"] == {"max_abs_phi": 0.0, "ok": True}
    assert metrics["surface_maneuvering"] == {"max_rate_error": 0.0, "ok": True}
    flex = metrics["ordering_flexible"]
    assert flex["ok"] and flex["centroid_error"] == pytest.approx(0.0, abs=1e-12)
    assert flex["neighbour_distance_min"] == pytest.approx(0.5) and flex[
        "neighbour_distance_max"
    ] == pytest.approx(0.5)
    assert flex["min_pair_distance_all_time"] == pytest.approx(0.5)
    assert metrics["physical_min_distance"] == pytest.approx(0.5)
    assert metrics["thresholds"]["window"] == [5.0, 10.0]
    json.dumps(metrics, allow_nan=False)  # JSON-ready


def test_window_decides_what_counts() -> None:
    traj = _trajectory(phi_offset=0.02)
    assert _metrics(traj)["surface_convergence"] == {"max_abs_phi": pytest.approx(0.02), "ok": False}
    assert _metrics(traj, window_s=2.5)["surface_convergence"]["ok"] is False
    assert _metrics(traj, window_s=2.5, thresholds={"max_abs_phi": 0.05})["surface_convergence"]["ok"] is True
    # a disturbance before the window does not count
    early = _trajectory()
    early["x"][:30, 0, 0] += 1.0
    assert _metrics(early)["surface_convergence"]["ok"] is True


def test_rate_and_centroid_errors() -> None:
    metrics = _metrics(_trajectory(rate_error=0.01))
    assert metrics["surface_maneuvering"] == {"max_rate_error": pytest.approx(0.01), "ok": False}
    shifted = _trajectory()
    shifted["omega_target"] = shifted["omega_target"] + np.array([0.0, 0.003])
    flex = _metrics(shifted)["ordering_flexible"]
    assert flex["centroid_error"] == pytest.approx(0.003) and not flex["ok"]


def test_neighbour_distances_and_barrier_history() -> None:
    close = _trajectory(gap=0.39)
    close["min_pair_distance"][:] = 0.39
    flex = _metrics(close)["ordering_flexible"]
    assert flex["neighbour_distance_min"] == pytest.approx(0.39) and not flex["ok"]
    touched = _trajectory()
    touched["min_pair_distance"][3] = 0.3999  # once, long before the window
    flex = _metrics(touched)["ordering_flexible"]
    assert flex["min_pair_distance_all_time"] == pytest.approx(0.3999) and not flex["ok"]
    apart = _trajectory(gap=0.7)  # nobody within R: no neighbour distances, so (b) cannot be shown
    flex = _metrics(apart)["ordering_flexible"]
    assert flex["neighbour_distance_min"] is None and not flex["ok"]


def test_unknown_threshold_is_named() -> None:
    with pytest.raises(ValueError, match="thresholds.max_phi"):
        _metrics(_trajectory(), thresholds={"max_phi": 1.0})


def test_ordering_is_by_angle_in_the_target_frame() -> None:
    # around the centroid: robot 2 ahead (angle 0), robot 0 to the left (pi/2), 3 behind, 1 right
    omega = np.array([[0.0, 1.0], [0.0, -1.0], [1.0, 0.0], [-1.0, 0.0]])
    assert formation_ordering(omega, [1.0, 0.0]) == [2, 0, 3, 1]
    # moving along +w2 instead rotates the frame: robot 0 is now ahead
    assert formation_ordering(omega, [0.0, 1.0]) == [0, 3, 1, 2]
    # translation and robot ids
    assert formation_ordering(omega + 5.0, [1.0, 0.0], robot_ids=np.array([10, 11, 12, 13])) == [
        12,
        10,
        13,
        11,
    ]


def _scattered() -> dict[str, np.ndarray]:
    """Five robots: one close pair (0.5 apart) and three alone, each > R from every other robot."""
    t = np.linspace(0.0, 10.0, 101)
    base = np.array([[0.0, 0.0], [0.0, 0.5], [3.0, 0.0], [0.0, 3.0], [-3.0, -3.0]])
    base -= base.mean(axis=0)  # the centroid sits on the target: only the formation is wrong
    target = t[:, None] * RATE
    omega = base[None] + target[:, None, :]
    x = np.concatenate([omega, np.zeros((len(t), 5, 1))], axis=2)
    return {"t": t, "x": x, "omega": omega, "omega_target": target,
            "omega_rate": np.broadcast_to(RATE, omega.shape).copy(),
            "min_pair_distance": np.full(len(t), 0.5)}  # fmt: skip


def test_a_scattered_formation_with_one_close_pair_fails_objective_3() -> None:
    flex = _metrics(_scattered())["ordering_flexible"]
    # the paper's (b) holds: its only neighbour pair is inside (r, R), and the centroid is right
    assert flex["centroid_ok"] and flex["neighbours_ok"] and flex["barrier_ok"]
    assert flex["neighbour_distance_min"] == pytest.approx(0.5) == flex["neighbour_distance_max"]
    # but three robots have no neighbour and the neighbour graph falls apart into four pieces
    assert flex["isolated_robots"] == 3 and flex["neighbour_graph_components"] == 4
    assert flex["cohesion_ok"] is False and flex["ok"] is False


def test_a_chain_is_connected_and_a_pair_below_r_fails_the_paper_check() -> None:
    flex = _metrics(_trajectory())["ordering_flexible"]
    assert flex["isolated_robots"] == 0 and flex["neighbour_graph_components"] == 1 and flex["cohesion_ok"]
    flex = _metrics(_trajectory(gap=0.39))["ordering_flexible"]
    assert not flex["neighbours_ok"] and not flex["ok"]


def test_objectives_table_is_the_one_source_of_names_and_thresholds() -> None:
    from cgvf.metrics import DEFAULT_THRESHOLDS, OBJECTIVE_NAMES, OBJECTIVES, objectives_met

    assert OBJECTIVE_NAMES == ("surface_convergence", "surface_maneuvering", "ordering_flexible")
    owned = [c.threshold for o in OBJECTIVES for c in o.checks if c.threshold is not None]
    assert sorted(owned) == sorted(DEFAULT_THRESHOLDS)
    metrics = _metrics(_trajectory())
    assert objectives_met(metrics)
    assert not objectives_met({k: v for k, v in metrics.items() if k != "surface_maneuvering"})
    assert not objectives_met(_metrics(_scattered()))
    # every check's flag is in the metrics it describes
    for objective in OBJECTIVES:
        for check in objective.checks:
            assert isinstance(metrics[objective.name][check.ok], bool), (objective.name, check.ok)
