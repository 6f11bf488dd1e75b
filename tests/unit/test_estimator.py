"""Target dynamics and the consensus-tracking estimator: graph condition, predicted rate, decay."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cgvf.estimator import (
    EstimatorError,
    build_graph,
    check_estimator_graph,
    convergence_rate,
    estimator_rate,
    target_state,
)


def test_target_state_moves_at_the_paper_rate() -> None:
    state = target_state(np.array([0.0, 2.0]), [0.5, -1.0], n=3)
    np.testing.assert_allclose(state.omega_rate_rad_s, [-1.0, -1.0])
    np.testing.assert_allclose(state.omega_rad, [[0.5, -1.0], [-1.5, -3.0]])
    np.testing.assert_allclose(target_state(1.0, [0, 0], n=2, m=(2.0, 3.0)).omega_rad, [3.0, -2.0])


def test_build_graph_shapes() -> None:
    ring = build_graph("ring", 5)
    assert ring.sum() == 10 and np.allclose(ring, ring.T) and ring[0, 4] == 1
    path = build_graph("path", 5)
    assert path.sum() == 8 and path[0, 4] == 0
    complete = build_graph("complete", 4)
    assert complete.sum() == 12 and np.all(np.diag(complete) == 0)
    assert build_graph("ring", 1).sum() == 0
    assert build_graph("ring", 2).sum() == 2
    edges = build_graph([[0, 1], [2, 1]], 3)
    assert edges[1, 2] == edges[2, 1] == 1 and edges[0, 2] == 0


@pytest.mark.parametrize(
    ("spec", "needle"),
    [("star", "estimator.graph: unknown graph 'star'"), ([[0, 5]], "estimator.graph[0]"),
     ([[1, 1]], "self-loop"), ([[0, 1, 2]], "estimator.graph[0]: an edge is [i, j]")],
)  # fmt: skip
def test_build_graph_rejects_bad_specs(spec: object, needle: str) -> None:
    with pytest.raises(EstimatorError) as info:
        build_graph(spec, 4)  # type: ignore[arg-type]
    assert needle in str(info.value)


def test_graph_condition_rejections() -> None:
    two_parts = build_graph([[0, 1], [2, 3]], 4)
    with pytest.raises(EstimatorError, match=r"robots \[2, 3\] cannot be reached"):
        check_estimator_graph(two_parts, [True, False, False, False])
    check_estimator_graph(two_parts, [True, False, True, False])
    with pytest.raises(EstimatorError, match="no robot hears the target"):
        check_estimator_graph(build_graph("ring", 4), np.zeros(4, dtype=bool))
    # directed chain 0 -> 1 -> 2 (a[1,0]: robot 1 listens to 0): pinned 0 reaches all, pinned 2 does not
    chain = np.zeros((3, 3))
    chain[1, 0] = chain[2, 1] = 1.0
    check_estimator_graph(chain, [True, False, False])
    with pytest.raises(EstimatorError, match=r"robots \[0, 1\]"):
        check_estimator_graph(chain, [False, False, True])
    assert convergence_rate(two_parts, [True, False, False, False], 1.0) == pytest.approx(0.0, abs=1e-12)


def test_convergence_rate_by_hand() -> None:
    # two robots, one pinned: L + B = [[2, -1], [-1, 1]], lambda_min = (3 - sqrt 5) / 2
    adjacency = build_graph("path", 2)
    assert convergence_rate(adjacency, [True, False], 2.0) == pytest.approx(3 - np.sqrt(5), rel=1e-12)
    # complete graph, everyone pinned: L + B = N I - 11^T + I -> lambda_min = 1
    assert convergence_rate(build_graph("complete", 5), np.ones(5, dtype=bool), 3.0) == pytest.approx(3.0)


def test_estimator_rate_by_hand() -> None:
    adjacency = build_graph("path", 3)
    hat = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 2.0]])
    rate = estimator_rate(
        hat, [True, False, False], adjacency, np.array([0.5, 0.5]), np.array([-1.0, -1.0]), 2.0
    )
    # row 0: -1 - 2 [(hat0 - hat1) + (hat0 - target)] = -1 - 2 [(1, 0) + (0.5, -0.5)]
    np.testing.assert_allclose(rate[0], [-4.0, 0.0])
    # row 1: -1 - 2 [(hat1 - hat0) + (hat1 - hat2)] = -1 - 2 (-1, -2)
    np.testing.assert_allclose(rate[1], [1.0, 3.0])
    np.testing.assert_allclose(rate[2], [-1.0, -5.0])


def test_error_decays_exponentially_at_the_predicted_rate() -> None:
    count, gain = 10, 1.5
    adjacency = build_graph("ring", count)
    pinned = np.zeros(count, dtype=bool)
    pinned[[0, 3, 6]] = True
    predicted = convergence_rate(adjacency, pinned, gain)
    omega0 = np.array([0.3, -0.2])
    rate = target_state(0.0, omega0, 3).omega_rate_rad_s
    hat0 = np.random.default_rng(0).normal(size=(count, 2))

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        hat = y.reshape(count, 2)
        return estimator_rate(hat, pinned, adjacency, omega0 + t * rate, rate, gain).ravel()

    times = np.linspace(0.0, 12.0, 7)
    sol = solve_ivp(rhs, (0, 12.0), hat0.ravel(), t_eval=times, rtol=1e-11, atol=1e-13)
    error = np.array(
        [np.linalg.norm(sol.y[:, j].reshape(count, 2) - (omega0 + t * rate)) for j, t in enumerate(times)]
    )
    # the slowest mode dominates late: log-slope between t = 8 and 12 is the predicted rate
    measured = -np.log(error[-1] / error[-3]) / (times[-1] - times[-3])
    assert measured == pytest.approx(predicted, rel=0.02)
    # and every error is below the bound |e(0)| exp(-rate t) (L + B symmetric positive definite)
    assert np.all(error <= error[0] * np.exp(-predicted * times) * (1 + 1e-6))
