"""The float path's uncertainty ball (``cgvf.networked._ball_one``) against the array reference.

``advance_one`` evaluates one neighbour's uncertainty in three places (the relevance filter at
both ends of the tick and every sub-step) through this one function; ``NeighbourView.uncertainty``
is the vectorized definition. Over random ages (negative: a message newer than the sub-step;
beyond the promise window), promises and clock errors (0 for one machine, or large enough that
the two ends straddle age 0 and the window), the two must agree exactly: the same operations in
the same order.
"""

from __future__ import annotations

import numpy as np

from cgvf.networked import NeighbourView, _ball_one


def _reference(age: np.ndarray, bound: np.ndarray, before: np.ndarray, error: np.ndarray,
               window: float, vmax: float, drift_speed: float) -> np.ndarray:
    count = len(age)
    view = NeighbourView(
        np.zeros(count, dtype=np.intp), np.zeros((count, 2)), -age, np.arange(count), bound, before, error
    )  # t = 0, so t - t_sent = age
    return view.uncertainty(0.0, window, vmax, drift_speed)


def test_ball_one_equals_the_view_uncertainty_on_random_inputs() -> None:
    rng = np.random.default_rng(13)
    for _ in range(200):
        count = 64
        window = float(rng.uniform(0.05, 1.0))
        vmax = float(rng.uniform(0.5, 30.0))
        drift_speed = float(rng.uniform(0.0, 2.0))
        age = rng.uniform(-0.3, 2.0, count)
        age[:4] = (0.0, window, -0.0, window + 1e-12)  # the branches' edges
        bound = rng.uniform(0.0, 3.0, count)
        before = bound * rng.uniform(1.0, 2.0, count)
        error = np.where(rng.random(count) < 0.5, rng.uniform(0.0, 0.5, count), 0.0)
        # the arrays take the no-error shortcut only when every error is 0: test that case too
        for errors in (error, np.zeros(count)):
            expected = _reference(age, bound, before, errors, window, vmax, drift_speed)
            got = [
                _ball_one(float(a), float(b), float(p), float(e), window, vmax, drift_speed)
                for a, b, p, e in zip(age, bound, before, errors, strict=True)
            ]
            np.testing.assert_array_equal(got, expected)
