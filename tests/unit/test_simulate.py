"""The reference simulator: barrier safety of both drivers, initial states, and the paper's case."""

from __future__ import annotations

import numpy as np
import pytest

from cgvf.diagnostics import omega_min_distance
from cgvf.estimator import build_graph, convergence_rate
from cgvf.law import BarrierViolation, LawParams, target_rate
from cgvf.metrics import compute_metrics
from cgvf.simulate import (
    EstimatorSetup,
    SimResult,
    _ClosedLoop,
    _rk4,
    generate_initial_state,
    simulate,
)
from cgvf.surfaces import Plane, Sphere, Torus

PAPER = LawParams(k=[0.6, 0.6, 0.6], c=3.0, sensing_radius=0.6, safe_radius=0.4)
R, r = 0.6, 0.4
# six robots packed just outside r: the barrier is at its stiffest
CROWD = np.array([[0, 0], [0.41, 0], [0.205, 0.37], [-0.25, 0.35], [0.0, -0.405], [0.6, 0.45]])


def _crowd_start() -> tuple[np.ndarray, np.ndarray]:
    return Torus().evaluate(CROWD).f + 0.5, CROWD.copy()


def test_generate_initial_state_satisfies_assumption_2() -> None:
    init = generate_initial_state(22, 3, 1, Torus(), 3.0, 2.0, 0.4)
    gap = omega_min_distance(init.omega0)
    assert gap > 0.4
    assert init.report == f"Assumption 2 holds: min pairwise Omega distance {gap:.3g} > r = 0.4"
    assert init.x0.shape == (22, 3) and np.all(np.abs(init.omega0) <= 2.0)
    assert np.all(np.abs(init.x0 - Torus().evaluate(init.omega0).f) <= 3.0)
    again = generate_initial_state(22, 3, 1, Torus(), 3.0, 2.0, 0.4)
    np.testing.assert_array_equal(again.omega0, init.omega0)
    other = generate_initial_state(22, 3, 2, Torus(), 3.0, 2.0, 0.4)
    assert not np.allclose(other.omega0, init.omega0)


def test_generate_initial_state_rejects_impossible_packing() -> None:
    with pytest.raises(ValueError, match="robots.omega_spread_rad"):
        generate_initial_state(200, 3, 1, Torus(), 1.0, 1.0, 0.4)
    with pytest.raises(ValueError, match="n: 2 does not match"):
        generate_initial_state(2, 2, 1, Torus(), 1.0, 1.0, 0.4)


def test_simulate_rejects_bad_input() -> None:
    x0, omega0 = _crowd_start()
    with pytest.raises(ValueError, match="x0"):
        simulate(Torus(), PAPER, x0[:, :2], omega0, 1.0)
    with pytest.raises(ValueError, match="omega0: Assumption 2 violated"):
        simulate(Torus(), PAPER, x0[:2], np.array([[0.0, 0.0], [0.3, 0.0]]), 1.0)
    with pytest.raises(ValueError, match="method"):
        simulate(Torus(), PAPER, x0, omega0, 1.0, method="Euler")
    with pytest.raises(ValueError, match="duration_s"):
        simulate(Torus(), PAPER, x0, omega0, -1.0)


def test_naive_fixed_step_crosses_the_barrier() -> None:
    # the negative control for the limiter below: plain RK4 at 0.05 s leaves the domain
    x0, omega0 = _crowd_start()
    loop = _ClosedLoop(Torus(), PAPER, len(x0), np.zeros(2), None)
    y = loop.pack(x0, omega0, None)
    with pytest.raises(BarrierViolation):
        for step in range(100):
            y = _rk4(loop, 0.05 * step, y, 0.05)
            if not loop.min_distance(y) > r:
                raise BarrierViolation(np.zeros(1, dtype=np.intp), np.array([loop.min_distance(y)]), r)


def test_fixed_step_limiter_is_barrier_safe_and_accurate() -> None:
    x0, omega0 = _crowd_start()
    fixed = simulate(Torus(), PAPER, x0, omega0, 4.0, method="fixed", fixed_step_s=0.05, sample_dt_s=0.1)
    assert fixed.stats["limited_steps"] > 0
    assert fixed.min_pair_distance_all_time > r
    reference = simulate(Torus(), PAPER, x0, omega0, 4.0, sample_dt_s=0.1)
    np.testing.assert_allclose(fixed.omega[-1], reference.omega[-1], atol=1e-5)
    np.testing.assert_allclose(fixed.x[-1], reference.x[-1], atol=1e-5)


@pytest.mark.parametrize("method", ["RK45", "RK23", "DOP853"])
def test_adaptive_solver_never_goes_below_r_even_with_loose_tolerances(method: str) -> None:
    x0, omega0 = _crowd_start()
    result = simulate(Torus(), PAPER, x0, omega0, 3.0, method=method, rtol=1e-1, atol=1e-1, sample_dt_s=0.1)
    assert result.min_pair_distance_all_time > r
    assert np.all(result.min_pair_distance > r)
    assert result.stats["barrier_retries"] > 0  # the retry path really ran
    assert np.all(np.isfinite(result.x))


@pytest.mark.parametrize("method", ["BDF", "Radau", "LSODA"])
def test_implicit_solvers_agree_with_rk45(method: str) -> None:
    x0, omega0 = _crowd_start()
    reference = simulate(Torus(), PAPER, x0, omega0, 1.0, sample_dt_s=0.1)
    result = simulate(Torus(), PAPER, x0, omega0, 1.0, method=method, sample_dt_s=0.1)
    assert result.stats["method"] == method
    assert result.min_pair_distance_all_time > r
    np.testing.assert_allclose(result.omega, reference.omega, atol=1e-6)
    np.testing.assert_allclose(result.x, reference.x, atol=1e-6)


def test_result_shapes_and_between_sample_minimum() -> None:
    x0, omega0 = _crowd_start()
    result = simulate(Torus(), PAPER, x0, omega0, 1.0, sample_dt_s=0.25, target_omega0=(0.1, 0.2))
    assert isinstance(result, SimResult)
    assert result.t.tolist() == [0.0, 0.25, 0.5, 0.75, 1.0]
    count = len(x0)
    shapes = {key: value.shape for key, value in result.trajectory_arrays().items()}
    assert shapes == {"t": (5,), "robot_ids": (count,), "x": (5, count, 3), "omega": (5, count, 2),
                      "omega_hat": (5, count, 2), "omega_target": (5, 2), "omega_rate": (5, count, 2),
                      "eta": (5, count, 2), "u": (5, count, 3), "min_pair_distance": (5,)}  # fmt: skip
    np.testing.assert_allclose(result.omega_target[-1], [0.1 - 1.0, 0.2 - 1.0])
    np.testing.assert_allclose(result.omega_hat[2], np.broadcast_to(result.omega_target[2], (count, 2)))
    at_samples = np.array([omega_min_distance(w) for w in result.omega])
    assert np.all(result.min_pair_distance <= at_samples + 1e-15)
    assert result.min_pair_distance_all_time == pytest.approx(np.min(result.min_pair_distance))


def test_progress_reports_every_sample() -> None:
    x0, omega0 = _crowd_start()
    seen: list[float] = []
    simulate(Torus(), PAPER, x0, omega0, 0.5, sample_dt_s=0.1, progress=lambda t, info: seen.append(t))
    np.testing.assert_allclose(seen, [0.1, 0.2, 0.3, 0.4, 0.5])


def test_plane_in_four_dimensions_converges() -> None:
    plane = Plane([0, 0, 0, 1.0], [1, 0, 0, 0], [0, 1, 0, 0.5])
    params = LawParams(k=[1.0] * 4, c=2.0, sensing_radius=R, safe_radius=r, m=(1.0, 0.5))
    init = generate_initial_state(5, 4, 3, plane, 1.0, 1.0, r)
    result = simulate(plane, params, init.x0, init.omega0, 25.0, sample_dt_s=0.5)
    metrics = compute_metrics(result.t, result.x, result.omega, result.omega_target, result.omega_rate,
                              result.min_pair_distance, surface=plane, sensing_radius=R, safe_radius=r,
                              rate_target=target_rate(4, (1.0, 0.5)))  # fmt: skip
    assert metrics["surface_convergence"]["ok"]
    assert metrics["ordering_flexible"]["min_pair_distance_all_time"] > r


def test_estimator_variant_short_run_tracks_target() -> None:
    init = generate_initial_state(6, 3, 4, Sphere(5.0), 1.0, 0.8, r)
    pinned = np.array([True, False, False, True, False, False])
    adjacency = build_graph("ring", 6)
    setup = EstimatorSetup(pinned, adjacency, gain=5.0)
    params = LawParams(k=[0.6] * 3, c=3.0, sensing_radius=R, safe_radius=r)
    result = simulate(Sphere(5.0), params, init.x0, init.omega0, 4.0, estimator=setup, sample_dt_s=0.5)
    error = np.linalg.norm(result.omega_hat - result.omega_target[:, None, :], axis=(1, 2))
    # the estimator runs beside the law inside the same integration; its error obeys the bound
    bound = error[0] * np.exp(-convergence_rate(adjacency, pinned, 5.0) * result.t)
    assert error[0] > 0.5
    assert np.all(error <= bound * (1 + 1e-5) + 1e-9)
    assert error[-1] < 0.01 * error[0]
    assert result.min_pair_distance_all_time > r


# --- the paper's case: Section IV, 22 robots on the torus ----------------------------------------
# 40 s of the paper's 60: every case meets every objective from about 30 s (seed 1: max |phi|
# 5e-4, rate error 1e-4 at 30 s), and at 40 s each is 12x or more inside its tolerance (rate error
# <= 7.8e-6 against 1e-4, RK45's 1.1e-5 against 1e-2; max |phi| and centroid error <= 2.3e-5
# against 1e-3), seeds 1 and 2 in the orderings they end in at 60 s. The fixture's cost is the
# integration, the estimator case's above all.
PAPER_HORIZON_S = 40.0


def _paper_run(seed: int, estimator: bool = False, method: str = "BDF") -> tuple[SimResult, dict]:
    surface = Torus()
    init = generate_initial_state(22, 3, seed, surface, 3.0, 2.0, r)
    setup = None
    if estimator:
        pinned = np.zeros(22, dtype=bool)
        pinned[[0, 7, 14]] = True
        setup = EstimatorSetup(pinned, build_graph("ring", 22), gain=5.0)
    result = simulate(surface, PAPER, init.x0, init.omega0, PAPER_HORIZON_S, estimator=setup, method=method)
    metrics = compute_metrics(result.t, result.x, result.omega, result.omega_target, result.omega_rate,
                              result.min_pair_distance, surface=surface, sensing_radius=R, safe_radius=r,
                              rate_target=target_rate(3))  # fmt: skip
    return result, metrics


@pytest.fixture(scope="module")
def paper_runs() -> dict[str, tuple[SimResult, dict]]:
    # BDF: the barrier makes the loop stiff; an implicit method is 6x cheaper here and its rates
    # are free of the explicit solvers' stability-limit chatter (see bench/README.md)
    return {
        "seed1": _paper_run(1),
        "seed2": _paper_run(2),
        "estimator": _paper_run(1, estimator=True),
        "seed1-rk45": _paper_run(1, method="RK45"),
    }


def _assert_paper_objectives(result: SimResult, metrics: dict, rate_tolerance: float) -> None:
    assert metrics["surface_convergence"]["ok"] and metrics["surface_maneuvering"]["ok"]
    assert metrics["ordering_flexible"]["ok"]
    assert metrics["surface_convergence"]["max_abs_phi"] < 1e-3
    assert metrics["surface_maneuvering"]["max_rate_error"] < rate_tolerance
    assert metrics["ordering_flexible"]["centroid_error"] < 1e-3
    assert r < metrics["ordering_flexible"]["neighbour_distance_min"]
    assert metrics["ordering_flexible"]["neighbour_distance_max"] < R  # true by construction (pairs < R)
    # what the upper bound cannot show: nobody is alone and the neighbour graph is connected
    assert metrics["ordering_flexible"]["cohesion_ok"] is True
    assert result.min_pair_distance_all_time > r
    assert np.all(result.min_pair_distance > r)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("case", "rate_tolerance"), [("seed1", 1e-4), ("seed2", 1e-4), ("estimator", 1e-4), ("seed1-rk45", 1e-2)]
)
def test_paper_case_meets_all_three_objectives(paper_runs: dict, case: str, rate_tolerance: float) -> None:
    _assert_paper_objectives(*paper_runs[case], rate_tolerance)


@pytest.mark.slow
def test_paper_case_two_seeds_end_in_different_orderings(paper_runs: dict) -> None:
    first, second = paper_runs["seed1"][1]["ordering"], paper_runs["seed2"][1]["ordering"]
    assert sorted(first) == sorted(second) == list(range(22))
    assert first != second


@pytest.mark.slow
def test_paper_case_fixed_step_never_crosses_r_and_matches_bdf() -> None:
    init = generate_initial_state(22, 3, 1, Torus(), 3.0, 2.0, r)
    fixed = simulate(Torus(), PAPER, init.x0, init.omega0, 10.0, method="fixed", fixed_step_s=1e-2)
    assert fixed.min_pair_distance_all_time > r and np.all(fixed.min_pair_distance > r)
    assert fixed.stats["limited_steps"] > 0
    reference = simulate(Torus(), PAPER, init.x0, init.omega0, 10.0, method="BDF")
    # RK4 near its stability bound is stable but only roughly accurate in the first fast transient
    # (|dOmega/dt| ~ 50 rad/s at t = 0): compare the trajectories loosely, the end tightly
    difference = np.abs(fixed.omega - reference.omega)
    assert difference.max() < 1e-2
    assert difference[-1].max() < 1e-4
