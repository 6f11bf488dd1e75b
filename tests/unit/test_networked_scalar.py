"""The agent's float path for one robot (``cgvf.networked._advance_one``) against the arrays.

Every agent integrates its robot through the float path; the networked simulator and the
proofs' tests through the vectorized one. Over random states -- neighbours inside the barrier
floor, stale and fresh messages, several sub-steps, both vehicle modes, every built-in closed
form surface -- the two must agree to 1e-12 (relative to the value where it exceeds 1: next to
the barrier floor the law's rate reaches 1e4 rad/s, and one ulp of a distance 0.002 above r
moves it by 1e-13 of itself).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from cgvf.law import LawParams, target_rate
from cgvf.networked import NeighbourView, SafetyConfig, advance
from cgvf.surfaces import Cylinder, Ellipsoid, Plane, Sphere, Surface, Torus, evaluate_point

PARAMS = LawParams(k=[0.6, 0.8, 1.1], c=3.0, sensing_radius=0.6, safe_radius=0.4)
TOL = 1e-12


def _assert_close(actual: np.ndarray, desired: np.ndarray, what: str) -> None:
    actual, desired = np.asarray(actual, dtype=float), np.asarray(desired, dtype=float)
    assert actual.shape == desired.shape, what
    both_inf = np.isinf(actual) & np.isinf(desired) & (np.sign(actual) == np.sign(desired))
    with np.errstate(invalid="ignore"):  # inf - inf where both are +inf (no neighbour at all)
        error = np.where(both_inf, 0.0, np.abs(actual - desired))
    allowed = TOL * np.maximum(1.0, np.where(both_inf, 1.0, np.abs(desired)))
    assert np.all(error <= allowed), f"{what}: {actual} != {desired} (error {error.max():.3g})"


def _random_case(rng: np.random.Generator, surface: Surface) -> tuple[tuple[object, ...], dict[str, object]]:
    count = int(rng.integers(0, 12))
    omega = rng.uniform(-1.0, 1.0, (1, 2))
    others = omega + rng.uniform(-1.2, 1.2, (count, 2))
    # some neighbours predicted inside the barrier floor (the law clips them, the rule freezes)
    close = rng.random(count) < 0.2
    angle = rng.uniform(0, 2 * np.pi, count)
    others[close] = omega + 0.401 * np.column_stack([np.cos(angle), np.sin(angle)])[close]
    t_sent = rng.uniform(-0.9, 0.03, count)  # stale beyond the window, and newer than t0
    bound = rng.uniform(0.05, 3.0, count)
    view = NeighbourView(
        np.zeros(count, dtype=np.intp), others, t_sent, np.arange(count), bound,
        bound * rng.uniform(1.0, 2.0, count),
    )  # fmt: skip
    x = surface.evaluate(omega).f + rng.normal(0, 0.3, (1, surface.n))
    hat = omega + rng.normal(0, 0.5, (1, 2))
    hat_rate = target_rate(surface.n)[None] + rng.normal(0, 0.1, (1, 2))
    span = float(rng.choice([0.0, 0.013, 0.02, 0.047, 0.06]))
    kwargs: dict[str, object] = {"speed_cap": np.array([rng.uniform(0.05, 25.0)])}
    if rng.random() < 0.3:
        kwargs["x_velocity"] = rng.normal(0, 2.0, (1, surface.n))
    # some neighbours' clocks known only to within an error (swarm.clock_sync), drawn last so the
    # states above are the ones this test always drew
    clock_error = np.where(rng.random(count) < 0.3, rng.uniform(0.0, 0.3, count), 0.0)
    view = dataclasses.replace(view, clock_error_s=clock_error)
    return (0.0, span, x, omega, hat, hat_rate, view, surface, PARAMS, SafetyConfig()), kwargs


@pytest.mark.parametrize("surface", [Torus(), Ellipsoid(1.5, 2.0, 0.7), Sphere(2.0), Cylinder(1.3), Plane()])
def test_the_float_path_equals_the_arrays_over_random_states(surface: Surface) -> None:
    rng = np.random.default_rng(13)
    limited = 0
    for _ in range(300):
        args, kwargs = _random_case(rng, surface)
        fast = advance(*args, **kwargs)  # type: ignore[arg-type]
        arrays = advance(*args, **kwargs, vectorized=True)  # type: ignore[arg-type]
        for name in ("x", "omega", "min_distance_bound"):
            _assert_close(getattr(fast, name), getattr(arrays, name), name)
        for name in ("u", "omega_rate", "phi", "eta", "coordination"):
            _assert_close(getattr(fast.law, name), getattr(arrays.law, name), name)
        for name in ("f", "f1", "f2"):
            _assert_close(getattr(fast.law.point, name), getattr(arrays.law.point, name), name)
        assert fast.substeps == arrays.substeps
        assert fast.limited[0] == arrays.limited[0]
        limited += int(fast.limited[0] > 0)
    assert limited > 20  # the safety rule acted in enough of the cases to be compared


@pytest.mark.parametrize("surface", [Torus(), Ellipsoid(1.5, 2.0, 0.7), Cylinder(1.3)])
def test_one_point_in_floats_is_the_surface_evaluated_on_arrays(surface: Surface) -> None:
    for w1, w2 in np.random.default_rng(2).uniform(-4, 4, (50, 2)):
        point = surface.evaluate(np.array([[w1, w2]]))
        f, f1, f2 = evaluate_point(surface, float(w1), float(w2))
        _assert_close(np.array(f), point.f[0], "f")
        _assert_close(np.array(f1), point.f1[0], "f1")
        _assert_close(np.array(f2), point.f2[0], "f2")


def relevance_cases(rng: np.random.Generator, cases: int) -> Iterator[tuple[Any, ...]]:
    """Neighbours from next to the robot to far beyond any limit, at every age and clock error,
    caps from a crawl to the ceiling, a third placed at the edge of the relevance bound: per case
    (view, rows, omega, t0, t1, drift, cap, safety)."""
    safety = SafetyConfig()
    drift = target_rate(3)
    for _ in range(cases):
        count = int(rng.integers(1, 40))
        omega = rng.uniform(-2.0, 2.0, (1, 2))
        distance = rng.uniform(0.3, 6.0, count)
        angle = rng.uniform(0, 2 * np.pi, count)
        others = omega + distance[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
        t0 = 10.0
        t1 = t0 + float(rng.choice([0.0, 0.02, 0.05]))
        t_sent = t0 - rng.uniform(-0.03, 1.5, count)
        bound = rng.uniform(0.0, 4.0, count)
        before = bound * rng.uniform(0.5, 2.0, count)
        error = np.where(rng.random(count) < 0.4, rng.uniform(0.0, 0.2, count), 0.0)
        cap = float(rng.uniform(0.01, safety.max_relative_speed))
        # a third placed at the edge: predicted within 0.05 rad of the distance the full test
        # decides on (limit + the larger ball at t0 and t1), with their promises and clock errors
        edge = rng.random(count) < 0.35
        span = t1 - t0
        limit = max(PARAMS.sensing_radius + cap * span,
                    3.0 * cap / safety.gap_rate + 3.0 * cap * span + PARAMS.safe_radius)
        balls = NeighbourView(np.zeros(count, dtype=np.intp), others, t_sent, np.arange(count), bound, before, error)
        drift_speed = float(np.hypot(*drift))
        unc1 = np.maximum(
            balls.uncertainty(t0, safety.promise_window_s, safety.max_relative_speed, drift_speed),
            balls.uncertainty(t1, safety.promise_window_s, safety.max_relative_speed, drift_speed),
        )
        at = limit + unc1 + rng.uniform(-0.05, 0.05, count)
        heading = np.column_stack([np.cos(angle), np.sin(angle)])
        others[edge] = (omega + at[:, None] * heading - (t0 - t_sent)[:, None] * drift[None])[edge]
        view = NeighbourView(np.zeros(count, dtype=np.intp), others, t_sent, np.arange(count), bound, before, error)
        rows = [
            (float(others[j, 0]), float(others[j, 1]), float(t_sent[j]), float(bound[j]), float(before[j]),
             float(error[j]))
            for j in range(count)
        ]  # fmt: skip
        yield view, rows, omega, t0, t1, drift, cap, safety


def test_the_float_relevance_filter_keeps_exactly_what_the_arrays_keep() -> None:
    # An agent of 100 robots knows 99, a few near: the bound that passes over far neighbours
    # without their balls must drop only those the full test drops.
    from cgvf.networked import _relevant, _relevant_one

    kept_some = dropped_some = 0
    for view, rows, omega, t0, t1, drift, cap, safety in relevance_cases(np.random.default_rng(29), 400):
        arrays = _relevant(view, omega, t0, t1, drift, np.array([cap]), safety, PARAMS)
        dx, dy = float(drift[0]), float(drift[1])
        floats = _relevant_one(rows, float(omega[0, 0]), float(omega[0, 1]), t0, t1, dx, dy, cap, safety,
                               PARAMS.sensing_radius, PARAMS.safe_radius)  # fmt: skip
        assert [rows.index(item) for item in floats] == arrays.ids.tolist()
        kept_some += bool(floats)
        dropped_some += len(floats) < len(rows)
    assert kept_some > 100 and dropped_some > 100  # both sides of the bound were exercised


@pytest.mark.parametrize("surface", [Torus(), Ellipsoid(1.5, 2.0, 0.7), Sphere(2.0), Cylinder(1.3), Plane()])
def test_coasting_in_floats_is_coasting_in_arrays(surface: Surface) -> None:
    # what a starved agent runs (agent.Agent.step) against cgvf.networked.coast, one row each
    from cgvf.law import OneRobotLaw
    from cgvf.networked import coast, coast_one_floats

    rng = np.random.default_rng(31)
    n = surface.n
    row = OneRobotLaw.checked(PARAMS.k[:n], 3.0, 0.6, 0.4, (-1.0, 1.0))
    for _ in range(50):
        omega = rng.uniform(-2.0, 2.0, (1, 2))
        x = surface.evaluate(omega).f + rng.normal(0, 0.5, (1, n))
        span = float(rng.uniform(0.0, 3.0))
        for move_x in (True, False):
            want_x, want_omega = coast(x, omega, span, surface, row.law_params(), move_x)
            got_x, got_omega = coast_one_floats(tuple(x[0]), tuple(omega[0]), span, surface, row, move_x)
            _assert_close(np.array([got_x]), want_x, "x")
            _assert_close(np.array([got_omega]), want_omega, "omega")
            # the same row given as LawParams, as the array paths hold it
            assert coast_one_floats(tuple(x[0]), tuple(omega[0]), span, surface, row.law_params(), move_x) == (
                got_x, got_omega)  # fmt: skip
