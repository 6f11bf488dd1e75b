"""The agent's sampled-data integrator (cgvf.networked): safety under stale information.

The central claim: a robot that knows its neighbours only through late, lossy messages never
brings a pair to Omega-distance <= r, because its speed relative to the drift is bounded by its
gap to the neighbours' *worst-case* positions (prediction +- promise * age). These tests drive
robots with adversarially stale views, check the claim on the true positions, and check that
the same situation does breach r when the rule is effectively switched off (so the tests can fail).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from cgvf.law import LawParams, cgvf, target_rate
from cgvf.networked import (
    NeighbourView,
    SafetyConfig,
    SpeedPromises,
    _Constraints,
    advance,
    coast,
    join_point,
    unheard_view,
)
from cgvf.surfaces import Torus

PARAMS = LawParams(k=[0.6, 0.6, 0.6], c=3.0, sensing_radius=0.6, safe_radius=0.4)
SURFACE = Torus()
DRIFT = target_rate(3)


def _pair_run(
    delay_s: float,
    safety: SafetyConfig,
    duration_s: float = 3.0,
    publish_dt: float = 0.02,
    loss: float = 0.0,
    seed: int = 0,
    believe_exact: bool = False,
) -> float:
    """Two robots pulled together hard (each one's target estimate sits on the other's side) that
    know each other only through messages ``delay_s`` old; returns the smallest true distance.
    ``believe_exact``: receivers ignore the senders' promises and take predictions as exact."""
    rng = np.random.default_rng(seed)
    omega = np.array([[-0.6, 0.0], [0.6, 0.0]])
    x = SURFACE.evaluate(omega).f
    # hat pulls robot 0 to +1.5 and robot 1 to -1.5 along w1: they must cross each other's path
    hat_offset = np.array([[1.5, 0.0], [-1.5, 0.0]])
    promises = [SpeedPromises(safety.promise_window_s, 0.3, safety.max_relative_speed) for _ in range(2)]
    sent: list[list[tuple[float, np.ndarray, float]]] = [[(0.0, omega[k].copy(), 0.3)] for k in range(2)]
    for p in promises:
        p.promise(0.0, 0.0, 0.0)
    h = 0.005
    t = 0.0
    smallest = np.inf
    wanted = np.zeros(2)
    actual = np.zeros(2)
    while t < duration_s:
        new_omega = omega.copy()
        new_x = x.copy()
        for i in range(2):
            k = 1 - i
            # the newest message from k that has arrived by now (sent at least delay_s ago)
            arrived = [m for m in sent[k] if m[0] <= t - delay_s] or sent[k][:1]
            t_sent, value, bound = arrived[-1]
            bound = 0.0 if believe_exact else bound
            view = NeighbourView(
                np.array([0]), value[None], np.array([t_sent]), np.array([k]), np.array([bound])
            )
            hat = (hat_offset[i] + t * DRIFT)[None]
            res = advance(
                t,
                t + h,
                x[i : i + 1],
                omega[i : i + 1],
                hat,
                DRIFT[None],
                view,
                SURFACE,
                PARAMS,
                safety,
                speed_cap=np.array([promises[i].cap(t)]),
            )
            new_omega[i], new_x[i] = res.omega[0], res.x[0]
            wanted[i] = np.linalg.norm(res.law.omega_rate[0] - DRIFT)
            actual[i] = np.linalg.norm((res.omega[0] - omega[i]) / h - DRIFT)
        omega, x = new_omega, new_x
        t += h
        smallest = min(smallest, float(np.linalg.norm(omega[0] - omega[1])))
        if abs(t / publish_dt - round(t / publish_dt)) < 1e-6:
            for i in range(2):
                bound = promises[i].promise(t, wanted[i], actual[i])
                if rng.random() >= loss:
                    sent[i].append((t, omega[i].copy(), bound))
    return smallest


@pytest.mark.parametrize("delay_s, loss", [(0.0, 0.0), (0.1, 0.0), (0.3, 0.3)])
def test_a_pair_pulled_together_never_reaches_r_with_stale_views(delay_s: float, loss: float) -> None:
    smallest = _pair_run(delay_s, SafetyConfig(substep_s=0.005), loss=loss)
    assert smallest > PARAMS.safe_radius


def test_without_the_rule_the_same_stale_pair_breaches_r() -> None:
    # predictions taken as exact and a rule that barely binds: the law alone, on information
    # 0.3 s old, overshoots into the barrier -- this is what the rule prevents
    off = SafetyConfig(substep_s=0.005, gap_rate=99.0, max_relative_speed=1e6)
    assert _pair_run(0.3, off, believe_exact=True) <= PARAMS.safe_radius


def test_fresh_information_reproduces_the_exact_law() -> None:
    """No staleness, the rule not binding: one step of advance agrees with the law's rates."""
    omega = np.array([[0.0, 0.0], [0.5, 0.1], [-0.2, 0.48]])
    x = SURFACE.evaluate(omega).f + 0.05
    hat = np.zeros((3, 2))
    rows, cols = np.nonzero(~np.eye(3, dtype=bool))
    view = NeighbourView(rows, omega[cols], np.zeros(len(rows)), cols, np.full(len(rows), 1e-9))
    h = 1e-4
    safety = SafetyConfig(substep_s=h, gap_rate=1000.0, max_relative_speed=1000.0)
    res = advance(0.0, h, x, omega, hat, np.tile(DRIFT, (3, 1)), view, SURFACE, PARAMS, safety)
    exact = cgvf(x, omega, hat, SURFACE, PARAMS)
    np.testing.assert_allclose((res.omega - omega) / h, exact.omega_rate, rtol=2e-2, atol=2e-2)
    np.testing.assert_allclose((res.x - x) / h, exact.u, rtol=2e-2, atol=2e-2)
    assert res.limited.sum() == 0


def test_constraints_allow_sliding_and_retreat_but_not_approach() -> None:
    # one neighbour exactly along -e1 at a small gap
    constraints = _Constraints(
        rows=np.array([0]),
        direction=np.array([[1.0, 0.0]]),
        direction_error=np.array([0.0]),
        closing_allowed=np.array([0.0]),
    )
    cap = np.array([10.0])
    towards, _ = constraints.filter(np.array([[-1.0, 0.0]]), cap)
    sideways, limited = constraints.filter(np.array([[0.0, 1.0]]), cap)
    away, _ = constraints.filter(np.array([[1.0, 0.0]]), cap)
    assert towards[0, 0] >= -1e-12  # no approach at all
    np.testing.assert_allclose(sideways, [[0.0, 1.0]])
    assert not limited[0]
    np.testing.assert_allclose(away, [[1.0, 0.0]])


def test_unknown_direction_freezes_the_relative_motion() -> None:
    # a neighbour whose uncertainty covers the robot: any direction might approach it
    constraints = _Constraints(np.array([0]), np.array([[1.0, 0.0]]), np.array([2.0]), np.array([0.0]))
    v, limited = constraints.filter(np.array([[0.3, -0.7]]), np.array([10.0]))
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    assert limited[0]


def test_filtered_velocity_satisfies_every_constraint() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        count = 5
        direction = rng.normal(size=(count, 2))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        constraints = _Constraints(
            np.zeros(count, dtype=np.intp), direction, rng.uniform(0, 0.5, count), rng.uniform(0, 1.0, count)
        )
        v, _ = constraints.filter(rng.normal(scale=3.0, size=(1, 2)), np.array([2.0]))
        approach = -direction @ v[0] + np.linalg.norm(v[0]) * constraints.direction_error
        assert np.all(approach <= constraints.closing_allowed + 1e-9)
        assert np.linalg.norm(v[0]) <= 2.0 + 1e-9


def test_speed_promises_keep_the_smallest_within_the_window_and_the_last_always() -> None:
    promises = SpeedPromises(timeout_s=0.5, floor=0.3, ceiling=20.0)
    assert promises.promise(0.0, wanted_speed=0.0, actual_speed=0.0) == 0.3
    # wants 10 but did nothing yet: at most twice what it did (the floor)
    assert promises.promise(0.1, wanted_speed=10.0, actual_speed=0.0) == pytest.approx(0.6)
    assert promises.cap(0.2) == pytest.approx(0.3)
    assert promises.cap(0.55) == pytest.approx(0.6)  # the 0.3 promise of t = 0 has expired
    # silent for a long time: still bound by the last promise
    assert promises.cap(100.0) == pytest.approx(0.6)
    assert promises.promise(100.0, wanted_speed=1e6, actual_speed=1e6) == 20.0


def test_safety_config_rejects_a_step_that_could_jump_a_gap() -> None:
    with pytest.raises(ValueError, match="substep_s \\* gap_rate"):
        SafetyConfig(substep_s=0.05, gap_rate=10.0)


def test_the_single_robot_path_equals_the_vectorized_one() -> None:
    """Agents take a float fast path for their one robot; it must compute what the arrays do."""
    rng = np.random.default_rng(1)
    for _ in range(20):
        others = rng.uniform(-0.9, 0.9, (8, 2))
        others = others[np.linalg.norm(others, axis=1) > 0.41]
        view = NeighbourView(
            np.zeros(len(others), dtype=np.intp),
            others,
            rng.uniform(-0.3, 0.0, len(others)),
            np.arange(len(others)),
            rng.uniform(0.05, 2.0, len(others)),
        )
        omega = np.zeros((1, 2))
        x = SURFACE.evaluate(omega).f + rng.normal(0, 0.3, (1, 3))
        hat = rng.normal(0, 0.5, (1, 2))
        args = (0.0, 0.04, x, omega, hat, DRIFT[None], view, SURFACE, PARAMS, SafetyConfig())
        fast = advance(*args, speed_cap=np.array([3.0]))
        arrays = advance(*args, speed_cap=np.array([3.0]), vectorized=True)
        np.testing.assert_allclose(fast.omega, arrays.omega, atol=1e-10)
        np.testing.assert_allclose(fast.x, arrays.x, atol=1e-10)
        np.testing.assert_allclose(fast.law.u, arrays.law.u, atol=1e-10)
        np.testing.assert_allclose(fast.min_distance_bound, arrays.min_distance_bound, atol=1e-12)
        assert fast.limited[0] == arrays.limited[0]


def _pulled_through(
    view: NeighbourView, true_place: Callable[[float], np.ndarray], t_end: float, t0: float = 0.0
) -> tuple[float, np.ndarray]:
    """One robot at the origin whose target estimate sits beyond ``view``'s neighbour (+1.5 along
    w1), ticked at 50 Hz with its own promises; the smallest true distance to ``true_place(t)``
    and its Omega at the end."""
    safety = SafetyConfig()
    omega = np.zeros((1, 2)) + t0 * DRIFT
    x = SURFACE.evaluate(omega).f
    promises = SpeedPromises(safety.promise_window_s, safety.promise_floor, safety.max_relative_speed)
    promises.promise(t0, 0.0, 0.0)
    smallest = np.inf
    t = t0
    while t < t_end - 1e-9:
        hat = np.array([[1.5, 0.0]]) + t * DRIFT
        res = advance(
            t, t + 0.02, x, omega, hat, DRIFT[None], view, SURFACE, PARAMS, safety,
            speed_cap=np.array([promises.cap(t)]),
        )  # fmt: skip
        speed = float(np.linalg.norm((res.omega[0] - omega[0]) / 0.02 - DRIFT))
        x, omega, t = res.x, res.omega, t + 0.02
        promises.promise(t, float(np.linalg.norm(res.law.omega_rate[0] - DRIFT)), speed)
        smallest = min(smallest, float(np.linalg.norm(omega[0] - true_place(t))))
    return smallest, omega[0]


def test_a_never_heard_neighbour_is_avoided_where_the_late_start_convention_puts_it() -> None:
    """Never heard: predicted at Omega_k(0) + t drift, the floor promise from t = 0 (then the
    ceiling): the robot pulled through that place never comes within r of it; a robot that
    forgot it (an empty view) does."""
    omega0 = np.array([[0.55, 0.02]])
    safety = SafetyConfig()
    view = unheard_view(omega0, np.array([7]), safety)
    np.testing.assert_allclose(view.uncertainty(0.2, 0.5, 20.0), [0.2 * safety.promise_floor])
    place = lambda t: omega0[0] + t * DRIFT  # noqa: E731
    smallest, _ = _pulled_through(view, place, 4.0)
    assert smallest > PARAMS.safe_radius
    forgotten, _ = _pulled_through(NeighbourView.empty(), place, 4.0)
    assert forgotten <= PARAMS.safe_radius


def test_a_long_silent_neighbour_freezes_a_robot_within_its_uncertainty() -> None:
    """Heard 30 s ago with a promise of 0.2 rad/s: it may be anywhere within 0.1 + 20 x 29.5
    rad of its prediction, so a robot pulled towards it moves exactly with the drift."""
    view = NeighbourView(
        np.array([0]), np.array([[1.0, 0.0]]), np.array([-30.0]), np.array([3]), np.array([0.2])
    )
    smallest, omega = _pulled_through(view, lambda t: np.array([1.0, 0.0]) + (t + 30.0) * DRIFT, 1.0)
    np.testing.assert_allclose(omega, 1.0 * DRIFT, atol=1e-12)
    assert smallest > PARAMS.safe_radius


def test_join_point_is_the_start_when_free_else_the_nearest_free_point_within_reach() -> None:
    safety = SafetyConfig()
    fresh = NeighbourView(
        np.zeros(2, dtype=np.intp), np.array([[0.0, 0.3], [0.2, -0.1]]), np.zeros(2), np.array([1, 2]),
        np.full(2, 0.05),
    )  # fmt: skip
    r, R = PARAMS.safe_radius, PARAMS.sensing_radius
    free = join_point(np.array([3.0, 0.0]), fresh, 0.0, DRIFT, safety, PARAMS, reach_rad=2.0)
    assert free is not None
    np.testing.assert_allclose(free[0], [3.0, 0.0])
    taken = join_point(np.zeros(2), fresh, 0.0, DRIFT, safety, PARAMS, reach_rad=2.0)
    assert taken is not None
    point, lower = taken
    distances = np.linalg.norm(fresh.omega_sent - point, axis=1)
    assert lower >= r + 0.5 * (R - r) and distances.min() >= r + 0.5 * (R - r)
    assert np.linalg.norm(point) < r + 0.5 * (R - r) + 0.5  # near the start, not anywhere
    assert join_point(np.zeros(2), fresh, 0.0, DRIFT, safety, PARAMS, reach_rad=0.0) is None
    # a neighbour heard long ago may be anywhere near: nothing is free
    old = NeighbourView(
        np.array([0]), np.array([[5.0, 5.0]]), np.array([-10.0]), np.array([1]), np.array([0.05])
    )
    assert join_point(np.zeros(2), old, 0.0, DRIFT, safety, PARAMS, reach_rad=2.0) is None


def test_coast_moves_omega_with_the_drift_and_lets_phi_decay_as_the_law_does() -> None:
    """Relative speed 0 (within any promise); in ideal mode x = f(Omega) + phi with phi' = -k phi,
    which is what x' = u of (desired_law) gives while Omega moves with the drift. Coasting in one
    call or in many gives the same state."""
    omega = np.array([[0.3, -0.2], [1.0, 0.5]])
    x = SURFACE.evaluate(omega).f + np.array([[0.2, -0.1, 0.05], [0.0, 0.3, -0.2]])
    phi0 = x - SURFACE.evaluate(omega).f
    x1, omega1 = coast(x, omega, 2.5, SURFACE, PARAMS)
    np.testing.assert_allclose(omega1, omega + 2.5 * DRIFT)
    np.testing.assert_allclose(x1 - SURFACE.evaluate(omega1).f, phi0 * np.exp(-0.6 * 2.5), atol=1e-12)
    xs, omegas = x, omega
    for _ in range(50):
        xs, omegas = coast(xs, omegas, 0.05, SURFACE, PARAMS)
    np.testing.assert_allclose(omegas, omega1, atol=1e-12)
    np.testing.assert_allclose(xs, x1, atol=1e-12)
    held, moved = coast(x, omega, 2.5, SURFACE, PARAMS, move_x=False)
    np.testing.assert_allclose(held, x)  # a real vehicle's x is measured, not coasted
    np.testing.assert_allclose(moved, omega1)
