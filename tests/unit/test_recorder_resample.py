"""Recorder bookkeeping and resampling on synthetic messages (pure, no Zenoh)."""

from __future__ import annotations

import numpy as np
import pytest

from recorder.recorder import Recording, RecordingError, recorder_metrics, resample
from swarm.messages import Diagnostics, RobotState, TargetState, keys

SWARM = "test"


def _diag(robot_id: int, seq: int, t: float, omega, min_distance: float = np.inf, dropped: int = 0) -> bytes:
    return Diagnostics(
        robot_id=robot_id, seq=seq, t_s=t, x=(t, 2 * t, 0.0), omega=omega, omega_hat=(t, 0.0),
        omega_rate=(1.0, -1.0), phi=(0.0, 0.0, 0.0), eta=(0.0, 0.0), u=(1.0, 0.0, 0.0),
        min_neighbour_distance=min_distance, neighbour_ids=(), link_dropped=dropped,
    ).to_bytes()


def _feed(rec: Recording, robot_id: int, times, omega_of, seq0: int = 0, skip=(), **kw) -> None:
    for k, t in enumerate(times):
        if k in skip:
            continue
        rec.on_diagnostics(_diag(robot_id, seq0 + k, t, omega_of(t), **kw), keys.diag(SWARM, robot_id))


def _feed_target(rec: Recording, times) -> None:
    for k, t in enumerate(times):
        rec.on_target(TargetState(k, t, (t, -t), (1.0, -1.0)).to_bytes(), keys.target(SWARM))


def test_resample_interpolates_each_robot_linearly_on_a_common_grid() -> None:
    rec = Recording([0, 1])
    # robot 0 at 50 Hz from t = 0.013, robot 1 at 30 Hz from t = 0.0; Omega linear in t
    _feed(rec, 0, np.arange(0.013, 2.0, 0.02), lambda t: (1.5 * t, 0.2))
    _feed(rec, 1, np.arange(0.0, 2.0, 1 / 30), lambda t: (1.5 * t + 0.5, 0.2))
    _feed_target(rec, np.arange(0.0, 2.1, 0.05))
    arrays = resample(rec, 0.05)
    t = arrays["t"]
    assert t[0] == pytest.approx(0.05) and np.allclose(np.diff(t), 0.05)
    assert t[-1] <= 2.0
    assert arrays["omega"].shape == (len(t), 2, 2)
    assert arrays["x"].shape == (len(t), 2, 3)
    np.testing.assert_allclose(arrays["omega"][:, 0, 0], 1.5 * t, atol=1e-12)
    np.testing.assert_allclose(arrays["omega"][:, 1, 0], 1.5 * t + 0.5, atol=1e-12)
    np.testing.assert_allclose(arrays["omega_target"], np.stack([t, -t], axis=1), atol=1e-12)
    np.testing.assert_allclose(arrays["min_pair_distance_interpolated"], 0.5, atol=1e-12)
    assert np.all(np.isinf(arrays["min_reported_neighbour_distance"]))
    np.testing.assert_allclose(arrays["min_pair_distance"], 0.5, atol=1e-12)
    assert list(arrays["robot_ids"]) == [0, 1]


def test_reported_distance_between_grid_instants_is_kept_and_wins_when_smaller() -> None:
    rec = Recording([0, 1])
    times = np.arange(0.0, 1.0, 0.01)
    _feed(rec, 0, times, lambda t: (0.0, 0.0), min_distance=0.6)
    # robot 1 reports one close approach at t = 0.43, between grid instants 0.4 and 0.45
    for k, t in enumerate(times):
        close = abs(t - 0.43) < 1e-9
        msg = _diag(1, k, t, (0.6, 0.0), min_distance=0.41 if close else 0.6)
        rec.on_diagnostics(msg, keys.diag(SWARM, 1))
    _feed_target(rec, np.arange(0.0, 1.0, 0.05))
    arrays = resample(rec, 0.05)
    slot = int(np.argmin(arrays["min_pair_distance"]))
    assert arrays["t"][slot] == pytest.approx(0.45)
    assert arrays["min_pair_distance"][slot] == pytest.approx(0.41)
    assert arrays["min_pair_distance_interpolated"][slot] == pytest.approx(0.6)


def test_gaps_are_counted_per_robot_and_bad_payloads_by_reason() -> None:
    rec = Recording([0, 1, 2])
    times = np.arange(0.0, 1.0, 0.02)
    _feed(rec, 0, times, lambda t: (t, 0.0))
    _feed(rec, 1, times, lambda t: (t, 1.0), skip={5, 6, 20}, dropped=7)
    rec.on_diagnostics(b"garbage", keys.diag(SWARM, 0))
    rec.on_diagnostics(_diag(1, 3, 0.5, (0.0, 0.0)), keys.diag(SWARM, 1))  # backwards
    rec.on_diagnostics(_diag(0, 999, 0.5, (0.0, 0.0)), keys.diag(SWARM, 1))  # id != key
    rec.on_robot_state(RobotState(0, 0, 1.0, (0, 0), (0, 0)).to_bytes(), keys.omega(SWARM, 0), 1.004)
    metrics = recorder_metrics(rec)
    summary = metrics["recorder"]
    assert summary["gaps_per_robot"] == {"0": 0, "1": 3}
    assert summary["gaps_total"] == 3
    assert summary["samples"]["diagnostics"] == 2 * len(times) - 3
    assert summary["rejected"] == {"magic": 1, "seq_backwards": 1, "id_mismatch": 1}
    assert summary["robots_missing"] == [2]
    assert summary["robot_state_latency_s"]["p50"] == pytest.approx(0.004)
    assert metrics["links"]["dropped"] == 7 and metrics["links"]["per_robot"]["1"]["dropped"] == 7
    _feed_target(rec, np.arange(0.0, 1.0, 0.05))
    assert list(resample(rec, 0.05)["robot_ids"]) == [0, 1]  # robot 2 left out, and named:
    assert recorder_metrics(rec)["recorder"]["robots_unrecorded"] == [2]
    with pytest.raises(RecordingError, match="no robot"):
        resample(Recording([0]), 0.05)


def test_resample_needs_the_target() -> None:
    rec = Recording([0])
    _feed(rec, 0, np.arange(0.0, 1.0, 0.02), lambda t: (t, 0.0))
    with pytest.raises(RecordingError, match="target"):
        resample(rec, 0.05)


def test_a_robot_lost_mid_run_is_left_out_and_named() -> None:
    rec = Recording([0, 1, 2])
    _feed(rec, 0, np.arange(0.0, 4.0, 0.02), lambda t: (t, 0.0))
    _feed(rec, 1, np.arange(0.0, 1.5, 0.02), lambda t: (t, 1.0))  # killed at 1.5 s
    _feed(rec, 2, np.arange(0.0, 4.0, 0.02), lambda t: (t, 2.0))
    _feed_target(rec, np.arange(0.0, 4.0, 0.05))
    arrays = resample(rec, 0.05)
    assert list(arrays["robot_ids"]) == [0, 2]
    assert arrays["t"][-1] > 3.9
    np.testing.assert_allclose(arrays["min_pair_distance"], 2.0)
    assert recorder_metrics(rec)["recorder"]["robots_lost"] == [1]


def test_robots_ending_at_slightly_different_times_are_not_lost() -> None:
    rec = Recording([0, 1, 2, 3])
    for i, end in enumerate((10.0, 9.2, 8.6, 10.0)):  # an overloaded machine: ends spread by ~1.4 s
        _feed(rec, i, np.arange(0.0, end, 0.02), lambda t, i=i: (t, float(i)))
    _feed_target(rec, np.arange(0.0, 10.0, 0.05))
    arrays = resample(rec, 0.05)
    assert list(arrays["robot_ids"]) == [0, 1, 2, 3]
    assert arrays["t"][-1] == pytest.approx(8.55)
