"""Which span and robots the recorder judges (issue 13): a restarted robot is not judged while it is
dead, a late RobotState stamped t = 0 is not a starting point, a target heard late does not cut the
trajectory, and metrics.json and the report say what was judged. Pure, no Zenoh."""

from __future__ import annotations

import numpy as np
import pytest
from test_recorder_resample import SWARM, _feed, _feed_target

from lab.report import format_objectives
from recorder.recorder import InitialStates, Recording, recorder_metrics, resample
from swarm.messages import RobotState, TargetState, keys

R = 0.4
DRIFT = np.array([1.0, -1.0])


def _initial(ids, omega0) -> InitialStates:
    return InitialStates(
        robot_ids=tuple(ids), x0=np.zeros((len(ids), 3)), omega0=np.asarray(omega0, dtype=float),
        drift_rad_s=DRIFT, target_omega0=np.zeros(2),
    )  # fmt: skip


def _restarted_robot_crossing_its_ghost() -> Recording:
    """Robot 1 dies at t = 2 s (seq 1..100) at Omega (2, 1) and its restarted process (seq from 1,
    accepted from its third message on, ``swarm.messages.SequenceGuard``) reports from t = 4 s at
    (4, -1); robot 0, at (3, 3 - t), crosses the straight line between those two points at t = 3 s,
    where nobody was. Before the death and after the restart the two are >= 1 rad apart."""
    rec = Recording([0, 1])
    _feed(rec, 0, np.arange(0.0, 6.0, 0.02), lambda t: (3.0, 3.0 - t))
    _feed(rec, 1, np.arange(0.0, 2.0, 0.02), lambda t: (2.0, 1.0), seq0=1)
    _feed(rec, 1, np.arange(4.0, 6.0, 0.02), lambda t: (4.0, -1.0), seq0=1)
    _feed_target(rec, np.arange(0.0, 6.0, 0.05))
    return rec


def test_a_restarted_robot_is_not_judged_between_its_death_and_its_successor() -> None:
    rec = _restarted_robot_crossing_its_ghost()
    arrays = resample(rec, 0.05)
    t = arrays["t"]
    dead = (t > 1.98) & (t < 4.04)
    assert np.all(np.isinf(arrays["min_pair_distance_interpolated"][dead]))
    assert np.all(arrays["heard"][dead, 1] == 0) and np.all(arrays["heard"][~dead, 1] == 1)
    assert float(arrays["min_pair_distance"].min()) > R
    judged = recorder_metrics(rec, arrays)["recorder"]["judged"]
    assert judged["restarted_not_judged_s"] == {"1": [[pytest.approx(1.98), pytest.approx(4.04)]]}
    assert "not judged while restarting: 1 in [1.98, 4.04] s" in format_objectives(
        {"recorder": {"judged": judged}}
    )


def test_the_ghost_would_breach_the_barrier_if_the_dead_robot_were_judged() -> None:
    # the same recording seen as one process (no restart): the straight line crosses robot 0
    rec = _restarted_robot_crossing_its_ghost()
    rec.drain()
    rec.restarts.clear()
    arrays = resample(rec, 0.05)
    assert float(arrays["min_pair_distance"].min()) < R


def test_a_robot_state_stamped_zero_after_the_first_diagnostics_is_not_a_starting_point() -> None:
    rec = Recording([0, 1])
    announce = RobotState(1, 1, 0.0, (0.5, 0.5), (0.0, 0.0)).to_bytes()
    rec.on_robot_state(announce, keys.omega(SWARM, 1), -0.5)
    _feed(rec, 0, np.arange(0.013, 3.0, 0.02), lambda t: (t, 2.0))  # within a grid step of 0: not "held"
    _feed(rec, 1, np.arange(1.0, 3.0, 0.02), lambda t: (t, 0.0), seq0=1)  # starts late: held until 1 s
    late = RobotState(1, 2, 0.0, (9.0, 9.0), (0.0, 0.0)).to_bytes()  # a restart announcing again
    rec.on_robot_state(late, keys.omega(SWARM, 1), 2.0)
    _feed_target(rec, np.arange(0.0, 3.0, 0.05))
    initial = _initial([0, 1], [[0.0, 2.0], [-1.0, -1.0]])
    arrays = resample(rec, 0.05, initial=initial)
    np.testing.assert_allclose(arrays["omega"][0, 1], [0.5, 0.5])  # the announcement before the epoch
    metrics = recorder_metrics(rec, arrays)["recorder"]
    assert metrics["initial_source"]["1"] == "announced"
    assert metrics["late_announcements_ignored"] == 1
    assert metrics["judged"]["held_until_first_record_s"] == {"1": pytest.approx(1.0)}


def test_a_target_heard_late_does_not_cut_the_trajectory() -> None:
    rec = Recording([0, 1])
    _feed(rec, 0, np.arange(0.0, 10.0, 0.02), lambda t: (t, 2.0))
    _feed(rec, 1, np.arange(0.0, 10.0, 0.02), lambda t: (t, 0.0))
    for k, t in enumerate(np.arange(6.0, 8.0, 0.05)):  # heard only in [6, 8) s (a starved recorder)
        rec.on_target(TargetState(k, t, tuple(DRIFT * t), tuple(DRIFT)).to_bytes(), keys.target(SWARM))
    arrays = resample(rec, 0.05, initial=_initial([0, 1], [[0.0, 2.0], [0.0, 0.0]]))
    assert arrays["t"][0] == 0.0 and arrays["t"][-1] == pytest.approx(9.95)
    np.testing.assert_allclose(arrays["omega_target"], arrays["t"][:, None] * DRIFT, atol=1e-12)
    judged = recorder_metrics(rec, arrays)["recorder"]["judged"]
    assert judged["span_s"] == [0.0, pytest.approx(9.95)]
    assert judged["target_filled_s"] == [[0.0, 6.0], [pytest.approx(7.95), pytest.approx(9.95)]]
    assert judged["robots"] == 2 and judged["robots_left_out"] == []


def test_starved_robots_that_stopped_reporting_early_are_left_out_not_fatal() -> None:
    # A third of the robots stop reporting at 3 s of a 10 s run; the others' trajectory is written.
    rec = Recording(list(range(6)))
    for i in range(6):
        end = 3.0 if i < 2 else 10.0
        _feed(rec, i, np.arange(0.0, end, 0.02), lambda t, i=i: (t, float(i)))
    _feed_target(rec, np.arange(0.0, 10.0, 0.05))
    arrays = resample(rec, 0.05, initial=_initial(range(6), [[0.0, float(i)] for i in range(6)]))
    assert list(arrays["robot_ids"]) == [2, 3, 4, 5] and arrays["t"][-1] > 9.9
    judged = recorder_metrics(rec, arrays)["recorder"]["judged"]
    assert judged["robots_left_out"] == [0, 1]
    assert "JUDGED: 4 robots over [0, 9.95] s; robots [0, 1] left out" in format_objectives(
        {"recorder": {"judged": judged}}
    )


def test_a_complete_run_prints_no_judged_line() -> None:
    rec = Recording([0, 1])
    _feed(rec, 0, np.arange(0.0, 2.0, 0.02), lambda t: (t, 2.0))
    _feed(rec, 1, np.arange(0.0, 2.0, 0.02), lambda t: (t, 0.0))
    _feed_target(rec, np.arange(0.0, 2.0, 0.05))
    arrays = resample(rec, 0.05, initial=_initial([0, 1], [[0.0, 2.0], [0.0, 0.0]]))
    judged = recorder_metrics(rec, arrays)["recorder"]["judged"]
    assert "JUDGED" not in format_objectives({"recorder": {"judged": judged}})
