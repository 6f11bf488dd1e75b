"""Definition 1's three objectives measured over the final window of a run (simulated or recorded).

1. Surface convergence: max |phi_ij| over the window.
2. Surface maneuvering: max_i ||dOmega_i/dt - dOmega*/dt|| over the window, with dOmega*/dt != 0.
3. Ordering-flexible coordination: (a) max ||mean_i Omega_i - Omega*|| over the window;
   (b) every neighbour distance (pairs closer than R) at the final sample inside (r, R), and the
   minimum pair distance over the whole run > r.

Plus the physical minimum inter-robot distance over the window and the final ordering.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from .diagnostics import physical_min_distance
from .surfaces import Surface
from .types import FloatArray, IntArray

DEFAULT_THRESHOLDS: dict[str, float] = {
    "max_abs_phi": 1e-3,
    # 0.7 % of |dOmega*/dt| = sqrt(2). The rate is the law evaluated at the state, which the
    # barrier makes stiff (~1e3 /s at the formation's gaps): an explicit solver at its stability
    # limit leaves tolerance-level chatter in the state that the rate amplifies. Paper's case,
    # last 5 s of 60 s, rtol 1e-8 (bench/README.md): RK45 2.5e-3, BDF 1e-7; phi and the centroid
    # error stay below 1e-4 with both. Callers using an implicit method can pass 1e-3 or less.
    "max_rate_error": 1e-2,
    "centroid_error": 1e-3,
}
"""Simulator-grade tolerances; callers judging a networked swarm pass looser ones."""


def formation_ordering(
    omega: FloatArray, rate_target: FloatArray, robot_ids: IntArray | None = None
) -> list[int]:
    """Robot ids sorted by the angle of Omega_i - centroid, counter-clockwise in [0, 2 pi), in the
    frame whose first axis is the target's direction of motion dOmega*/dt (ties: nearer first).

    Using the direction of motion makes the ordering independent of where the formation is and
    of the absolute heading, so two runs (two seeds) can be compared by equality.
    """
    w = np.asarray(omega, dtype=float)
    ids = np.arange(len(w)) if robot_ids is None else np.asarray(robot_ids)
    axis = np.asarray(rate_target, dtype=float)
    norm = float(np.linalg.norm(axis))
    axis = np.array([1.0, 0.0]) if norm == 0 else axis / norm
    normal = np.array([-axis[1], axis[0]])
    rel = w - w.mean(axis=0)
    angle = np.mod(np.arctan2(rel @ normal, rel @ axis), 2.0 * np.pi)
    radius = np.linalg.norm(rel, axis=1)
    order = np.lexsort((radius, angle))
    return [int(i) for i in ids[order]]


def compute_metrics(
    t: FloatArray,
    x: FloatArray,
    omega: FloatArray,
    omega_target: FloatArray,
    omega_rate: FloatArray,
    min_pair_distance: FloatArray,
    *,
    surface: Surface,
    sensing_radius: float,
    safe_radius: float,
    rate_target: FloatArray,
    window_s: float = 5.0,
    robot_ids: IntArray | None = None,
    thresholds: dict[str, float] | None = None,
) -> dict[str, Any]:
    """The objectives of Definition 1 as a JSON-ready dict.

    Parameters
    ----------
    t : (T,) [s]; x : (T, N, n) [m]; omega, omega_rate : (T, N, 2); omega_target : (T, 2);
    min_pair_distance : (T,) smallest Omega-distance at/between samples [rad].
    surface : gives phi = x - f(Omega), eq. (err_phi).
    sensing_radius, safe_radius : R and r [rad]; rate_target : (2,) dOmega*/dt [rad/s].
    window_s : length of the final window of simulated time [s].
    thresholds : overrides for ``DEFAULT_THRESHOLDS``.

    Returns
    -------
    dict
        ``surface_convergence`` {max_abs_phi, ok}, ``surface_maneuvering`` {max_rate_error, ok},
        ``ordering_flexible`` {centroid_error, min_pair_distance_all_time, neighbour_distance_min,
        neighbour_distance_max, ok}, ``physical_min_distance`` (over the window) [m],
        ``ordering`` (robot ids, ``formation_ordering`` at the final sample), ``thresholds``
        (with ``window_s`` and the window's [start, end]).
    """
    limits = {**DEFAULT_THRESHOLDS, **(thresholds or {})}
    unknown = sorted(set(limits) - set(DEFAULT_THRESHOLDS))
    if unknown:
        raise ValueError(
            f"thresholds.{unknown[0]}: unknown threshold (known: {', '.join(DEFAULT_THRESHOLDS)})"
        )
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or len(t) == 0:
        raise ValueError(f"t: must be a non-empty (T,) array, got shape {t.shape}")
    if not (np.isfinite(window_s) and window_s >= 0):
        raise ValueError(f"run.metrics_window_s: must be a finite number >= 0, got {window_s!r}")
    in_window = t >= t[-1] - window_s
    x_w = np.asarray(x, dtype=float)[in_window]
    omega_all = np.asarray(omega, dtype=float)
    omega_w = omega_all[in_window]
    count = omega_w.shape[1]
    rate = np.asarray(rate_target, dtype=float).reshape(2)

    flat = omega_w.reshape(-1, 2)
    phi = x_w.reshape(len(flat), -1) - surface.evaluate(flat).f
    max_abs_phi = float(np.max(np.abs(phi)))

    rate_error = np.linalg.norm(np.asarray(omega_rate, dtype=float)[in_window] - rate, axis=-1)
    max_rate_error = float(np.max(rate_error))

    centroid = omega_w.mean(axis=1) - np.asarray(omega_target, dtype=float)[in_window]
    centroid_error = float(np.max(np.linalg.norm(centroid, axis=1)))

    final = omega_all[-1]
    # None (JSON null) when no pair is within R: a single robot has no neighbours to measure
    neighbour_min: float | None = None
    neighbour_max: float | None = None
    if count > 1:
        pairs = cKDTree(final).query_pairs(sensing_radius, output_type="ndarray")
        if len(pairs):
            distance = np.linalg.norm(final[pairs[:, 0]] - final[pairs[:, 1]], axis=1)
            distance = distance[distance < sensing_radius]
            if len(distance):
                neighbour_min, neighbour_max = float(np.min(distance)), float(np.max(distance))
    min_all_time = float(np.min(np.asarray(min_pair_distance, dtype=float)))
    neighbours_ok = (count == 1) or (
        neighbour_min is not None
        and neighbour_max is not None
        and safe_radius < neighbour_min
        and neighbour_max < sensing_radius
    )
    physical = physical_min_distance(x_w)
    physical_w = float(np.min(physical)) if np.ndim(physical) else float(physical)

    return {
        "surface_convergence": {"max_abs_phi": max_abs_phi, "ok": bool(max_abs_phi < limits["max_abs_phi"])},
        "surface_maneuvering": {
            "max_rate_error": max_rate_error,
            "ok": bool(max_rate_error < limits["max_rate_error"] and np.linalg.norm(rate) > 0),
        },
        "ordering_flexible": {
            "centroid_error": centroid_error,
            "min_pair_distance_all_time": min_all_time,
            "neighbour_distance_min": neighbour_min,
            "neighbour_distance_max": neighbour_max,
            "ok": bool(
                centroid_error < limits["centroid_error"] and min_all_time > safe_radius and neighbours_ok
            ),
        },
        "physical_min_distance": physical_w,
        "ordering": formation_ordering(final, rate, robot_ids),
        "thresholds": {
            **limits,
            "safe_radius": float(safe_radius),
            "sensing_radius": float(sensing_radius),
            "window_s": float(window_s),
            "window": [float(t[in_window][0]), float(t[-1])],
        },
    }
