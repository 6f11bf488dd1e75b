"""Paths that fly each vehicle from where it is to its start point x_i(0), apart from the others.

The rule (altitude layers): a vehicle whose start point is within ``clearance_m`` horizontally of
where it is climbs (or descends) straight to it. Every other vehicle climbs vertically to its own
transfer altitude L_i, flies horizontally at L_i to above its start point and descends vertically
onto it. The layers are chosen so that the paths, taken as sets of points, keep ``clearance_m``
from each other whatever the timing of the vehicles:

- a vehicle whose horizontal leg passes within ``clearance_m`` of another's vertical column flies
  ``clearance_m`` above that column's top (so it passes over a vehicle climbing there, holding
  at its start point or still on the ground);
- two horizontal legs within ``clearance_m`` of each other fly ``clearance_m`` apart in altitude;
- every transfer altitude is ``clearance_m`` above both ends of its own leg.

Layers are assigned in an order where every vehicle comes after the columns it passes over
(vertical vehicles first), each taking the lowest altitude its constraints allow, so only the
vehicles that need it fly high. What the rule cannot separate (two vehicles that each pass over
the other's column, or two columns closer than ``clearance_m`` with overlapping heights: a vehicle
taking off under another's start point) is not hidden: :func:`plan_start_paths` returns those
pairs, measured on the final paths by :func:`path_separation_m`, the same check the tests use.

Everything is in one frame (the swarm's ENU, metres); the bridge converts each path to its
vehicle's local NED.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cgvf.types import FloatArray

DEFAULT_CLEARANCE_M = 2.0
"""Separation kept between any two paths [m]: a few rotor diameters of a small copter plus the
position controller's tracking error while it flies the legs."""


@dataclass(frozen=True)
class StartPath:
    """One vehicle's way to its start point.

    ``waypoints_enu_m`` (K, 3) [m, swarm ENU] begins where the vehicle is and ends at its start
    point; ``transfer_up_m`` is the altitude of its horizontal leg (None: it flies vertically).
    ``takeoff_up_m`` is the altitude of the first climb (the take-off altitude)."""

    waypoints_enu_m: FloatArray
    transfer_up_m: float | None

    @property
    def takeoff_up_m(self) -> float:
        """Altitude the vertical climb from the take-off point reaches [m, swarm ENU up]."""
        return float(self.waypoints_enu_m[1, 2])

    @property
    def length_m(self) -> float:
        """Length of the whole path [m]."""
        return float(np.sum(np.linalg.norm(np.diff(self.waypoints_enu_m, axis=0), axis=1)))


@dataclass(frozen=True)
class StartPlan:
    """Paths for all vehicles and the pairs (by row) that still come closer than the clearance."""

    paths: tuple[StartPath, ...]
    clearance_m: float
    unresolved: tuple[tuple[int, int, float], ...]
    """(row a, row b, separation [m]) of each pair whose paths come within ``clearance_m``."""


def segment_distance_m(p0: FloatArray, p1: FloatArray, q0: FloatArray, q1: FloatArray) -> float:
    """Shortest distance between the segments p0-p1 and q0-q1 (3,) [m] (closed form, degenerate
    segments allowed)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = float(d1 @ d1), float(d2 @ d2), float(d2 @ r)
    eps = 1e-12
    if a <= eps and e <= eps:
        return float(np.linalg.norm(r))
    if a <= eps:
        s, t = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = float(d1 @ r)
        if e <= eps:
            s, t = min(max(-c / a, 0.0), 1.0), 0.0
        else:
            b = float(d1 @ d2)
            denom = a * e - b * b
            s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > eps else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                s, t = min(max(-c / a, 0.0), 1.0), 0.0
            elif t > 1.0:
                s, t = min(max((b - c) / a, 0.0), 1.0), 1.0
    return float(np.linalg.norm(p0 + s * d1 - (q0 + t * d2)))


def path_separation_m(a: FloatArray, b: FloatArray) -> float:
    """Smallest distance between two polylines (K, 3) and (M, 3) [m], as sets of points."""
    return min(
        segment_distance_m(a[i], a[i + 1], b[j], b[j + 1])
        for i in range(len(a) - 1)
        for j in range(len(b) - 1)
    )


def _flat(point: FloatArray) -> FloatArray:
    return np.array([point[0], point[1], 0.0])


def plan_start_paths(
    current_enu_m: FloatArray, start_enu_m: FloatArray, clearance_m: float = DEFAULT_CLEARANCE_M
) -> StartPlan:
    """Paths from ``current_enu_m`` (N, 3) to ``start_enu_m`` (N, 3) [m, one frame], by the rule of
    the module docstring; rejects bad input naming the argument."""
    here = np.asarray(current_enu_m, dtype=np.float64)
    goal = np.asarray(start_enu_m, dtype=np.float64)
    if here.ndim != 2 or here.shape[1] != 3 or here.shape != goal.shape:
        raise ValueError(
            f"current_enu_m, start_enu_m: need two (N, 3) arrays, got {here.shape}, {goal.shape}"
        )
    if not (np.all(np.isfinite(here)) and np.all(np.isfinite(goal))):
        raise ValueError("current_enu_m, start_enu_m: must be finite")
    if not (np.isfinite(clearance_m) and clearance_m > 0):
        raise ValueError(f"clearance_m: must be a finite number > 0, got {clearance_m!r}")
    count = len(here)
    transfer = np.hypot(*(goal[:, :2] - here[:, :2]).T) >= clearance_m
    # Horizontal projections: a transfer leg is the segment here.xy-goal.xy, a column a point.
    columns = [[_flat(here[k]), _flat(goal[k])] if transfer[k] else [_flat(here[k])] for k in range(count)]
    over: dict[int, set[int]] = {i: set() for i in range(count)}  # i's leg passes over k's column
    for i in np.flatnonzero(transfer):
        for k in range(count):
            if k != i and any(
                segment_distance_m(_flat(here[i]), _flat(goal[i]), c, c) < clearance_m for c in columns[k]
            ):
                over[int(i)].add(k)
    order = _order(over, count)
    position = {row: n for n, row in enumerate(order)}
    top = np.maximum(here[:, 2], goal[:, 2])  # a vertical vehicle's column top
    layer = np.full(count, np.nan)
    for i in order:
        if not transfer[i]:
            continue
        floor = top[i] + clearance_m
        for k in over[i]:
            if position[k] < position[i]:
                floor = max(floor, (layer[k] if transfer[k] else top[k]) + clearance_m)
        # Crossing legs: keep clearance_m from every leg already placed that comes that close.
        placed = [
            j
            for j in order[: position[i]]
            if transfer[j]
            and segment_distance_m(_flat(here[i]), _flat(goal[i]), _flat(here[j]), _flat(goal[j]))
            < clearance_m
        ]
        layer[i] = _lowest_free(floor, [float(layer[j]) for j in placed], clearance_m)
    paths = []
    for k in range(count):
        if transfer[k]:
            up = float(layer[k])
            points = [here[k], [*here[k, :2], up], [*goal[k, :2], up], goal[k]]
            paths.append(StartPath(np.array(points, dtype=np.float64), up))
        else:
            points = [here[k], [*here[k, :2], goal[k, 2]], goal[k]]
            paths.append(StartPath(np.array(points, dtype=np.float64), None))
    unresolved = []
    for a in range(count):
        for b in range(a + 1, count):
            gap = path_separation_m(paths[a].waypoints_enu_m, paths[b].waypoints_enu_m)
            if gap < clearance_m - 1e-9:
                unresolved.append((a, b, gap))
    return StartPlan(tuple(paths), clearance_m, tuple(unresolved))


def _order(over: dict[int, set[int]], count: int) -> list[int]:
    """Rows so that each comes after the columns it passes over; a cycle is broken at its lowest
    row (the pair is then reported as unresolved by the separation check)."""
    waiting = {i: set(over[i]) for i in range(count)}
    order: list[int] = []
    while waiting:
        ready = sorted(i for i, needs in waiting.items() if not needs)
        pick = ready[0] if ready else min(waiting)
        order.append(pick)
        del waiting[pick]
        for needs in waiting.values():
            needs.discard(pick)
    return order


def _lowest_free(floor: float, taken: list[float], gap: float) -> float:
    """The lowest altitude >= ``floor`` at least ``gap`` from every altitude in ``taken``."""
    candidates = sorted([floor] + [t + gap for t in taken if t + gap >= floor])
    for up in candidates:
        if all(abs(up - t) >= gap - 1e-9 for t in taken):
            return up
    raise AssertionError("unreachable: the highest candidate is gap above every taken altitude")
