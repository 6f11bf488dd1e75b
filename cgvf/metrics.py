"""Definition 1's three objectives measured over the final window of a run (simulated or recorded).

The paper's Definition 1 (ordering-flexible multi-robot surface navigation), as t -> infinity:

1. Surface convergence: phi_ij(p_i(t)) -> 0 for every robot i and coordinate j.
2. Surface maneuvering: dOmega_i/dt -> dOmega_k/dt != 0 for all i != k (here: every robot's rate
   -> dOmega*/dt, which Lemma 3 gives and which implies the paper's statement).
3. Ordering-flexible coordination:
   (a) mean_i Omega_i(t) - Omega*(t) -> 0;
   (b) r < ||Omega_i(t) - Omega_k(t)|| < R for every i and every k in N_i(t), where
       N_i(t) = {k != i : ||Omega_i - Omega_k|| < R} (eq. sening_neighbor).

Measured here as, over the final window (``OBJECTIVES`` holds each check's name and threshold):

1. max |phi_ij|; 2. max_i ||dOmega_i/dt - dOmega*/dt||, with dOmega*/dt != 0;
3. (a) max ||mean_i Omega_i - Omega*||; (b) neighbours: every pair within R at the final sample
   is farther apart than r; barrier: the minimum pair distance over the whole run > r.

Since N_i holds only pairs closer than R, the paper's (b) cannot fail on its upper bound: a formation
that scatters, with one close pair left, meets it. The check ``cohesion`` goes beyond the paper and
is reported on its own line: at the final sample every robot has a neighbour within (r, R) and the
neighbour graph (pairs within R) is connected. Objective 3 is met only when all four hold.

Plus the physical minimum inter-robot distance over the window and over the run, and the final
ordering.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .diagnostics import physical_min_distance, physical_min_distance_over_run
from .surfaces import Surface
from .types import FloatArray, IntArray


class Check(NamedTuple):
    """One verdict of an objective, as ``metrics[objective][ok]``.

    ok : the key of its boolean in the objective's dict; label : the row's name in the table;
    text : what is measured; value : format of the measured value from the objective's dict's keys;
    unit : of the value; required : format of the requirement from ``metrics["thresholds"]``' keys;
    threshold : the key in ``DEFAULT_THRESHOLDS`` this check owns, None when it is judged against
    r and R; default : that threshold's default; paper : False for a check beyond Definition 1.
    """

    ok: str
    label: str
    text: str
    value: str
    unit: str
    required: str
    threshold: str | None = None
    default: float | None = None
    paper: bool = True


class Objective(NamedTuple):
    """One objective of Definition 1: its key in the metrics, its title, its checks (all must hold)."""

    name: str
    title: str
    checks: tuple[Check, ...]
    figures: str


# max_rate_error's default, 1e-2, is 0.7 % of the paper's |dOmega*/dt| = sqrt(2): the rate is the law
# evaluated at the state, which the barrier makes stiff, so solver noise in the state shows in it
# amplified. `cgvf sim` judges at 1e-3 (lab.report.SIM_THRESHOLDS), which the simulator meets with
# explicit methods too since it integrates in the frame moving with Omega*.
OBJECTIVES: tuple[Objective, ...] = (
    Objective("surface_convergence", "1 surface convergence", (
        Check("ok", "1 surface convergence", "max |phi| in final window", "{max_abs_phi}", "m",
              "< {max_abs_phi}", "max_abs_phi", 1e-3),
    ), "phi, trajectories_3d"),
    Objective("surface_maneuvering", "2 surface maneuvering", (
        Check("ok", "2 surface maneuvering", "max |dOmega_i/dt - dOmega*/dt|", "{max_rate_error}", "rad/s",
              "< {max_rate_error}", "max_rate_error", 1e-2),
    ), "coordination, top_view"),
    Objective("ordering_flexible", "3 ordering-flexible", (
        Check("centroid_ok", "  (a) centroid", "centroid error |mean Omega - Omega*|", "{centroid_error}",
              "rad", "< {centroid_error}", "centroid_error", 1e-3),
        Check("neighbours_ok", "  (b) neighbours", "final neighbour distances [min, max]",
              "[{neighbour_distance_min}, {neighbour_distance_max}]", "rad",
              "in ({safe_radius}, {sensing_radius})"),
        Check("barrier_ok", "  (b) barrier", "min pair distance over the run", "{min_pair_distance_all_time}",
              "rad", "> {safe_radius}"),
        Check("cohesion_ok", "  (b+) cohesion", "beyond the paper: final neighbour graph",
              "{isolated_robots} alone, {neighbour_graph_components} component(s)", "",
              "0 alone, 1 component", paper=False),
    ), "formation, min_distance"),
)  # fmt: skip
"""Definition 1's objectives and their checks: the one place their names and default thresholds live."""

OBJECTIVE_NAMES: tuple[str, ...] = tuple(objective.name for objective in OBJECTIVES)
"""The objectives' keys in the metrics dict, in order."""

DEFAULT_THRESHOLDS: dict[str, float] = {
    check.threshold: float(check.default)
    for objective in OBJECTIVES
    for check in objective.checks
    if check.threshold is not None and check.default is not None
}
"""Simulator-grade tolerances, from ``OBJECTIVES``; callers judging a networked swarm pass looser ones."""


def objectives_met(metrics: Mapping[str, Any]) -> bool:
    """True when every objective of ``OBJECTIVES`` is met in ``metrics`` (a missing one is not)."""
    return all(bool(metrics.get(name, {}).get("ok")) for name in OBJECTIVE_NAMES)


def neighbour_graph(omega: FloatArray, safe_radius: float, sensing_radius: float) -> tuple[int, int]:
    """(robots without a neighbour at distance in (r, R), connected components of the graph of pairs
    closer than R) for one formation omega (N, 2) [rad]. A single robot: (0, 1)."""
    w = np.asarray(omega, dtype=float)
    count = len(w)
    if count < 2:
        return 0, 1
    pairs = cKDTree(w).query_pairs(sensing_radius, output_type="ndarray")
    pairs = pairs.reshape(-1, 2)
    distance = np.linalg.norm(w[pairs[:, 0]] - w[pairs[:, 1]], axis=1)
    inside = pairs[(distance > safe_radius) & (distance < sensing_radius)]
    has_neighbour = np.zeros(count, dtype=bool)
    has_neighbour[inside.ravel()] = True
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(count, count))
    components, _ = connected_components(graph, directed=False)
    return int(np.count_nonzero(~has_neighbour)), int(components)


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
        neighbour_distance_max, isolated_robots, neighbour_graph_components, centroid_ok,
        neighbours_ok, barrier_ok, cohesion_ok, ok} (the checks of ``OBJECTIVES``),
        ``physical_min_distance`` (over the window) [m], ``physical_min_distance_all_time`` (over
        the run, ``physical_min_distance_over_run``) [m] and ``physical_min_distance_t`` its time [s],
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
            neighbour_min, neighbour_max = float(np.min(distance)), float(np.max(distance))
    min_all_time = float(np.min(np.asarray(min_pair_distance, dtype=float)))
    # Definition 1 (b): every pair within R (the neighbours) is farther apart than r; with no pair
    # within R there is no neighbour distance to judge, and a formation of N > 1 robots has failed
    neighbours_ok = (count == 1) or (
        neighbour_min is not None
        and neighbour_max is not None
        and safe_radius < neighbour_min
        and neighbour_max < sensing_radius
    )
    isolated, components = neighbour_graph(final, safe_radius, sensing_radius)
    cohesion_ok = isolated == 0 and components == 1
    centroid_ok = centroid_error < limits["centroid_error"]
    barrier_ok = min_all_time > safe_radius
    physical = physical_min_distance(x_w)
    physical_w = float(np.min(physical)) if np.ndim(physical) else float(physical)
    physical_run, physical_index = physical_min_distance_over_run(np.asarray(x, dtype=float))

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
            "isolated_robots": isolated,
            "neighbour_graph_components": components,
            "centroid_ok": bool(centroid_ok),
            "neighbours_ok": bool(neighbours_ok),
            "barrier_ok": bool(barrier_ok),
            "cohesion_ok": bool(cohesion_ok),
            "ok": bool(centroid_ok and neighbours_ok and barrier_ok and cohesion_ok),
        },
        "physical_min_distance": physical_w,
        "physical_min_distance_all_time": physical_run,
        "physical_min_distance_t": None if physical_index is None else float(t[physical_index]),
        "ordering": formation_ordering(final, rate, robot_ids),
        "thresholds": {
            **limits,
            "safe_radius": float(safe_radius),
            "sensing_radius": float(sensing_radius),
            "window_s": float(window_s),
            "window": [float(t[in_window][0]), float(t[-1])],
        },
    }
