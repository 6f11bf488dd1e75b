"""The clock-offset estimator (min-RTT window), the bounds the agent hands the rule, and the rule's
ball with a clock error (``swarm.clock_sync``, ``cgvf.networked``; issue 9, clocks)."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pytest

from cgvf.law import LawParams, target_rate
from cgvf.networked import NeighbourView, SafetyConfig, advance
from cgvf.surfaces import Plane
from swarm import clock_sync
from swarm.clock import UNKNOWN_EPOCH_S
from swarm.clock_sync import ClockBounds, OffsetEstimator
from swarm.scenario import ScenarioError, load_scenario

PLANE = Path(__file__).resolve().parents[2] / "scenarios" / "plane.toml"


def test_one_exchange_bounds_the_offset_by_half_the_round_trip() -> None:
    estimator = OffsetEstimator(rate_bound=0.0)
    # the peer is 0.3 s ahead; its reading was taken somewhere inside our [10.00, 10.04]
    assert estimator.add(1, 10.00, 10.31, 10.04)
    estimate = estimator.estimate(1, 10.04)
    assert estimate is not None
    assert estimate.offset_s == pytest.approx(0.29)
    assert estimate.error_s == pytest.approx(0.02)
    assert abs(estimate.offset_s - 0.3) <= estimate.error_s


def test_the_minimum_round_trip_sample_of_the_window_wins() -> None:
    estimator = OffsetEstimator(rate_bound=0.0)
    estimator.add(1, 0.0, 0.5, 0.2)  # slow reply: offset 0.4 +- 0.1
    estimator.add(1, 1.0, 1.301, 1.002)  # fast: 0.3 +- 0.001
    estimator.add(1, 2.0, 2.35, 2.1)  # slow again
    estimate = estimator.estimate(1, 2.1)
    assert estimate is not None
    assert estimate.offset_s == pytest.approx(0.3) and estimate.error_s == pytest.approx(0.001)


def test_an_old_tight_sample_gives_way_to_a_fresh_one_as_the_clocks_may_drift() -> None:
    estimator = OffsetEstimator(window_s=1000.0, rate_bound=1e-4)
    estimator.add(1, 0.0, 0.3, 0.002)  # +- 0.001 at once
    estimator.add(1, 100.0, 100.304, 100.006)  # +- 0.003 at once
    early = estimator.estimate(1, 1.0)
    late = estimator.estimate(1, 200.0)
    assert early is not None and late is not None
    assert early.error_s == pytest.approx(0.001 + 1e-4 * 0.998)
    # at t = 200 the first is +- 0.021, the second +- 0.013
    assert late.offset_s == pytest.approx(0.301) and late.error_s == pytest.approx(0.003 + 1e-4 * 99.994)


def test_samples_leave_the_window_by_age_and_by_count() -> None:
    estimator = OffsetEstimator(window_s=10.0, samples=2, rate_bound=0.0)
    estimator.add(1, 0.0, 0.0, 0.001)  # the tightest, pushed out by count
    estimator.add(1, 1.0, 1.0, 1.01)
    estimator.add(1, 2.0, 2.0, 2.02)
    estimate = estimator.estimate(1, 2.02)
    assert estimate is not None and estimate.error_s == pytest.approx(0.005)
    assert estimator.estimate(1, 100.0) is None  # all older than the window
    assert estimator.measured() == set()
    assert estimator.estimate(7, 0.0) is None  # never measured


@pytest.mark.parametrize(
    "exchange",
    [(1.0, 1.0, 0.5), (math.nan, 1.0, 2.0), (1.0, math.inf, 2.0), (-UNKNOWN_EPOCH_S, 1.0, 2.0)],
    ids=["negative-rtt", "nan", "inf", "before-the-epoch"],
)
def test_an_exchange_that_bounds_nothing_is_rejected_and_counted(exchange: tuple[float, ...]) -> None:
    estimator = OffsetEstimator()
    assert not estimator.add(1, *exchange)
    assert estimator.rejected == 1 and estimator.measured() == set()


def test_bounds_default_until_measured_then_the_estimate_and_a_rate_limited_warning(
    caplog: pytest.LogCaptureFixture,
) -> None:
    estimator = OffsetEstimator(rate_bound=0.0)
    bounds = ClockBounds(estimator, default_bound_s=0.004, max_offset_s=0.05, robot_id=0)
    bounds.refresh(0.0)
    assert bounds.correction(3) == (0.0, 0.004)
    assert bounds.ahead_s == 0.004
    estimator.add(3, 0.5, 0.801, 0.502)
    with caplog.at_level(logging.WARNING, logger="swarm.clock_sync"):
        bounds.refresh(0.6)  # within REFRESH_S of the last: nothing recomputed
        assert bounds.correction(3) == (0.0, 0.004)
        for t in np.arange(1.0, 1.0 + clock_sync.WARN_INTERVAL_S, 1.0):
            bounds.refresh(float(t))
    offset, error = bounds.correction(3)
    assert offset == pytest.approx(0.3) and error == pytest.approx(0.001)
    assert bounds.ahead_s == pytest.approx(0.301)
    assert bounds.over_limit == {3}
    assert bounds.warnings == 1  # one line per peer per WARN_INTERVAL_S
    assert [r.getMessage() for r in caplog.records] == [
        "robot 0: robot 3's clock is +0.3000 s off (+- 0.0010 s), beyond swarm.max_clock_offset_s = 0.05 s: "
        "its ages carry that bound"
    ]
    bounds.refresh(1.0 + clock_sync.WARN_INTERVAL_S)
    assert bounds.warnings == 2


def test_a_peer_within_the_limit_is_not_warned_about() -> None:
    estimator = OffsetEstimator(rate_bound=0.0)
    bounds = ClockBounds(estimator, default_bound_s=0.004, max_offset_s=0.05, robot_id=0)
    estimator.add(3, 0.0, 0.02, 0.002)
    bounds.refresh(1.0)
    assert bounds.warnings == 0 and bounds.over_limit == set()


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("clock_offset_bound_s", -0.001, "swarm.clock_offset_bound_s: must be a number >= 0"),
        ("max_clock_offset_s", 0, "swarm.max_clock_offset_s: must be a number > 0"),
        ("max_clock_offset_s", "1s", "swarm.max_clock_offset_s: must be a number"),
    ],
)
def test_scenario_fields_are_validated_with_their_names(
    tmp_path: Path, field: str, value: object, message: str
) -> None:
    path = tmp_path / "s.toml"
    base = PLANE.read_text()
    rendered = f'"{value}"' if isinstance(value, str) else repr(value)
    path.write_text(base.replace("[swarm]", f"[swarm]\n{field} = {rendered}", 1) if "[swarm]" in base
                    else base + f"\n[swarm]\n{field} = {rendered}\n")  # fmt: skip
    with pytest.raises(ScenarioError, match="^" + message.replace(".", r"\.")):
        load_scenario(path)


def test_scenario_defaults() -> None:
    swarm = load_scenario(PLANE).swarm
    assert swarm.clock_offset_bound_s == 0.005 and swarm.max_clock_offset_s == 0.05


# ---------------------------------------------------------------------------------- the rule's ball


def _view(t_sent: float, error_s: float) -> NeighbourView:
    return NeighbourView(
        np.zeros(1, dtype=np.intp), np.array([[0.5, 0.0]]), np.array([t_sent]), np.array([1], dtype=np.intp),
        np.array([0.05]), np.array([0.1]), np.array([error_s]),
    )  # fmt: skip


def test_the_ball_covers_every_true_age_within_the_clock_error() -> None:
    window, vmax, drift_speed = 0.5, 20.0, 1.5
    plain = _view(1.0, 0.0)
    for t in (0.9, 1.0, 1.05, 1.2, 1.6, 3.0):  # newer-than-now, fresh, old, beyond the window
        for error in (0.01, 0.1, 0.3):
            ball = _view(1.0, error).uncertainty(t, window, vmax, drift_speed)[0]
            for true_age_shift in np.linspace(-error, error, 21):
                # the truth: the ball of the true age, plus predicting along the drift over the wrong age
                need = plain.uncertainty(t + true_age_shift, window, vmax)[0]
                need += drift_speed * abs(true_age_shift)
                assert ball >= need - 1e-12, (t, error, true_age_shift)
    assert _view(1.0, 0.0).uncertainty(1.2, window, vmax, drift_speed)[0] == pytest.approx(0.05 * 0.2)


def test_a_clock_error_only_lowers_the_rules_bound_on_the_distance() -> None:
    # the float path against the arrays with clock errors: tests/unit/test_networked_scalar.py
    surface = Plane()
    params = LawParams(k=[0.6, 0.8, 1.1], c=3.0, sensing_radius=0.6, safe_radius=0.4)
    x, omega = np.zeros((1, 3)), np.zeros((1, 2))
    hat, hat_rate = np.array([[2.0, 0.0]]), target_rate(surface.n)[None]
    bounds = []
    for error in (0.0, 0.05, 0.2):
        view = _view(0.98, error)
        step = advance(0.98, 1.0, x, omega, hat, hat_rate, view, surface, params, SafetyConfig())
        bounds.append(float(step.min_distance_bound[0]))
    assert bounds[0] > bounds[1] > bounds[2]


def test_an_offset_within_its_own_error_is_not_corrected_and_the_bound_covers_it() -> None:
    """One machine's namespaces: the offset is 0 and each estimate is noise within its error. The
    peer's stamps are then used as they are, with |offset| + error as the bound, so the law's
    prediction of that peer does not jitter along the drift at every refresh."""
    estimator = OffsetEstimator(rate_bound=0.0)
    bounds = ClockBounds(estimator, default_bound_s=0.004, max_offset_s=0.05, robot_id=0)
    estimator.add(3, 0.0, 0.0013, 0.004)  # offset -0.0007, error 0.002: 0 is within it
    estimator.add(4, 0.0, 0.0313, 0.004)  # offset +0.0293, error 0.002: a real offset
    bounds.refresh(1.0)
    offset_3, error_3 = bounds.correction(3)
    assert offset_3 == 0.0 and error_3 == pytest.approx(0.0027)
    offset_4, error_4 = bounds.correction(4)
    assert offset_4 == pytest.approx(0.0293) and error_4 == pytest.approx(0.002)
